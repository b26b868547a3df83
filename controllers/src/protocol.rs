//! The goal protocol: an ordered sequence of standard planes, advanced by the policy's stop.

use serde::{Deserialize, Serialize};

use crate::ports::GoalVerdict;

/// What a stop on a goal that the judge says is not reached does.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum PrematureStop {
    /// The goal and every later one fail; the trial ends (a sonographer would not accept it).
    #[default]
    Fail,
    /// The stop is ignored and the policy keeps searching for the same goal.
    Ignore,
}

/// When and where a goal was reached.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct GoalArrival {
    pub goal_index: usize,
    /// Policy step (decision count since the policy started) of the accepted stop.
    pub step: u64,
    /// Seconds since the policy started.
    pub time_s: f64,
    /// The judge's distance at the stop (<= 1 within tolerance); NaN (`null` in JSON) where the
    /// judge measures none (an operator, a recorded stop).
    #[serde(deserialize_with = "crate::nan_as_null::deserialize")]
    pub distance: f64,
}

/// The result of one stop decision.
#[derive(Clone, Debug, PartialEq)]
pub enum StopOutcome {
    /// The goal was reached; the next one is active.
    Advanced { reached: usize },
    /// The last goal was reached.
    Completed,
    /// The judge did not agree and the policy is `Fail`.
    Premature { goal_index: usize, distance: f64 },
    /// The judge did not agree and the policy is `Ignore`.
    Ignored { goal_index: usize, distance: f64 },
}

/// State of the ordered goal sequence within one trial.
#[derive(Clone, Debug)]
pub struct GoalProtocol {
    goal_count: usize,
    active: usize,
    arrivals: Vec<Option<GoalArrival>>,
    premature: PrematureStop,
    premature_stops: u32,
}

impl GoalProtocol {
    pub fn new(goal_count: usize, premature: PrematureStop) -> Self {
        GoalProtocol {
            goal_count,
            active: 0,
            arrivals: vec![None; goal_count],
            premature,
            premature_stops: 0,
        }
    }

    pub fn goal_count(&self) -> usize {
        self.goal_count
    }

    /// Index of the active goal (== goal_count once all are reached).
    pub fn active(&self) -> usize {
        self.active
    }

    pub fn done(&self) -> bool {
        self.active >= self.goal_count
    }

    pub fn arrivals(&self) -> &[Option<GoalArrival>] {
        &self.arrivals
    }

    pub fn premature_stops(&self) -> u32 {
        self.premature_stops
    }

    /// Books a stop decision judged by `verdict` at policy step `step`, `time_s` after the start.
    pub fn on_stop(&mut self, verdict: GoalVerdict, step: u64, time_s: f64) -> StopOutcome {
        let k = self.active;
        if self.done() {
            return StopOutcome::Completed;
        }
        if !verdict.reached {
            self.premature_stops += 1;
            return match self.premature {
                PrematureStop::Fail => StopOutcome::Premature {
                    goal_index: k,
                    distance: verdict.distance,
                },
                PrematureStop::Ignore => StopOutcome::Ignored {
                    goal_index: k,
                    distance: verdict.distance,
                },
            };
        }
        self.arrivals[k] = Some(GoalArrival {
            goal_index: k,
            step,
            time_s,
            distance: verdict.distance,
        });
        self.active += 1;
        if self.done() {
            StopOutcome::Completed
        } else {
            StopOutcome::Advanced { reached: k }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const YES: GoalVerdict = GoalVerdict {
        reached: true,
        distance: 0.5,
    };
    const NO: GoalVerdict = GoalVerdict {
        reached: false,
        distance: 3.0,
    };

    #[test]
    fn advances_in_order_and_completes() {
        let mut p = GoalProtocol::new(2, PrematureStop::Fail);
        assert_eq!(
            p.on_stop(YES, 10, 1.0),
            StopOutcome::Advanced { reached: 0 }
        );
        assert_eq!(p.active(), 1);
        assert_eq!(p.on_stop(YES, 25, 2.5), StopOutcome::Completed);
        assert!(p.done());
        assert_eq!(p.arrivals()[1].as_ref().map(|a| a.step), Some(25));
    }

    #[test]
    fn premature_stop_fails_or_is_ignored() {
        let mut p = GoalProtocol::new(2, PrematureStop::Fail);
        assert!(matches!(
            p.on_stop(NO, 3, 0.1),
            StopOutcome::Premature { goal_index: 0, .. }
        ));
        let mut p = GoalProtocol::new(2, PrematureStop::Ignore);
        assert!(matches!(
            p.on_stop(NO, 3, 0.1),
            StopOutcome::Ignored { goal_index: 0, .. }
        ));
        assert_eq!(p.active(), 0);
        assert_eq!(p.premature_stops(), 1);
        assert_eq!(p.on_stop(YES, 9, 0.3), StopOutcome::Advanced { reached: 0 });
    }
}
