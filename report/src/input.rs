//! What a report is made of: the runs it shows (read from results files, checked before any
//! figure is drawn), the stored runs of the same scenario, and where it all came from.

use std::path::{Path, PathBuf};

use scenarios::policy_table::PolicyRow;
use scenarios::report::{CampaignResults, RESULTS_SCHEMA_VERSION};
use scenarios::store::StoredRun;
use scenarios::suite::SuiteResults;

use crate::ReportError;

/// One campaign the report shows.
#[derive(Clone, Debug)]
pub struct ReportRun {
    /// How the figures name it (the scenario, or the policy of a `--baselines` row).
    pub label: String,
    pub results: CampaignResults,
    /// The results file it was read from.
    pub source: Option<PathBuf>,
    /// The build that ran it, where known (the running build for `run --report`, else the
    /// results store's row for this run).
    pub software_version: Option<String>,
    /// Its id in the results store, where it is stored.
    pub store_id: Option<i64>,
}

/// Everything one report shows.
#[derive(Clone, Debug, Default)]
pub struct ReportInput {
    pub runs: Vec<ReportRun>,
    /// The stored runs of the first run's scenario, oldest first (the regression trend).
    pub trend: Vec<StoredRun>,
    /// Where the trend came from, or why there is none.
    pub trend_source: String,
    /// Rerun recordings of these runs (linked from the page, relative to it where possible).
    pub recordings: Vec<PathBuf>,
    /// The build writing the report.
    pub generated_by: String,
    /// The machine writing the report (CPU model, cores).
    pub machine: String,
    /// When, RFC 3339 UTC.
    pub generated_at: String,
}

/// Reads the runs in `path`: a campaign's results, a `run --baselines` table (one run per
/// policy) or a suite's results (one run per member). Refuses, naming the file, what a report
/// cannot show honestly: another results version, a truncated file, a shard part.
pub fn read_runs(path: &Path) -> Result<Vec<ReportRun>, ReportError> {
    let bad = |why: String| ReportError::Input {
        file: path.to_path_buf(),
        why,
    };
    let text = std::fs::read_to_string(path).map_err(|e| bad(format!("cannot read it: {e}")))?;
    let value: serde_json::Value = serde_json::from_str(&text).map_err(|e| {
        if e.is_eof() {
            bad(format!(
                "truncated: the JSON ends early ({e}); was the campaign still writing it?"
            ))
        } else {
            bad(format!("not JSON: {e}"))
        }
    })?;
    let runs = match &value {
        serde_json::Value::Array(rows) => rows
            .iter()
            .enumerate()
            .map(|(i, row)| {
                check_version(row.get("results").unwrap_or(row))
                    .map_err(|why| bad(format!("row {i}: {why}")))?;
                let row: PolicyRow = serde_json::from_value(row.clone()).map_err(|e| {
                    bad(format!(
                        "row {i} is not a `run --baselines` row (policy, privileged, results): {e}"
                    ))
                })?;
                Ok((row.policy, row.results))
            })
            .collect::<Result<Vec<_>, ReportError>>()?,
        serde_json::Value::Object(map) if map.contains_key("members") => {
            let suite: SuiteResults = serde_json::from_value(value.clone())
                .map_err(|e| bad(format!("not a suite's results: {e}")))?;
            for m in &suite.members {
                check_version_number(u64::from(m.schema_version))
                    .map_err(|why| bad(format!("member {}: {why}", m.scenario)))?;
            }
            suite
                .members
                .into_iter()
                .map(|m| (m.scenario.clone(), m))
                .collect()
        }
        serde_json::Value::Object(_) => {
            check_version(&value).map_err(bad)?;
            let r: CampaignResults = serde_json::from_value(value)
                .map_err(|e| bad(format!("not a sonotwin results file: {e}")))?;
            vec![(r.scenario.clone(), r)]
        }
        _ => {
            return Err(bad(
                "expected a results object, a `run --baselines` array or a suite's results".into(),
            ))
        }
    };
    if runs.is_empty() {
        return Err(bad("holds no campaign".into()));
    }
    runs.into_iter()
        .map(|(label, results)| {
            if let Some(part) = &results.shard {
                return Err(bad(format!(
                    "is shard {}/{} of a campaign (trials {}..{} of {}): merge the parts with \
                     `sonotwin merge` and report the merge",
                    part.index, part.count, part.first_trial, part.end_trial, part.trials_total
                )));
            }
            Ok(ReportRun {
                label,
                results,
                source: Some(path.to_path_buf()),
                software_version: None,
                store_id: None,
            })
        })
        .collect()
}

/// The `schema_version` of a results object must be this build's (absent reads as 1).
fn check_version(v: &serde_json::Value) -> Result<(), String> {
    let version = match v.get("schema_version") {
        None => 1,
        Some(n) => n
            .as_u64()
            .ok_or_else(|| format!("schema_version is {n}, expected an integer"))?,
    };
    check_version_number(version)
}

fn check_version_number(version: u64) -> Result<(), String> {
    if version != u64::from(RESULTS_SCHEMA_VERSION) {
        return Err(format!(
            "results format version {version}; this build reads version {RESULTS_SCHEMA_VERSION} \
             (schema/results-v{RESULTS_SCHEMA_VERSION}.json): report it with the build that wrote it"
        ));
    }
    Ok(())
}

/// Checks that `runs` can share one report: at least one, all of one task, and gives runs
/// that would read alike distinct labels.
pub fn check_runs(runs: &mut [ReportRun]) -> Result<(), ReportError> {
    let Some(first) = runs.first() else {
        return Err(ReportError::NoRuns);
    };
    let task = first.results.task;
    if let Some(other) = runs.iter().find(|r| r.results.task != task) {
        let name = |r: &ReportRun| {
            r.source
                .as_ref()
                .map_or_else(|| r.label.clone(), |p| p.display().to_string())
        };
        return Err(ReportError::MixedTasks(format!(
            "{} is {} but {} is {}: a report compares runs of one task",
            name(first),
            first.results.task.name(),
            name(other),
            other.results.task.name()
        )));
    }
    let labels: Vec<String> = runs.iter().map(|r| r.label.clone()).collect();
    for (i, run) in runs.iter_mut().enumerate() {
        if labels.iter().filter(|l| **l == labels[i]).count() > 1 {
            let file = run
                .source
                .as_ref()
                .and_then(|p| p.file_name())
                .map(|f| f.to_string_lossy().into_owned())
                .unwrap_or_default();
            run.label = format!("{} [{} #{}]", labels[i], file, i + 1);
        }
    }
    Ok(())
}
