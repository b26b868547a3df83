//! Hybrid force/position control in the probe frame.
//!
//! Each of the six probe-frame axes is either position-controlled (it follows the commanded
//! relative motions under velocity and acceleration limits) or force-controlled (an admittance law
//! drives the wrench the probe applies on the tissue to its setpoint; commanded motions on such an
//! axis are added as feed-forward, so a policy can still ask for them). The paper's deployment
//! split — x, y, rx, ry by position, z and rz by the force module — is [`HybridConfig::paper`].
//!
//! The controller integrates a reference TCP pose and turns it into joint targets with IK seeded by
//! the previous target, so successive targets stay on one IK branch and move by small amounts.

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::kinematics::Kinematics;
use crate::ports::{ArmState, JOINTS};
use crate::primitives::RelativeMotion;
use crate::wrench::Wrench;

/// How one probe-frame axis is controlled.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum AxisMode {
    Position,
    Force,
}

/// Named selection presets, for scenario files.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ControlPreset {
    /// The paper's deployment split: x, y, rx, ry position; z, rz force.
    Paper,
    /// Only the normal force is regulated; every other axis is position-controlled.
    NormalForceOnly,
    /// No force control at all (free-space motion, calibration moves).
    PositionOnly,
}

impl ControlPreset {
    pub fn selection(self) -> [AxisMode; 6] {
        use AxisMode::{Force as F, Position as P};
        match self {
            ControlPreset::Paper => [P, P, F, P, P, F],
            ControlPreset::NormalForceOnly => [P, P, F, P, P, P],
            ControlPreset::PositionOnly => [P; 6],
        }
    }
}

/// Default of [`HybridConfig::guard_joint_margin_rad`], degrees.
pub const GUARD_JOINT_MARGIN_DEG: f64 = 8.0;
/// A refusal is reported once; the guard re-arms its event only after the targets moved this
/// far back out of the guarded region (a joint 0.5 deg clear of its margin, the dexterity 5 %
/// above its bound), so a policy leaning on a limit makes one event, not one per decision.
const GUARD_HYSTERESIS_RAD: f64 = 0.5 * std::f64::consts::PI / 180.0;
const GUARD_HYSTERESIS_SHARE: f64 = 0.05;

/// Default of [`HybridConfig::guard_min_dexterity_m`].
pub const GUARD_MIN_DEXTERITY_M: f64 = 0.012;

/// Parameters of the hybrid controller. Axes are `[x, y, z, rx, ry, rz]` of the probe frame.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct HybridConfig {
    /// Control rate; the loop calls `update` at this rate.
    pub rate_hz: f64,
    pub selection: [AxisMode; 6],
    /// Wrench the probe should apply to the tissue, about the TCP: N for x..z, N m for rx..rz.
    /// Only force-controlled axes use it. 4 N normal: robotic neck scans use a few newtons.
    pub wrench_setpoint: [f64; 6],
    /// Admittance gains: commanded velocity per unit wrench error (m/s/N, rad/s/(N m)). With
    /// ~10 N/mm tissue, 3e-3 m/s/N gives a ~35 ms force time constant (soft fat, ~2 N/mm:
    /// ~0.17 s), fast enough to follow a curved neck at scanning speed; the servo's ~5-10 ms of
    /// delay keeps it well damped.
    pub admittance_gain: [f64; 6],
    /// Wrench errors below this are ignored (sensor noise should not make the probe hunt).
    pub deadband: [f64; 6],
    /// Speed limits per axis (m/s, rad/s). 20 mm/s and ~9 deg/s: rotating about the probe face
    /// swings the wrist through ~0.3 m of lever, so a fast rotation turns servo lag into
    /// millimetres of indentation (newtons) at the face.
    pub max_speed: [f64; 6],
    /// Acceleration limits per axis (m/s^2, rad/s^2).
    pub max_accel: [f64; 6],
    /// Commanded motion not yet executed is capped at this many times the request, so a stream of
    /// decisions cannot wind up a large backlog that moves after the policy has changed its mind.
    pub max_backlog_m: f64,
    pub max_backlog_rad: f64,
    /// Motions that bring a joint closer to its limit than this are refused (the motion part
    /// of the tick is dropped, the force part kept where it alone is fine). Wider than the
    /// safety monitor's margin (3 deg), so that a policy pushing toward a limit meets a refusal
    /// with an event long before the monitor has to retract, and a retract still has joints
    /// free to back away with.
    pub guard_joint_margin_rad: f64,
    /// Motions that take the arm's dexterity ([`crate::kinematics::probe_dexterity_m`]) below
    /// this are refused the same way. Near the elbow and wrist singularities the control-rate
    /// IK stops converging and a straight retract stalls. 0 disables the guard.
    pub guard_min_dexterity_m: f64,
}

