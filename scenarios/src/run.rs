//! One trial, wherever it runs: in this process against the twin (`trial`), or through the
//! RealMan driver against the twin served on loopback when the scenario injects link faults
//! (`link_trial`). Campaigns, recordings and the CLI call [`run_trial`] and need not know which.

use anyhow::Result;
use controllers::episode::EpisodeObserver;

use crate::scenario::Scenario;
use crate::trial::{build_world, run_in_world, CampaignContext, TrialRun};

/// Runs trial `index` of `scenario` with campaign seed `campaign_seed`.
pub fn run_trial(
    ctx: &CampaignContext,
    scenario: &Scenario,
    index: u32,
    campaign_seed: u64,
    observer: &mut dyn EpisodeObserver,
) -> Result<TrialRun> {
    if let crate::scenario::ArmSpec::Realman(spec) = &scenario.arm {
        // Campaign machinery (threads, shards, recordings, suites) runs on the twin; a real
        // arm runs one session at a time through `deploy::run_session` (`sonotwin run`).
        anyhow::bail!(
            "{}: [arm] driver = \"realman\" (addr = \"{}\") runs through `sonotwin run` alone, one trial at a time on the arm; it cannot be part of a suite, a shard, a recording or a training sweep",
            scenario.origin(),
            spec.addr
        );
    }
    if scenario.faults.link.is_some() {
        // Link faults live in the protocol: the trial runs through the driver (no observer).
        return crate::link_trial::run_link_trial(ctx, scenario, index, campaign_seed);
    }
    let world = build_world(ctx, scenario, index, campaign_seed)?;
    run_in_world(ctx, scenario, &world, observer)
}
