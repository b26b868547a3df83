//! The finish stage: the arm brought to rest once the trial has ended, whatever ended it.
//!
//! A stopped arm left pressing on the neck is unsupervised, and a patient leaning into it would
//! meet a rigid probe: so an armed monitor first lifts the probe off the skin (its retract,
//! without a breach event), then the arm stops. On hardware a failed stop means the arm may
//! still be moving, so it outranks every other end reason.

use super::types::{EndReason, EpisodeOutcome, ForceStats};
use crate::kinematics::Kinematics;
use crate::ports::{ArmState, Clock, ForceTorqueSensor, PortError};
use crate::safety::{MonitorMode, SafeArm, SafetyInputs};
use crate::wrench::Wrench;

/// Where the loop left the trial, as the finish needs it.
pub(super) struct LoopEnd<'a> {
    pub kinematics: &'a dyn Kinematics,
    /// `lift_off_at_end` of the trial's configuration.
    pub lift_off: bool,
    /// The control period, seconds.
    pub period_s: f64,
    /// The trial clock's first reading and the ticks run since: the lift-off keeps the ticks'
    /// schedule.
    pub start_s: f64,
    pub ticks: u64,
    /// The last arm state read, for a lift-off whose own read fails.
    pub last_state: &'a ArmState,
}

/// Brings the arm to rest: the lift-off where it is asked for and the monitor is still armed
/// (a monitor that tripped has retracted already), then the stop. Returns `end`, or a port
/// failure naming it where the lift-off or the stop failed.
pub(super) fn bring_to_rest(
    safe: &mut SafeArm<'_>,
    clock: &mut dyn Clock,
    ft: &mut dyn ForceTorqueSensor,
    at: &LoopEnd<'_>,
    end: EndReason,
) -> EndReason {
    let mut end = end;
    if at.lift_off && *safe.monitor().mode() == MonitorMode::Armed {
        if let Err(e) = lift_off(safe, clock, ft, at) {
            end = end_of_trial_stop_failed(
                end,
                &format!("end-of-trial stop failed during the lift-off: {e}"),
            );
        }
    }
    if let Err(e) = safe.finish() {
        end = end_of_trial_stop_failed(end, &format!("end-of-trial stop failed: {e}"));
    }
    end
}

/// The finish of a trial whose first arm read failed: nothing ran, but the arm is still told
/// to stop (it may have been moving when the link dropped). Its end is at its own start:
/// `end_time_s` counts from the first clock reading, as on every other path.
pub(super) fn not_started(
    safe: &mut SafeArm<'_>,
    e: &PortError,
    goal_count: usize,
) -> EpisodeOutcome {
    let mut outcome = EpisodeOutcome {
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
    };
    if let Err(stop) = safe.finish() {
        outcome.end =
            end_of_trial_stop_failed(outcome.end, &format!("end-of-trial stop failed: {stop}"));
    }
    outcome
}

