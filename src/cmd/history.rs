//! `sonotwin history [--scenario F]`: the runs in the results store, oldest first, with success per
//! goal and its change from the previous run of the same scenario.

use std::path::PathBuf;

use anyhow::Result;

use scenarios::history::history_table;
use scenarios::scenario::Scenario;
use scenarios::store::RunFilter;

#[derive(clap::Args)]
pub struct HistoryArgs {
    /// Only runs of this scenario (matched by its content hash, so edits that change what it
    /// runs start a new history).
    #[arg(long)]
    pub scenario: Option<PathBuf>,
    /// The results store (default: $SONOTWIN_STORE, else results/sonotwin-runs.sqlite).
    #[arg(long, value_name = "FILE")]
    pub store: Option<PathBuf>,
    /// At most this many runs, the newest.
    #[arg(long, default_value_t = 30)]
    pub limit: usize,
    /// Print the runs as JSON instead of a table.
    #[arg(long)]
    pub json: bool,
}

pub fn run(a: HistoryArgs) -> Result<()> {
    let scenario_hash = a
        .scenario
        .as_deref()
        .map(|p| Scenario::load(p).map(|s| s.content_hash()))
        .transpose()?;
    let store = super::store::open_for_reading(a.store.as_deref())?;
    let runs = store.runs(&RunFilter {
        scenario_hash,
        limit: Some(a.limit),
        ..RunFilter::default()
    })?;
    if a.json {
        let rows: Vec<serde_json::Value> = runs
            .iter()
            .map(|r| {
                serde_json::json!({
                    "id": r.id,
                    "recorded_at": r.recorded_at(),
                    "scenario": r.scenario,
                    "scenario_hash": r.scenario_hash,
                    "task": r.task,
                    "seed": r.seed,
                    "trials": r.trials,
                    "partial": r.partial,
                    "policy_hash": r.policy_hash,
                    "software_version": r.software_version,
                    "wall_time_s": r.wall_time_s,
                    "source": r.source,
                    "goals": r.goals,
                })
            })
            .collect();
        println!("{}", serde_json::to_string_pretty(&rows)?);
        return Ok(());
    }
    if runs.is_empty() {
        println!("no runs in {}", store.path().display());
        return Ok(());
    }
    print!("{}", history_table(&runs));
    println!("{} runs from {}", runs.len(), store.path().display());
    Ok(())
}