impl Default for HybridConfig {
    fn default() -> Self {
        Self::paper()
    }
}

impl HybridConfig {
    pub fn paper() -> Self {
        Self::with_preset(ControlPreset::Paper)
    }

    pub fn with_preset(preset: ControlPreset) -> Self {
        HybridConfig {
            rate_hz: 250.0,
            selection: preset.selection(),
            wrench_setpoint: [0.0, 0.0, 4.0, 0.0, 0.0, 0.0],
            admittance_gain: [1.0e-3, 1.0e-3, 3.0e-3, 0.15, 0.15, 0.15],
            deadband: [0.05, 0.05, 0.05, 0.002, 0.002, 0.002],
            max_speed: [0.02, 0.02, 0.02, 0.15, 0.15, 0.15],
            max_accel: [0.3, 0.3, 0.5, 2.0, 2.0, 2.0],
            max_backlog_m: 0.003,
            max_backlog_rad: 0.05,
            guard_joint_margin_rad: GUARD_JOINT_MARGIN_DEG.to_radians(),
            guard_min_dexterity_m: GUARD_MIN_DEXTERITY_M,
        }
    }

    /// Index and value of every force-controlled axis's setpoint.
    pub fn normal_force_setpoint_n(&self) -> Option<f64> {
        (self.selection[2] == AxisMode::Force).then_some(self.wrench_setpoint[2])
    }

    pub fn validate(&self) -> Result<(), ControlError> {
        let bad = |field: &'static str, why: &'static str| Err(ControlError::Config { field, why });
        if !(self.rate_hz.is_finite() && self.rate_hz > 0.0 && self.rate_hz <= 2000.0) {
            return bad("rate_hz", "expected 0 < rate_hz <= 2000");
        }
        for d in 0..6 {
            if !(self.max_speed[d].is_finite() && self.max_speed[d] > 0.0) {
                return bad("max_speed", "expected finite values > 0");
            }
            if !(self.max_accel[d].is_finite() && self.max_accel[d] > 0.0) {
                return bad("max_accel", "expected finite values > 0");
            }
            if !(self.admittance_gain[d].is_finite() && self.admittance_gain[d] >= 0.0) {
                return bad("admittance_gain", "expected finite values >= 0");
            }
            if !self.wrench_setpoint[d].is_finite() {
                return bad("wrench_setpoint", "expected finite values");
            }
            if !(self.deadband[d].is_finite() && self.deadband[d] >= 0.0) {
                return bad("deadband", "expected finite values >= 0");
            }
        }
        if !(self.guard_joint_margin_rad.is_finite()
            && (0.0..=0.5).contains(&self.guard_joint_margin_rad))
        {
            return bad("guard_joint_margin_rad", "expected 0 <= margin <= 0.5 rad");
        }
        if !(self.guard_min_dexterity_m.is_finite() && self.guard_min_dexterity_m >= 0.0) {
            return bad("guard_min_dexterity_m", "expected a finite value >= 0");
        }
        if self.selection[2] == AxisMode::Force && self.wrench_setpoint[2] < 0.0 {
            return bad(
                "wrench_setpoint",
                "a negative normal force would pull on the skin",
            );
        }
        Ok(())
    }
}

