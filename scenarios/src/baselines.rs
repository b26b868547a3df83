//! Baselines that separate navigation failures from stop failures (`[policy] kind = "baseline"`):
//! a motion source paired with a stop source.
//!
//! - random motion + oracle stop: how often wandering reaches the goal at all;
//! - hold still + oracle stop: how often a start is already on the goal (never, by design:
//!   starts are drawn at least 1.5 tolerances away);
//! - learned motion + oracle stop: the visual policy's navigation alone;
//! - expert motion + learned stop: the visual policy's stop alone.
//!
//! Oracle stops and expert motion read the twin's ground truth: those rows are privileged, and
//! every table says so.

use controllers::{Axis, Bin, Decision, GoalJudge, Observation, Policy, PortError};
use rand_chacha::ChaCha8Rng;
use sim::PhantomJudge;
use worldmodel::visual::VisualPolicy;

use crate::policies::{random_moving, DescentExpert};

pub enum MotionPart {
    Random(Box<ChaCha8Rng>),
    Hold,
    Learned(Box<VisualPolicy>),
    Expert(Box<DescentExpert>),
}

pub enum StopPart {
    Oracle(Box<PhantomJudge>),
    Learned(Box<VisualPolicy>),
}

pub struct BaselinePolicy {
    motion: MotionPart,
    stop: StopPart,
}

const HOLD: Decision = Decision {
    axis: Axis::X,
    bin: Bin::None,
    stop: false,
};

impl BaselinePolicy {
    pub fn new(motion: MotionPart, stop: StopPart) -> Self {
        BaselinePolicy { motion, stop }
    }
}

impl Policy for BaselinePolicy {
    fn reset(&mut self) {
        if let MotionPart::Learned(p) = &mut self.motion {
            p.reset();
        }
        if let StopPart::Learned(p) = &mut self.stop {
            p.reset();
        }
    }

    fn wants_images(&self) -> bool {
        matches!(self.motion, MotionPart::Learned(_)) || matches!(self.stop, StopPart::Learned(_))
    }

    fn decide(&mut self, obs: &Observation<'_>) -> Result<Decision, PortError> {
        // Both parts decide at every step, so a learned part keeps the history it would have.
        let stop = match &mut self.stop {
            StopPart::Oracle(judge) => judge.judge(obs.goal_index)?.reached,
            StopPart::Learned(p) => p.decide(obs)?.stop,
        };
        let motion = match &mut self.motion {
            MotionPart::Random(rng) => random_moving(rng),
            MotionPart::Hold => HOLD,
            MotionPart::Learned(p) => p.decide(obs)?,
            MotionPart::Expert(e) => {
                let d = e.decide(obs)?;
                // The expert's own stop is not this baseline's: it holds instead.
                if d.stop {
                    HOLD
                } else {
                    d
                }
            }
        };
        Ok(if stop {
            Decision { stop: true, ..HOLD }
        } else {
            Decision {
                stop: false,
                ..motion
            }
        })
    }
}
