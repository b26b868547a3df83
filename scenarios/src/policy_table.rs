//! Several policies on the same trials (same scenario, seed, subjects and starts) in one table:
//! the learned policy next to the baselines that could succeed, privileged rows marked, and
//! the learned row broken down per subject.

use serde::{Deserialize, Serialize};

use crate::report::{wilson95, CampaignResults};
use crate::scenario::{MotionSource, PolicySpec, Scenario, StopSource};

/// One policy's campaign.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct PolicyRow {
    pub policy: String,
    /// Reads the phantom's ground truth (a bound, not a deployable policy).
    pub privileged: bool,
    pub results: CampaignResults,
}

/// The scenario once with its own policy, then once with each of [`baseline_specs`] in its
/// place (everything else the same): the campaigns `sonotwin run --baselines` and `sonotwin eval
/// rank` run.
pub fn with_baselines(scenario: &Scenario) -> Vec<Scenario> {
    std::iter::once(scenario.policy.clone())
        .chain(baseline_specs(scenario))
        .map(|policy| {
            let mut s = scenario.clone();
            s.policy = policy;
            s
        })
        .collect()
}

/// The rows `sonotwin run --baselines` adds to the scenario's own policy: the descent expert,
/// random motion (with and without an oracle stop), holding still with an oracle stop, and,
/// where the scenario's policy is the visual one, its motion with an oracle stop and the
/// expert's motion with its stop.
pub fn baseline_specs(scenario: &Scenario) -> Vec<PolicySpec> {
    let mut rows = vec![
        PolicySpec::Descent(Default::default()),
        PolicySpec::Random {
            stop_probability: 0.01,
        },
    ];
    let oracle =
        |motion: MotionSource, checkpoint: Option<std::path::PathBuf>| PolicySpec::Baseline {
            motion,
            stop: StopSource::Oracle,
            checkpoint,
            stop_threshold: 0.8,
            stop_repeats: 3,
        };
    rows.push(oracle(MotionSource::Random, None));
    rows.push(oracle(MotionSource::Hold, None));
    if let PolicySpec::Visual {
        checkpoint,
        stop_threshold,
        stop_repeats,
    } = &scenario.policy
    {
        rows.push(oracle(MotionSource::Learned, Some(checkpoint.clone())));
        rows.push(PolicySpec::Baseline {
            motion: MotionSource::Expert,
            stop: StopSource::Learned,
            checkpoint: Some(checkpoint.clone()),
            stop_threshold: *stop_threshold,
            stop_repeats: *stop_repeats,
        });
    }
    rows
}

/// Cumulative success per goal with Wilson intervals, one row per policy.
pub fn policy_table(rows: &[PolicyRow]) -> String {
    let Some(first) = rows.first() else {
        return String::new();
    };
    let goals = first.results.goals.len();
    let mut headers = vec!["Policy".to_string(), "Trials".into()];
    for g in &first.results.goals {
        headers.push(format!("Goal {} ({})", g.index + 1, g.name));
    }
    headers.extend(["Max F (N)".into(), ">12 N".into(), "Wall (s)".into()]);
    let body: Vec<Vec<String>> = rows
        .iter()
        .map(|r| {
            let mut cells = vec![
                if r.privileged {
                    format!("{} [privileged]", r.policy)
                } else {
                    r.policy.clone()
                },
                r.results.trials.len().to_string(),
            ];
            for k in 0..goals {
                cells.push(match r.results.goals.get(k) {
                    Some(g) => {
                        format!("{:.2} [{:.2}, {:.2}]", g.success_rate, g.ci95[0], g.ci95[1])
                    }
                    None => "-".into(),
                });
            }
            // The twin's true contact force (what the tissue felt), where it was recorded.
            let max_true = r
                .results
                .trials
                .iter()
                .filter_map(|t| t.safety.as_ref().map(|s| s.truth.max_force_n))
                .fold(r.results.safety.max_force_n, f64::max);
            let violations = r
                .results
                .trials
                .iter()
                .filter(|t| t.safety.as_ref().is_some_and(|s| s.hard_violation))
                .count()
                .max(r.results.safety.hard_limit_violations);
            cells.push(format!("{max_true:.1}"));
            cells.push(violations.to_string());
            cells.push(format!("{:.0}", r.results.wall_time_s));
            cells
        })
        .collect();
    let refs: Vec<&str> = headers.iter().map(String::as_str).collect();
    crate::report::table(&refs, &body)
}

/// Success per subject of one campaign: the goals each subject's trials reached.
pub fn subject_table(r: &CampaignResults) -> String {
    let mut subjects: Vec<String> = r.trials.iter().map(|t| t.subject.clone()).collect();
    subjects.sort();
    subjects.dedup();
    let mut headers = vec!["Subject".to_string(), "Trials".into()];
    for g in &r.goals {
        headers.push(format!("Goal {}", g.index + 1));
    }
    let body: Vec<Vec<String>> = subjects
        .iter()
        .map(|s| {
            let trials: Vec<_> = r.trials.iter().filter(|t| &t.subject == s).collect();
            let mut cells = vec![s.clone(), trials.len().to_string()];
            for k in 0..r.goals.len() {
                let ok = trials
                    .iter()
                    .filter(|t| t.goals.get(k).is_some_and(|g| g.reached))
                    .count();
                let ci = wilson95(ok, trials.len());
                cells.push(format!(
                    "{ok}/{} [{:.2}, {:.2}]",
                    trials.len(),
                    ci[0],
                    ci[1]
                ));
            }
            cells
        })
        .collect();
    let refs: Vec<&str> = headers.iter().map(String::as_str).collect();
    crate::report::table(&refs, &body)
}
