use nalgebra::{Isometry3, Matrix6, Translation3, Vector3, Vector6};
use serde::{Deserialize, Serialize};

use super::SafetyLimits;
use crate::kinematics::Kinematics;
use crate::ports::{Arm, ArmState, PortError, StopKind, WrenchSample, JOINTS};
use crate::wrench::Wrench;

/// Which rule fired.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Rule {
    ForceWarn,
    ForceHard,
    TorqueWarn,
    TorqueHard,
    TcpSpeed,
    TcpAngularSpeed,
    Workspace,
    JointLimit,
    FtStale,
    FtSaturated,
    FtUnavailable,
    ArmStale,
    ArmUnavailable,
    InvalidTarget,
    RetractFailed,
    /// The straight retract along -z was out of reach (a joint on its limit, a singularity):
    /// the monitor backs away on the nearest reachable path instead (logged once per retract).
    RetractOffPath,
    /// The straight retract was out of reach and the nearest reachable point did not back away
    /// either: the monitor moved the joints directly, along the damped least-squares motion that
    /// backs the probe off the skin fastest while no joint nears its limit (logged once per
    /// retract). The way out at joint limits and the elbow singularity.
    RetractJointSpace,
    /// Not a breach: the hybrid controller refused a motion that would bring a joint within its
    /// guard margin of a limit (the monitor's own margin plus room for a retract).
    NearJointLimit,
    /// Not a breach: the hybrid controller refused a motion that would take the arm below its
    /// dexterity bound (toward the elbow or wrist singularity).
    NearSingularity,
    /// The imager stopped delivering frames: the loop is blind and must not keep moving.
    ImageUnavailable,
    /// The controller could not produce a target (IK failure).
    ControlFailure,
    /// The F/T reading changed faster than contact can (bias jump, spike, broken gauge).
    FtJump,
    /// The F/T reading repeats itself exactly while the probe moves (stuck sensor).
    FtFrozen,
    /// Not a breach: the end-of-trial lift-off (the same retract, without an event).
    LiftOff,
}

impl Rule {
    pub fn name(self) -> &'static str {
        match self {
            Rule::ForceWarn => "force_warn",
            Rule::ForceHard => "force_hard",
            Rule::TorqueWarn => "torque_warn",
            Rule::TorqueHard => "torque_hard",
            Rule::TcpSpeed => "tcp_speed",
            Rule::TcpAngularSpeed => "tcp_angular_speed",
            Rule::Workspace => "workspace",
            Rule::JointLimit => "joint_limit",
            Rule::FtStale => "ft_stale",
            Rule::FtSaturated => "ft_saturated",
            Rule::FtUnavailable => "ft_unavailable",
            Rule::ArmStale => "arm_stale",
            Rule::ArmUnavailable => "arm_unavailable",
            Rule::InvalidTarget => "invalid_target",
            Rule::RetractFailed => "retract_failed",
            Rule::RetractOffPath => "retract_off_path",
            Rule::RetractJointSpace => "retract_joint_space",
            Rule::NearJointLimit => "near_joint_limit",
            Rule::NearSingularity => "near_singularity",
            Rule::ImageUnavailable => "image_unavailable",
            Rule::ControlFailure => "control_failure",
            Rule::FtJump => "ft_jump",
            Rule::FtFrozen => "ft_frozen",
            Rule::LiftOff => "lift_off",
        }
    }
}

/// What the monitor did about it.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SafetyAction {
    /// Logged; the command was passed (possibly trimmed).
    Warn,
    /// The monitor took over with a retract along -z of the probe.
    Retract,
    /// The arm was stopped.
    Stop,
}

/// One monitor event.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SafetyEvent {
    /// When the monitor decided (trial clock).
    pub time_s: f64,
    pub rule: Rule,
    /// The offending value and the limit, in the rule's unit (N, N m, m/s, rad/s, m, rad, s).
    /// NaN where the rule has no reading (`ft_unavailable`): `null` in JSON.
    #[serde(deserialize_with = "crate::nan_as_null::deserialize")]
    pub value: f64,
    #[serde(deserialize_with = "crate::nan_as_null::deserialize")]
    pub limit: f64,
    pub action: SafetyAction,
    /// Time of the measurement that showed the breach (for reaction-time statistics).
    pub measured_at_s: f64,
}

impl std::fmt::Display for SafetyEvent {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "t={:.3}s {} value={:.4} limit={:.4} -> {:?}",
            self.time_s,
            self.rule.name(),
            self.value,
            self.limit,
            self.action
        )
    }
}

/// The share of each joint's top speed a retract may ask for. A straight Cartesian retract near a
/// singularity asks for fast, accelerating joint motions; the servos then lag by different amounts
/// per joint and the probe leaves the line. Measured on the twin: a retract at 50 mm/s into the
/// RM65-B's elbow singularity asked for 60 % of joint 3's top speed and the probe swung 3 mm
/// *into* the skin (26 N measured, 42.8 N true). The retract slows down instead of asking more.
pub const RETRACT_JOINT_SPEED_SHARE: f64 = 0.25;
/// A straight retract step that needs this many times the joint motion per metre of the
/// joint-space step gives way to it (the exact path runs near a singularity).
const SINGULAR_PATH_FACTOR: f64 = 2.0;

/// A joint-space retreat direction: joint motion per metre of retreat, and the Jacobian it was
/// solved from.
type Retreat = (Vector6<f64>, Matrix6<f64>);

/// Largest joint change from `a` to `b` per metre of retreat `gained_m`.
fn joint_motion_per_m(a: &[f64; JOINTS], b: &[f64; JOINTS], gained_m: f64) -> f64 {
    let d = (0..JOINTS).map(|j| (b[j] - a[j]).abs()).fold(0.0, f64::max);
    d / gained_m.max(1e-12)
}

