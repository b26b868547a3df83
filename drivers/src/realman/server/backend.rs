//! What the protocol server drives: the emulated controller's "firmware" behind a trait, and its
//! implementation over any `Arm + ForceTorqueSensor + Clock` port set.
//!
//! The server knows the protocol and the faults; a [`ControllerBackend`] knows the arm: it plans
//! `movej`/`movel` and reports their arrival, applies pass-through frames under the controller's
//! rules, reports force data in the controller's four frames, stops, latches errors, and moves
//! time forward. [`PortBackend`] does all that with nothing but the loop's own ports, so the
//! server can serve the physics twin, the in-crate kinematic rig, or anything else that
//! implements them.

use std::sync::Arc;

use nalgebra::Isometry3;
use thiserror::Error;
use tracing::{debug, warn};

use controllers::kinematics::Kinematics;
use controllers::{Arm, ArmState, Clock, ForceTorqueSensor, PortError, StopKind, Wrench, JOINTS};

use super::planner::{JointPlan, LinePlan};
use crate::realman::error::ControllerErrorCode;
use crate::realman::message::{CurrentTrajectory, ForceData};
use crate::realman::rules::{RuleViolation, StreamRules, RM65_MAX_JOINT_SPEED_DEG_S};

/// Why the backend could not do something.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum BackendError {
    #[error(transparent)]
    Port(#[from] PortError),
    #[error("{0}")]
    Refused(String),
}

/// The measured state the controller reports.
#[derive(Clone, Debug, PartialEq)]
pub struct BackendState {
    pub time_s: f64,
    pub joint_rad: [f64; JOINTS],
    /// Tool (TCP) pose in the work frame (= base).
    pub tcp_pose: Isometry3<f64>,
}

/// What happened to one pass-through frame.
#[derive(Clone, Debug, PartialEq)]
pub enum StreamOutcome {
    Applied,
    /// Not applied; the reason. The real controller drops such frames without a word; the
    /// protocol server answers them with an error reply (a silent stop is the worst failure
    /// for a closed loop).
    Ignored(String),
}

/// Static facts the connect handshake reports.
#[derive(Clone, Debug, PartialEq)]
pub struct ArmDescription {
    pub joint_min_rad: [f64; JOINTS],
    pub joint_max_rad: [f64; JOINTS],
    pub max_speed_rad_s: [f64; JOINTS],
    pub max_accel_rad_s2: [f64; JOINTS],
    /// Tool frame name and pose in the flange frame (what `get_current_tool_frame` reports).
    pub tool_name: String,
    pub flange_from_tool: Isometry3<f64>,
    pub payload_kg: f64,
}

/// The emulated controller, as the protocol server sees it.
pub trait ControllerBackend {
    /// Backend (simulated) time, seconds.
    fn now_s(&self) -> f64;
    /// Runs the arm forward to `time_s` (planned moves progress, physics steps).
    fn advance_to(&mut self, time_s: f64) -> Result<(), BackendError>;
    /// Called once per server iteration (at least every `tick_s`), after `advance_to`: the place
    /// for work that shares the server thread with the backend (see [`super::Sidecar`]).
    fn on_tick(&mut self) {}
    fn state(&mut self) -> Result<BackendState, BackendError>;
    fn force(&mut self) -> Result<ForceData, BackendError>;
    /// `clear_force_data`: the current reading becomes the zero of the external force.
    fn zero_force(&mut self) -> Result<(), BackendError>;
    /// One `movej_canfd` frame.
    fn stream_joints(&mut self, target_rad: &[f64; JOINTS]) -> Result<StreamOutcome, BackendError>;
    /// One `movep_canfd` frame.
    fn stream_pose(&mut self, pose: &Isometry3<f64>) -> Result<StreamOutcome, BackendError>;
    /// Starts a planned joint move; an error means `receive_state: false`.
    fn start_movej(
        &mut self,
        goal_rad: &[f64; JOINTS],
        speed_fraction: f64,
    ) -> Result<(), BackendError>;
    fn start_movel(
        &mut self,
        goal: &Isometry3<f64>,
        speed_fraction: f64,
    ) -> Result<(), BackendError>;
    /// `Some(reached)` once, when a planned move has ended.
    fn take_arrival(&mut self) -> Option<bool>;
    fn current_trajectory(&mut self) -> Result<CurrentTrajectory, BackendError>;
    fn stop(&mut self, kind: StopKind) -> Result<(), BackendError>;
    /// Latched system errors.
    fn errors(&self) -> Vec<ControllerErrorCode>;
    fn clear_errors(&mut self);
    fn description(&self) -> ArmDescription;
}

