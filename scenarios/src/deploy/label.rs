//! `sonotwin label SESSION`: the verdicts of a session recorded with `[judge] kind = "record"`
//! (every stop accepted as the policy's word), given afterwards by someone looking at each
//! stop's frame. The labels go to `SESSION/labels.json`; the relabelled results to
//! `SESSION/results-labelled.json`, judged `operator (labelled)`. The goals are ordered: a
//! goal counts only when its stop and every earlier goal's stop were confirmed.

use std::path::Path;

use anyhow::{bail, Context, Result};
use serde::{Deserialize, Serialize};

use super::judges::SharedConsole;
use super::session::{write_json_atomic, RecordedStop};
use crate::report::{summarise_goals, CampaignResults};

/// One label.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct StopLabel {
    pub trial: u32,
    pub goal: usize,
    pub frame: Option<String>,
    pub reached: bool,
}

/// The stops of every trial in the session, in order.
pub fn read_stops(session: &Path) -> Result<Vec<RecordedStop>> {
    let mut stops = Vec::new();
    let mut dirs: Vec<_> = std::fs::read_dir(session)
        .with_context(|| format!("session {}", session.display()))?
        .filter_map(|e| e.ok())
        .map(|e| e.path())
        .filter(|p| {
            p.is_dir()
                && p.file_name()
                    .and_then(|n| n.to_str())
                    .is_some_and(|n| n.starts_with("trial-"))
        })
        .collect();
    dirs.sort();
    for dir in dirs {
        let path = dir.join("stops.jsonl");
        let Ok(text) = std::fs::read_to_string(&path) else {
            continue;
        };
        for (n, line) in text
            .lines()
            .enumerate()
            .filter(|(_, l)| !l.trim().is_empty())
        {
            let stop: RecordedStop = serde_json::from_str(line)
                .with_context(|| format!("{} line {}", path.display(), n + 1))?;
            stops.push(stop);
        }
    }
    Ok(stops)
}

/// Asks for every stop's verdict, writes the labels and the relabelled results.
pub fn label_session(session: &Path, console: &SharedConsole) -> Result<CampaignResults> {
    let results_path = session.join("results.json");
    let text = std::fs::read_to_string(&results_path).with_context(|| {
        format!(
            "{}: not a recorded session (no results.json)",
            session.display()
        )
    })?;
    let mut results: CampaignResults = serde_json::from_str(&text)
        .with_context(|| format!("reading {}", results_path.display()))?;
    let judge = results.deployment.as_ref().map(|d| d.judge.clone());
    if judge.as_deref() != Some("record") {
        bail!(
            "{}: judged by {:?}, not recorded for labelling ([judge] kind = \"record\")",
            session.display(),
            judge.unwrap_or_else(|| "the twin".into())
        );
    }
    let stops = read_stops(session)?;
    let mut labels = Vec::new();
    for stop in &stops {
        let name = results
            .goals
            .get(stop.goal)
            .map_or_else(|| format!("{}", stop.goal + 1), |g| g.name.clone());
        let frame = stop.frame.as_ref().map_or_else(
            || "no frame".to_string(),
            |f| session.join(f).display().to_string(),
        );
        let mut c = console.borrow_mut();
        c.say(&format!(
            "trial {}, goal \"{name}\" at {:.1} s: {frame}",
            stop.trial, stop.time_s
        ));
        let reached = loop {
            match c.ask("  is the goal plane in view? [y/n]").as_deref() {
                Some("y" | "yes") => break true,
                Some("n" | "no") => break false,
                None => bail!("input ended before every stop was labelled; nothing written"),
                Some(_) => c.say("  answer y or n"),
            }
        };
        labels.push(StopLabel {
            trial: stop.trial,
            goal: stop.goal,
            frame: stop.frame.clone(),
            reached,
        });
    }
    write_json_atomic(&session.join("labels.json"), &labels)?;
    apply_labels(&mut results, &labels);
    write_json_atomic(&session.join("results-labelled.json"), &results)?;
    Ok(results)
}

/// Goal `k` of a trial stays reached only when the trial's last stop for it was confirmed and
/// every earlier goal is still reached (the protocol is ordered).
pub fn apply_labels(results: &mut CampaignResults, labels: &[StopLabel]) {
    for t in &mut results.trials {
        let mut earlier_ok = true;
        for g in &mut t.goals {
            let confirmed = labels
                .iter()
                .rev()
                .find(|l| l.trial == t.trial && l.goal == g.index)
                .is_some_and(|l| l.reached);
            g.reached = g.reached && confirmed && earlier_ok;
            if !g.reached {
                g.step = None;
                g.time_s = None;
                earlier_ok = false;
            }
        }
    }
    let names: Vec<String> = results.goals.iter().map(|g| g.name.clone()).collect();
    results.goals = summarise_goals(&results.trials, &names);
    if let Some(d) = results.deployment.as_mut() {
        d.judge = "operator (labelled)".into();
    }
}