/// The end-of-trial lift-off: the monitor's retract, ticked at the control rate until it stops
/// the arm (or anything goes wrong, which stops it too). A port error (a lift-off target or the
/// stop that ends it not accepted) is returned: the arm may not have stopped. A clock failure
/// only cuts the lift-off short; the caller's stop follows.
fn lift_off(
    safe: &mut SafeArm<'_>,
    clock: &mut dyn Clock,
    ft: &mut dyn ForceTorqueSensor,
    at: &LoopEnd<'_>,
) -> Result<(), PortError> {
    let kin = at.kinematics;
    let dt = at.period_s;
    let mut tick = at.ticks;
    let state = safe.read_state().unwrap_or_else(|_| at.last_state.clone());
    safe.begin_lift_off(kin, &state, clock.now_s())?;
    let limits = safe.monitor().limits();
    let ticks = ((limits.retract_distance_m / limits.retract_speed_m_s + 1.0) / dt).ceil() as u64;
    for _ in 0..ticks {
        if *safe.monitor().mode() == MonitorMode::Stopped {
            return Ok(());
        }
        tick += 1;
        if clock.wait_until(at.start_s + tick as f64 * dt).is_err() {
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::episode::fakes::{FakeArm, FakeClock, FakeFt, Time};
    use crate::ports::StopKind;
    use crate::safety::{Rule, SafetyLimits};
    use crate::testing::{down_pose_q, state_at, CartesianKinematics};

    fn q0() -> [f64; 6] {
        down_pose_q(0.4, 0.0, 0.15)
    }

    /// The fakes at t = 1 s, 250 ticks into a trial that started at 0.
    struct Bench {
        time: Time,
        clock: FakeClock,
        arm: FakeArm,
        ft: FakeFt,
        limits: SafetyLimits,
        lift_off: bool,
    }

    impl Bench {
        fn new() -> Bench {
            let time = Time::default();
            time.set(1.0);
            Bench {
                clock: FakeClock::new(&time),
                arm: FakeArm::new(&time, q0()),
                ft: FakeFt::new(&time, 0.0),
                time,
                limits: SafetyLimits::default(),
                lift_off: true,
            }
        }

        /// Finishes a trial that ended for `end`; `before` may act on the monitor first.
        fn finish(&mut self, end: EndReason, before: impl FnOnce(&mut SafeArm<'_>)) -> EndReason {
            let last_state = state_at(q0(), 1.0);
            let at = LoopEnd {
                kinematics: &CartesianKinematics,
                lift_off: self.lift_off,
                period_s: 0.004,
                start_s: 0.0,
                ticks: 250,
                last_state: &last_state,
            };
            let mut safe = SafeArm::new(&mut self.arm, self.limits.clone());
            before(&mut safe);
            bring_to_rest(&mut safe, &mut self.clock, &mut self.ft, &at, end)
        }

        /// How far the probe is above where it was (base z; the probe points down).
        fn lifted_m(&self) -> f64 {
            self.arm.q[2] - q0()[2]
        }
    }

    fn rejected() -> PortError {
        PortError::Rejected {
            port: "arm",
            detail: "stop refused".into(),
        }
    }

    #[test]
    fn the_finish_lifts_off_by_the_retract_distance_then_stops_slowly() {
        let mut b = Bench::new();
        let end = b.finish(EndReason::StepBudget, |_| {});
        assert_eq!(end, EndReason::StepBudget);
        assert!(
            (b.lifted_m() - b.limits.retract_distance_m).abs() < 1e-3,
            "lifted {} m",
            b.lifted_m()
        );
        assert!(b.arm.targets > 1);
        assert_eq!(b.arm.stops, vec![StopKind::Slow]);
        // On the ticks' schedule: the clock only moved forward in whole periods.
        let ticks = (b.time.now() - 1.0) / 0.004;
        assert!(
            (ticks - ticks.round()).abs() < 1e-6 && ticks >= 1.0,
            "{ticks}"
        );
    }

    #[test]
    fn without_lift_off_at_end_the_arm_only_stops() {
        let mut b = Bench::new();
        b.lift_off = false;
        assert_eq!(b.finish(EndReason::Completed, |_| {}), EndReason::Completed);
        assert_eq!(b.arm.targets, 0);
        assert_eq!(b.lifted_m(), 0.0);
        assert_eq!(b.arm.stops, vec![StopKind::Slow]);
        assert_eq!(b.time.now(), 1.0);
    }

    #[test]
    fn a_monitor_that_took_over_is_not_lifted_off_again() {
        let mut b = Bench::new();
        let end = b.finish(EndReason::SafetyStop { rule: "x".into() }, |safe| {
            safe.trip(
                &CartesianKinematics,
                &state_at(q0(), 1.0),
                1.0,
                Rule::ImageUnavailable,
            )
            .expect("a retract target sent");
        });
        assert_eq!(end, EndReason::SafetyStop { rule: "x".into() });
        // The trip's one retract target, no lift-off ticks; then the stop.
        assert_eq!(b.arm.targets, 1);
        assert_eq!(b.time.now(), 1.0);
        assert_eq!(b.arm.stops, vec![StopKind::Slow]);
    }

    #[test]
    fn a_failed_stop_outranks_the_end_and_names_it() {
        let mut b = Bench::new();
        b.arm.stop_error = Some(rejected());
        assert_eq!(
            b.finish(EndReason::StepBudget, |_| {}),
            EndReason::PortFailure {
                detail: "end-of-trial stop failed during the lift-off: arm: command rejected: \
                         stop refused (the trial had ended: StepBudget)"
                    .into()
            }
        );
        // The lift-off's stop failed; it is not sent twice.
        assert_eq!(b.arm.stops, vec![StopKind::Slow]);

        let mut b = Bench::new();
        b.arm.stop_error = Some(rejected());
        b.lift_off = false;
        let earlier = EndReason::PortFailure {
            detail: "clock: device fault: timer died".into(),
        };
        assert_eq!(
            b.finish(earlier, |_| {}),
            EndReason::PortFailure {
                detail: "clock: device fault: timer died; \
                         end-of-trial stop failed: arm: command rejected: stop refused"
                    .into()
            }
        );
    }

    #[test]
    fn a_clock_failure_cuts_the_lift_off_short_and_the_stop_follows() {
        let mut b = Bench::new();
        b.clock.fail_from_s = Some(1.0 + 10.5 * 0.004);
        assert_eq!(
            b.finish(EndReason::TimeBudget, |_| {}),
            EndReason::TimeBudget
        );
        let lifted_m = b.lifted_m();
        assert!(
            lifted_m > 0.0 && lifted_m < 0.5 * b.limits.retract_distance_m,
            "{lifted_m}"
        );
        assert_eq!(b.arm.stops, vec![StopKind::Slow]);
    }

    #[test]
    fn a_trial_that_never_started_still_stops_the_arm() {
        let mut b = Bench::new();
        let lost = PortError::Disconnected {
            port: "arm",
            detail: "reset".into(),
        };
        let mut safe = SafeArm::new(&mut b.arm, b.limits.clone());
        let o = not_started(&mut safe, &lost, 2);
        assert_eq!(o.goals, vec![None, None]);
        assert_eq!((o.steps, o.end_time_s, o.commands_sent), (0, 0.0, 0));
        assert_eq!(
            o.end,
            EndReason::PortFailure {
                detail: "arm: link lost: reset".into()
            }
        );
        drop(safe);
        assert_eq!(b.arm.stops, vec![StopKind::Slow]);

        b.arm.stop_error = Some(rejected());
        let mut safe = SafeArm::new(&mut b.arm, b.limits.clone());
        assert_eq!(
            not_started(&mut safe, &lost, 0).end,
            EndReason::PortFailure {
                detail: "arm: link lost: reset; \
                         end-of-trial stop failed: arm: command rejected: stop refused"
                    .into()
            }
        );
    }
}