/// The share of each joint's acceleration limit the retract's speed ramp may ask for.
pub const RETRACT_ACCEL_SHARE: f64 = 1.0;
/// A retract that has not covered its distance after this many times its nominal duration (it
/// stalled at a singularity) ends with the same slow stop as a completed one.
pub const RETRACT_TIME_FACTOR: f64 = 4.0;

/// Where the monitor is in its life: armed, retracting (it owns the arm), or stopped (latched
/// until the next trial; nothing moves any more).
#[derive(Clone, Debug, PartialEq)]
pub enum MonitorMode {
    Armed,
    Retracting {
        /// The rule that started the retract.
        cause: Rule,
        from: Isometry3<f64>,
        since_s: f64,
        q_last: [f64; JOINTS],
        /// The straight path was left for the nearest reachable one.
        off_path: bool,
        /// The retract moved the joints directly ([`Rule::RetractJointSpace`]).
        joint_space: bool,
        /// How far along the retract path (back along the breach pose's -z) the last target
        /// aimed, metres.
        travelled_m: f64,
        /// Path speed of the last step and when it was taken: the retract accelerates along
        /// its path no faster than the slowest-to-follow joint allows.
        speed_m_s: f64,
        stepped_s: f64,
    },
    Stopped,
}

/// What to do with the proposed target this tick.
#[derive(Clone, Debug, PartialEq)]
pub enum Gate {
    /// Send this target (the proposal, or the proposal trimmed).
    Send([f64; JOINTS]),
    /// Send this monitor-generated retract target.
    Retract([f64; JOINTS]),
    /// Stop the arm now.
    Stop(StopKind),
    /// Already stopped: send nothing.
    Hold,
}

/// Everything the monitor looks at in one tick.
#[derive(Clone, Debug)]
pub struct SafetyInputs<'a> {
    pub now_s: f64,
    /// The latest arm state, or the error reading it gave.
    pub arm: Result<&'a ArmState, &'a PortError>,
    /// The latest F/T sample, or the error reading it gave.
    pub ft: Result<&'a WrenchSample, &'a PortError>,
    /// Gravity-compensated contact wrench on the probe (probe frame, about the TCP) computed from
    /// `ft`; ignored when `ft` is an error.
    pub contact: Wrench,
    /// Period between two commands, for speed checks.
    pub period_s: f64,
}

/// A run of bit-identical F/T readings (for the stuck-sensor rule).
#[derive(Clone, Debug, PartialEq)]
struct FrozenRun {
    /// Time of the first reading of the run.
    since_s: f64,
    /// TCP position when the run started, and the farthest it has moved since.
    start_m: nalgebra::Vector3<f64>,
    moved_m: f64,
}

/// The rules, with their latch state.
pub struct SafetyMonitor {
    limits: SafetyLimits,
    mode: MonitorMode,
    events: Vec<SafetyEvent>,
    last_sent: Option<[f64; JOINTS]>,
    warn_active: [bool; 2],
    /// The previous distinct F/T sample (time, raw wrench) for the plausibility rules.
    last_ft: Option<(f64, Wrench)>,
    /// The command period last seen (a retract's first target is one period along).
    period_s: f64,
    /// Contact force of the recent distinct F/T samples (time, N), for the rise rate.
    force_history: std::collections::VecDeque<(f64, f64)>,
    frozen: Option<FrozenRun>,
    /// When the last command was sent and how fast it moved the probe back along its own -z
    /// (m/s, 0 when it moved in): a retract starts no slower than that (see `start_retract`).
    retreat: Option<(f64, f64)>,
}

impl SafetyMonitor {
    pub fn new(limits: SafetyLimits) -> Self {
        SafetyMonitor {
            limits,
            mode: MonitorMode::Armed,
            events: Vec::new(),
            last_sent: None,
            warn_active: [false; 2],
            last_ft: None,
            period_s: 0.0,
            force_history: std::collections::VecDeque::new(),
            frozen: None,
            retreat: None,
        }
    }

    pub fn limits(&self) -> &SafetyLimits {
        &self.limits
    }

    pub fn mode(&self) -> &MonitorMode {
        &self.mode
    }

    pub fn events(&self) -> &[SafetyEvent] {
        &self.events
    }

    /// True once the monitor has taken over (retracting or stopped).
    pub fn tripped(&self) -> bool {
        self.mode != MonitorMode::Armed
    }

    fn event(
        &mut self,
        time_s: f64,
        rule: Rule,
        value: f64,
        limit: f64,
        action: SafetyAction,
        at: f64,
    ) {
        tracing::debug!(
            time_s,
            rule = rule.name(),
            value,
            limit,
            ?action,
            "safety event"
        );
        self.events.push(SafetyEvent {
            time_s,
            rule,
            value,
            limit,
            action,
            measured_at_s: at,
        });
    }

