//! Runs over time, read from the results store: the `history` table (each run's success per goal
//! and its change from the run of the same scenario before it) and the `regress` verdict (a
//! run against a baseline, with the `compare` statistics).

use serde::Serialize;

use crate::report::{campaign_differences, newcombe95, pair_goals, table};
use crate::results::CampaignResults;
use crate::store::StoredRun;

/// One goal's change between a baseline run and a later one.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct GoalChange {
    /// 1-based, as the tables number goals.
    pub goal: usize,
    pub name: String,
    pub baseline: [usize; 2],
    pub run: [usize; 2],
    /// Success rate of the run minus the baseline's.
    pub change: f64,
    /// Newcombe's 95 % interval of the change.
    pub change_ci95: [f64; 2],
}

impl GoalChange {
    /// The interval lies wholly below zero: a drop that chance is unlikely to explain.
    pub fn significant_drop(&self) -> bool {
        self.change_ci95[1] < 0.0
    }

    pub fn significant_rise(&self) -> bool {
        self.change_ci95[0] > 0.0
    }
}

fn rate(k: usize, n: usize) -> f64 {
    if n == 0 {
        0.0
    } else {
        k as f64 / n as f64
    }
}

/// The change of every goal both runs have (paired by name, as `compare` pairs them).
pub fn goal_changes(baseline: &CampaignResults, run: &CampaignResults) -> Vec<GoalChange> {
    pair_goals(baseline, run)
        .into_iter()
        .filter_map(|p| {
            let (o, n) = (p.old?, p.new?);
            Some(GoalChange {
                goal: n.index + 1,
                name: p.name.clone(),
                baseline: [o.successes, o.trials],
                run: [n.successes, n.trials],
                change: rate(n.successes, n.trials) - rate(o.successes, o.trials),
                change_ci95: newcombe95(o.successes, o.trials, n.successes, n.trials),
            })
        })
        .collect()
}

/// `regress`'s verdict on one run against its baseline.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Verdict {
    pub baseline_run: i64,
    pub run: i64,
    pub goals: Vec<GoalChange>,
}

impl Verdict {
    /// Refuses runs whose goals do not correspond (another task or goal list): a drop between
    /// them would mean nothing.
    pub fn new(
        baseline_run: i64,
        baseline: &CampaignResults,
        run_id: i64,
        run: &CampaignResults,
    ) -> Result<Verdict, String> {
        let d = campaign_differences(baseline, run);
        if !d.is_empty() {
            return Err(d.join("; "));
        }
        Ok(Verdict {
            baseline_run,
            run: run_id,
            goals: goal_changes(baseline, run),
        })
    }

    pub fn drops(&self) -> Vec<&GoalChange> {
        self.goals.iter().filter(|g| g.significant_drop()).collect()
    }

    pub fn table(&self) -> String {
        let rows: Vec<Vec<String>> = self
            .goals
            .iter()
            .map(|g| {
                let side = |[k, n]: [usize; 2]| format!("{k}/{n} = {:.3}", rate(k, n));
                let note = if g.significant_drop() {
                    "DROP (95% CI below 0)"
                } else if g.significant_rise() {
                    "better (95% CI above 0)"
                } else {
                    "no significant change"
                };
                vec![
                    format!("{} {}", g.goal, g.name),
                    side(g.baseline),
                    side(g.run),
                    format!("{:+.3}", g.change),
                    format!("[{:+.2}, {:+.2}]", g.change_ci95[0], g.change_ci95[1]),
                    note.to_string(),
                ]
            })
            .collect();
        table(
            &[
                "Goal",
                &format!("Baseline #{}", self.baseline_run),
                &format!("Run #{}", self.run),
                "Change",
                "95% CI of change",
                "Verdict",
            ],
            &rows,
        )
    }
}

fn short(hash: Option<&str>) -> String {
    hash.map(|h| h.chars().take(8).collect())
        .unwrap_or_else(|| "-".into())
}

/// Success per goal of every run, oldest first, with each goal's change from the run of the same
/// scenario before it (`*` where that change is significant).
pub fn history_table(runs: &[StoredRun]) -> String {
    let mut rows = Vec::new();
    for (i, r) in runs.iter().enumerate() {
        let before = runs[..i]
            .iter()
            .rev()
            .find(|p| p.scenario_hash.is_some() && p.scenario_hash == r.scenario_hash);
        let success = r
            .goals
            .iter()
            .map(|g| format!("{:.2}", rate(g.successes, g.trials)))
            .collect::<Vec<_>>()
            .join(" ");
        let trend = match before {
            None => "first".to_string(),
            Some(p) => r
                .goals
                .iter()
                .map(|g| match p.goals.iter().find(|o| o.name == g.name) {
                    None => "new".to_string(),
                    Some(o) => {
                        let ci = newcombe95(o.successes, o.trials, g.successes, g.trials);
                        let d = rate(g.successes, g.trials) - rate(o.successes, o.trials);
                        let star = if ci[1] < 0.0 || ci[0] > 0.0 { "*" } else { "" };
                        format!("{d:+.2}{star}")
                    }
                })
                .collect::<Vec<_>>()
                .join(" "),
        };
        rows.push(vec![
            format!("#{}", r.id),
            r.recorded_at(),
            r.scenario.clone(),
            short(r.scenario_hash.as_deref()),
            r.seed.to_string(),
            format!("{}{}", r.trials, if r.partial { " (partial)" } else { "" }),
            short(r.policy_hash.as_deref()),
            r.software_version.clone(),
            success,
            trend,
        ]);
    }
    let mut out = table(
        &[
            "Run",
            "Recorded (UTC)",
            "Scenario",
            "Hash",
            "Seed",
            "Trials",
            "Policy",
            "Version",
            "Success per goal",
            "Change vs previous run of the scenario",
        ],
        &rows,
    );
    out.push_str(
        "Success per goal: goal 1 first. Change: per goal, against the previous stored run with \
         the same scenario hash; * where its 95% interval excludes 0.\n",
    );
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::store::tests::results;

    #[test]
    fn a_large_drop_is_significant_and_a_rerun_is_not() {
        let base = results("a", "h", &[19, 18], 20);
        let same = Verdict::new(1, &base, 2, &base).expect("same goals");
        assert!(same.drops().is_empty());
        assert!(same.goals.iter().all(|g| g.change == 0.0));
        let worse = results("a", "h", &[19, 6], 20);
        let v = Verdict::new(1, &base, 3, &worse).expect("same goals");
        let drops = v.drops();
        assert_eq!(drops.len(), 1);
        assert_eq!(drops[0].goal, 2);
        assert!(v.table().contains("DROP"), "{}", v.table());
        // A small dip on 20 trials is within chance.
        let dip = results("a", "h", &[17, 18], 20);
        assert!(Verdict::new(1, &base, 4, &dip)
            .expect("ok")
            .drops()
            .is_empty());
    }

    #[test]
    fn runs_of_other_goals_are_refused() {
        let base = results("a", "h", &[19, 18], 20);
        let other = results("b", "h2", &[19], 20);
        let e = Verdict::new(1, &base, 2, &other).expect_err("refused");
        assert!(e.contains("goal"), "{e}");
    }
}
