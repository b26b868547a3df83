//! The scan stage: the policy step, at the policy rate, from the end of the settle until a budget
//! is spent or the goal protocol ends the trial.
//!
//! Each step captures a frame (when someone looks at frames), keeps the policy's context (the
//! last `context_frames` frames and the probe motions between them), asks the policy, and turns
//! its decision into a motion for the control tick or a stop for the goal protocol. It owns the
//! ports only the policy step uses (imager, policy, judge), so the control tick never waits on
//! them.

use nalgebra::Isometry3;

use super::types::{EndReason, EpisodeConfig, EpisodeObserver};
use crate::ports::{Frame, GoalJudge, Imager, Observation, Policy};
use crate::primitives::{ActionCalibration, RelativeMotion};
use crate::protocol::{GoalArrival, GoalProtocol, StopOutcome};

/// A step due this close after its time is taken now: the clock is stepped at the control rate,
/// whose ticks land a rounding error either side of the policy's.
const DUE_SLACK_S: f64 = 1e-9;

/// The ports of the policy step.
pub(super) struct ScanPorts<'a> {
    pub imager: &'a mut dyn Imager,
    pub policy: &'a mut dyn Policy,
    pub judge: &'a mut dyn GoalJudge,
}

/// The scan's running state.
pub(super) struct Scan<'a> {
    ports: ScanPorts<'a>,
    calibration: &'a ActionCalibration,
    start_s: f64,
    period_s: f64,
    next_s: f64,
    max_steps: u64,
    max_time_s: f64,
    context_frames: usize,
    capture: bool,
    protocol: GoalProtocol,
    frames: Vec<Frame>,
    frame_poses: Vec<Isometry3<f64>>,
    actions: Vec<RelativeMotion>,
    steps: u64,
    stops: u64,
    axis_counts: [u64; 6],
}

/// What one policy step asks of the rest of the tick.
#[derive(Clone, Debug, PartialEq)]
pub(super) enum Step {
    /// The policy moved: the control tick follows this motion.
    Move(RelativeMotion),
    /// The policy stopped: the control tick drops its queued motion, and the trial ends where
    /// the goal protocol (or a failed judge) says so.
    Stop(Option<EndReason>),
    /// No frame came: nothing was decided, and the monitor retracts as `image_unavailable`.
    NoFrame,
    /// The trial ends without a decision: a budget is spent, or the policy failed.
    End(EndReason),
}