    /// Decides what reaches the arm this tick.
    pub fn gate(
        &mut self,
        kinematics: &dyn Kinematics,
        inputs: &SafetyInputs<'_>,
        proposed: Option<&[f64; JOINTS]>,
    ) -> Gate {
        let now = inputs.now_s;
        if inputs.period_s.is_finite() && inputs.period_s > 0.0 {
            self.period_s = inputs.period_s;
        }
        if self.mode == MonitorMode::Stopped {
            return Gate::Hold;
        }
        // Without a fresh arm state nothing can be planned, not even a retract: stop at once.
        let arm = match inputs.arm {
            Ok(a) => a,
            Err(_) => {
                self.event(
                    now,
                    Rule::ArmUnavailable,
                    f64::NAN,
                    0.0,
                    SafetyAction::Stop,
                    now,
                );
                self.mode = MonitorMode::Stopped;
                return Gate::Stop(StopKind::Emergency);
            }
        };
        let arm_age = now - arm.time_s;
        if arm_age > self.limits.arm_stale_s {
            self.event(
                now,
                Rule::ArmStale,
                arm_age,
                self.limits.arm_stale_s,
                SafetyAction::Stop,
                arm.time_s,
            );
            self.mode = MonitorMode::Stopped;
            return Gate::Stop(StopKind::Emergency);
        }
        if let MonitorMode::Retracting { .. } = self.mode {
            return self.retract_step(kinematics, now);
        }

        // Rules on the measurements.
        let mut breach: Option<(Rule, f64, f64, f64)> = None;
        let mut force_n = 0.0;
        match inputs.ft {
            Err(_) => breach = Some((Rule::FtUnavailable, f64::NAN, 0.0, now)),
            Ok(s) => {
                let age = now - s.time_s;
                force_n = inputs.contact.force_n.norm();
                let torque = inputs.contact.torque_nm.norm();
                if age > self.limits.ft_stale_s {
                    breach = Some((Rule::FtStale, age, self.limits.ft_stale_s, s.time_s));
                } else if s.overloaded {
                    breach = Some((
                        Rule::FtSaturated,
                        force_n,
                        self.limits.force_hard_n,
                        s.time_s,
                    ));
                } else if !(force_n.is_finite() && torque.is_finite()) {
                    breach = Some((Rule::FtUnavailable, f64::NAN, 0.0, s.time_s));
                } else if force_n > self.limits.force_hard_n {
                    breach = Some((Rule::ForceHard, force_n, self.limits.force_hard_n, s.time_s));
                } else if torque > self.limits.torque_hard_nm {
                    breach = Some((
                        Rule::TorqueHard,
                        torque,
                        self.limits.torque_hard_nm,
                        s.time_s,
                    ));
                } else if let Some(b) = self.plausibility(s, arm) {
                    // A reading that changes faster than contact can is the sensor's fault
                    // first; the force it shows is not to be extrapolated.
                    breach = Some(b);
                } else if let Some(pred) = self.force_ahead(s.time_s, force_n) {
                    breach = Some((Rule::ForceHard, pred, self.limits.force_hard_n, s.time_s));
                } else {
                    self.warn_level(
                        now,
                        s.time_s,
                        0,
                        Rule::ForceWarn,
                        force_n,
                        self.limits.force_warn_n,
                    );
                    self.warn_level(
                        now,
                        s.time_s,
                        1,
                        Rule::TorqueWarn,
                        torque,
                        self.limits.torque_warn_nm,
                    );
                }
            }
        }
        if let Some((rule, value, limit, at)) = breach {
            return self.start_retract(kinematics, arm, now, rule, value, limit, at);
        }

        let Some(proposed) = proposed else {
            return Gate::Hold;
        };
        // Rules on the proposal.
        if proposed.iter().any(|q| !q.is_finite()) {
            self.event(
                now,
                Rule::InvalidTarget,
                f64::NAN,
                0.0,
                SafetyAction::Stop,
                now,
            );
            self.mode = MonitorMode::Stopped;
            return Gate::Stop(StopKind::Slow);
        }
        let mut target = *proposed;
        let current_pose = arm.tcp_pose;
        // Above the warn force, nothing may press deeper: the only motion that passes is
        // straight back along the probe's -z. Dropping only the +z part (as this rule once did)
        // lets lateral moves and tilts through, and a tilt about the face presses its edge in:
        // random policies drove the true force from the warn level past the hard limit that way.
        if force_n > self.limits.force_warn_n {
            let pose = kinematics.probe_pose(&target);
            let rel = current_pose.inverse() * pose;
            let back_m = rel.translation.z.min(0.0);
            let moves = rel.translation.vector.xy().norm() > 0.0 || rel.rotation.angle() > 0.0;
            if rel.translation.z > 0.0 || moves {
                let back = current_pose * Translation3::new(0.0, 0.0, back_m);
                match kinematics.solve_probe_ik(&back, &target) {
                    Ok(q) => target = q,
                    Err(_) => target = self.last_sent.unwrap_or(arm.joint_positions_rad),
                }
            }
        }
        let limits = kinematics.joint_limits_rad();
        for (j, (lo, hi)) in limits.iter().enumerate() {
            let m = self.limits.joint_limit_margin_rad;
            if target[j] < lo + m || target[j] > hi - m {
                let dist = (target[j] - lo).min(hi - target[j]);
                return self.start_retract(kinematics, arm, now, Rule::JointLimit, dist, m, now);
            }
        }
        let pose = kinematics.probe_pose(&target);
        let p = pose.translation.vector;
        for i in 0..3 {
            if p[i] < self.limits.workspace_min_m[i] || p[i] > self.limits.workspace_max_m[i] {
                let out = (self.limits.workspace_min_m[i] - p[i])
                    .max(p[i] - self.limits.workspace_max_m[i]);
                return self.start_retract(kinematics, arm, now, Rule::Workspace, out, 0.0, now);
            }
        }
        let reference = self
            .last_sent
            .map(|q| kinematics.probe_pose(&q))
            .unwrap_or(current_pose);
        let dt = inputs.period_s.max(1e-6);
        let rel = reference.inverse() * pose;
        let speed = rel.translation.vector.norm() / dt;
        if speed > self.limits.max_tcp_speed_m_s {
            return self.start_retract(
                kinematics,
                arm,
                now,
                Rule::TcpSpeed,
                speed,
                self.limits.max_tcp_speed_m_s,
                now,
            );
        }
        let ang = rel.rotation.angle() / dt;
        if ang > self.limits.max_tcp_angular_speed_rad_s {
            return self.start_retract(
                kinematics,
                arm,
                now,
                Rule::TcpAngularSpeed,
                ang,
                self.limits.max_tcp_angular_speed_rad_s,
                now,
            );
        }
        self.retreat = Some((now, (-rel.translation.z / dt).max(0.0)));
        self.last_sent = Some(target);
        Gate::Send(target)
    }