#[derive(Debug, Error, Clone, PartialEq)]
pub enum ControlError {
    #[error("hybrid controller config `{field}`: {why}")]
    Config {
        field: &'static str,
        why: &'static str,
    },
    #[error("no joint solution for the reference pose: {0}")]
    Ik(String),
}

/// The controller's state between ticks.
pub struct HybridController {
    config: HybridConfig,
    reference: Isometry3<f64>,
    q_target: [f64; JOINTS],
    /// Motion requested but not executed yet, probe frame.
    backlog: [f64; 6],
    motion_velocity: [f64; 6],
    force_velocity: [f64; 6],
    /// The guard refused the last tick's motion (for events on entry only).
    guarding: Option<Guard>,
    /// A refusal that started this tick, for the loop to log once.
    guard_started: Option<GuardRefusal>,
    /// Lowest dexterity the targets reached (for reports).
    min_dexterity_m: f64,
}

/// Why the guard refused a motion.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Guard {
    JointLimit,
    Dexterity,
}

/// What the guards make of one step.
struct Verdict {
    refusal: Option<GuardRefusal>,
    /// The step ends inside a guarded region or at its edge (refused or not).
    inside: bool,
    dexterity_m: f64,
}

/// A guard refusal: which guard, the value it saw and its bound (rad to the limit, or m).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GuardRefusal {
    pub guard: Guard,
    pub value: f64,
    pub bound: f64,
    /// The joint nearest its limit (joint-limit guard).
    pub joint: Option<usize>,
}

impl HybridController {
    /// Starts at the arm's measured state: the reference is the measured TCP pose.
    pub fn new(config: HybridConfig, state: &ArmState) -> Result<Self, ControlError> {
        config.validate()?;
        Ok(HybridController {
            config,
            reference: state.tcp_pose,
            q_target: state.joint_positions_rad,
            backlog: [0.0; 6],
            motion_velocity: [0.0; 6],
            force_velocity: [0.0; 6],
            guarding: None,
            guard_started: None,
            min_dexterity_m: f64::INFINITY,
        })
    }

    /// The guard refusal that started on the last tick, if any (taken: reported once).
    pub fn take_guard_refusal(&mut self) -> Option<GuardRefusal> {
        self.guard_started.take()
    }

    /// Lowest dexterity of any target sent so far (m; infinity before the first check).
    pub fn min_dexterity_m(&self) -> f64 {
        self.min_dexterity_m
    }

    /// Whether moving the targets from `from` to `to` goes deeper into a guarded region: a
    /// joint inside its guard margin moving closer to its limit, or the dexterity below its
    /// bound and falling. Motions out of (or along the edge of) a region are always allowed, so
    /// the policy can back out of where it went.
    fn refusal(
        &self,
        kinematics: &dyn Kinematics,
        from: &[f64; JOINTS],
        to: &[f64; JOINTS],
    ) -> Verdict {
        let cfg = &self.config;
        let limits = kinematics.joint_limits_rad();
        let margin = cfg.guard_joint_margin_rad;
        let mut worst: Option<GuardRefusal> = None;
        let mut inside = false;
        for j in 0..JOINTS {
            let (lo, hi) = limits[j];
            let d_to = (to[j] - lo).min(hi - to[j]);
            let d_from = (from[j] - lo).min(hi - from[j]);
            inside |= d_to < margin + GUARD_HYSTERESIS_RAD;
            if d_to < margin && d_to < d_from - 1e-12 && worst.is_none_or(|w| d_to < w.value) {
                worst = Some(GuardRefusal {
                    guard: Guard::JointLimit,
                    value: d_to,
                    bound: margin,
                    joint: Some(j),
                });
            }
        }
        if cfg.guard_min_dexterity_m <= 0.0 {
            return Verdict {
                refusal: worst,
                inside,
                dexterity_m: f64::INFINITY,
            };
        }
        let d_to = crate::kinematics::probe_dexterity_m(&kinematics.probe_jacobian(to));
        inside |= d_to < cfg.guard_min_dexterity_m * (1.0 + GUARD_HYSTERESIS_SHARE);
        if worst.is_none() && d_to < cfg.guard_min_dexterity_m {
            let d_from = crate::kinematics::probe_dexterity_m(&kinematics.probe_jacobian(from));
            if d_to < d_from {
                worst = Some(GuardRefusal {
                    guard: Guard::Dexterity,
                    value: d_to,
                    bound: cfg.guard_min_dexterity_m,
                    joint: None,
                });
            }
        }
        Verdict {
            refusal: worst,
            inside,
            dexterity_m: d_to,
        }
    }

