//! Campaign results: per-trial records, the paper-style cumulative table, the safety table,
//! and comparison of two result files with confidence intervals.

use std::path::Path;

use anyhow::{Context, Result};
use controllers::episode::EndReason;
use controllers::safety::SafetyAction;

pub use crate::results::{
    cpu_model, CampaignResults, GoalRecord, GoalSummary, PartialRun, SafetySummary, ShardPart,
    TrialRecord, RESULTS_SCHEMA_VERSION,
};

/// Wilson score interval for `k` successes in `n` trials at 95 %.
pub fn wilson95(k: usize, n: usize) -> [f64; 2] {
    if n == 0 {
        return [0.0, 1.0];
    }
    let z = 1.959_963_984_540_054_f64;
    let n_f = n as f64;
    let p = k as f64 / n_f;
    let denom = 1.0 + z * z / n_f;
    let centre = (p + z * z / (2.0 * n_f)) / denom;
    let half = z * ((p * (1.0 - p) / n_f + z * z / (4.0 * n_f * n_f)).sqrt()) / denom;
    [(centre - half).max(0.0), (centre + half).min(1.0)]
}

/// Newcombe's hybrid-score 95 % interval for the difference p2 - p1 of two independent rates.
pub fn newcombe95(k1: usize, n1: usize, k2: usize, n2: usize) -> [f64; 2] {
    let p1 = if n1 > 0 { k1 as f64 / n1 as f64 } else { 0.0 };
    let p2 = if n2 > 0 { k2 as f64 / n2 as f64 } else { 0.0 };
    let [l1, u1] = wilson95(k1, n1);
    let [l2, u2] = wilson95(k2, n2);
    let d = p2 - p1;
    let lower = d - ((p2 - l2).powi(2) + (u1 - p1).powi(2)).sqrt();
    let upper = d + ((u2 - p2).powi(2) + (p1 - l1).powi(2)).sqrt();
    [lower.max(-1.0), upper.min(1.0)]
}