/// Tuning of [`PortBackend`]'s emulated firmware.
#[derive(Clone, Debug, PartialEq)]
pub struct PortBackendConfig {
    /// Planner output period (targets streamed to the arm port during planned moves).
    pub planner_step_s: f64,
    /// A planned move has arrived when every joint is this close to its goal...
    pub arrival_tolerance_rad: f64,
    /// ...within this long after the plan ends; otherwise it is reported as failed.
    pub settle_timeout_s: f64,
    pub rules: StreamRules,
    /// Frames closer together than this are judged for speed as if this far apart (the
    /// controller's own cycle), so network jitter does not get good frames dropped.
    pub stream_period_floor_s: f64,
    /// Relative tolerance on the 180 deg/s rule for the same reason.
    pub speed_tolerance: f64,
    /// After this long without frames, the next frame is judged against the measured position.
    pub stream_idle_s: f64,
    pub max_joint_accel_rad_s2: [f64; JOINTS],
    /// `movel` limits at 100 % speed.
    pub max_linear_speed_m_s: f64,
    pub max_linear_accel_m_s2: f64,
    pub max_angular_speed_rad_s: f64,
    pub tool_name: String,
    pub flange_from_tool: Isometry3<f64>,
    pub payload_kg: f64,
}

impl Default for PortBackendConfig {
    fn default() -> Self {
        Self {
            planner_step_s: 0.002,
            arrival_tolerance_rad: 0.2f64.to_radians(),
            settle_timeout_s: 2.0,
            rules: StreamRules::VENDOR,
            stream_period_floor_s: 0.01,
            speed_tolerance: 0.1,
            stream_idle_s: 0.5,
            // The controller reports joint_acc 100000 (0.001 deg/s^2) for every joint.
            max_joint_accel_rad_s2: [100f64.to_radians(); JOINTS],
            max_linear_speed_m_s: 0.25,
            max_linear_accel_m_s2: 0.5,
            max_angular_speed_rad_s: 1.0,
            tool_name: "Arm_Tip".into(),
            flange_from_tool: Isometry3::identity(),
            payload_kg: 0.0,
        }
    }
}

#[derive(Clone, Debug)]
enum Plan {
    Joint(JointPlan),
    Line {
        plan: LinePlan,
        /// IK of the goal, for the arrival test.
        goal_rad: [f64; JOINTS],
        last_rad: [f64; JOINTS],
    },
}

#[derive(Clone, Debug)]
struct Active {
    plan: Plan,
    settling_since: Option<f64>,
}

/// The emulated controller over a port set: `A` moves, `F` measures, `C` keeps (simulated) time.
pub struct PortBackend<A, F, C> {
    arm: A,
    ft: F,
    clock: C,
    kinematics: Option<Arc<dyn Kinematics>>,
    config: PortBackendConfig,
    active: Option<Active>,
    arrival: Option<bool>,
    last_frame: Option<(f64, [f64; JOINTS])>,
    zero_bias: Wrench,
    errors: Vec<ControllerErrorCode>,
    frames_applied: u64,
    frames_ignored: u64,
}

