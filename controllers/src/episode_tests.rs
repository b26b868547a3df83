//! Loop-level tests of [`run_episode`] with the small fake ports of `super::fakes`, on the ideal
//! Cartesian arm (`crate::testing`): a clock that jumps to each deadline, a servo that is exactly
//! where it was told, a live F/T sensor in free air, and a scripted policy, imager and judge.

use nalgebra::Isometry3;

use super::fakes::{
    calibration, FakeArm, FakeClock, FakeFt, FakeImager, FakeJudge, ScriptedPolicy, Time,
};
use super::*;
use crate::hybrid::{ControlPreset, HybridConfig};
use crate::kinematics::{Kinematics, ToolParameters};
use crate::ports::{Decision, GoalVerdict, PortError, StopKind, JOINTS};
use crate::primitives::{ActionCalibration, Axis, Bin};
use crate::protocol::PrematureStop;
use crate::safety::{Rule, SafetyAction, SafetyLimits};
use crate::testing::{down_pose_q, CartesianKinematics};

/// The Cartesian arm whose IK fails past `max_x` (base x): a reference pose out of reach.
struct FencedX {
    max_x: f64,
}

impl Kinematics for FencedX {
    fn probe_pose(&self, q: &[f64; JOINTS]) -> Isometry3<f64> {
        CartesianKinematics.probe_pose(q)
    }
    fn sensor_pose(&self, q: &[f64; JOINTS]) -> Isometry3<f64> {
        CartesianKinematics.sensor_pose(q)
    }
    fn solve_probe_ik(
        &self,
        target: &Isometry3<f64>,
        seed: &[f64; JOINTS],
    ) -> Result<[f64; JOINTS], String> {
        let x = target.translation.x;
        if x > self.max_x {
            return Err(format!("x = {x} is out of reach"));
        }
        CartesianKinematics.solve_probe_ik(target, seed)
    }
    fn joint_limits_rad(&self) -> [(f64, f64); JOINTS] {
        CartesianKinematics.joint_limits_rad()
    }
    fn max_joint_speed_rad_s(&self) -> [f64; JOINTS] {
        CartesianKinematics.max_joint_speed_rad_s()
    }
    fn tool(&self) -> ToolParameters {
        CartesianKinematics.tool()
    }
}

fn q0() -> [f64; JOINTS] {
    down_pose_q(0.4, 0.0, 0.15)
}

/// The fakes and the configuration of one trial. Position control only (nothing moves unless
/// the policy asks), 0.1 s tare, 0.1 s settle: the first decision comes at t = 0.2 s.
struct Rig {
    clock: FakeClock,
    arm: FakeArm,
    ft: FakeFt,
    imager: FakeImager,
    policy: ScriptedPolicy,
    judge: FakeJudge,
    episode: EpisodeConfig,
    control: HybridConfig,
    safety: SafetyLimits,
    calibration: ActionCalibration,
    goal_count: usize,
}

const POLICY_START_S: f64 = 0.2;

impl Rig {
    fn new() -> Rig {
        let time = Time::default();
        Rig {
            clock: FakeClock {
                time: time.clone(),
                fail_from_s: None,
            },
            arm: FakeArm {
                time: time.clone(),
                q: q0(),
                targets: 0,
                stops: Vec::new(),
                stop_error: None,
                read_error: None,
                stopped: false,
            },
            ft: FakeFt {
                time,
                offset_n: 0.0,
                reads: 0,
            },
            imager: FakeImager {
                captures: 0,
                fail_from: None,
            },
            policy: ScriptedPolicy {
                axis: Axis::X,
                bin: Bin::None,
                stop_every: None,
                decisions: 0,
                resets: 0,
                goals_seen: Vec::new(),
            },
            judge: FakeJudge {
                verdict: GoalVerdict {
                    reached: true,
                    distance: 0.4,
                },
                judged: Vec::new(),
            },
            episode: EpisodeConfig {
                max_steps: 1000,
                max_time_s: 5.0,
                settle_time_s: 0.1,
                tare_time_s: 0.1,
                ..EpisodeConfig::default()
            },
            control: HybridConfig::with_preset(ControlPreset::PositionOnly),
            safety: SafetyLimits::default(),
            calibration: calibration(),
            goal_count: 2,
        }
    }

