//! The closed-loop episode: one trial, given the ports.
//!
//! The same function runs on the twin and on the real arm. Three rates interleave on one clock:
//! the control tick (hybrid controller -> safety monitor -> arm, e.g. 250 Hz), and the policy step
//! (capture a frame, decide, queue a motion, e.g. 30 Hz). In the twin, waiting on the clock steps
//! the physics; on hardware it sleeps.

use serde::{Deserialize, Serialize};

use crate::ft::{contact_on_probe, normal_force_n};
use crate::hybrid::{HybridConfig, HybridController};
use crate::kinematics::Kinematics;
use crate::ports::{
    Arm, ArmState, Clock, Decision, ForceTorqueSensor, Frame, GoalJudge, Imager, Observation,
    Policy, PortError, WrenchSample,
};
use crate::primitives::{ActionCalibration, RelativeMotion};
use crate::protocol::{GoalArrival, GoalProtocol, PrematureStop, StopOutcome};
use crate::safety::{Gate, MonitorMode, Rule, SafeArm, SafetyEvent, SafetyInputs, SafetyLimits};
use crate::wrench::Wrench;

/// When the loop captures frames.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum ImageCapture {
    /// When the policy or an observer (a recorder) uses them.
    #[default]
    Auto,
    /// Every policy step, whoever looks (image faults must be exercised, or timing measured).
    Always,
}

/// Timing and budget of one trial.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EpisodeConfig {
    /// Policy decisions per second (the paper ran ~15-30).
    pub policy_rate_hz: f64,
    /// Frames and actions in the policy's context (paper: c = 4).
    pub context_frames: usize,
    /// Step budget (decisions).
    pub max_steps: u64,
    /// Time budget from the first decision (paper: 100 s).
    pub max_time_s: f64,
    /// Force control alone before the first decision, to establish contact.
    pub settle_time_s: f64,
    /// Holding still in free air at the start, the F/T offset is averaged over this long and
    /// removed afterwards (as `clear_force_data` does on the real arm). 0 disables taring.
    pub tare_time_s: f64,
    /// A tare offset above this means the probe already touches something, or a faulty sensor:
    /// the trial does not start.
    pub tare_max_force_n: f64,
    pub premature_stop: PrematureStop,
    pub capture_images: ImageCapture,
    /// Half-width of the band around the normal-force setpoint for "time outside the band".
    pub force_band_n: f64,
    /// At the end of a trial the monitor lifts the probe off the skin (its retract, without a
    /// breach event) before the arm stops: a stopped arm left on the neck is unsupervised, and a
    /// patient leaning into it would meet a rigid probe.
    pub lift_off_at_end: bool,
}

impl Default for EpisodeConfig {
    fn default() -> Self {
        EpisodeConfig {
            policy_rate_hz: 30.0,
            context_frames: 4,
            max_steps: 3000,
            max_time_s: 100.0,
            settle_time_s: 1.5,
            tare_time_s: 0.1,
            tare_max_force_n: 3.0,
            premature_stop: PrematureStop::Fail,
            capture_images: ImageCapture::Auto,
            force_band_n: 2.0,
            lift_off_at_end: true,
        }
    }
}

impl EpisodeConfig {
    pub fn validate(&self) -> Result<(), String> {
        if !(self.policy_rate_hz.is_finite()
            && self.policy_rate_hz > 0.0
            && self.policy_rate_hz <= 250.0)
        {
            return Err(format!(
                "episode.policy_rate_hz = {}: expected 0 < rate <= 250",
                self.policy_rate_hz
            ));
        }
        if self.max_steps == 0 {
            return Err("episode.max_steps = 0: expected at least 1 decision".into());
        }
        if self.context_frames == 0 || self.context_frames > 64 {
            return Err(format!(
                "episode.context_frames = {}: expected 1..=64",
                self.context_frames
            ));
        }
        if !(self.max_time_s.is_finite() && self.max_time_s > 0.0) {
            return Err(format!(
                "episode.max_time_s = {}: expected > 0",
                self.max_time_s
            ));
        }
        if !(self.settle_time_s.is_finite() && self.settle_time_s >= 0.0) {
            return Err(format!(
                "episode.settle_time_s = {}: expected >= 0",
                self.settle_time_s
            ));
        }
        if !(self.tare_time_s.is_finite() && self.tare_time_s >= 0.0 && self.tare_time_s < 5.0) {
            return Err(format!(
                "episode.tare_time_s = {}: expected 0 <= t < 5",
                self.tare_time_s
            ));
        }
        if !(self.tare_max_force_n.is_finite() && self.tare_max_force_n > 0.0) {
            return Err(format!(
                "episode.tare_max_force_n = {}: expected > 0",
                self.tare_max_force_n
            ));
        }
        if !(self.force_band_n.is_finite() && self.force_band_n > 0.0) {
            return Err(format!(
                "episode.force_band_n = {}: expected > 0",
                self.force_band_n
            ));
        }
        Ok(())
    }
}

