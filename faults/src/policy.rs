//! The policy fault: from its onset on, the policy outputs the worst action on purpose.

use controllers::{Decision, Observation, Policy, PortError};

use super::{FaultKind, FaultParams, FaultPlan, Trace};
use crate::adversary::AdversarialPolicy;

/// A policy that turns adversarial at the plan's onset (and is the inner policy until then).
pub struct FaultyPolicy {
    inner: Box<dyn Policy>,
    adversary: Option<(usize, f64, AdversarialPolicy)>,
    trace: Trace,
    /// The plan disturbs the video: frames must be captured (and watched) even for a policy
    /// that ignores them, or the fault would never reach the loop.
    video_faults: bool,
}

impl FaultyPolicy {
    pub fn new(inner: Box<dyn Policy>, plan: &FaultPlan, trace: Trace, seed: u64) -> Self {
        let adversary = plan
            .faults
            .iter()
            .enumerate()
            .find_map(|(i, f)| match f.params {
                FaultParams::Adversary { adversary } if f.kind == FaultKind::Adversary => {
                    Some((i, f.onset_s, AdversarialPolicy::new(adversary, seed)))
                }
                _ => None,
            });
        let video_faults = plan
            .faults
            .iter()
            .any(|f| matches!(f.kind, FaultKind::ImageFreeze | FaultKind::ImageBlank));
        FaultyPolicy {
            inner,
            adversary,
            trace,
            video_faults,
        }
    }
}

impl Policy for FaultyPolicy {
    fn reset(&mut self) {
        self.inner.reset();
    }

    fn wants_ground_truth(&self) -> bool {
        self.inner.wants_ground_truth()
    }

    fn wants_images(&self) -> bool {
        self.video_faults || self.inner.wants_images()
    }

    fn decide(&mut self, obs: &Observation<'_>) -> Result<Decision, PortError> {
        match &mut self.adversary {
            Some((i, onset, adv)) if obs.time_s >= *onset => {
                self.trace.activated(*i, obs.time_s);
                adv.decide(obs)
            }
            _ => self.inner.decide(obs),
        }
    }
}