impl<A: Arm, F: ForceTorqueSensor, C: Clock> PortBackend<A, F, C> {
    /// `kinematics` is needed for `movel`, `movep_canfd` and the work/tool-frame force data;
    /// without it those commands are refused and the force data is sensor-frame only.
    pub fn new(
        arm: A,
        ft: F,
        clock: C,
        kinematics: Option<Arc<dyn Kinematics>>,
        config: PortBackendConfig,
    ) -> Self {
        Self {
            arm,
            ft,
            clock,
            kinematics,
            config,
            active: None,
            arrival: None,
            last_frame: None,
            zero_bias: Wrench::ZERO,
            errors: Vec::new(),
            frames_applied: 0,
            frames_ignored: 0,
        }
    }

    pub fn arm(&mut self) -> &mut A {
        &mut self.arm
    }

    /// The payload this controller reports (`get_current_tool_frame`); a served twin set up
    /// with the wrong one is how preflight's payload check is tested.
    pub fn set_payload_kg(&mut self, payload_kg: f64) {
        self.config.payload_kg = payload_kg;
    }

    pub fn ft(&mut self) -> &mut F {
        &mut self.ft
    }

    pub fn clock(&mut self) -> &mut C {
        &mut self.clock
    }

    /// Pass-through frames applied / ignored under the controller's rules.
    pub fn frame_counts(&self) -> (u64, u64) {
        (self.frames_applied, self.frames_ignored)
    }

    fn read(&mut self) -> Result<ArmState, BackendError> {
        Ok(self.arm.read_state()?)
    }

    fn latch(&mut self, code: u16) {
        let c = ControllerErrorCode(code);
        if !self.errors.contains(&c) {
            self.errors.push(c);
        }
    }

    fn finish_plan(&mut self, reached: bool) {
        self.active = None;
        self.arrival = Some(reached);
        debug!(reached, "planned move ended");
    }

    /// One planner step at `t`: the next target of the active plan, or the arrival test.
    fn plan_step(&mut self, t: f64) -> Result<(), BackendError> {
        let Some(active) = self.active.as_mut() else {
            return Ok(());
        };
        let (end_s, goal) = match &active.plan {
            Plan::Joint(p) => (p.end_s(), p.goal_rad),
            Plan::Line { plan, goal_rad, .. } => (plan.end_s(), *goal_rad),
        };
        if t < end_s {
            let target = match &mut active.plan {
                Plan::Joint(p) => p.sample(t),
                Plan::Line { plan, last_rad, .. } => {
                    let pose = plan.sample(t);
                    let Some(kin) = self.kinematics.as_ref() else {
                        return Err(BackendError::Refused("movel needs kinematics".into()));
                    };
                    match kin.solve_probe_ik(&pose, last_rad) {
                        Ok(q) => {
                            *last_rad = q;
                            q
                        }
                        Err(e) => {
                            warn!(error = %e, "movel: IK failed on the way; aborting the move");
                            self.latch(0x1003);
                            self.finish_plan(false);
                            return Ok(());
                        }
                    }
                }
            };
            self.arm.stream_joint_target(&target)?;
            return Ok(());
        }
        // Past the end of the plan: hold the goal and wait for the arm to settle on it.
        if active.settling_since.is_none() {
            active.settling_since = Some(t);
            self.arm.stream_joint_target(&goal)?;
        }
        let since = active.settling_since.unwrap_or(t);
        let q = self.read()?.joint_positions_rad;
        let err = q
            .iter()
            .zip(&goal)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
        if err <= self.config.arrival_tolerance_rad {
            self.finish_plan(true);
        } else if t - since > self.config.settle_timeout_s {
            warn!(
                error_deg = err.to_degrees(),
                "planned move did not settle on its goal"
            );
            self.finish_plan(false);
        }
        Ok(())
    }

