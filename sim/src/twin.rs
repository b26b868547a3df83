//! The twin: arm servos, a physics backend, tissue contact, F/T sensor and the rapier collision
//! world, advanced together on a fixed step.
//!
//! One step: the six servos advance toward their streamed targets and hand the backend their
//! reference; the backend moves the arm (kinematically for `rapier`, dynamically for `mujoco`);
//! the contact model sees the probe's true pose and twist and its wrench goes back to the
//! backend; the F/T model samples the backend's flange wrench when due; rapier refreshes arm
//! collisions at its own, lower rate. Nothing here reads a clock: same seed, same inputs, same
//! trace, bit for bit (on one machine and library build, for MuJoCo).

use std::sync::Arc;
use std::time::{Duration, Instant};

use controllers::{StopKind, Wrench, WrenchSample};
use nalgebra::{Isometry3, Vector3};
use robot_models::{FrameMotion, KinematicModel, SegmentPoses, DOF};

use crate::backend::build_backend;
use crate::collision_world::{Collision, CollisionWorld, Obstacle};
use crate::config::{LimitPolicy, TwinConfig};
use crate::contact::{ContactModel, ContactOutput};
use crate::engine::PhysicsEngine;
use crate::error::SimError;
use crate::ft_sensor::FtSensorModel;
use crate::physics::{JointCommand, JointState, PhysicsBackend};
use crate::servo::JointServo;

/// What became of one streamed frame.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct StreamOutcome {
    /// Per joint: the new target was taken (false: ignored under the vendor's step/speed rules).
    pub accepted: [bool; DOF],
    /// Some joint was clamped into its limits (with [`LimitPolicy::Clamp`]).
    pub clamped: bool,
    /// The arm is stopped: the whole frame was ignored.
    pub stopped: bool,
}

/// Counters over the twin's life.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct TwinStats {
    pub steps: u64,
    pub frames_received: u64,
    /// Joint-frames ignored under the vendor's 10 deg / 180 deg/s rules.
    pub joint_frames_ignored: u64,
    pub frames_clamped: u64,
    pub frames_while_stopped: u64,
    /// Hard stops at a position limit inside the servo model.
    pub limit_hits: u64,
    pub collision_updates: u64,
    /// Numerical blow-ups of the physics engine (each restarted the arm at rest on its
    /// reference; see [`PhysicsBackend::faults`]).
    pub physics_faults: u64,
}

/// Wall time spent per phase (only while profiling is on).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct StepProfile {
    pub steps: u64,
    /// The servo model and the physics backend's step (kinematics, or MuJoCo's dynamics).
    pub servo_and_kinematics: Duration,
    pub contact: Duration,
    pub ft: Duration,
    pub collision: Duration,
}

/// The physics twin of the RM65-B with F/T sensor and probe.
pub struct Twin {
    model: Arc<KinematicModel>,
    config: TwinConfig,
    contact: Box<dyn ContactModel>,
    seed: u64,
    steps: u64,
    servos: [JointServo; DOF],
    physics: Box<dyn PhysicsBackend>,
    last_contact: ContactOutput,
    ft: FtSensorModel,
    world: Option<CollisionWorld>,
    collision_every: u64,
    last_frame_s: Option<f64>,
    /// Joint angles at the last collision update: an arm that has not moved cannot have new
    /// collisions (obstacles are fixed), so rapier is skipped while it holds still.
    collision_q: Option<[f64; DOF]>,
    stats: TwinStats,
    profile: Option<StepProfile>,
    /// The kind of the last stop the arm received (cleared by `set_joint_positions`), so a
    /// safety report can tell an emergency stop in contact from a controlled one.
    last_stop: Option<StopKind>,
}

impl Twin {
    /// A twin at rest at the zero configuration, time 0, on the engine `config.physics` names.
    /// `seed` is the trial seed: the F/T sensor's random streams derive from it by name.
    pub fn new(
        model: Arc<KinematicModel>,
        config: TwinConfig,
        contact: Box<dyn ContactModel>,
        seed: u64,
    ) -> Result<Twin, SimError> {
        config.validate()?;
        let q0 = model.clamp_to_limits(&[0.0; DOF]);
        let physics = build_backend(model.clone(), &config, &q0)?;
        Self::with_physics(model, config, physics, contact, seed)
    }