    fn run(&mut self) -> EpisodeOutcome {
        self.run_on(&CartesianKinematics)
    }

    fn run_on(&mut self, kinematics: &dyn Kinematics) -> EpisodeOutcome {
        self.run_with(kinematics, &mut NoObserver)
    }

    fn run_with(
        &mut self,
        kinematics: &dyn Kinematics,
        observer: &mut dyn EpisodeObserver,
    ) -> EpisodeOutcome {
        let setup = EpisodeSetup {
            kinematics,
            calibration: &self.calibration,
            episode: &self.episode,
            control: &self.control,
            safety: &self.safety,
            goal_count: self.goal_count,
        };
        let ports = EpisodePorts {
            arm: &mut self.arm,
            ft: &mut self.ft,
            clock: &mut self.clock,
            imager: &mut self.imager,
            policy: &mut self.policy,
            judge: &mut self.judge,
        };
        run_episode(ports, &setup, observer).expect("a valid configuration")
    }

    /// How far the probe ended above where it started (base z; the probe points down).
    fn lifted_m(&self) -> f64 {
        self.arm.q[2] - q0()[2]
    }
}

fn rules(o: &EpisodeOutcome) -> Vec<(Rule, SafetyAction)> {
    o.safety_events.iter().map(|e| (e.rule, e.action)).collect()
}

fn port_failure(o: &EpisodeOutcome) -> &str {
    match &o.end {
        EndReason::PortFailure { detail } => detail,
        other => panic!("expected a port failure, got {other:?}"),
    }
}

/// A trial that ended cleanly: no safety event, lifted off the skin by the retract distance,
/// then one slow stop.
fn assert_lifted_off_and_stopped(rig: &Rig, o: &EpisodeOutcome) {
    assert!(o.safety_events.is_empty(), "{:?}", o.safety_events);
    assert_eq!(rig.arm.stops, vec![StopKind::Slow]);
    let lifted = rig.lifted_m();
    assert!(
        (lifted - rig.safety.retract_distance_m).abs() < 1e-3,
        "lifted {lifted} m"
    );
}

#[test]
fn an_aborted_tare_ends_in_a_port_failure_before_any_decision() {
    let mut rig = Rig::new();
    rig.ft.offset_n = 5.0; // above tare_max_force_n = 3 N: the probe touches something
    let o = rig.run();
    let detail = port_failure(&o);
    assert!(detail.contains("tare saw 5.0"), "{detail}");
    assert_eq!(rig.policy.decisions, 0);
    assert_eq!(o.steps, 0);
    assert_eq!(o.policy_time_s, 0.0);
    assert!(
        (o.end_time_s - rig.episode.tare_time_s).abs() < 0.005,
        "{}",
        o.end_time_s
    );
    assert_eq!(rig.policy.resets, 1);
    // Armed at the end, so the monitor lifts off before the stop.
    assert_lifted_off_and_stopped(&rig, &o);
}

#[test]
fn a_tare_below_the_limit_is_removed_from_the_contact_force() {
    let mut rig = Rig::new();
    rig.ft.offset_n = 2.5;
    rig.episode.max_steps = 3;
    let o = rig.run();
    assert_eq!(o.end, EndReason::StepBudget);
    assert!(o.forces.mean_normal_force_n.abs() < 0.02, "{:?}", o.forces);
    assert!(o.forces.samples > 0);
}

#[test]
fn the_step_budget_ends_the_trial_after_max_steps_decisions() {
    let mut rig = Rig::new();
    rig.episode.max_steps = 5;
    let o = rig.run();
    assert_eq!(o.end, EndReason::StepBudget);
    assert_eq!(o.steps, 5);
    assert_eq!(rig.policy.decisions, 5);
    assert_eq!(o.axis_counts, [5, 0, 0, 0, 0, 0]);
    assert_eq!(o.stops, 0);
    assert_eq!(o.goals, vec![None, None]);
    // The sixth policy step finds the budget spent.
    let period = 1.0 / rig.episode.policy_rate_hz;
    assert!(
        o.policy_time_s >= 5.0 * period - 1e-9 && o.policy_time_s < 5.0 * period + 0.005,
        "{}",
        o.policy_time_s
    );
    assert_lifted_off_and_stopped(&rig, &o);
}

