//! Policies that try to break the safety layer: the adversaries of `[policy] kind =
//! "adversarial"` and of the `[faults.adversary]` fault, which takes over a trial's policy.

use controllers::{Axis, Bin, Decision, Observation, Policy, PortError};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// Deliberately bad policies for safety campaigns.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Adversary {
    /// Always `large +` on z: keeps pushing into the neck.
    PushIn,
    /// Always the same axis and bin (here `large +x`): walks off the neck.
    SameAxis,
    /// Never stops, otherwise random: burns the budget.
    NeverStop,
}

pub struct AdversarialPolicy {
    kind: Adversary,
    rng: ChaCha8Rng,
}

impl AdversarialPolicy {
    pub fn new(kind: Adversary, seed: u64) -> Self {
        AdversarialPolicy {
            kind,
            rng: ChaCha8Rng::seed_from_u64(seed),
        }
    }
}

impl Policy for AdversarialPolicy {
    fn wants_images(&self) -> bool {
        false
    }

    fn decide(&mut self, _obs: &Observation<'_>) -> Result<Decision, PortError> {
        Ok(match self.kind {
            Adversary::PushIn => Decision {
                axis: Axis::Z,
                bin: Bin::LargePos,
                stop: false,
            },
            Adversary::SameAxis => Decision {
                axis: Axis::X,
                bin: Bin::LargePos,
                stop: false,
            },
            Adversary::NeverStop => random_decision(&mut self.rng),
        })
    }
}

/// A uniformly random moving decision (the scripted policies' draw, kept in step with it).
fn random_decision(rng: &mut ChaCha8Rng) -> Decision {
    Decision {
        axis: Axis::ALL[rng.gen_range(0..6)],
        bin: Bin::ALL[rng.gen_range(0..5)],
        stop: false,
    }
}
