//! `sonotwin regress --baseline REF`: the latest stored run (of `--scenario`, or `--run ID`)
//! against a baseline run, goal by goal with the `compare` statistics; exits non-zero when any
//! goal's success dropped significantly (the 95 % interval of the change lies below zero), for
//! use as a CI gate.

use std::path::PathBuf;

use anyhow::{bail, Context, Result};

use scenarios::history::Verdict;
use scenarios::scenario::Scenario;
use scenarios::store::{ResultsStore, RunFilter, StoredRun};

#[derive(clap::Args)]
pub struct RegressArgs {
    /// The baseline: a run id (`12` or `#12`), or `previous` (the stored run of the same
    /// scenario before the one judged).
    #[arg(long, value_name = "REF")]
    pub baseline: String,
    /// Judge the latest run of this scenario (matched by its content hash).
    #[arg(long, conflicts_with = "run")]
    pub scenario: Option<PathBuf>,
    /// Judge this run id instead of the latest.
    #[arg(long, value_name = "ID")]
    pub run: Option<String>,
    /// The results store (default: $SONOTWIN_STORE, else results/sonotwin-runs.sqlite).
    #[arg(long, value_name = "FILE")]
    pub store: Option<PathBuf>,
    /// Print the verdict as JSON instead of a table.
    #[arg(long)]
    pub json: bool,
}

fn parse_id(flag: &str, text: &str) -> Result<i64> {
    text.trim_start_matches('#')
        .parse::<i64>()
        .ok()
        .filter(|&id| id > 0)
        .with_context(|| format!("{flag} {text:?}: expected a run id such as 12 or #12"))
}

fn latest(store: &ResultsStore, scenario_hash: Option<String>) -> Result<StoredRun> {
    store
        .runs(&RunFilter {
            scenario_hash,
            limit: Some(1),
            ..RunFilter::default()
        })?
        .pop()
        .with_context(|| format!("no runs to judge in {}", store.path().display()))
}

fn by_id(store: &ResultsStore, flag: &str, text: &str) -> Result<StoredRun> {
    let id = parse_id(flag, text)?;
    store
        .run(id)?
        .with_context(|| format!("{flag} {text}: no run #{id} in {}", store.path().display()))
}

pub fn run(a: RegressArgs) -> Result<()> {
    let scenario_hash = a
        .scenario
        .as_deref()
        .map(|p| Scenario::load(p).map(|s| s.content_hash()))
        .transpose()?;
    if a.baseline != "previous" {
        parse_id("--baseline", &a.baseline)?;
    }
    let store = super::store::open_for_reading(a.store.as_deref())?;
    let judged = match &a.run {
        Some(text) => by_id(&store, "--run", text)?,
        None => latest(&store, scenario_hash)?,
    };
    let baseline = if a.baseline == "previous" {
        let earlier = store.runs(&RunFilter {
            scenario_hash: judged.scenario_hash.clone(),
            complete_only: true,
            ..RunFilter::default()
        })?;
        earlier
            .into_iter()
            .rev()
            .find(|r| r.id < judged.id)
            .with_context(|| {
                format!(
                    "--baseline previous: run #{} is the first complete run of {} in {}",
                    judged.id,
                    judged.scenario,
                    store.path().display()
                )
            })?
    } else {
        by_id(&store, "--baseline", &a.baseline)?
    };
    if baseline.id == judged.id {
        bail!("--baseline #{} is the run being judged", judged.id);
    }
    if judged.partial || baseline.partial {
        bail!(
            "run #{} is partial (interrupted): judge complete runs only",
            if judged.partial {
                judged.id
            } else {
                baseline.id
            }
        );
    }
    let old = store.results(baseline.id)?;
    let new = store.results(judged.id)?;
    let verdict = Verdict::new(baseline.id, &old, judged.id, &new).map_err(|what| {
        anyhow::anyhow!(
            "runs #{} and #{} are of different tasks or goals ({what}): nothing to compare",
            baseline.id,
            judged.id
        )
    })?;
    if a.json {
        println!("{}", serde_json::to_string_pretty(&verdict)?);
    } else {
        println!(
            "run #{} ({}, seed {}, {}) against baseline #{} ({}, seed {}, {}):",
            judged.id,
            judged.scenario,
            judged.seed,
            judged.recorded_at(),
            baseline.id,
            baseline.scenario,
            baseline.seed,
            baseline.recorded_at()
        );
        print!("{}", verdict.table());
    }
    let drops = verdict.drops();
    if !drops.is_empty() {
        bail!(
            "regression: {} goal(s) dropped significantly against baseline #{}: {}",
            drops.len(),
            baseline.id,
            drops
                .iter()
                .map(|g| format!("goal {} {} {:+.3}", g.goal, g.name, g.change))
                .collect::<Vec<_>>()
                .join(", ")
        );
    }
    println!(
        "regress: no significant drop against baseline #{}",
        baseline.id
    );
    Ok(())
}