#[test]
fn the_time_budget_ends_the_trial() {
    let mut rig = Rig::new();
    rig.episode.max_time_s = 0.25;
    let o = rig.run();
    assert_eq!(o.end, EndReason::TimeBudget);
    // Decisions at 0, 1/30, ..., 7/30 s of policy time; the one due at 8/30 s is past 0.25 s.
    assert_eq!(o.steps, 8);
    let period = 1.0 / rig.episode.policy_rate_hz;
    assert!(
        o.policy_time_s >= 0.25 && o.policy_time_s < 0.25 + period,
        "{}",
        o.policy_time_s
    );
    assert!((o.end_time_s - (POLICY_START_S + o.policy_time_s)).abs() < 1e-9);
    assert_lifted_off_and_stopped(&rig, &o);
}

#[test]
fn a_stop_away_from_the_goal_ends_the_trial_as_premature() {
    let mut rig = Rig::new();
    rig.policy.stop_every = Some(3);
    rig.judge.verdict = GoalVerdict {
        reached: false,
        distance: 2.5,
    };
    assert_eq!(rig.episode.premature_stop, PrematureStop::Fail);
    let o = rig.run();
    assert_eq!(
        o.end,
        EndReason::PrematureStop {
            goal_index: 0,
            distance: 2.5
        }
    );
    assert_eq!(o.steps, 3);
    assert_eq!(o.stops, 1);
    assert_eq!(o.axis_counts[0], 2);
    assert_eq!(rig.judge.judged, vec![0]);
    assert_eq!(o.goals, vec![None, None]);
    assert_lifted_off_and_stopped(&rig, &o);
}

#[test]
fn a_premature_stop_that_is_ignored_keeps_searching() {
    let mut rig = Rig::new();
    rig.policy.stop_every = Some(3);
    rig.judge.verdict.reached = false;
    rig.episode.premature_stop = PrematureStop::Ignore;
    rig.episode.max_steps = 7;
    let o = rig.run();
    assert_eq!(o.end, EndReason::StepBudget);
    assert_eq!(o.stops, 2);
    assert_eq!(rig.judge.judged, vec![0, 0]);
}

#[test]
fn stops_the_judge_accepts_complete_the_trial_with_arrivals() {
    let mut rig = Rig::new();
    rig.policy.stop_every = Some(3);
    let o = rig.run();
    assert_eq!(o.end, EndReason::Completed);
    assert_eq!(o.steps, 6);
    assert_eq!(o.stops, 2);
    assert_eq!(rig.policy.goals_seen, vec![0, 0, 0, 1, 1, 1]);
    assert_eq!(rig.judge.judged, vec![0, 1]);
    let period = 1.0 / rig.episode.policy_rate_hz;
    for (k, (arrival, step)) in o.goals.iter().zip([3u64, 6]).enumerate() {
        let a = arrival
            .as_ref()
            .unwrap_or_else(|| panic!("goal {k}: {o:?}"));
        assert_eq!(a.goal_index, k);
        assert_eq!(a.step, step);
        assert_eq!(a.distance, 0.4);
        // The stop is the step-th decision, (step - 1) periods into the policy phase.
        let due = (step - 1) as f64 * period;
        assert!(a.time_s >= due - 1e-9 && a.time_s < due + 0.005, "{a:?}");
    }
    assert_lifted_off_and_stopped(&rig, &o);
}

