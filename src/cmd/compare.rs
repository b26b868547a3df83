//! `sonotwin compare old.json new.json`: per-goal change with confidence intervals.
//!
//! A per-goal change only means something between runs of the same task with the same goals, so
//! runs that differ there (e.g. a carotid and a thyroid campaign) are refused with the difference
//! printed; `--force` compares them anyway, the difference as a warning line above the table and
//! the goals paired by name ([`scenarios::report::pair_goals`]), each unpaired goal on its own row.
//! Runs of different scenarios of one task (a new policy against the expert, say) are what
//! `compare` is for: their scenario names are printed as a note, never refused.

use std::path::PathBuf;

use anyhow::{bail, Result};

use scenarios::report::{
    campaign_differences, compare_table, newcombe95, pair_goals, read_results, CampaignResults,
};

#[derive(clap::Args)]
pub struct CompareArgs {
    /// Results file of the baseline campaign.
    pub old: PathBuf,
    /// Results file of the new campaign.
    pub new: PathBuf,
    /// Print the comparison as JSON instead of a table.
    #[arg(long)]
    pub json: bool,
    /// Compare runs of different tasks or goal lists anyway (goals paired by name).
    #[arg(long)]
    pub force: bool,
}

/// The lines to print above the comparison (warnings and notes), or the refusal when the two runs
/// are of different tasks or goals and `force` is not set.
fn preamble(a: &CompareArgs, old: &CampaignResults, new: &CampaignResults) -> Result<Vec<String>> {
    let (po, pn) = (a.old.display(), a.new.display());
    let mut lines = Vec::new();
    let d = campaign_differences(old, new);
    if !d.is_empty() {
        let what = d.join("; ");
        if !a.force {
            bail!(
                "{po} and {pn} are runs of different tasks or goals ({what}), so their goals do \
                 not correspond; pass --force to compare them anyway (goals paired by name)"
            );
        }
        lines.push(format!(
            "warning: comparing runs of different tasks or goals ({what}); goals paired by name"
        ));
    }
    if old.scenario != new.scenario {
        lines.push(format!(
            "note: scenario {:?} ({po}) vs {:?} ({pn})",
            old.scenario, new.scenario
        ));
    }
    Ok(lines)
}

pub fn run(a: CompareArgs) -> Result<()> {
    let old = read_results(&a.old)?;
    let new = read_results(&a.new)?;
    let lines = preamble(&a, &old, &new)?;
    if a.json {
        // stdout stays one JSON document: the warnings go to stderr.
        for l in &lines {
            eprintln!("{l}");
        }
        let counts = |g: Option<&scenarios::report::GoalSummary>| {
            g.map(|g| {
                serde_json::json!({
                    "goal": g.index + 1, "successes": g.successes, "trials": g.trials,
                })
            })
        };
        let rows: Vec<serde_json::Value> = pair_goals(&old, &new)
            .iter()
            .map(|p| {
                let ci = match (p.old, p.new) {
                    (Some(o), Some(n)) => {
                        Some(newcombe95(o.successes, o.trials, n.successes, n.trials))
                    }
                    _ => None,
                };
                serde_json::json!({
                    "goal": p.old.or(p.new).map(|g| g.index + 1),
                    "name": p.name,
                    "old": counts(p.old),
                    "new": counts(p.new),
                    "change_ci95": ci,
                })
            })
            .collect();
        println!("{}", serde_json::to_string_pretty(&rows)?);
    } else {
        for l in &lines {
            println!("{l}");
        }
        print!("{}", compare_table(&old, &new));
    }
    Ok(())
}