pub fn summarise_goals(trials: &[TrialRecord], goal_names: &[String]) -> Vec<GoalSummary> {
    goal_names
        .iter()
        .enumerate()
        .map(|(i, name)| {
            let n = trials.len();
            let reached: Vec<&GoalRecord> = trials
                .iter()
                .filter_map(|t| t.goals.get(i))
                .filter(|g| g.reached)
                .collect();
            let k = reached.len();
            let mean = |f: &dyn Fn(&GoalRecord) -> Option<f64>| {
                let v: Vec<f64> = reached.iter().filter_map(|g| f(g)).collect();
                (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
            };
            GoalSummary {
                index: i,
                name: name.clone(),
                trials: n,
                successes: k,
                success_rate: if n > 0 { k as f64 / n as f64 } else { 0.0 },
                ci95: wilson95(k, n),
                avg_steps: mean(&|g| g.step.map(|s| s as f64)),
                avg_time_s: mean(&|g| g.time_s),
            }
        })
        .collect()
}

pub fn summarise_safety(trials: &[TrialRecord], hard_limit_n: f64) -> SafetySummary {
    let mut s = SafetySummary::default();
    for t in trials {
        let o = &t.outcome;
        s.max_force_n = s.max_force_n.max(o.forces.max_force_n);
        s.p99_force_n = s.p99_force_n.max(o.forces.p99_force_n);
        s.max_torque_nm = s.max_torque_nm.max(o.forces.max_torque_nm);
        s.mean_time_outside_band_s += o.forces.time_outside_band_s;
        s.time_above_warn_s += o.forces.time_above_warn_s;
        if o.forces.max_force_n > hard_limit_n {
            s.hard_limit_violations += 1;
        }
        if matches!(o.end, EndReason::SafetyStop { .. }) {
            s.trials_ended_by_safety += 1;
        }
        for e in &o.safety_events {
            match e.action {
                SafetyAction::Warn => s.warn_events += 1,
                SafetyAction::Retract => s.retracts += 1,
                SafetyAction::Stop => s.stops += 1,
            }
            *s.events_by_rule
                .entry(e.rule.name().to_string())
                .or_default() += 1;
        }
    }
    if !trials.is_empty() {
        s.mean_time_outside_band_s /= trials.len() as f64;
    }
    s
}

pub fn table(headers: &[&str], rows: &[Vec<String>]) -> String {
    let mut widths: Vec<usize> = headers.iter().map(|h| h.len()).collect();
    for r in rows {
        for (i, c) in r.iter().enumerate() {
            widths[i] = widths[i].max(c.len());
        }
    }
    let line = |cells: Vec<String>| {
        cells
            .iter()
            .enumerate()
            .map(|(i, c)| format!("{:<w$}", c, w = widths[i]))
            .collect::<Vec<_>>()
            .join(" | ")
    };
    let mut out = line(headers.iter().map(|h| h.to_string()).collect());
    out.push('\n');
    out.push_str(
        &widths
            .iter()
            .map(|w| "-".repeat(*w))
            .collect::<Vec<_>>()
            .join("-+-"),
    );
    for r in rows {
        out.push('\n');
        out.push_str(&line(r.clone()));
    }
    out.push('\n');
    out
}

fn opt(v: Option<f64>, digits: usize) -> String {
    v.map(|v| format!("{v:.digits$}"))
        .unwrap_or_else(|| "-".into())
}

/// The paper's Table III layout, with the 95 % interval added.
pub fn success_table(r: &CampaignResults) -> String {
    let rows: Vec<Vec<String>> = r
        .goals
        .iter()
        .map(|g| {
            vec![
                r.task.name().to_string(),
                g.trials.to_string(),
                format!("Goal {} ({})", g.index + 1, g.name),
                format!("{:.3}", g.success_rate),
                format!("[{:.2}, {:.2}]", g.ci95[0], g.ci95[1]),
                opt(g.avg_steps, 0),
                opt(g.avg_time_s, 1),
            ]
        })
        .collect();
    let t = table(
        &[
            "Task",
            "Trials",
            "Goal Plane",
            "Success Rate",
            "95% CI",
            "Avg Steps",
            "Avg Time (s)",
        ],
        &rows,
    );
    // A deployment's verdicts are not the phantom's: the table says whose they are.
    match &r.deployment {
        Some(d) => format!(
            "{t}\ngoals judged by: {} ({} images; controller {} at {})",
            judge_words(&d.judge),
            d.imager,
            d.controller_version,
            d.addr
        ),
        None => t,
    }
}

fn judge_words(judge: &str) -> String {
    match judge {
        "served" => "the served twin (its phantom ground truth)".into(),
        "operator" => "the operator at each stop".into(),
        "record" => "nobody yet: every stop accepted, to be labelled with `sonotwin label`".into(),
        other => other.into(),
    }
}

pub fn safety_table(r: &CampaignResults) -> String {
    let s = &r.safety;
    let rules = if s.events_by_rule.is_empty() {
        "none".to_string()
    } else {
        s.events_by_rule
            .iter()
            .map(|(k, v)| format!("{k}:{v}"))
            .collect::<Vec<_>>()
            .join(" ")
    };
    let rows = vec![vec![
        format!("{:.2}", s.max_force_n),
        format!("{:.2}", s.p99_force_n),
        format!("{:.3}", s.max_torque_nm),
        format!("{:.2}", s.mean_time_outside_band_s),
        format!("{}/{}/{}", s.warn_events, s.retracts, s.stops),
        format!("{}", s.hard_limit_violations),
        rules,
    ]];
    table(
        &[
            "Max F (N)",
            "p99 F (N)",
            "Max T (N m)",
            "Out of band (s/trial)",
            "Warn/Retract/Stop",
            &format!("> {:.0} N", r.force_hard_limit_n),
            "Events",
        ],
        &rows,
    )
}

pub fn read_results(path: &Path) -> Result<CampaignResults> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
    serde_json::from_str(&text)
        .with_context(|| format!("{} is not a sonotwin results file", path.display()))
}

/// One row of a comparison: a goal of the old campaign, of the new one, or of both.
#[derive(Clone, Debug, PartialEq)]
pub struct GoalPair<'a> {
    pub name: String,
    pub old: Option<&'a GoalSummary>,
    pub new: Option<&'a GoalSummary>,
}