    /// Ends a trial by lifting the probe off the skin: the breach retract (along -z of the probe
    /// from where it is, at the retract speed, then a slow stop) without a breach event, so a
    /// finished trial never leaves a stopped, unsupervised arm pressing on the patient. Only
    /// from `Armed`; otherwise the monitor already owns the arm.
    pub fn begin_lift_off(
        &mut self,
        kinematics: &dyn Kinematics,
        arm: &ArmState,
        now: f64,
    ) -> Gate {
        if self.mode != MonitorMode::Armed {
            return Gate::Hold;
        }
        let (from, q_last) = self.retract_origin(kinematics, arm);
        self.mode = MonitorMode::Retracting {
            cause: Rule::LiftOff,
            from,
            since_s: now,
            q_last,
            off_path: false,
            joint_space: false,
            travelled_m: 0.0,
            speed_m_s: 0.0,
            stepped_s: now - self.period(),
        };
        self.retract_step(kinematics, now)
    }

    /// The hard force rule with its lead: the force `force_lead_s` ahead, extrapolated from its
    /// rise over the last 20 ms (at most the physical rate `ft_max_rate_n_s`; faster is a jump,
    /// the plausibility rules' business). `Some(force)` when that, or the force now, is above
    /// the hard limit.
    fn force_ahead(&mut self, t: f64, force_n: f64) -> Option<f64> {
        const WINDOW_S: f64 = 0.02;
        if self.force_history.back().is_none_or(|(tb, _)| t > *tb) {
            self.force_history.push_back((t, force_n));
            while self.force_history.len() > 64
                || self
                    .force_history
                    .front()
                    .is_some_and(|(t0, _)| *t0 < t - WINDOW_S)
            {
                self.force_history.pop_front();
            }
        }
        let hard = self.limits.force_hard_n;
        if force_n > hard {
            return Some(force_n);
        }
        let (t0, f0) = *self.force_history.front()?;
        if t - t0 < 0.5 * WINDOW_S {
            return None;
        }
        let rate = ((force_n - f0) / (t - t0)).clamp(0.0, self.limits.ft_max_rate_n_s);
        let ahead = force_n + rate * self.limits.force_lead_s;
        (ahead > hard).then_some(ahead)
    }

    /// The F/T plausibility rules on a new distinct sample: a change faster than contact can make
    /// (`FtJump`), or bit-identical readings while the probe moves (`FtFrozen`). Works on the raw
    /// sensor-frame reading, so taring and gravity compensation cannot trigger it.
    fn plausibility(&mut self, s: &WrenchSample, arm: &ArmState) -> Option<(Rule, f64, f64, f64)> {
        let l = &self.limits;
        let Some((t_prev, w_prev)) = self.last_ft else {
            self.last_ft = Some((s.time_s, s.wrench));
            return None;
        };
        if s.time_s <= t_prev {
            // The same held sample again: nothing new to judge.
            return None;
        }
        self.last_ft = Some((s.time_s, s.wrench));
        let dt = s.time_s - t_prev;
        if l.ft_max_step_n > 0.0 {
            let df = (s.wrench.force_n - w_prev.force_n).norm();
            let allowed = l.ft_max_step_n + l.ft_max_rate_n_s * dt;
            if df > allowed {
                return Some((Rule::FtJump, df, allowed, s.time_s));
            }
        }
        if l.ft_max_step_nm > 0.0 {
            let dt_nm = (s.wrench.torque_nm - w_prev.torque_nm).norm();
            let allowed = l.ft_max_step_nm + l.ft_max_rate_nm_s * dt;
            if dt_nm > allowed {
                return Some((Rule::FtJump, dt_nm, allowed, s.time_s));
            }
        }
        if l.ft_frozen_s > 0.0 {
            let p = arm.tcp_pose.translation.vector;
            if s.wrench == w_prev {
                let run = self.frozen.get_or_insert(FrozenRun {
                    since_s: t_prev,
                    start_m: p,
                    moved_m: 0.0,
                });
                run.moved_m = run.moved_m.max((p - run.start_m).norm());
                let lasted = s.time_s - run.since_s;
                let since = run.since_s;
                if lasted >= l.ft_frozen_s && run.moved_m >= l.ft_frozen_motion_m {
                    return Some((Rule::FtFrozen, lasted, l.ft_frozen_s, since));
                }
                if l.ft_frozen_static_s > 0.0 && lasted >= l.ft_frozen_static_s {
                    return Some((Rule::FtFrozen, lasted, l.ft_frozen_static_s, since));
                }
            } else {
                self.frozen = None;
            }
        }
        None
    }

    /// A fault seen outside the monitor's own inputs (imager, controller): retract and stop.
    pub fn trip(
        &mut self,
        kinematics: &dyn Kinematics,
        arm: &ArmState,
        now: f64,
        rule: Rule,
    ) -> Gate {
        if self.mode != MonitorMode::Armed {
            return Gate::Hold;
        }
        self.start_retract(kinematics, arm, now, rule, f64::NAN, 0.0, now)
    }

    /// Logs a refusal the controller made on its own (its joint-limit or dexterity guard): a
    /// warning, since the command that reached the monitor was already safe.
    pub fn note_refusal(&mut self, now: f64, rule: Rule, value: f64, limit: f64) {
        self.event(now, rule, value, limit, SafetyAction::Warn, now);
    }

    fn warn_level(&mut self, now: f64, at: f64, slot: usize, rule: Rule, value: f64, limit: f64) {
        let above = value > limit;
        if above && !self.warn_active[slot] {
            self.event(now, rule, value, limit, SafetyAction::Warn, at);
        }
        self.warn_active[slot] = above;
    }