    pub fn config(&self) -> &HybridConfig {
        &self.config
    }

    pub fn period_s(&self) -> f64 {
        1.0 / self.config.rate_hz
    }

    /// The reference TCP pose the joint targets realise.
    pub fn reference(&self) -> &Isometry3<f64> {
        &self.reference
    }

    /// Queues a relative probe motion (probe frame) to be executed under the limits.
    pub fn command_motion(&mut self, motion: &RelativeMotion) {
        for d in 0..6 {
            let cap = if d < 3 {
                self.config.max_backlog_m
            } else {
                self.config.max_backlog_rad
            };
            self.backlog[d] = (self.backlog[d] + motion.0[d]).clamp(-cap, cap);
        }
    }

    /// Drops queued motion (the policy stopped, or the safety monitor took over).
    pub fn clear_motion(&mut self) {
        self.backlog = [0.0; 6];
        self.motion_velocity = [0.0; 6];
    }

    /// Motion not yet executed.
    pub fn backlog(&self) -> &[f64; 6] {
        &self.backlog
    }

    /// Changes the normal-force setpoint at run time (bounded by the caller's safety limits).
    pub fn set_normal_force_setpoint_n(&mut self, force_n: f64) {
        self.config.wrench_setpoint[2] = force_n.max(0.0);
    }

    /// One control tick: `contact` is the wrench of the tissue on the probe (probe frame, about
    /// the TCP, from [`crate::ft::contact_on_probe`]). Returns the next joint target.
    pub fn update(
        &mut self,
        kinematics: &dyn Kinematics,
        contact: &Wrench,
        dt_s: f64,
    ) -> Result<[f64; JOINTS], ControlError> {
        let cfg = &self.config;
        let applied = (-contact.to_vector6())
            .into_iter()
            .copied()
            .collect::<Vec<f64>>();
        let mut twist = [0.0; 6];
        for d in 0..6 {
            let vmax = cfg.max_speed[d];
            let dv = cfg.max_accel[d] * dt_s;
            // Motion part: trapezoidal approach to the backlog, never overshooting it.
            let rem = self.backlog[d];
            let stop_speed = (2.0 * cfg.max_accel[d] * rem.abs()).sqrt();
            let want = rem.signum() * vmax.min(stop_speed).min(rem.abs() / dt_s);
            let v_m = (self.motion_velocity[d] + (want - self.motion_velocity[d]).clamp(-dv, dv))
                .clamp(-vmax, vmax);
            let step = v_m * dt_s;
            let step = if rem >= 0.0 {
                step.clamp(0.0, rem)
            } else {
                step.clamp(rem, 0.0)
            };
            self.backlog[d] -= step;
            self.motion_velocity[d] = step / dt_s;
            // Force part: admittance on the wrench error.
            let mut v_f = 0.0;
            if cfg.selection[d] == AxisMode::Force {
                let mut err = cfg.wrench_setpoint[d] - applied[d];
                if err.abs() < cfg.deadband[d] {
                    err = 0.0;
                }
                let want_f = (cfg.admittance_gain[d] * err).clamp(-vmax, vmax);
                v_f = self.force_velocity[d] + (want_f - self.force_velocity[d]).clamp(-dv, dv);
                self.force_velocity[d] = v_f;
            }
            twist[d] = self.motion_velocity[d] + v_f;
        }
        let delta = Isometry3::from_parts(
            Translation3::new(twist[0] * dt_s, twist[1] * dt_s, twist[2] * dt_s),
            UnitQuaternion::from_scaled_axis(Vector3::new(twist[3], twist[4], twist[5]) * dt_s),
        );
        let next = self.reference * delta;
        let q = kinematics
            .solve_probe_ik(&next, &self.q_target)
            .map_err(ControlError::Ik)?;
        let verdict = self.refusal(kinematics, &self.q_target, &q);
        let Some(refused) = verdict.refusal else {
            // Leaving the guarded region (with hysteresis) re-arms the event.
            if !verdict.inside {
                self.guarding = None;
            }
            self.min_dexterity_m = self.min_dexterity_m.min(verdict.dexterity_m);
            self.reference = next;
            self.q_target = q;
            return Ok(q);
        };
        // Refused: the queued motion is dropped (the policy asked for it; it must ask for
        // something else), and the force part alone is kept if it does not go deeper either.
        if self.guarding != Some(refused.guard) {
            self.guard_started = Some(refused);
        }
        self.guarding = Some(refused.guard);
        self.clear_motion();
        let force_only = Isometry3::from_parts(
            Translation3::new(
                self.force_velocity[0] * dt_s,
                self.force_velocity[1] * dt_s,
                self.force_velocity[2] * dt_s,
            ),
            UnitQuaternion::from_scaled_axis(
                Vector3::new(
                    self.force_velocity[3],
                    self.force_velocity[4],
                    self.force_velocity[5],
                ) * dt_s,
            ),
        );
        let next = self.reference * force_only;
        if let Ok(q) = kinematics.solve_probe_ik(&next, &self.q_target) {
            let verdict = self.refusal(kinematics, &self.q_target, &q);
            if verdict.refusal.is_none() {
                self.min_dexterity_m = self.min_dexterity_m.min(verdict.dexterity_m);
                self.reference = next;
                self.q_target = q;
            }
        }
        Ok(self.q_target)
    }