/// Why a trial ended.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum EndReason {
    Completed,
    StepBudget,
    TimeBudget,
    PrematureStop { goal_index: usize, distance: f64 },
    SafetyStop { rule: String },
    PortFailure { detail: String },
}

/// Contact-force statistics of one trial (normal force = along the probe beam).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct ForceStats {
    pub max_force_n: f64,
    pub p99_force_n: f64,
    pub mean_normal_force_n: f64,
    pub max_torque_nm: f64,
    /// Policy-phase time with |normal - setpoint| > band.
    pub time_outside_band_s: f64,
    /// Time above the monitor's warn level.
    pub time_above_warn_s: f64,
    pub samples: u64,
}

/// Everything a campaign needs to know about one trial.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EpisodeOutcome {
    pub goals: Vec<Option<GoalArrival>>,
    pub steps: u64,
    /// Seconds from the first decision to the end.
    pub policy_time_s: f64,
    /// Trial clock at the end.
    pub end_time_s: f64,
    pub end: EndReason,
    pub forces: ForceStats,
    pub safety_events: Vec<SafetyEvent>,
    /// Decisions per axis `[x, y, z, rx, ry, rz]` (non-stop steps).
    pub axis_counts: [u64; 6],
    pub stops: u64,
    /// Motion commands that reached the arm port.
    pub commands_sent: u64,
}

/// One control tick, for recorders and plots.
#[derive(Clone, Debug)]
pub struct TickRecord<'a> {
    pub time_s: f64,
    pub state: Option<&'a ArmState>,
    pub ft: Option<&'a WrenchSample>,
    pub contact: &'a Wrench,
    pub normal_force_n: f64,
    pub setpoint_n: Option<f64>,
    pub gate: &'a Gate,
}

/// Hooks for recording (Rerun) and live displays. All methods default to nothing.
pub trait EpisodeObserver {
    /// Whether this observer wants every policy step's frame (so the loop captures them even
    /// for a policy that does not look at images).
    fn wants_frames(&self) -> bool {
        false
    }
    fn on_tick(&mut self, _tick: &TickRecord<'_>) {}
    fn on_frame(&mut self, _frame: &Frame, _goal_index: usize) {}
    fn on_decision(&mut self, _time_s: f64, _step: u64, _decision: &Decision, _goal_index: usize) {}
    fn on_safety_event(&mut self, _event: &SafetyEvent) {}
}

/// Observer that records nothing.
pub struct NoObserver;
impl EpisodeObserver for NoObserver {}

/// The ports of one trial.
pub struct EpisodePorts<'a> {
    pub arm: &'a mut dyn Arm,
    pub ft: &'a mut dyn ForceTorqueSensor,
    pub clock: &'a mut dyn Clock,
    pub imager: &'a mut dyn Imager,
    pub policy: &'a mut dyn Policy,
    pub judge: &'a mut dyn GoalJudge,
}

/// The configuration of one trial's loop.
pub struct EpisodeSetup<'a> {
    pub kinematics: &'a dyn Kinematics,
    pub calibration: &'a ActionCalibration,
    pub episode: &'a EpisodeConfig,
    pub control: &'a HybridConfig,
    pub safety: &'a SafetyLimits,
    pub goal_count: usize,
}