impl GoalPair<'_> {
    /// `Goal 2 (longitudinal)`; `Goal 1→3 (name)` where the goal sits at another place in each.
    pub fn label(&self) -> String {
        match (self.old, self.new) {
            (Some(o), Some(n)) if o.index != n.index => {
                format!("Goal {}→{} ({})", o.index + 1, n.index + 1, self.name)
            }
            (Some(g), _) | (None, Some(g)) => format!("Goal {} ({})", g.index + 1, self.name),
            (None, None) => self.name.clone(),
        }
    }
}

/// Pairs the goals of two campaigns by name: the old campaign's goals in order, each with the new
/// goal of the same name, then the new goals no old goal has. Why by name: pairing by position
/// across tasks put thyroid's goal 1 under carotid's "bifurcation_transverse" and read a change
/// out of two unrelated goals; for runs of one task both pairings are the same.
pub fn pair_goals<'a>(old: &'a CampaignResults, new: &'a CampaignResults) -> Vec<GoalPair<'a>> {
    let mut used = vec![false; new.goals.len()];
    let mut pairs: Vec<GoalPair<'a>> = old
        .goals
        .iter()
        .map(|o| {
            let m = (0..new.goals.len()).find(|&j| !used[j] && new.goals[j].name == o.name);
            if let Some(j) = m {
                used[j] = true;
            }
            GoalPair {
                name: o.name.clone(),
                old: Some(o),
                new: m.map(|j| &new.goals[j]),
            }
        })
        .collect();
    pairs.extend(
        new.goals
            .iter()
            .zip(&used)
            .filter(|(_, &u)| !u)
            .map(|(n, _)| GoalPair {
                name: n.name.clone(),
                old: None,
                new: Some(n),
            }),
    );
    pairs
}

/// What makes two campaigns runs of different things: their tasks or their goal lists, one
/// `what old vs new` phrase each; empty when a per-goal comparison is meaningful.
pub fn campaign_differences(old: &CampaignResults, new: &CampaignResults) -> Vec<String> {
    let mut d = Vec::new();
    if old.task != new.task {
        d.push(format!("task {} vs {}", old.task.name(), new.task.name()));
    }
    let names = |r: &CampaignResults| {
        r.goals
            .iter()
            .map(|g| g.name.as_str())
            .collect::<Vec<_>>()
            .join(", ")
    };
    let (on, nn) = (names(old), names(new));
    if on != nn {
        d.push(format!("goals [{on}] vs [{nn}]"));
    }
    d
}