    /// Re-anchors the reference at a measured state (after a stop, or to drop accumulated error).
    pub fn resync(&mut self, state: &ArmState) {
        self.reference = state.tcp_pose;
        self.q_target = state.joint_positions_rad;
        self.clear_motion();
        self.force_velocity = [0.0; 6];
        self.guarding = None;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kinematics::{probe_dexterity_m, ArmKinematics};
    use crate::primitives::RelativeMotion;
    use crate::testing::{down_pose_q, state_at, FencedKinematics};

    /// The Cartesian test arm with joint 0 (x) limited to `[-4, hi]`.
    fn fenced(hi: f64) -> FencedKinematics {
        FencedKinematics {
            joint: 0,
            range: (-4.0, hi),
        }
    }

    fn position_only() -> HybridConfig {
        HybridConfig::with_preset(ControlPreset::PositionOnly)
    }

    /// Runs `ticks` control ticks with no contact; returns the last target.
    fn run(c: &mut HybridController, kin: &dyn Kinematics, ticks: usize) -> [f64; JOINTS] {
        let mut q = [0.0; JOINTS];
        for _ in 0..ticks {
            q = c.update(kin, &Wrench::ZERO, 0.004).expect("IK");
        }
        q
    }

    #[test]
    fn a_motion_toward_a_joint_limit_stops_at_the_guard_margin_with_one_refusal() {
        let start = down_pose_q(0.0, 0.0, 0.2);
        let margin = position_only().guard_joint_margin_rad;
        // The limit 0.3 "rad" (metres on this arm) ahead: walking +x must stop at hi - margin.
        let kin = fenced(0.3);
        let mut c = HybridController::new(position_only(), &state_at(start, 0.0)).unwrap();
        let mut refusals = Vec::new();
        for _ in 0..400 {
            c.command_motion(&RelativeMotion([0.002, 0.0, 0.0, 0.0, 0.0, 0.0]));
            run(&mut c, &kin, 10);
            refusals.extend(c.take_guard_refusal());
        }
        let x = c.reference().translation.x;
        assert!(x <= 0.3 - margin + 1e-9, "walked to {x}");
        assert!(x > 0.3 - margin - 0.01, "stopped early at {x}");
        // One event on entering the guard, not one per tick.
        assert_eq!(refusals.len(), 1, "{refusals:?}");
        assert_eq!(refusals[0].guard, Guard::JointLimit);
        assert_eq!(refusals[0].joint, Some(0));
        // Backing out is allowed at once, and the backlog the refusal dropped does not return.
        c.command_motion(&RelativeMotion([-0.002, 0.0, 0.0, 0.0, 0.0, 0.0]));
        run(&mut c, &kin, 100);
        assert!((c.reference().translation.x - (x - 0.002)).abs() < 1e-6);
        // Leaning on the edge again from just inside the hysteresis is the same episode ...
        c.command_motion(&RelativeMotion([0.003, 0.0, 0.0, 0.0, 0.0, 0.0]));
        run(&mut c, &kin, 100);
        assert!(c.take_guard_refusal().is_none());
        // ... but coming back after leaving the region for good is a new refusal.
        for _ in 0..10 {
            c.command_motion(&RelativeMotion([-0.002, 0.0, 0.0, 0.0, 0.0, 0.0]));
            run(&mut c, &kin, 40);
        }
        for _ in 0..15 {
            c.command_motion(&RelativeMotion([0.002, 0.0, 0.0, 0.0, 0.0, 0.0]));
            run(&mut c, &kin, 40);
            refusals.extend(c.take_guard_refusal());
        }
        assert_eq!(refusals.len(), 2, "{refusals:?}");
    }

    #[test]
    fn a_zero_margin_guard_lets_the_motion_through() {
        let start = down_pose_q(0.0, 0.0, 0.2);
        let kin = fenced(0.3);
        let cfg = HybridConfig {
            guard_joint_margin_rad: 0.0,
            ..position_only()
        };
        let mut c = HybridController::new(cfg, &state_at(start, 0.0)).unwrap();
        for _ in 0..100 {
            c.command_motion(&RelativeMotion([0.002, 0.0, 0.0, 0.0, 0.0, 0.0]));
            run(&mut c, &kin, 40);
        }
        assert!(
            c.reference().translation.x > 0.19,
            "{}",
            c.reference().translation.x
        );
        assert!(c.take_guard_refusal().is_none());
    }

    #[test]
    fn the_dexterity_guard_refuses_motion_toward_the_rm65_elbow_singularity() {
        let model = std::sync::Arc::new(robot_models::KinematicModel::rm65b().unwrap());
        let kin = ArmKinematics::new(model);
        // The neck home pose with the elbow a little bent: moving the probe away from the base
        // (base +x, along the arm) straightens the elbow.
        let q = robot_models::RM65B_NECK_HOME_DEG.map(f64::to_radians);
        let d0 = probe_dexterity_m(&kin.probe_jacobian(&q));
        let cfg = HybridConfig {
            guard_min_dexterity_m: 0.8 * d0,
            guard_joint_margin_rad: 0.0,
            ..position_only()
        };
        let mut st = state_at(q, 0.0);
        st.tcp_pose = kin.probe_pose(&q);
        let mut c = HybridController::new(cfg.clone(), &st).unwrap();
        let outward = st.tcp_pose.rotation.inverse() * nalgebra::Vector3::x();
        let mut refused = None;
        let mut q_last = q;
        for _ in 0..300 {
            let d = outward * 0.002;
            c.command_motion(&RelativeMotion([d.x, d.y, d.z, 0.0, 0.0, 0.0]));
            for _ in 0..10 {
                q_last = c.update(&kin, &Wrench::ZERO, 0.004).unwrap();
            }
            refused = refused.or(c.take_guard_refusal());
        }
        let r = refused.expect("the guard never refused");
        assert_eq!(r.guard, Guard::Dexterity);
        let d_end = probe_dexterity_m(&kin.probe_jacobian(&q_last));
        // It holds at the bound (one tick's worth below at most), it does not sink toward zero.
        assert!(
            d_end > 0.95 * cfg.guard_min_dexterity_m,
            "{d_end} vs {}",
            cfg.guard_min_dexterity_m
        );
        assert!(c.min_dexterity_m() > 0.95 * cfg.guard_min_dexterity_m);
    }
}