    /// A twin on a backend of the caller's (`config.physics` is then not consulted; the
    /// backend is reset to the zero configuration here).
    pub fn with_physics(
        model: Arc<KinematicModel>,
        config: TwinConfig,
        physics: Box<dyn PhysicsBackend>,
        contact: Box<dyn ContactModel>,
        seed: u64,
    ) -> Result<Twin, SimError> {
        config.validate()?;
        let q0 = model.clamp_to_limits(&[0.0; DOF]);
        let servos =
            std::array::from_fn(|k| JointServo::new(model.joint_limits()[k], &config.servo, q0[k]));
        let collision_every = if config.collision.rate_hz > 0.0 {
            ((1.0 / (config.collision.rate_hz * config.step_s)).round() as u64).max(1)
        } else {
            0
        };
        let world = if collision_every > 0 {
            Some(CollisionWorld::new(
                &model,
                config.collision.pipeline,
                config.step_s * collision_every as f64,
            )?)
        } else {
            None
        };
        let ft = FtSensorModel::new(config.ft.clone(), seed)?;
        let mut twin = Twin {
            model,
            config,
            contact,
            seed,
            steps: 0,
            servos,
            physics,
            last_contact: ContactOutput::NONE,
            ft,
            world,
            collision_every,
            last_frame_s: None,
            collision_q: None,
            stats: TwinStats::default(),
            profile: None,
            last_stop: None,
        };
        twin.settle_at_current();
        Ok(twin)
    }

    /// Evaluates contact, sensor and collisions for the current state without advancing time.
    fn settle_at_current(&mut self) {
        let q = std::array::from_fn(|k| self.servos[k].q);
        self.physics.reset(&q);
        let t = self.time_s();
        self.evaluate_contact(t);
        self.ft.restart(t);
        let w = self.physics.flange_wrench();
        self.ft.update(t, self.config.step_s, &w);
        self.update_collisions(true);
    }

    /// Asks the contact model about the probe's current motion and hands its wrench to the
    /// backend.
    fn evaluate_contact(&mut self, t: f64) {
        let probe = self.physics.probe_motion();
        self.last_contact =
            self.contact
                .contact(&probe.pose, &probe.lin_vel_m_s, &probe.ang_vel_rad_s, t);
        self.physics
            .set_contact_wrench(&self.last_contact.wrench_on_probe_base);
    }

    /// Refreshes rapier's view of the arm unless (`force` aside) it has not moved since.
    fn update_collisions(&mut self, force: bool) {
        let Some(world) = &mut self.world else { return };
        let q = self.physics.joint_state().q_rad;
        if !force && self.collision_q == Some(q) {
            return;
        }
        world.update(self.physics.segment_poses());
        self.collision_q = Some(q);
        self.stats.collision_updates += 1;
    }

    pub fn model(&self) -> &Arc<KinematicModel> {
        &self.model
    }

    pub fn config(&self) -> &TwinConfig {
        &self.config
    }

    pub fn seed(&self) -> u64 {
        self.seed
    }

    /// Simulated seconds since construction (an exact multiple of the step).
    pub fn time_s(&self) -> f64 {
        self.steps as f64 * self.config.step_s
    }

    pub fn step_s(&self) -> f64 {
        self.config.step_s
    }

    /// The engine this twin runs on.
    pub fn physics(&self) -> PhysicsEngine {
        self.physics.engine()
    }

    /// Joint angles as the physics has them (what the encoders read).
    pub fn joint_positions(&self) -> [f64; DOF] {
        self.physics.joint_state().q_rad
    }

    pub fn joint_velocities(&self) -> [f64; DOF] {
        self.physics.joint_state().qd_rad_s
    }

    /// Joint accelerations over the last step.
    pub fn joint_accelerations(&self) -> [f64; DOF] {
        self.physics.joint_state().qdd_rad_s2
    }

    /// Where the servo model puts each joint now: the reference the physics follows (equal to
    /// [`Self::joint_positions`] with `rapier`; MuJoCo's arm tracks it with a small error).
    pub fn servo_reference(&self) -> JointState {
        JointState {
            q_rad: std::array::from_fn(|k| self.servos[k].q),
            qd_rad_s: std::array::from_fn(|k| self.servos[k].qd),
            qdd_rad_s2: std::array::from_fn(|k| self.servos[k].qdd),
        }
    }

    /// The targets the servos are heading for (last accepted frame).
    pub fn joint_targets(&self) -> [f64; DOF] {
        std::array::from_fn(|k| self.servos[k].target())
    }

    /// Effective servo limits (URDF limits times the configured scales).
    pub fn servo_speed_limits_rad_s(&self) -> [f64; DOF] {
        std::array::from_fn(|k| self.servos[k].max_speed_rad_s())
    }

    pub fn servo_accel_limits_rad_s2(&self) -> [f64; DOF] {
        std::array::from_fn(|k| self.servos[k].max_accel_rad_s2())
    }