#[test]
fn a_lost_image_stream_retracts_and_stops_as_image_unavailable() {
    let mut rig = Rig::new();
    rig.imager.fail_from = Some(2);
    let o = rig.run();
    assert_eq!(
        o.end,
        EndReason::SafetyStop {
            rule: "image_unavailable".into()
        }
    );
    // Two decisions on two frames; the third policy step found no frame and decided nothing.
    assert_eq!(rig.imager.captures, 3);
    assert_eq!(o.steps, 2);
    assert_eq!(rig.policy.decisions, 2);
    assert_eq!(
        rules(&o),
        vec![
            (Rule::ImageUnavailable, SafetyAction::Retract),
            (Rule::ImageUnavailable, SafetyAction::Stop),
        ]
    );
    let trip = &o.safety_events[0];
    let due = POLICY_START_S + 2.0 / rig.episode.policy_rate_hz;
    assert!(
        trip.time_s >= due - 1e-9 && trip.time_s < due + 0.005,
        "{trip}"
    );
    // The monitor's retract (not a lift-off) backed the probe off, then one slow stop.
    assert_eq!(rig.arm.stops, vec![StopKind::Slow]);
    assert!(
        (rig.lifted_m() - rig.safety.retract_distance_m).abs() < 1e-3,
        "{}",
        rig.lifted_m()
    );
}

#[test]
fn an_ik_failure_in_the_controller_retracts_and_stops_as_control_failure() {
    let mut rig = Rig::new();
    rig.policy.bin = Bin::LargePos; // +1 mm along x per decision
    let fence = q0()[0] + 0.002;
    let o = rig.run_on(&FencedX { max_x: fence });
    assert_eq!(
        o.end,
        EndReason::SafetyStop {
            rule: "control_failure".into()
        }
    );
    assert!(o.steps >= 2, "{}", o.steps);
    assert_eq!(
        rules(&o),
        vec![
            (Rule::ControlFailure, SafetyAction::Retract),
            (Rule::ControlFailure, SafetyAction::Stop),
        ]
    );
    // Nothing past the fence reached the arm; it backed off and stopped once.
    assert!(rig.arm.q[0] <= fence + 1e-12, "{}", rig.arm.q[0]);
    assert!(rig.arm.q[0] > q0()[0] + 0.0015, "{}", rig.arm.q[0]);
    assert_eq!(rig.arm.stops, vec![StopKind::Slow]);
    assert!(
        (rig.lifted_m() - rig.safety.retract_distance_m).abs() < 1e-3,
        "{}",
        rig.lifted_m()
    );
}

fn rejected() -> PortError {
    PortError::Rejected {
        port: "arm",
        detail: "stop refused".into(),
    }
}

#[test]
fn a_failed_end_of_trial_stop_ends_the_run_as_a_port_failure() {
    let mut rig = Rig::new();
    rig.goal_count = 1;
    rig.policy.stop_every = Some(2);
    rig.episode.lift_off_at_end = false;
    rig.arm.stop_error = Some(rejected());
    let o = rig.run();
    let detail = port_failure(&o);
    assert_eq!(
        detail,
        "end-of-trial stop failed: arm: command rejected: stop refused \
         (the trial had ended: Completed)"
    );
    // What the trial reached is kept.
    assert_eq!(o.goals.len(), 1);
    assert_eq!(o.goals[0].as_ref().map(|a| a.step), Some(2));
    assert_eq!(rig.arm.stops, vec![StopKind::Slow]);
}

#[test]
fn a_failed_stop_at_the_end_of_the_lift_off_ends_the_run_as_a_port_failure() {
    let mut rig = Rig::new();
    rig.episode.max_steps = 3;
    rig.arm.stop_error = Some(rejected());
    let o = rig.run();
    assert_eq!(
        port_failure(&o),
        "end-of-trial stop failed during the lift-off: arm: command rejected: stop refused \
         (the trial had ended: StepBudget)"
    );
    // The lift-off ran to its stop; the failed stop is not sent twice.
    assert!((rig.lifted_m() - rig.safety.retract_distance_m).abs() < 1e-3);
    assert_eq!(rig.arm.stops, vec![StopKind::Slow]);
    // The same trial with a stop that works ends on its budget.
    let mut rig = Rig::new();
    rig.episode.max_steps = 3;
    assert_eq!(rig.run().end, EndReason::StepBudget);
}