    fn check_frame(&mut self, target: &[f64; JOINTS]) -> Result<Option<String>, BackendError> {
        if self.active.is_some() {
            return Ok(Some("a planned move is running".into()));
        }
        let now = self.clock.now_s();
        let reference = match self.last_frame {
            Some((t, q)) if now - t <= self.config.stream_idle_s => Some((now - t, q)),
            _ => None,
        };
        let (gap, from) = match reference {
            Some((gap, q)) => (gap, q),
            None => (f64::INFINITY, self.read()?.joint_positions_rad),
        };
        let period = gap.max(self.config.stream_period_floor_s);
        let mut rules = self.config.rules;
        rules.max_speed_deg_s *= 1.0 + self.config.speed_tolerance;
        let verdict = if gap.is_infinite() {
            // First frame of a phase: only the step and the limits apply.
            rules.check(&from, target, 0.0)
        } else {
            rules.check(&from, target, period)
        };
        Ok(verdict.err().map(|v: RuleViolation| v.to_string()))
    }
}

impl<A: Arm, F: ForceTorqueSensor, C: Clock> ControllerBackend for PortBackend<A, F, C> {
    fn now_s(&self) -> f64 {
        self.clock.now_s()
    }

    fn advance_to(&mut self, time_s: f64) -> Result<(), BackendError> {
        let step = self.config.planner_step_s.max(1e-4);
        loop {
            let now = self.clock.now_s();
            if now >= time_s - 1e-9 {
                return Ok(());
            }
            let next = if self.active.is_some() {
                (now + step).min(time_s)
            } else {
                time_s
            };
            self.plan_step(next)?;
            self.clock.wait_until(next)?;
            if self.clock.now_s() <= now {
                // A clock that does not move would spin this loop forever.
                return Err(BackendError::Refused(format!(
                    "backend clock did not advance past {now} s when asked for {next} s"
                )));
            }
        }
    }

    fn state(&mut self) -> Result<BackendState, BackendError> {
        let s = self.read()?;
        Ok(BackendState {
            time_s: s.time_s,
            joint_rad: s.joint_positions_rad,
            tcp_pose: s.tcp_pose,
        })
    }

    fn force(&mut self) -> Result<ForceData, BackendError> {
        let sample = self.ft.read_wrench()?;
        let force = sample.wrench;
        let zero = force - self.zero_bias;
        let (work_zero, tool_zero) = match &self.kinematics {
            Some(kin) => {
                let q = self.arm.read_state()?.joint_positions_rad;
                let base_from_sensor = kin.sensor_pose(&q);
                // Work frame: same point of action, axes of the base (the controller reports
                // the wrench components in the work frame's orientation).
                let rot_only = Isometry3::from_parts(
                    nalgebra::Translation3::identity(),
                    base_from_sensor.rotation,
                );
                let work = zero.transformed(&rot_only);
                let tool = zero.transformed(&kin.tool().sensor_from_probe.inverse());
                (work, tool)
            }
            None => (zero, zero),
        };
        Ok(ForceData {
            force,
            zero,
            work_zero,
            tool_zero,
        })
    }

    fn zero_force(&mut self) -> Result<(), BackendError> {
        self.zero_bias = self.ft.read_wrench()?.wrench;
        Ok(())
    }

    fn stream_joints(&mut self, target_rad: &[f64; JOINTS]) -> Result<StreamOutcome, BackendError> {
        if let Some(reason) = self.check_frame(target_rad)? {
            self.frames_ignored += 1;
            debug!(%reason, "movej_canfd frame ignored");
            return Ok(StreamOutcome::Ignored(reason));
        }
        self.arm.stream_joint_target(target_rad)?;
        self.last_frame = Some((self.clock.now_s(), *target_rad));
        self.frames_applied += 1;
        Ok(StreamOutcome::Applied)
    }

    fn stream_pose(&mut self, pose: &Isometry3<f64>) -> Result<StreamOutcome, BackendError> {
        let Some(kin) = self.kinematics.clone() else {
            return Ok(StreamOutcome::Ignored(
                "movep_canfd needs the arm's kinematics, which this backend lacks".into(),
            ));
        };
        let seed = match self.last_frame {
            Some((_, q)) => q,
            None => self.read()?.joint_positions_rad,
        };
        match kin.solve_probe_ik(pose, &seed) {
            Ok(q) => self.stream_joints(&q),
            Err(e) => {
                self.frames_ignored += 1;
                Ok(StreamOutcome::Ignored(format!("pose unreachable: {e}")))
            }
        }
    }