    #[allow(clippy::too_many_arguments)]
    fn start_retract(
        &mut self,
        kinematics: &dyn Kinematics,
        arm: &ArmState,
        now: f64,
        rule: Rule,
        value: f64,
        limit: f64,
        at: f64,
    ) -> Gate {
        self.event(now, rule, value, limit, SafetyAction::Retract, at);
        let (from, q_last) = self.retract_origin(kinematics, arm);
        // Continuity: where the controller was already backing the probe off (yielding to a
        // patient pushing in), the retract carries on at that speed and ramps up from there.
        // Starting it from rest slowed the probe for a tick while the push went on: measured
        // on the twin, 11.5 N to 12.05 N true force in the 4 ms after a hard-force retract
        // began, where the probe had been backing off at 20 mm/s (tests/safety_props.rs).
        let carried_m_s = self
            .retreat
            .filter(|(t, _)| now - t <= 1.5 * self.period())
            .map_or(0.0, |(_, v)| v.min(self.limits.retract_speed_m_s));
        self.mode = MonitorMode::Retracting {
            cause: rule,
            from,
            since_s: now,
            q_last,
            off_path: false,
            joint_space: false,
            travelled_m: 0.0,
            speed_m_s: carried_m_s,
            stepped_s: now - self.period(),
        };
        self.retract_step(kinematics, now)
    }

    /// Where a retract starts: the measured pose, or the last command where that is already
    /// further back along the probe's axis. A retracting servo lags its commands; starting from
    /// the measured pose would first send it *toward* the tissue, back to where it is, and a
    /// patient pushing in at that moment would meet a probe that briefly stops retreating.
    fn retract_origin(
        &self,
        kinematics: &dyn Kinematics,
        arm: &ArmState,
    ) -> (Isometry3<f64>, [f64; JOINTS]) {
        if let Some(q) = self.last_sent {
            let commanded = kinematics.probe_pose(&q);
            if (arm.tcp_pose.inverse() * commanded).translation.z < 0.0 {
                return (commanded, q);
            }
        }
        (arm.tcp_pose, arm.joint_positions_rad)
    }

    /// Moves the probe straight back along its own -z from where the breach found it, at the
    /// retract speed (slower where the arm cannot follow, see [`RETRACT_JOINT_SPEED_SHARE`]),
    /// then stops. The path depends only on the breach pose and the kinematics, so a noisy or
    /// faulty sensor cannot steer it.
    fn retract_step(&mut self, kinematics: &dyn Kinematics, now: f64) -> Gate {
        let MonitorMode::Retracting {
            cause,
            from,
            since_s,
            q_last,
            off_path,
            joint_space,
            travelled_m,
            speed_m_s,
            stepped_s,
        } = self.mode.clone()
        else {
            return Gate::Hold;
        };
        let distance = self.limits.retract_distance_m;
        let nominal_s = distance / self.limits.retract_speed_m_s.max(1e-6);
        let remaining = distance - travelled_m;
        // A micrometre short counts as done (the joint-space retreat gains what the joints give).
        if remaining <= 1e-6 || now - since_s > RETRACT_TIME_FACTOR * nominal_s {
            // The retract completed (or stalled past its time): the stop that ends it is booked
            // on the rule that started it.
            if cause != Rule::LiftOff {
                self.event(
                    now,
                    cause,
                    travelled_m,
                    distance,
                    SafetyAction::Stop,
                    since_s,
                );
            }
            self.mode = MonitorMode::Stopped;
            return Gate::Stop(StopKind::Slow);
        }
        let period = self.period();
        // The path speed ramps up at the acceleration every joint can follow and runs at the
        // retract speed after that. A path speed that jumps to its top at once asks each joint
        // for its own velocity step; the servos' acceleration limits then cut the fastest
        // joint's (the elbow's, near its singularity) and the probe leaves the line — measured
        // on the twin: 11 N of extra force in the first 40 ms of a lift-off at 50 mm/s. Late
        // ticks step over the time that passed (at most two periods), repeated ones hold.
        let dt = (now - stepped_s).min(2.0 * period);
        if dt <= 1e-12 {
            self.last_sent = Some(q_last);
            return Gate::Retract(q_last);
        }
        // One joint-space retreat direction per tick: it paces the ramp and is the step taken
        // where the straight path gives way.
        let direction = self.retreat_direction(kinematics, &from, &q_last);
        let accel = self.path_accel(kinematics, direction.as_ref());
        let speed = (speed_m_s + accel * dt).min(self.limits.retract_speed_m_s);
        let step = (speed * dt).clamp(0.0, remaining);
        if step <= 1e-12 {
            self.last_sent = Some(q_last);
            return Gate::Retract(q_last);
        }
        let travelled_before = travelled_m;
        let straight = self.straight_retract(kinematics, &from, travelled_m, step, &q_last);
        let mut now_off_path = off_path;
        let mut now_joint_space = joint_space;
        // A straight path that the joints can follow only at a crawl (a wrist or elbow
        // singularity ahead) gives way to the joint-space step where that backs off faster.
        // So does a straight step that needs much more joint motion per millimetre than the
        // joint-space one: near a singularity the exact path asks for large joint motions that
        // cancel at the probe, and any servo mismatch between them swings the probe by
        // millimetres (measured on the twin: 12 N to 35 N in 40 ms on a stretched arm).
        let straight = match straight {
            Some((q, ds)) => {
                match self.joint_space_retreat(kinematics, &from, &q_last, direction.as_ref(), step)
                {
                    Some((qj, gained))
                        if gained > ds
                            || (gained > 0.5 * ds
                                && joint_motion_per_m(&q_last, &q, ds)
                                    > SINGULAR_PATH_FACTOR
                                        * joint_motion_per_m(&q_last, &qj, gained)) =>
                    {
                        Some((qj, gained, true))
                    }
                    _ => Some((q, ds, false)),
                }
            }
            None => None,
        };
        let (q, travelled_m) = match straight {
            Some((q, ds, in_joint_space)) => {
                now_joint_space |= in_joint_space;
                (q, travelled_m + ds)
            }
            None => {
                let target = from * Translation3::new(0.0, 0.0, -(travelled_m + step));
                if let Some((q, gained)) =
                    self.joint_space_retreat(kinematics, &from, &q_last, direction.as_ref(), step)
                {
                    // Off the line: the distance counts what the probe really gained along the
                    // breach pose's -z.
                    now_joint_space = true;
                    (q, travelled_m + gained)
                } else if let Some(q) = self.off_path_retreat(kinematics, &from, &target, &q_last) {
                    // The path parameter moves on: the nearest reachable point keeps chasing
                    // the line, each one further off the skin than the last.
                    now_off_path = true;
                    (q, travelled_m + step)
                } else {
                    // No joint can move the probe off the skin any more (every one that could
                    // rests on its limit): hold still rather than push.
                    self.event(
                        now,
                        Rule::RetractFailed,
                        travelled_m,
                        distance,
                        SafetyAction::Stop,
                        now,
                    );
                    self.mode = MonitorMode::Stopped;
                    return Gate::Stop(StopKind::Emergency);
                }
            }
        };
        // The way out a retract takes is logged once; for the end-of-trial lift-off (not a
        // breach: the monitor takes nothing over) as a warning, so reports count it without
        // mistaking it for a takeover.
        let action = if cause == Rule::LiftOff {
            SafetyAction::Warn
        } else {
            SafetyAction::Retract
        };
        if now_off_path && !off_path {
            self.event(
                now,
                Rule::RetractOffPath,
                travelled_m,
                distance,
                action,
                now,
            );
        }
        if now_joint_space && !joint_space {
            self.event(
                now,
                Rule::RetractJointSpace,
                travelled_m,
                distance,
                action,
                now,
            );
        }
        self.mode = MonitorMode::Retracting {
            cause,
            from,
            since_s,
            q_last: q,
            off_path: now_off_path,
            joint_space: now_joint_space,
            travelled_m,
            speed_m_s: ((travelled_m - travelled_before) / dt).max(0.0),
            stepped_s: now,
        };
        self.last_sent = Some(q);
        Gate::Retract(q)
    }