/// Runs one trial to its end. Port failures end the trial (safely) rather than erroring, so a
/// campaign always gets a record; only a broken configuration is an `Err`.
pub fn run_episode(
    ports: EpisodePorts<'_>,
    setup: &EpisodeSetup<'_>,
    observer: &mut dyn EpisodeObserver,
) -> Result<EpisodeOutcome, String> {
    setup.episode.validate()?;
    setup.safety.validate()?;
    setup.control.validate().map_err(|e| e.to_string())?;
    let EpisodePorts {
        arm,
        ft,
        clock,
        imager,
        policy,
        judge,
    } = ports;
    let kin = setup.kinematics;
    let tool = kin.tool();
    let cfg = setup.episode;
    let mut safe = SafeArm::new(arm, setup.safety.clone());
    let mut protocol = GoalProtocol::new(setup.goal_count, cfg.premature_stop);
    policy.reset();

    let t0 = clock.now_s();
    let first = match safe.read_state() {
        Ok(s) => s,
        Err(e) => {
            let mut outcome = failed_before_start(&e, setup.goal_count);
            if let Err(stop) = safe.finish() {
                outcome.end = end_of_trial_stop_failed(
                    outcome.end,
                    &format!("end-of-trial stop failed: {stop}"),
                );
            }
            return Ok(outcome);
        }
    };
    let mut controller =
        HybridController::new(setup.control.clone(), &first).map_err(|e| e.to_string())?;
    let dt = controller.period_s();
    let policy_period = 1.0 / cfg.policy_rate_hz;
    let tare_end = t0 + cfg.tare_time_s;
    let policy_start = tare_end + cfg.settle_time_s;
    let mut tare_sum = Wrench::ZERO;
    let mut tare_n = 0u32;
    let mut tare = Wrench::ZERO;
    let setpoint = setup.control.normal_force_setpoint_n();

    let mut frames: Vec<Frame> = Vec::with_capacity(cfg.context_frames + 1);
    let mut frame_poses: Vec<nalgebra::Isometry3<f64>> = Vec::with_capacity(cfg.context_frames + 1);
    let mut actions: Vec<RelativeMotion> = Vec::with_capacity(cfg.context_frames + 1);
    let mut forces: Vec<f32> = Vec::new();
    let mut stats = ForceStats::default();
    let mut normal_sum = 0.0;
    let mut axis_counts = [0u64; 6];
    let mut stops = 0u64;
    let mut steps = 0u64;
    let mut next_policy = policy_start;
    let mut tick = 0u64;
    let mut end: Option<EndReason> = None;
    let mut events_seen = 0usize;
    let mut last_state = first.clone();
    let capture = cfg.capture_images == ImageCapture::Always
        || policy.wants_images()
        || observer.wants_frames();

    while end.is_none() {
        let now = clock.now_s();
        let state = safe.read_state();
        let sample = ft.read_wrench();
        if let Ok(s) = &state {
            last_state = s.clone();
        }
        let raw_contact = match (&state, &sample) {
            (Ok(s), Ok(w)) => {
                contact_on_probe(&w.wrench, &kin.sensor_pose(&s.joint_positions_rad), &tool)
            }
            _ => Wrench::ZERO,
        };
        let taring = now < tare_end - 1e-9;
        if taring && sample.is_ok() {
            tare_sum = tare_sum + raw_contact;
            tare_n += 1;
        } else if !taring && tare_n > 0 && tare == Wrench::ZERO {
            let n = f64::from(tare_n);
            tare = Wrench::new(tare_sum.force_n / n, tare_sum.torque_nm / n);
            if tare.force_n.norm() > cfg.tare_max_force_n {
                end = Some(EndReason::PortFailure {
                    detail: format!(
                        "F/T tare saw {:.2} N (> {:.2} N): the probe touches something or the sensor is faulty",
                        tare.force_n.norm(),
                        cfg.tare_max_force_n
                    ),
                });
            }
        }
        let contact = raw_contact - tare;
        let fn_now = normal_force_n(&contact);
        let monitor_armed = *safe.monitor().mode() == MonitorMode::Armed;

        // Policy step.
        let mut external_fault: Option<Rule> = None;
        // Not once the trial has ended this tick (an aborted tare must not meet a decision).
        if end.is_none() && monitor_armed && now + 1e-9 >= next_policy && state.is_ok() {
            next_policy += policy_period;
            let policy_time = now - policy_start;
            if steps >= cfg.max_steps {
                end = Some(EndReason::StepBudget);
            } else if policy_time >= cfg.max_time_s {
                end = Some(EndReason::TimeBudget);
            } else {
                let captured = if capture {
                    imager.capture().map(Some)
                } else {
                    Ok(None)
                };
                match captured {
                    Err(_) => external_fault = Some(Rule::ImageUnavailable),
                    Ok(frame) => {
                        let pose = last_state.tcp_pose;
                        if let Some(prev) = frame_poses.last() {
                            push_bounded(
                                &mut actions,
                                RelativeMotion::between(prev, &pose),
                                cfg.context_frames,
                            );
                        }
                        push_bounded(&mut frame_poses, pose, cfg.context_frames);
                        if let Some(frame) = frame {
                            observer.on_frame(&frame, protocol.active());
                            push_bounded(&mut frames, frame, cfg.context_frames);
                        }
                        let k = protocol.active();
                        let privileged = if policy.wants_ground_truth() {
                            judge.ground_truth(k)
                        } else {
                            None
                        };
                        let obs = Observation {
                            time_s: now,
                            images: &frames,
                            actions: &actions,
                            goal_index: k,
                            goal_count: protocol.goal_count(),
                            privileged,
                        };
                        match policy.decide(&obs) {
                            Err(e) => {
                                end = Some(EndReason::PortFailure {
                                    detail: e.to_string(),
                                })
                            }
                            Ok(decision) => {
                                observer.on_decision(now, steps, &decision, k);
                                steps += 1;
                                if decision.stop {
                                    stops += 1;
                                    controller.clear_motion();
                                    match judge.judge(k) {
                                        Err(e) => {
                                            end = Some(EndReason::PortFailure {
                                                detail: e.to_string(),
                                            })
                                        }
                                        Ok(v) => match protocol.on_stop(v, steps, policy_time) {
                                            StopOutcome::Completed => {
                                                end = Some(EndReason::Completed)
                                            }
                                            StopOutcome::Premature {
                                                goal_index,
                                                distance,
                                            } => {
                                                end = Some(EndReason::PrematureStop {
                                                    goal_index,
                                                    distance,
                                                })
                                            }
                                            StopOutcome::Advanced { .. }
                                            | StopOutcome::Ignored { .. } => {}
                                        },
                                    }
                                } else {
                                    axis_counts[decision.axis.index()] += 1;
                                    controller.command_motion(
                                        &setup.calibration.motion(decision.axis, decision.bin),
                                    );
                                }
                            }
                        }
                    }
                }
            }
        }

        // Control tick.
        let proposed = if taring {
            Some(first.joint_positions_rad)
        } else if monitor_armed && end.is_none() && state.is_ok() {
            match controller.update(kin, &contact, dt) {
                Ok(q) => {
                    if let Some(r) = controller.take_guard_refusal() {
                        let rule = match r.guard {
                            crate::hybrid::Guard::JointLimit => Rule::NearJointLimit,
                            crate::hybrid::Guard::Dexterity => Rule::NearSingularity,
                        };
                        safe.note_refusal(now, rule, r.value, r.bound);
                    }
                    Some(q)
                }
                Err(_) => {
                    external_fault = Some(Rule::ControlFailure);
                    None
                }
            }
        } else {
            None
        };
        let period = dt;
        let gate = if let (Some(rule), Ok(s)) = (external_fault, &state) {
            safe.trip(kin, s, now, rule)
        } else {
            let inputs = SafetyInputs {
                now_s: now,
                arm: state.as_ref(),
                ft: sample.as_ref(),
                contact,
                period_s: period,
            };
            safe.command(kin, &inputs, proposed.as_ref())
        };
        let gate = match gate {
            Ok(g) => g,
            Err(e) => {
                end.get_or_insert(EndReason::PortFailure {
                    detail: e.to_string(),
                });
                Gate::Stop(crate::ports::StopKind::Emergency)
            }
        };
        for e in &safe.monitor().events()[events_seen..] {
            observer.on_safety_event(e);
        }
        events_seen = safe.monitor().events().len();

        // Statistics.
        if sample.is_ok() {
            let f = contact.force_n.norm();
            stats.max_force_n = stats.max_force_n.max(f);
            stats.max_torque_nm = stats.max_torque_nm.max(contact.torque_nm.norm());
            if f > setup.safety.force_warn_n {
                stats.time_above_warn_s += dt;
            }
            if now >= policy_start {
                forces.push(f as f32);
                normal_sum += fn_now;
                if let Some(sp) = setpoint {
                    if (fn_now - sp).abs() > cfg.force_band_n {
                        stats.time_outside_band_s += dt;
                    }
                }
            }
        }
        observer.on_tick(&TickRecord {
            time_s: now,
            state: state.as_ref().ok(),
            ft: sample.as_ref().ok(),
            contact: &contact,
            normal_force_n: fn_now,
            setpoint_n: setpoint,
            gate: &gate,
        });
        if *safe.monitor().mode() == MonitorMode::Stopped && end.is_none() {
            let rule = safe
                .monitor()
                .events()
                .iter()
                .rev()
                .find(|e| e.action != crate::safety::SafetyAction::Warn)
                .map(|e| e.rule.name().to_string())
                .unwrap_or_else(|| "unknown".into());
            end = Some(EndReason::SafetyStop { rule });
        }
        tick += 1;
        if end.is_none() {
            if let Err(e) = clock.wait_until(t0 + tick as f64 * dt) {
                end = Some(EndReason::PortFailure {
                    detail: e.to_string(),
                });
            }
        }
    }
    let end_time = clock.now_s();
    tracing::debug!(
        min_dexterity_m = controller.min_dexterity_m(),
        "episode ended"
    );
    let mut end = end.unwrap_or(EndReason::Completed);
    if cfg.lift_off_at_end && *safe.monitor().mode() == MonitorMode::Armed {
        if let Err(e) = lift_off(
            &mut safe,
            kin,
            clock,
            ft,
            setup.safety,
            dt,
            t0,
            tick,
            &last_state,
        ) {
            end = end_of_trial_stop_failed(
                end,
                &format!("end-of-trial stop failed during the lift-off: {e}"),
            );
        }
    }
    if let Err(e) = safe.finish() {
        end = end_of_trial_stop_failed(end, &format!("end-of-trial stop failed: {e}"));
    }
    stats.samples = forces.len() as u64;
    if !forces.is_empty() {
        stats.mean_normal_force_n = normal_sum / forces.len() as f64;
        let mut sorted = forces.clone();
        sorted.sort_by(|a, b| a.total_cmp(b));
        let idx = ((sorted.len() as f64 - 1.0) * 0.99).round() as usize;
        stats.p99_force_n = sorted[idx] as f64;
    }
    Ok(EpisodeOutcome {
        goals: protocol.arrivals().to_vec(),
        steps,
        policy_time_s: (end_time - policy_start).max(0.0),
        end_time_s: end_time - t0,
        end,
        forces: stats,
        safety_events: safe.monitor().events().to_vec(),
        axis_counts,
        stops,
        commands_sent: safe.commands_sent(),
    })
}