/// Per-goal change between two campaigns, with Newcombe intervals of the difference. Goals are
/// paired by name ([`pair_goals`]); a goal only one campaign has gets its own row, with no change.
pub fn compare_table(old: &CampaignResults, new: &CampaignResults) -> String {
    let mut rows = Vec::new();
    for pair in pair_goals(old, new) {
        let side = |g: Option<&GoalSummary>| {
            g.map(|g| {
                let p = if g.trials > 0 {
                    g.successes as f64 / g.trials as f64
                } else {
                    0.0
                };
                (g.successes, g.trials, p)
            })
        };
        let cell = |s: Option<(usize, usize, f64)>| {
            s.map(|(k, n, p)| format!("{k}/{n} = {p:.3}"))
                .unwrap_or_else(|| "-".into())
        };
        let (o, w) = (side(pair.old), side(pair.new));
        let (change, interval, note) = match (o, w) {
            (Some((ok, on, po)), Some((nk, nn, pn))) => {
                let ci = newcombe95(ok, on, nk, nn);
                let note = if ci[0] > 0.0 {
                    "better (95% CI excludes 0)"
                } else if ci[1] < 0.0 {
                    "worse (95% CI excludes 0)"
                } else {
                    "no significant change"
                };
                (
                    format!("{:+.3}", pn - po),
                    format!("[{:+.2}, {:+.2}]", ci[0], ci[1]),
                    note,
                )
            }
            (Some(_), None) => ("-".into(), "-".into(), "only in old"),
            _ => ("-".into(), "-".into(), "only in new"),
        };
        rows.push(vec![
            pair.label(),
            cell(o),
            cell(w),
            change,
            interval,
            note.to_string(),
        ]);
    }
    let mut out = table(
        &["Goal", "Old", "New", "Change", "95% CI of change", "Note"],
        &rows,
    );
    out.push_str(&format!(
        "max force: {:.2} N -> {:.2} N; safety events: {} -> {}\n",
        old.safety.max_force_n,
        new.safety.max_force_n,
        old.safety.events_by_rule.values().sum::<usize>(),
        new.safety.events_by_rule.values().sum::<usize>()
    ));
    if old.trials.len() < 50 || new.trials.len() < 50 {
        out.push_str(
            "note: with this few trials only large changes are distinguishable from chance.\n",
        );
    }
    out
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    #[test]
    fn wilson_matches_known_values() {
        // 18/20: Wilson 95 % = [0.699, 0.972] (standard tables).
        let [l, u] = wilson95(18, 20);
        assert!(
            (l - 0.699).abs() < 1e-3 && (u - 0.972).abs() < 1e-3,
            "{l} {u}"
        );
        let [l, u] = wilson95(0, 20);
        assert!(l == 0.0 && (u - 0.161).abs() < 1e-3);
    }

    #[test]
    fn newcombe_contains_the_difference_and_is_wide_for_few_trials() {
        let [l, u] = newcombe95(14, 20, 18, 20);
        assert!(l < 0.2 && 0.2 < u);
        assert!(l < 0.0, "14/20 vs 18/20 is not significant: {l}");
        let [l, _] = newcombe95(20, 200, 180, 200);
        assert!(l > 0.0);
    }

    /// A results file with the given goals (`(name, successes)` of 20 trials), built from JSON so
    /// it keeps up with fields added to the format with defaults.
    pub(crate) fn results_with(
        scenario: &str,
        task: &str,
        goals: &[(&str, usize)],
    ) -> CampaignResults {
        let goals: Vec<serde_json::Value> = goals
            .iter()
            .enumerate()
            .map(|(i, (name, k))| {
                serde_json::json!({
                    "index": i, "name": name, "trials": 20, "successes": k,
                    "success_rate": *k as f64 / 20.0, "ci95": wilson95(*k, 20),
                    "avg_steps": null, "avg_time_s": null,
                })
            })
            .collect();
        serde_json::from_value(serde_json::json!({
            "scenario": scenario, "task": task, "seed": 1, "goals": goals,
            "safety": serde_json::to_value(SafetySummary::default()).unwrap(),
            "force_hard_limit_n": 12.0, "trials": [], "wall_time_s": 0.0, "sim_time_s": 0.0,
        }))
        .unwrap()
    }

    #[test]
    fn goals_are_paired_by_name_not_by_position() {
        let carotid = results_with(
            "c",
            "carotid",
            &[("bifurcation_transverse", 18), ("longitudinal", 14)],
        );
        let thyroid = results_with(
            "t",
            "thyroid",
            &[
                ("lobe_centred_transverse", 20),
                ("cranial_until_disappears", 16),
            ],
        );
        let d = campaign_differences(&carotid, &thyroid);
        assert_eq!(d.len(), 2, "{d:?}");
        assert!(d[0].contains("Carotid vs Thyroid"), "{d:?}");
        let t = compare_table(&carotid, &thyroid);
        // No row compares a carotid goal with a thyroid goal.
        assert!(
            !t.contains("better") && !t.contains("no significant"),
            "{t}"
        );
        assert_eq!(t.matches("only in old").count(), 2, "{t}");
        assert_eq!(t.matches("only in new").count(), 2, "{t}");
        let row: Vec<&str> = t
            .lines()
            .find(|l| l.starts_with("Goal 1 (bifurcation_transverse)"))
            .unwrap_or_else(|| panic!("{t}"))
            .split('|')
            .map(str::trim)
            .collect();
        assert_eq!(row[1..4], ["18/20 = 0.900", "-", "-"], "{t}");

        // A goal that moved is still compared with itself.
        let a = results_with("a", "carotid", &[("x", 10), ("y", 20)]);
        let b = results_with("b", "carotid", &[("y", 0), ("x", 10)]);
        let p = pair_goals(&a, &b);
        assert_eq!(p.len(), 2);
        assert_eq!((p[1].name.as_str(), p[1].new.unwrap().successes), ("y", 0));
        let t = compare_table(&a, &b);
        assert!(t.contains("Goal 2→1 (y)") && t.contains("worse"), "{t}");
        // Same task and goals: nothing to report, rows in order.
        assert!(campaign_differences(&a, &a).is_empty());
        assert!(compare_table(&a, &a).contains("Goal 1 (x)"));
    }
}
