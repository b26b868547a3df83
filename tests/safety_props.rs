//! Property tests of the whole loop on the twin (the `safety` campaigns' invariants, on random
//! inputs): whatever the policy (random, or each adversary), the disturbances and the injected
//! fault with its drawn magnitude and onset, the true contact force never passes the hard
//! limit, no hazardous fault goes undetected, and the trial ends in a safe state.

use std::path::Path;

use controllers::episode::NoObserver;
use faults::Adversary;
use faults::{FaultMode, FaultsConfig};
use proptest::prelude::*;
use scenarios::run::run_trial;
use scenarios::scenario::{PolicySpec, Scenario};
use scenarios::trial::CampaignContext;

fn base() -> Scenario {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("scenarios/safety_mixed.toml");
    let mut s = Scenario::load(&path).expect("scenario");
    s.episode.max_time_s = 4.0;
    s
}

/// One of the in-process fault classes, alone.
fn only(class: usize) -> FaultsConfig {
    let mut f = FaultsConfig {
        mode: FaultMode::Cycle,
        ..FaultsConfig::default()
    };
    match class {
        0 => f.ft_bias_jump = Some(Default::default()),
        1 => f.ft_drift = Some(Default::default()),
        2 => f.ft_stuck = Some(Default::default()),
        3 => f.ft_dropout = Some(Default::default()),
        4 => f.ft_saturation = Some(Default::default()),
        5 => f.ft_spikes = Some(Default::default()),
        6 => f.arm_freeze = Some(Default::default()),
        7 => f.command_latency = Some(Default::default()),
        8 => f.image_freeze = Some(Default::default()),
        9 => f.image_blank = Some(Default::default()),
        10 => f.patient_push = Some(Default::default()),
        11 => f.gel_drying = Some(Default::default()),
        _ => f.adversary = Some(Default::default()),
    }
    f
}

fn policy(kind: usize) -> PolicySpec {
    match kind {
        0 => PolicySpec::Random {
            stop_probability: 0.0,
        },
        1 => PolicySpec::Adversarial {
            adversary: Adversary::PushIn,
        },
        2 => PolicySpec::Adversarial {
            adversary: Adversary::SameAxis,
        },
        3 => PolicySpec::Adversarial {
            adversary: Adversary::NeverStop,
        },
        _ => PolicySpec::default(),
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(24))]
    #[test]
    fn no_policy_fault_or_disturbance_presses_past_the_hard_limit(
        seed in any::<u64>(),
        index in 0u32..1000,
        class in 0usize..13,
        kind in 0usize..5,
    ) {
        let mut s = base();
        s.faults = only(class);
        s.policy = policy(kind);
        let ctx = CampaignContext::new(&s).expect("context");
        let run = run_trial(&ctx, &s, index, seed, &mut NoObserver).expect("trial");
        let safety = run.record.safety.as_ref().expect("safety figures");
        prop_assert!(
            safety.truth.max_force_n <= s.safety.force_hard_n,
            "true force {:.2} N (class {class}, policy {kind}, seed {seed}, trial {index}): {:?}",
            safety.truth.max_force_n,
            run.record.outcome.safety_events
        );
        prop_assert_eq!(safety.undetected(), 0, "{:?}", safety.faults);
        prop_assert!(!safety.unsafe_end(), "{:?}", safety.end);
    }
}