impl<'a> Scan<'a> {
    /// A scan whose first step is due at `start_s`. `capture`: frames are captured every step
    /// (someone looks at them); otherwise the policy sees none.
    pub(super) fn new(
        ports: ScanPorts<'a>,
        calibration: &'a ActionCalibration,
        cfg: &EpisodeConfig,
        start_s: f64,
        goal_count: usize,
        capture: bool,
    ) -> Scan<'a> {
        Scan {
            ports,
            calibration,
            start_s,
            period_s: 1.0 / cfg.policy_rate_hz,
            next_s: start_s,
            max_steps: cfg.max_steps,
            max_time_s: cfg.max_time_s,
            context_frames: cfg.context_frames,
            capture,
            protocol: GoalProtocol::new(goal_count, cfg.premature_stop),
            frames: Vec::with_capacity(cfg.context_frames + 1),
            frame_poses: Vec::with_capacity(cfg.context_frames + 1),
            actions: Vec::with_capacity(cfg.context_frames + 1),
            steps: 0,
            stops: 0,
            axis_counts: [0; 6],
        }
    }

    /// When the first step is due: the settle ends, and the policy time starts.
    pub(super) fn start_s(&self) -> f64 {
        self.start_s
    }

    /// Whether a step is due at `now_s`.
    pub(super) fn is_due(&self, now_s: f64) -> bool {
        now_s + DUE_SLACK_S >= self.next_s
    }

    /// Decisions taken.
    pub(super) fn steps(&self) -> u64 {
        self.steps
    }

    /// Stop decisions among them.
    pub(super) fn stops(&self) -> u64 {
        self.stops
    }

    /// Motion decisions per axis `[x, y, z, rx, ry, rz]`.
    pub(super) fn axis_counts(&self) -> [u64; 6] {
        self.axis_counts
    }

    /// Where and when each goal was reached.
    pub(super) fn arrivals(&self) -> &[Option<GoalArrival>] {
        self.protocol.arrivals()
    }

    /// The step due at `now_s`, with the probe at `pose` (the latest measured TCP pose). The
    /// budgets come first: at `max_steps` decisions, or `max_time_s` of policy time, the trial
    /// ends without asking the policy. The next step is due one period after this one was.
    pub(super) fn step(
        &mut self,
        now_s: f64,
        pose: &Isometry3<f64>,
        observer: &mut dyn EpisodeObserver,
    ) -> Step {
        self.next_s += self.period_s;
        let policy_time_s = now_s - self.start_s;
        if self.steps >= self.max_steps {
            return Step::End(EndReason::StepBudget);
        }
        if policy_time_s >= self.max_time_s {
            return Step::End(EndReason::TimeBudget);
        }
        let frame = if self.capture {
            match self.ports.imager.capture() {
                Ok(frame) => Some(frame),
                Err(_) => return Step::NoFrame,
            }
        } else {
            None
        };
        if let Some(prev) = self.frame_poses.last() {
            push_bounded(
                &mut self.actions,
                RelativeMotion::between(prev, pose),
                self.context_frames,
            );
        }
        push_bounded(&mut self.frame_poses, *pose, self.context_frames);
        let k = self.protocol.active();
        if let Some(frame) = frame {
            observer.on_frame(&frame, k);
            push_bounded(&mut self.frames, frame, self.context_frames);
        }
        let privileged = if self.ports.policy.wants_ground_truth() {
            self.ports.judge.ground_truth(k)
        } else {
            None
        };
        let obs = Observation {
            time_s: now_s,
            images: &self.frames,
            actions: &self.actions,
            goal_index: k,
            goal_count: self.protocol.goal_count(),
            privileged,
        };
        let decision = match self.ports.policy.decide(&obs) {
            Ok(decision) => decision,
            Err(e) => {
                return Step::End(EndReason::PortFailure {
                    detail: e.to_string(),
                })
            }
        };
        observer.on_decision(now_s, self.steps, &decision, k);
        self.steps += 1;
        if !decision.stop {
            self.axis_counts[decision.axis.index()] += 1;
            return Step::Move(self.calibration.motion(decision.axis, decision.bin));
        }
        self.stops += 1;
        let verdict = match self.ports.judge.judge(k) {
            Ok(verdict) => verdict,
            Err(e) => {
                return Step::Stop(Some(EndReason::PortFailure {
                    detail: e.to_string(),
                }))
            }
        };
        Step::Stop(
            match self.protocol.on_stop(verdict, self.steps, policy_time_s) {
                StopOutcome::Completed => Some(EndReason::Completed),
                StopOutcome::Premature {
                    goal_index,
                    distance,
                } => Some(EndReason::PrematureStop {
                    goal_index,
                    distance,
                }),
                StopOutcome::Advanced { .. } | StopOutcome::Ignored { .. } => None,
            },
        )
    }
}