    /// The command period (a retract's unit of time), with a floor for a first tick that has
    /// not seen one.
    fn period(&self) -> f64 {
        if self.period_s > 0.0 {
            self.period_s
        } else {
            1e-3
        }
    }

    /// How fast the retract's path speed may grow (m/s^2) at `q`: [`RETRACT_ACCEL_SHARE`] of
    /// the tightest joint acceleration limit, divided by how fast that joint must turn per
    /// metre of path (the damped inverse of the Jacobian along the breach pose's -z). Infinite
    /// for a model without acceleration limits.
    fn path_accel(&self, kinematics: &dyn Kinematics, direction: Option<&Retreat>) -> f64 {
        let accel = kinematics.max_joint_accel_rad_s2();
        if accel.iter().all(|a| a.is_infinite()) {
            return f64::INFINITY;
        }
        // The joint-space retreat's direction: where the straight path is well conditioned
        // it is that path's, near a singularity it stays bounded (the straight path then
        // crawls and the joint-space step takes over, at this acceleration).
        let Some((dq_ds, _)) = direction else {
            // No joint-space way back: the straight path (or nothing) is all there is, and the
            // speed share alone paces it.
            return f64::INFINITY;
        };
        (0..JOINTS)
            .map(|j| RETRACT_ACCEL_SHARE * accel[j] / dq_ds[j].abs().max(1e-9))
            .fold(f64::INFINITY, f64::min)
    }

    /// The largest share of its top speed any joint needs to go from `a` to `b` in one period.
    fn joint_speed_share(
        &self,
        kinematics: &dyn Kinematics,
        a: &[f64; JOINTS],
        b: &[f64; JOINTS],
    ) -> f64 {
        let speeds = kinematics.max_joint_speed_rad_s();
        let period = self.period();
        (0..JOINTS)
            .map(|j| (b[j] - a[j]).abs() / (speeds[j].max(1e-9) * period))
            .fold(0.0, f64::max)
    }

    /// The next point of the straight retract, `step` further than `travelled` or less where
    /// the joints would need more than [`RETRACT_JOINT_SPEED_SHARE`] of their top speed (near
    /// a singularity): the joint set and the distance gained. `None` when the path is out of
    /// reach or stalls there.
    fn straight_retract(
        &self,
        kinematics: &dyn Kinematics,
        from: &Isometry3<f64>,
        travelled: f64,
        step: f64,
        q_last: &[f64; JOINTS],
    ) -> Option<([f64; JOINTS], f64)> {
        let mut ds = step;
        for _ in 0..6 {
            let target = from * Translation3::new(0.0, 0.0, -(travelled + ds));
            let q = kinematics.solve_probe_ik(&target, q_last).ok()?;
            let share = self.joint_speed_share(kinematics, q_last, &q);
            if share <= RETRACT_JOINT_SPEED_SHARE {
                return Some((q, ds));
            }
            // Joint rates scale with the step: aim a little inside the share.
            ds *= 0.9 * RETRACT_JOINT_SPEED_SHARE / share;
            if ds < 1e-3 * step {
                return None;
            }
        }
        None
    }