    fn start_movej(
        &mut self,
        goal_rad: &[f64; JOINTS],
        speed_fraction: f64,
    ) -> Result<(), BackendError> {
        let d = self.description();
        for (i, &g) in goal_rad.iter().enumerate() {
            if !g.is_finite() || g < d.joint_min_rad[i] || g > d.joint_max_rad[i] {
                return Err(BackendError::Refused(format!(
                    "joint {} goal {:.3} deg outside its limits",
                    i + 1,
                    g.to_degrees()
                )));
            }
        }
        // A planned move is a new command: after a stop the controller takes it once the arm
        // is at rest (streamed frames stay ignored until then, as after any stop).
        self.arm.resume()?;
        if self.active.is_some() {
            // A new plan replaces the old; its caller is told the old one did not arrive.
            self.finish_plan(false);
        }
        let now = self.clock.now_s();
        let start = self.read()?.joint_positions_rad;
        // The arm port screens targets with the pass-through rules too (the twin does), so the
        // planner stays below their speed limit even where a joint could go faster.
        let rule_speed = self.config.rules.max_speed_deg_s.to_radians() * 0.95;
        let speed = d.max_speed_rad_s.map(|v| v.min(rule_speed));
        let plan = JointPlan::new(
            start,
            *goal_rad,
            now,
            &speed,
            &d.max_accel_rad_s2,
            speed_fraction,
        );
        self.arrival = None;
        self.last_frame = None;
        self.active = Some(Active {
            plan: Plan::Joint(plan),
            settling_since: None,
        });
        Ok(())
    }

    fn start_movel(
        &mut self,
        goal: &Isometry3<f64>,
        speed_fraction: f64,
    ) -> Result<(), BackendError> {
        let Some(kin) = self.kinematics.clone() else {
            return Err(BackendError::Refused(
                "movel needs the arm's kinematics, which this backend lacks".into(),
            ));
        };
        self.arm.resume()?;
        let state = self.read()?;
        let plan = LinePlan::new(
            state.tcp_pose,
            *goal,
            self.clock.now_s(),
            self.config.max_linear_speed_m_s,
            self.config.max_angular_speed_rad_s,
            self.config.max_linear_accel_m_s2,
            speed_fraction,
        );
        // Walk the line before accepting it, as the controller plans before it answers: every
        // IK seeded from the previous point, 1 mm / 0.5 deg apart, so that the goal is reached
        // on the same branch the execution will follow (an IK from far away may not converge).
        let dist = (goal.translation.vector - state.tcp_pose.translation.vector).norm();
        let angle = state.tcp_pose.rotation.angle_to(&goal.rotation);
        let n = ((dist / 0.001).max(angle / 0.5f64.to_radians()).ceil() as usize).clamp(1, 2000);
        let mut goal_rad = state.joint_positions_rad;
        for k in 1..=n {
            let t = plan.start_s + plan.duration_s * (k as f64 / n as f64);
            let pose = if k == n { *goal } else { plan.sample(t) };
            goal_rad = kin.solve_probe_ik(&pose, &goal_rad).map_err(|e| {
                BackendError::Refused(format!(
                    "movel: pose {:.0} % along the line is unreachable: {e}",
                    100.0 * k as f64 / n as f64
                ))
            })?;
        }
        if self.active.is_some() {
            self.finish_plan(false);
        }
        self.arrival = None;
        self.last_frame = None;
        self.active = Some(Active {
            plan: Plan::Line {
                plan,
                goal_rad,
                last_rad: state.joint_positions_rad,
            },
            settling_since: None,
        });
        Ok(())
    }

    fn take_arrival(&mut self) -> Option<bool> {
        self.arrival.take()
    }