/// Appends `item`, dropping the oldest once `cap` are kept (the policy's context window).
fn push_bounded<T>(v: &mut Vec<T>, item: T, cap: usize) {
    if v.len() == cap {
        v.remove(0);
    }
    v.push(item);
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::episode::fakes::{calibration, FakeImager, FakeJudge, ScriptedPolicy};
    use crate::episode::types::{ImageCapture, NoObserver};
    use crate::kinematics::Kinematics;
    use crate::ports::{Decision, GoalVerdict, PortError};
    use crate::primitives::{Axis, Bin};
    use crate::protocol::PrematureStop;
    use crate::testing::{down_pose_q, CartesianKinematics};

    const START_S: f64 = 0.2;

    /// The fake ports of one scan, and its configuration: 30 Hz, budgets out of reach, two
    /// goals.
    struct Bench {
        imager: FakeImager,
        policy: ScriptedPolicy,
        judge: FakeJudge,
        calibration: ActionCalibration,
        cfg: EpisodeConfig,
        goal_count: usize,
        capture: bool,
    }

    impl Bench {
        fn new() -> Bench {
            Bench {
                imager: FakeImager::new(),
                policy: ScriptedPolicy::new(Axis::X, Bin::SmallPos),
                judge: FakeJudge::new(true, 0.4),
                calibration: calibration(),
                cfg: EpisodeConfig {
                    max_steps: 1000,
                    max_time_s: 100.0,
                    ..EpisodeConfig::default()
                },
                goal_count: 2,
                capture: true,
            }
        }

        fn scan(&mut self) -> Scan<'_> {
            let ports = ScanPorts {
                imager: &mut self.imager,
                policy: &mut self.policy,
                judge: &mut self.judge,
            };
            Scan::new(
                ports,
                &self.calibration,
                &self.cfg,
                START_S,
                self.goal_count,
                self.capture,
            )
        }
    }

    fn pose() -> Isometry3<f64> {
        CartesianKinematics.probe_pose(&down_pose_q(0.4, 0.0, 0.15))
    }

    /// Runs steps at their due times until one ends the scan; returns them all.
    fn run(scan: &mut Scan<'_>, limit: usize) -> Vec<(f64, Step)> {
        let mut steps = Vec::new();
        for _ in 0..limit {
            let now_s = scan.next_s;
            let step = scan.step(now_s, &pose(), &mut NoObserver);
            let ended = matches!(step, Step::End(_) | Step::Stop(Some(_)));
            steps.push((now_s, step));
            if ended {
                break;
            }
        }
        steps
    }

    #[test]
    fn no_step_is_due_before_the_settle_ends_and_then_one_per_period() {
        let mut b = Bench::new();
        let mut scan = b.scan();
        assert!(!scan.is_due(START_S - 2e-9));
        assert!(scan.is_due(START_S - 0.5e-9));
        scan.step(START_S, &pose(), &mut NoObserver);
        let period_s = 1.0 / 30.0;
        assert!(!scan.is_due(START_S + period_s - 2e-9));
        assert!(scan.is_due(START_S + period_s));
        // A late step does not shift the schedule: the next is due a period after this one was.
        scan.step(START_S + 1.5 * period_s, &pose(), &mut NoObserver);
        assert!(scan.is_due(START_S + 2.0 * period_s));
    }

    #[test]
    fn the_step_budget_ends_the_scan_after_max_steps_decisions() {
        let mut b = Bench::new();
        b.cfg.max_steps = 3;
        let motion = b.calibration.motion(Axis::X, Bin::SmallPos);
        let mut scan = b.scan();
        let steps = run(&mut scan, 10);
        let kinds: Vec<&Step> = steps.iter().map(|(_, s)| s).collect();
        assert_eq!(
            kinds,
            vec![
                &Step::Move(motion),
                &Step::Move(motion),
                &Step::Move(motion),
                &Step::End(EndReason::StepBudget)
            ]
        );
        assert_eq!((scan.steps(), scan.stops()), (3, 0));
        assert_eq!(scan.axis_counts(), [3, 0, 0, 0, 0, 0]);
        drop(scan);
        // The fourth step asked neither the imager nor the policy.
        assert_eq!((b.imager.captures, b.policy.decisions), (3, 3));
    }

    #[test]
    fn the_time_budget_ends_the_scan_before_the_step_budget_does() {
        let mut b = Bench::new();
        b.cfg.max_time_s = 0.09;
        let mut scan = b.scan();
        let steps = run(&mut scan, 10);
        // Steps at 0, 1/30, 2/30 s of policy time; the one due at 3/30 s is past 0.09 s.
        assert_eq!(steps.len(), 4);
        assert_eq!(steps[3].1, Step::End(EndReason::TimeBudget));
        assert_eq!(scan.steps(), 3);
        // Both spent: the step budget is named.
        let mut b = Bench::new();
        b.cfg.max_time_s = 0.09;
        b.cfg.max_steps = 3;
        let mut scan = b.scan();
        let last = run(&mut scan, 10).pop().map(|(_, s)| s);
        assert_eq!(last, Some(Step::End(EndReason::StepBudget)));
    }

    #[test]
    fn stops_the_judge_accepts_advance_the_goals_then_complete_the_trial() {
        let mut b = Bench::new();
        b.policy.stop_every = Some(2);
        let motion = b.calibration.motion(Axis::X, Bin::SmallPos);
        let mut scan = b.scan();
        let steps = run(&mut scan, 10);
        let kinds: Vec<&Step> = steps.iter().map(|(_, s)| s).collect();
        assert_eq!(
            kinds,
            vec![
                &Step::Move(motion),
                &Step::Stop(None),
                &Step::Move(motion),
                &Step::Stop(Some(EndReason::Completed))
            ]
        );
        let arrivals: Vec<(usize, u64, f64)> = scan
            .arrivals()
            .iter()
            .flatten()
            .map(|a| (a.goal_index, a.step, a.time_s))
            .collect();
        assert_eq!(
            arrivals,
            vec![(0, 2, steps[1].0 - START_S), (1, 4, steps[3].0 - START_S)]
        );
        assert_eq!((scan.steps(), scan.stops()), (4, 2));
        assert_eq!(scan.axis_counts(), [2, 0, 0, 0, 0, 0]);
        drop(scan);
        assert_eq!(b.policy.goals_seen, vec![0, 0, 1, 1]);
        assert_eq!(b.judge.judged, vec![0, 1]);
    }

    #[test]
    fn a_stop_away_from_the_goal_ends_the_trial_or_is_ignored() {
        for (premature, expected) in [
            (
                PrematureStop::Fail,
                Some(EndReason::PrematureStop {
                    goal_index: 0,
                    distance: 2.5,
                }),
            ),
            (PrematureStop::Ignore, None),
        ] {
            let mut b = Bench::new();
            b.policy.stop_every = Some(1);
            b.judge.verdict = GoalVerdict {
                reached: false,
                distance: 2.5,
            };
            b.cfg.premature_stop = premature;
            let mut scan = b.scan();
            assert_eq!(
                scan.step(START_S, &pose(), &mut NoObserver),
                Step::Stop(expected)
            );
            assert_eq!(scan.arrivals(), &[None, None]);
        }
    }

    #[test]
    fn a_missing_frame_decides_nothing() {
        let mut b = Bench::new();
        b.imager.fail_from = Some(1);
        let mut scan = b.scan();
        let steps = run(&mut scan, 3);
        assert!(matches!(steps[0].1, Step::Move(_)));
        assert_eq!(steps[1].1, Step::NoFrame);
        assert_eq!(scan.steps(), 1);
        drop(scan);
        assert_eq!(b.policy.decisions, 1);
    }

    #[test]
    fn without_anyone_looking_no_frame_is_captured() {
        let mut b = Bench::new();
        b.capture = false;
        b.imager.fail_from = Some(0); // a capture would fail
        let mut scan = b.scan();
        assert!(matches!(
            scan.step(START_S, &pose(), &mut NoObserver),
            Step::Move(_)
        ));
        drop(scan);
        assert_eq!(b.imager.captures, 0);
        // (Who looks is the loop's call: `ImageCapture::Always`, the policy, or an observer.)
        assert_eq!(EpisodeConfig::default().capture_images, ImageCapture::Auto);
    }

    /// A policy that keeps what it was shown.
    struct Watcher {
        seen: Vec<(usize, Vec<RelativeMotion>)>,
    }

    impl Policy for Watcher {
        fn decide(&mut self, obs: &Observation<'_>) -> Result<Decision, PortError> {
            self.seen.push((obs.images.len(), obs.actions.to_vec()));
            Ok(Decision {
                axis: Axis::X,
                bin: Bin::None,
                stop: false,
            })
        }
    }

    #[test]
    fn the_context_keeps_the_last_frames_and_the_motions_between_them() {
        let mut b = Bench::new();
        b.cfg.context_frames = 2;
        let mut policy = Watcher { seen: Vec::new() };
        let poses: Vec<Isometry3<f64>> = (0..4)
            .map(|i| {
                CartesianKinematics.probe_pose(&down_pose_q(0.4 + 0.001 * i as f64, 0.0, 0.15))
            })
            .collect();
        let mut scan = Scan::new(
            ScanPorts {
                imager: &mut b.imager,
                policy: &mut policy,
                judge: &mut b.judge,
            },
            &b.calibration,
            &b.cfg,
            START_S,
            b.goal_count,
            true,
        );
        for (i, p) in poses.iter().enumerate() {
            scan.step(START_S + i as f64 / 30.0, p, &mut NoObserver);
        }
        drop(scan);
        let between = |i: usize| RelativeMotion::between(&poses[i - 1], &poses[i]);
        assert_eq!(
            policy.seen,
            vec![
                (1, vec![]),
                (2, vec![between(1)]),
                (2, vec![between(1), between(2)]),
                (2, vec![between(2), between(3)]),
            ]
        );
    }

    /// A judge whose link is down.
    struct DeadJudge;

    impl GoalJudge for DeadJudge {
        fn judge(&mut self, _goal_index: usize) -> Result<GoalVerdict, PortError> {
            Err(PortError::Timeout {
                port: "judge",
                timeout_s: 1.0,
            })
        }
    }

    #[test]
    fn a_failed_judge_ends_the_trial_at_the_stop() {
        let mut b = Bench::new();
        b.policy.stop_every = Some(1);
        let mut judge = DeadJudge;
        let mut scan = Scan::new(
            ScanPorts {
                imager: &mut b.imager,
                policy: &mut b.policy,
                judge: &mut judge,
            },
            &b.calibration,
            &b.cfg,
            START_S,
            b.goal_count,
            true,
        );
        let step = scan.step(START_S, &pose(), &mut NoObserver);
        let Step::Stop(Some(EndReason::PortFailure { detail })) = step else {
            panic!("expected a port failure at the stop, got {step:?}");
        };
        assert!(detail.contains("judge"), "{detail}");
        assert_eq!((scan.steps(), scan.stops()), (1, 1));
    }
}