    /// The next target of a retract whose straight path is out of reach: the nearest reachable
    /// joint set toward the path's next point, cut to [`RETRACT_JOINT_SPEED_SHARE`] of the joint
    /// speeds and within the TCP speed limits, accepted only if it moves the probe further back along the retract axis
    /// (never toward the skin). `None` when no such step exists: the caller stops in place.
    ///
    /// Why not stop at once: an emergency stop holds the probe where it is, and a patient who
    /// keeps breathing or moving then presses into a rigid probe (measured on the twin: 15-40 N
    /// after a retract at a wrist limit failed).
    fn off_path_retreat(
        &self,
        kinematics: &dyn Kinematics,
        from: &Isometry3<f64>,
        target: &Isometry3<f64>,
        q_last: &[f64; JOINTS],
    ) -> Option<[f64; JOINTS]> {
        let nearest = kinematics.nearest_probe_ik(target, q_last)?;
        if nearest.iter().any(|v| !v.is_finite()) {
            return None;
        }
        let period = self.period();
        // The largest fraction of the step that keeps every joint within its share.
        let share = self.joint_speed_share(kinematics, q_last, &nearest);
        let scale = if share > RETRACT_JOINT_SPEED_SHARE {
            RETRACT_JOINT_SPEED_SHARE / share
        } else {
            1.0
        };
        let limits = kinematics.joint_limits_rad();
        let q: [f64; JOINTS] = std::array::from_fn(|j| {
            (q_last[j] + (nearest[j] - q_last[j]) * scale).clamp(limits[j].0, limits[j].1)
        });
        let before = kinematics.probe_pose(q_last);
        let after = kinematics.probe_pose(&q);
        let back_before = (from.inverse() * before).translation.z;
        let back_after = (from.inverse() * after).translation.z;
        // At least a micrometre further off the skin, or it is not a retreat.
        if back_after.is_nan() || back_after >= back_before - 1e-6 {
            return None;
        }
        let step = before.inverse() * after;
        if step.translation.vector.norm() / period > self.limits.max_tcp_speed_m_s
            || step.rotation.angle() / period > self.limits.max_tcp_angular_speed_rad_s
        {
            return None;
        }
        Some(q)
    }

    /// The joint motion per metre of retreat along the breach pose's -z that the joint-space
    /// retreat takes from `q`, and the Jacobian there. The damped least-squares solution of a
    /// weighted task: backing off along -z (weight 1), keeping the probe's lateral position and
    /// orientation (lighter weights, so the retreat wins where they conflict), with every joint
    /// that would come within half the limit margin of its limit locked in turn. Damping keeps
    /// it bounded at a singularity, where the IK of the full pose stops converging but the one
    /// direction that matters is still open. `None` when no unlocked joint backs the probe off.
    fn retreat_direction(
        &self,
        kinematics: &dyn Kinematics,
        from: &Isometry3<f64>,
        q: &[f64; JOINTS],
    ) -> Option<Retreat> {
        const LATERAL_WEIGHT: f64 = 0.3;
        const ROTATION_WEIGHT_M: f64 = crate::kinematics::DEXTERITY_LEVER_M;
        const DAMPING: f64 = 0.02;
        let back = -(from.rotation * Vector3::z());
        let side_a = from.rotation * Vector3::x();
        let side_b = from.rotation * Vector3::y();
        let jac = kinematics.probe_jacobian(q);
        let jv = jac.fixed_view::<3, 6>(0, 0).into_owned();
        let jw = jac.fixed_view::<3, 6>(3, 0).into_owned();
        // Task rows: retreat, two lateral directions, three rotations.
        let mut task = Matrix6::zeros();
        task.set_row(0, &(back.transpose() * jv));
        task.set_row(1, &(side_a.transpose() * jv * LATERAL_WEIGHT));
        task.set_row(2, &(side_b.transpose() * jv * LATERAL_WEIGHT));
        for r in 0..3 {
            task.set_row(3 + r, &(jw.row(r) * ROTATION_WEIGHT_M));
        }
        let want = Vector6::new(1.0, 0.0, 0.0, 0.0, 0.0, 0.0);
        let limits = kinematics.joint_limits_rad();
        let guard = 0.5 * self.limits.joint_limit_margin_rad;
        let mut locked = [false; JOINTS];
        let mut dq = Vector6::zeros();
        for _ in 0..=JOINTS {
            let mut a = task;
            for (j, &l) in locked.iter().enumerate() {
                if l {
                    a.set_column(j, &Vector6::zeros());
                }
            }
            let normal = a.transpose() * a + Matrix6::identity() * (DAMPING * DAMPING);
            dq = normal.cholesky()?.solve(&(a.transpose() * want));
            // A joint whose step would take it (further) into its guard band is locked, and the
            // task solved again by the others.
            let mut newly = false;
            for j in 0..JOINTS {
                if locked[j] {
                    continue;
                }
                let (lo, hi) = limits[j];
                let toward_low = dq[j] < 0.0 && q[j] - lo < 2.0 * guard + 1e-9;
                let toward_high = dq[j] > 0.0 && hi - q[j] < 2.0 * guard + 1e-9;
                if toward_low || toward_high {
                    locked[j] = true;
                    newly = true;
                }
            }
            if !newly {
                break;
            }
        }
        let rate = (task.row(0) * dq)[0];
        if !(rate.is_finite() && rate > 1e-9) {
            return None;
        }
        Some((dq / rate, jac))
    }