    /// True probe TCP pose in `base` (ground truth).
    pub fn true_probe_pose(&self) -> Isometry3<f64> {
        self.physics.probe_motion().pose
    }

    /// Probe TCP `(linear, angular)` velocity in `base`.
    pub fn probe_velocity(&self) -> (Vector3<f64>, Vector3<f64>) {
        let p = self.physics.probe_motion();
        (p.lin_vel_m_s, p.ang_vel_rad_s)
    }

    /// Pose, twist and acceleration of the probe TCP.
    pub fn probe_motion(&self) -> &FrameMotion {
        self.physics.probe_motion()
    }

    /// Segment frames at the current configuration (base, then each joint's child).
    pub fn segment_poses(&self) -> &SegmentPoses {
        self.physics.segment_poses()
    }

    /// Every link's pose in `base` (visualisation).
    pub fn link_poses(&self) -> Vec<(String, Isometry3<f64>)> {
        self.model.link_poses(&self.joint_positions())
    }

    pub fn last_contact(&self) -> &ContactOutput {
        &self.last_contact
    }

    /// The held F/T sample (what the port returns).
    pub fn ft_sample(&self) -> Option<WrenchSample> {
        self.ft.latest()
    }

    /// The noise-free wrench at the last F/T input (ground truth).
    pub fn ft_true_wrench(&self) -> Wrench {
        self.ft.true_wrench()
    }

    pub fn ft_model(&self) -> &FtSensorModel {
        &self.ft
    }

    /// Interpenetrating shape pairs at the last collision update (empty with rapier off).
    pub fn collisions(&self) -> &[Collision] {
        self.world.as_ref().map_or(&[], |w| w.collisions())
    }

    /// Number of arm collision shapes in the rapier world (0 with rapier off).
    pub fn collision_shape_count(&self) -> usize {
        self.world.as_ref().map_or(0, |w| w.shape_count)
    }

    /// Segment `segment`'s body pose as rapier holds it (f32, last collision update), for
    /// visualising what collision detection sees.
    pub fn collision_body_pose(&self, segment: usize) -> Option<Isometry3<f64>> {
        self.world.as_ref().and_then(|w| w.body_pose(segment))
    }

    pub fn add_obstacle(&mut self, obstacle: &Obstacle) -> Result<(), SimError> {
        match &mut self.world {
            Some(w) => {
                w.add_obstacle(obstacle)?;
                self.update_collisions(true);
                Ok(())
            }
            None => Err(SimError::BadObstacle {
                name: obstacle.name.clone(),
                detail: "collision detection is off (collision.rate_hz = 0)".into(),
            }),
        }
    }

    pub fn stats(&self) -> TwinStats {
        let mut s = self.stats;
        s.steps = self.steps;
        s.limit_hits = self.servos.iter().map(|j| j.limit_hits).sum();
        s.physics_faults = self.physics.faults();
        s
    }

    /// Turns per-phase wall-clock accounting on or off (off by default; costs ~0.1 us/step).
    pub fn set_profiling(&mut self, on: bool) {
        self.profile = on.then(StepProfile::default);
    }

    pub fn profile(&self) -> Option<StepProfile> {
        self.profile
    }

    /// The kind of the last stop since the arm was last placed (an emergency stop sticks).
    pub fn last_stop_kind(&self) -> Option<StopKind> {
        self.last_stop
    }

    pub fn is_stopped(&self) -> bool {
        self.servos.iter().any(|s| s.is_stopped())
    }

    /// Teleports the arm to `q_rad` at rest (trial starts): targets follow, a stop is cleared,
    /// the contact model is reset and the F/T sensor restarts sampling now.
    pub fn set_joint_positions(&mut self, q_rad: &[f64; DOF]) -> Result<(), SimError> {
        self.check_limits(q_rad)?;
        for (s, &q) in self.servos.iter_mut().zip(q_rad) {
            s.reset(q);
        }
        self.last_frame_s = None;
        self.last_stop = None;
        self.contact.reset();
        self.settle_at_current();
        Ok(())
    }

    fn check_limits(&self, q_rad: &[f64; DOF]) -> Result<(), SimError> {
        for (k, (&q, l)) in q_rad.iter().zip(self.model.joint_limits()).enumerate() {
            if !q.is_finite() {
                return Err(SimError::NonFinite {
                    joint: k + 1,
                    value: q,
                });
            }
            if !l.contains(q) {
                return Err(SimError::OutOfLimits {
                    joint: k + 1,
                    value_rad: q,
                    lower_rad: l.lower_rad,
                    upper_rad: l.upper_rad,
                });
            }
        }
        Ok(())
    }