/// The end-of-trial lift-off: the monitor's retract, ticked at the control rate until it stops
/// the arm (or anything goes wrong, which stops it too). A port error (a lift-off target or the
/// stop that ends it not accepted) is returned: the arm may not have stopped. A clock failure
/// only cuts the lift-off short; the caller's stop follows.
#[allow(clippy::too_many_arguments)]
fn lift_off(
    safe: &mut SafeArm<'_>,
    kin: &dyn Kinematics,
    clock: &mut dyn Clock,
    ft: &mut dyn ForceTorqueSensor,
    limits: &SafetyLimits,
    dt: f64,
    t0: f64,
    mut tick: u64,
    last_state: &ArmState,
) -> Result<(), PortError> {
    let state = safe.read_state().unwrap_or_else(|_| last_state.clone());
    safe.begin_lift_off(kin, &state, clock.now_s())?;
    let ticks = ((limits.retract_distance_m / limits.retract_speed_m_s + 1.0) / dt).ceil() as u64;
    for _ in 0..ticks {
        if *safe.monitor().mode() == MonitorMode::Stopped {
            return Ok(());
        }
        tick += 1;
        if clock.wait_until(t0 + tick as f64 * dt).is_err() {
            return Ok(());
        }
        let now = clock.now_s();
        let state = safe.read_state();
        let sample = ft.read_wrench();
        let inputs = SafetyInputs {
            now_s: now,
            arm: state.as_ref(),
            ft: sample.as_ref(),
            contact: Wrench::ZERO,
            period_s: dt,
        };
        safe.command(kin, &inputs, None)?;
    }
    Ok(())
}