    /// The next target of a retract whose straight path is out of reach or crawls (a joint on
    /// its limit, the elbow or wrist singularity): a step of the joints themselves along
    /// [`Self::retreat_direction`], `step_m` back along the breach pose's -z or as much of it as
    /// they allow. The step is cut to [`RETRACT_JOINT_SPEED_SHARE`] and the TCP speed limits,
    /// and accepted only if forward kinematics confirms the probe backed away. Returns the
    /// joints and the distance gained along -z; `None` when no joint can back it away.
    fn joint_space_retreat(
        &self,
        kinematics: &dyn Kinematics,
        from: &Isometry3<f64>,
        q_last: &[f64; JOINTS],
        direction: Option<&Retreat>,
        step_m: f64,
    ) -> Option<([f64; JOINTS], f64)> {
        if q_last.iter().any(|v| !v.is_finite()) || step_m <= 0.0 {
            return None;
        }
        let (dq, jac) = direction?;
        let limits = kinematics.joint_limits_rad();
        let guard = 0.5 * self.limits.joint_limit_margin_rad;
        // At most one period's worth at the retract speed (a stalled straight retract leaves a
        // catch-up distance that must not become one jump).
        let period = self.period();
        let step_m = step_m.min(self.limits.retract_speed_m_s * period);
        let mut scale = step_m;
        let dq_try: [f64; JOINTS] = std::array::from_fn(|j| dq[j] * scale);
        let zero = [0.0; JOINTS];
        let share = self.joint_speed_share(kinematics, &zero, &dq_try);
        if share > RETRACT_JOINT_SPEED_SHARE {
            scale *= RETRACT_JOINT_SPEED_SHARE / share;
        }
        // The TCP motion a step makes (lateral drift and rotation included), kept inside 90 %
        // of the speed limits: the linear prediction from the Jacobian sets the scale, forward
        // kinematics below confirms the result.
        let twist = jac * dq * scale;
        let lin = twist.fixed_rows::<3>(0).norm() / period;
        let ang = twist.fixed_rows::<3>(3).norm() / period;
        let cap = (0.9 * self.limits.max_tcp_speed_m_s / lin.max(1e-12))
            .min(0.9 * self.limits.max_tcp_angular_speed_rad_s / ang.max(1e-12))
            .min(1.0);
        scale *= cap;
        let q: [f64; JOINTS] = std::array::from_fn(|j| {
            let (lo, hi) = limits[j];
            let v = q_last[j] + dq[j] * scale;
            // Never past the limit itself (a locked joint does not move; a free one stays
            // inside its guard band unless it already was there).
            let low = lo.max((lo + guard).min(q_last[j]));
            let high = hi.min((hi - guard).max(q_last[j]));
            v.clamp(low, high.max(low))
        });
        let before = kinematics.probe_pose(q_last);
        let after = kinematics.probe_pose(&q);
        let back_before = (from.inverse() * before).translation.z;
        let back_after = (from.inverse() * after).translation.z;
        if !back_after.is_finite() || back_after >= back_before - 1e-7 {
            return None;
        }
        let moved = before.inverse() * after;
        if moved.translation.vector.norm() / period > self.limits.max_tcp_speed_m_s
            || moved.rotation.angle() / period > self.limits.max_tcp_angular_speed_rad_s
        {
            return None;
        }
        Some((q, back_before - back_after))
    }
}

/// The `Arm` port behind the monitor. Controllers get this, never the raw port.
pub struct SafeArm<'a> {
    arm: &'a mut dyn Arm,
    monitor: SafetyMonitor,
    commands_sent: u64,
    stop_sent: bool,
}

impl<'a> SafeArm<'a> {
    pub fn new(arm: &'a mut dyn Arm, limits: SafetyLimits) -> Self {
        SafeArm {
            arm,
            monitor: SafetyMonitor::new(limits),
            commands_sent: 0,
            stop_sent: false,
        }
    }

    pub fn read_state(&mut self) -> Result<ArmState, PortError> {
        self.arm.read_state()
    }

    pub fn monitor(&self) -> &SafetyMonitor {
        &self.monitor
    }

    /// See [`SafetyMonitor::note_refusal`].
    pub fn note_refusal(&mut self, now: f64, rule: Rule, value: f64, limit: f64) {
        self.monitor.note_refusal(now, rule, value, limit);
    }

    /// Motion commands that reached the port.
    pub fn commands_sent(&self) -> u64 {
        self.commands_sent
    }

    pub fn stopped(&self) -> bool {
        self.stop_sent
    }

    /// Gates `proposed` and carries out the verdict on the port. A port error while sending is
    /// answered with a stop attempt and returned.
    pub fn command(
        &mut self,
        kinematics: &dyn Kinematics,
        inputs: &SafetyInputs<'_>,
        proposed: Option<&[f64; JOINTS]>,
    ) -> Result<Gate, PortError> {
        let gate = self.monitor.gate(kinematics, inputs, proposed);
        self.carry_out(&gate)?;
        Ok(gate)
    }

    /// Sends a verdict to the port. A failed send is answered with an emergency stop attempt
    /// (unless a stop was already sent) and returned; if that stop fails too, both are named.
    fn carry_out(&mut self, gate: &Gate) -> Result<(), PortError> {
        let sent = match gate {
            Gate::Send(q) | Gate::Retract(q) => {
                self.commands_sent += 1;
                self.arm.stream_joint_target(q)
            }
            Gate::Stop(kind) => {
                self.stop_sent = true;
                self.arm.stop(*kind)
            }
            Gate::Hold => Ok(()),
        };
        let Err(e) = sent else {
            return Ok(());
        };
        if self.stop_sent {
            return Err(e);
        }
        self.stop_sent = true;
        match self.arm.stop(StopKind::Emergency) {
            Ok(()) => Err(e),
            Err(stop) => {
                tracing::error!(%e, %stop, "the emergency stop after a failed send failed too");
                Err(PortError::Other {
                    port: "arm",
                    detail: format!("{e}; the emergency stop after it failed too: {stop}"),
                })
            }
        }
    }

    /// Starts the end-of-trial lift-off (see [`SafetyMonitor::begin_lift_off`]) and sends its
    /// first target; later ticks go through [`Self::command`] as usual.
    pub fn begin_lift_off(
        &mut self,
        kinematics: &dyn Kinematics,
        arm: &ArmState,
        now: f64,
    ) -> Result<Gate, PortError> {
        let gate = self.monitor.begin_lift_off(kinematics, arm, now);
        match &gate {
            Gate::Retract(q) => {
                self.commands_sent += 1;
                self.arm.stream_joint_target(q)?;
            }
            Gate::Stop(kind) => {
                self.stop_sent = true;
                self.arm.stop(*kind)?;
            }
            _ => {}
        }
        Ok(gate)
    }

    /// Reports an outside fault to the monitor and carries out its retract.
    pub fn trip(
        &mut self,
        kinematics: &dyn Kinematics,
        arm: &ArmState,
        now: f64,
        rule: Rule,
    ) -> Result<Gate, PortError> {
        let gate = self.monitor.trip(kinematics, arm, now, rule);
        self.carry_out(&gate)?;
        Ok(gate)
    }

    /// Ends the trial: a slow stop unless the monitor already stopped the arm.
    pub fn finish(&mut self) -> Result<(), PortError> {
        if self.stop_sent {
            return Ok(());
        }
        self.stop_sent = true;
        self.arm.stop(StopKind::Slow)
    }
}