    /// One pass-through joint frame (RealMan `movej_canfd`), applied at the current time.
    pub fn stream_joint_target(
        &mut self,
        target_rad: &[f64; DOF],
    ) -> Result<StreamOutcome, SimError> {
        let now = self.time_s();
        self.stats.frames_received += 1;
        let mut target = *target_rad;
        let mut clamped = false;
        if let Err(e) = self.check_limits(&target) {
            match (&e, self.config.stream.out_of_limits) {
                (SimError::OutOfLimits { .. }, LimitPolicy::Clamp) => {
                    target = self.model.clamp_to_limits(&target);
                    clamped = true;
                    self.stats.frames_clamped += 1;
                }
                _ => return Err(e),
            }
        }
        if self.is_stopped() {
            self.stats.frames_while_stopped += 1;
            return Ok(StreamOutcome {
                accepted: [false; DOF],
                clamped,
                stopped: true,
            });
        }
        let period = self.last_frame_s.map(|t| (now - t).max(self.config.step_s));
        let mut accepted = [true; DOF];
        for k in 0..DOF {
            let step = (target[k] - self.servos[k].target()).abs();
            let too_fast =
                period.is_some_and(|p| step / p > self.config.stream.max_frame_speed_rad_s);
            if step > self.config.stream.max_frame_step_rad || too_fast {
                accepted[k] = false;
                self.stats.joint_frames_ignored += 1;
                tracing::debug!(
                    joint = k + 1,
                    step_rad = step,
                    "joint ignores frame (vendor step/speed rule)"
                );
            } else {
                self.servos[k].set_target(target[k], now, &self.config.servo);
            }
        }
        self.last_frame_s = Some(now);
        Ok(StreamOutcome {
            accepted,
            clamped,
            stopped: false,
        })
    }

    /// After a stop, once every joint has come to rest: tracking again, holding where it
    /// stopped (a controller takes new commands after a stop). `Err` with the reason while a
    /// joint is still braking. The stop stays on record ([`Self::last_stop_kind`]).
    pub fn resume(&mut self) -> Result<(), SimError> {
        if !self.is_stopped() {
            return Ok(());
        }
        if let Some(k) = self
            .servos
            .iter()
            .position(|s| s.is_stopped() && !s.is_at_rest_after_stop())
        {
            return Err(SimError::StillStopping { joint: k + 1 });
        }
        for s in &mut self.servos {
            let q = s.q;
            s.reset(q);
        }
        self.last_frame_s = None;
        Ok(())
    }

    /// Stops the arm; streamed frames are ignored until [`Self::set_joint_positions`] or
    /// [`Self::resume`].
    pub fn stop(&mut self, kind: StopKind) {
        // An emergency stop stays on record even if a slow one follows (a report must see it).
        if self.last_stop != Some(StopKind::Emergency) {
            self.last_stop = Some(kind);
        }
        for s in &mut self.servos {
            s.stop(kind, &self.config.servo);
        }
    }

    /// Advances the twin by one physics step.
    pub fn step(&mut self) {
        let dt = self.config.step_s;
        let t0 = self.time_s();
        let clock = self.profile.is_some().then(Instant::now);
        let start = self.servo_reference();
        for s in &mut self.servos {
            s.step(t0, dt);
        }
        let command = JointCommand {
            start,
            end: self.servo_reference(),
        };
        self.physics.step(&command);
        self.steps += 1;
        let t = self.time_s();
        let c1 = clock.map(|_| Instant::now());

        self.evaluate_contact(t);
        let c2 = clock.map(|_| Instant::now());

        if self.ft.needs_input(t) {
            let w = self.physics.flange_wrench();
            self.ft.update(t, dt, &w);
        }
        let c3 = clock.map(|_| Instant::now());

        if self.collision_every > 0 && self.steps % self.collision_every == 0 {
            self.update_collisions(false);
        }
        if let (Some(p), Some(c0), Some(c1), Some(c2), Some(c3)) =
            (&mut self.profile, clock, c1, c2, c3)
        {
            let c4 = Instant::now();
            p.steps += 1;
            p.servo_and_kinematics += c1 - c0;
            p.contact += c2 - c1;
            p.ft += c3 - c2;
            p.collision += c4 - c3;
        }
    }

    /// Steps until `time_s() >= until_s` (within a nanosecond, so grid times are hit exactly).
    pub fn step_until(&mut self, until_s: f64) -> Result<u64, SimError> {
        if !until_s.is_finite() {
            return Err(SimError::BadWait {
                target_s: until_s,
                detail: "not a finite time".into(),
            });
        }
        let mut n = 0;
        while self.time_s() < until_s - 1e-9 {
            self.step();
            n += 1;
        }
        Ok(n)
    }
}