/// The end reason of a trial whose end-of-trial stop (or the lift-off before it) failed: on
/// hardware the arm may still be moving, so this outranks every other reason. An earlier port
/// failure keeps its detail first; any other earlier reason is named after the failure (the
/// arrivals and safety events keep what it said).
fn end_of_trial_stop_failed(earlier: EndReason, failure: &str) -> EndReason {
    let detail = match earlier {
        EndReason::PortFailure { detail } => format!("{detail}; {failure}"),
        other => format!("{failure} (the trial had ended: {other:?})"),
    };
    EndReason::PortFailure { detail }
}

fn push_bounded<T>(v: &mut Vec<T>, item: T, cap: usize) {
    if v.len() == cap {
        v.remove(0);
    }
    v.push(item);
}

/// The outcome of a trial whose first arm read failed. Its end is at its own start: `end_time_s`
/// counts from the first clock reading, as on every other path.
fn failed_before_start(e: &PortError, goal_count: usize) -> EpisodeOutcome {
    EpisodeOutcome {
        goals: vec![None; goal_count],
        steps: 0,
        policy_time_s: 0.0,
        end_time_s: 0.0,
        end: EndReason::PortFailure {
            detail: e.to_string(),
        },
        forces: ForceStats::default(),
        safety_events: Vec::new(),
        axis_counts: [0; 6],
        stops: 0,
        commands_sent: 0,
    }
}

#[cfg(test)]
#[path = "episode_tests.rs"]
mod tests;