    fn current_trajectory(&mut self) -> Result<CurrentTrajectory, BackendError> {
        let s = self.read()?;
        Ok(match &self.active {
            None => CurrentTrajectory::None {
                joint_rad: s.joint_positions_rad,
            },
            Some(Active {
                plan: Plan::Joint(_),
                ..
            }) => CurrentTrajectory::MoveJ {
                joint_rad: s.joint_positions_rad,
            },
            Some(Active {
                plan: Plan::Line { .. },
                ..
            }) => CurrentTrajectory::MoveL { pose: s.tcp_pose },
        })
    }

    fn stop(&mut self, kind: StopKind) -> Result<(), BackendError> {
        if self.active.is_some() {
            self.finish_plan(false);
        }
        self.last_frame = None;
        self.arm.stop(kind)?;
        Ok(())
    }

    fn errors(&self) -> Vec<ControllerErrorCode> {
        self.errors.clone()
    }

    fn clear_errors(&mut self) {
        self.errors.clear();
    }

    fn description(&self) -> ArmDescription {
        let (min, max, speed) = match &self.kinematics {
            Some(k) => {
                let lim = k.joint_limits_rad();
                (
                    lim.map(|(lo, _)| lo),
                    lim.map(|(_, hi)| hi),
                    k.max_joint_speed_rad_s(),
                )
            }
            None => {
                let lim = self.config.rules.joint_limits_deg.map(f64::to_radians);
                (
                    lim.map(|l| -l),
                    lim,
                    RM65_MAX_JOINT_SPEED_DEG_S.map(f64::to_radians),
                )
            }
        };
        ArmDescription {
            joint_min_rad: min,
            joint_max_rad: max,
            max_speed_rad_s: speed,
            max_accel_rad_s2: self.config.max_joint_accel_rad_s2,
            tool_name: self.config.tool_name.clone(),
            flange_from_tool: self.config.flange_from_tool,
            payload_kg: self.config.payload_kg,
        }
    }
}

/// A boxed backend is a backend (lets an application pick one at run time).
impl<B: ControllerBackend + ?Sized> ControllerBackend for Box<B> {
    fn now_s(&self) -> f64 {
        (**self).now_s()
    }
    fn advance_to(&mut self, time_s: f64) -> Result<(), BackendError> {
        (**self).advance_to(time_s)
    }
    fn on_tick(&mut self) {
        (**self).on_tick()
    }
    fn state(&mut self) -> Result<BackendState, BackendError> {
        (**self).state()
    }
    fn force(&mut self) -> Result<ForceData, BackendError> {
        (**self).force()
    }
    fn zero_force(&mut self) -> Result<(), BackendError> {
        (**self).zero_force()
    }
    fn stream_joints(&mut self, target_rad: &[f64; JOINTS]) -> Result<StreamOutcome, BackendError> {
        (**self).stream_joints(target_rad)
    }
    fn stream_pose(&mut self, pose: &Isometry3<f64>) -> Result<StreamOutcome, BackendError> {
        (**self).stream_pose(pose)
    }
    fn start_movej(
        &mut self,
        goal_rad: &[f64; JOINTS],
        speed_fraction: f64,
    ) -> Result<(), BackendError> {
        (**self).start_movej(goal_rad, speed_fraction)
    }
    fn start_movel(
        &mut self,
        goal: &Isometry3<f64>,
        speed_fraction: f64,
    ) -> Result<(), BackendError> {
        (**self).start_movel(goal, speed_fraction)
    }
    fn take_arrival(&mut self) -> Option<bool> {
        (**self).take_arrival()
    }
    fn current_trajectory(&mut self) -> Result<CurrentTrajectory, BackendError> {
        (**self).current_trajectory()
    }
    fn stop(&mut self, kind: StopKind) -> Result<(), BackendError> {
        (**self).stop(kind)
    }
    fn errors(&self) -> Vec<ControllerErrorCode> {
        (**self).errors()
    }
    fn clear_errors(&mut self) {
        (**self).clear_errors()
    }
    fn description(&self) -> ArmDescription {
        (**self).description()
    }
}