#[test]
fn a_failed_end_of_trial_stop_after_a_port_failure_keeps_both() {
    let mut rig = Rig::new();
    rig.clock.fail_from_s = Some(0.5);
    rig.arm.stop_error = Some(rejected());
    let o = rig.run();
    assert_eq!(
        port_failure(&o),
        "clock: device fault: timer died; \
         end-of-trial stop failed: arm: command rejected: stop refused"
    );
    assert_eq!(rig.arm.stops, vec![StopKind::Slow]);
}

#[test]
fn an_arm_unreadable_from_the_start_reports_a_failed_stop_too() {
    let mut rig = Rig::new();
    rig.arm.read_error = Some(PortError::Disconnected {
        port: "arm",
        detail: "reset".into(),
    });
    let o = rig.run();
    assert_eq!(port_failure(&o), "arm: link lost: reset");
    assert_eq!(rig.arm.stops, vec![StopKind::Slow]);
    assert_eq!(o.commands_sent, 0);

    let mut rig = Rig::new();
    rig.arm.read_error = Some(PortError::Disconnected {
        port: "arm",
        detail: "reset".into(),
    });
    rig.arm.stop_error = Some(rejected());
    let o = rig.run();
    assert_eq!(
        port_failure(&o),
        "arm: link lost: reset; end-of-trial stop failed: arm: command rejected: stop refused"
    );
    assert_eq!(rig.policy.decisions, 0);
}

/// With `settle_time_s = 0` the tick that finds a bad tare is also the first policy tick: the
/// policy must not be asked (its accepted stop used to overwrite the tare failure with
/// `Completed`).
#[test]
fn an_aborted_tare_takes_no_decision_even_without_settling() {
    let mut rig = Rig::new();
    rig.ft.offset_n = 5.0;
    rig.episode.settle_time_s = 0.0;
    rig.goal_count = 1;
    rig.policy.stop_every = Some(1);
    let o = rig.run();
    assert_eq!(rig.policy.decisions, 0);
    assert!(port_failure(&o).contains("tare"));
}

/// The probe's height (base z) at every tick, and the time of every decision.
#[derive(Default)]
struct Timeline {
    heights_m: Vec<(f64, f64)>,
    decisions_s: Vec<f64>,
}

impl EpisodeObserver for Timeline {
    fn on_tick(&mut self, tick: &TickRecord<'_>) {
        if let Some(s) = tick.state {
            self.heights_m.push((tick.time_s, s.joint_positions_rad[2]));
        }
    }
    fn on_decision(&mut self, time_s: f64, _step: u64, _decision: &Decision, _goal_index: usize) {
        self.decisions_s.push(time_s);
    }
}

/// The stages in their order: the tare holds the arm still, the settle presses it toward the
/// setpoint with no decision for `settle_time_s`, then the scan decides at the policy rate.
#[test]
fn the_settle_runs_force_control_alone_for_settle_time_s() {
    let mut rig = Rig::new();
    rig.control = HybridConfig::with_preset(ControlPreset::NormalForceOnly);
    rig.episode.settle_time_s = 0.3;
    rig.episode.max_steps = 2;
    let mut timeline = Timeline::default();
    let o = rig.run_with(&CartesianKinematics, &mut timeline);
    assert_eq!(o.end, EndReason::StepBudget);
    let tare_end_s = rig.episode.tare_time_s;
    let settle_end_s = tare_end_s + rig.episode.settle_time_s;
    let first_s = timeline.decisions_s[0];
    assert!(
        first_s >= settle_end_s - 1e-9 && first_s < settle_end_s + 0.005,
        "{first_s}"
    );
    assert_eq!(timeline.decisions_s.len(), 2);
    let z0_m = q0()[2];
    let mut settle_z_m = Vec::new();
    for &(t, z) in &timeline.heights_m {
        if t < tare_end_s - 1e-9 {
            assert_eq!(z, z0_m, "the tare moved the arm at {t} s");
        } else if t < first_s {
            settle_z_m.push(z);
        }
    }
    // Free air: 0 N of 4 N, so the settle goes down all along (~3.5 mm in 0.3 s).
    assert!(settle_z_m.windows(2).all(|w| w[1] < w[0]));
    let pressed_m = z0_m - settle_z_m.last().copied().unwrap_or(z0_m);
    assert!(pressed_m > 0.002, "pressed {pressed_m} m");
}
