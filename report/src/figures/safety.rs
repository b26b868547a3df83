//! The safety monitor's side: events by rule, and how fast it reacts to breaches and detects
//! injected faults.

use std::collections::BTreeMap;

use plotters::coord::Shift;
use plotters::prelude::*;

use super::draw::{
    category_chart, colour, draw_box, five_numbers, note, run_entries, short, with_legend, Drawn,
    YAxis,
};
use crate::input::{ReportInput, ReportRun};

fn rules(input: &ReportInput) -> Vec<String> {
    let mut names: Vec<String> = input
        .runs
        .iter()
        .flat_map(|r| r.results.safety.events_by_rule.keys().cloned())
        .collect();
    names.sort();
    names.dedup();
    names
}

pub fn events_by_rule<DB: DrawingBackend>(
    input: &ReportInput,
    area: &DrawingArea<DB, Shift>,
) -> Drawn {
    let title = "Safety monitor events by rule (all trials)";
    let rules = rules(input);
    let top = input
        .runs
        .iter()
        .flat_map(|r| r.results.safety.events_by_rule.values().copied())
        .max()
        .unwrap_or(0);
    if rules.is_empty() || top == 0 {
        return note(area, title, "no safety event in any trial");
    }
    area.fill(&WHITE)?;
    let area = &with_legend(area, &run_entries(input))?;
    let n_runs = input.runs.len();
    let mut chart = category_chart(
        area,
        title,
        &rules,
        None,
        YAxis {
            desc: "events",
            range: 0.0..top as f64 * 1.15,
            percent: false,
        },
    )?;
    let group = 0.8;
    let width = (group / n_runs as f64).min(0.3);
    for (r, run) in input.runs.iter().enumerate() {
        let c = colour(r);
        chart.draw_series(rules.iter().enumerate().map(|(k, rule)| {
            let n = run
                .results
                .safety
                .events_by_rule
                .get(rule)
                .copied()
                .unwrap_or(0);
            let x = k as f64 - group / 2.0 + width * (r as f64 + 0.5);
            Rectangle::new(
                [(x - width * 0.42, 0.0), (x + width * 0.42, n as f64)],
                c.filled(),
            )
        }))?;
    }
    Ok(())
}

/// Reaction times by the rule that acted first, and detection latencies by fault kind, in
/// milliseconds, per run.
fn latencies(run: &ReportRun) -> BTreeMap<String, Vec<f64>> {
    let mut out: BTreeMap<String, Vec<f64>> = BTreeMap::new();
    for s in run.results.trials.iter().filter_map(|t| t.safety.as_ref()) {
        if let (Some(rule), Some(r)) = (&s.first_action_rule, s.reaction_s) {
            out.entry(format!("R: {rule}")).or_default().push(r * 1e3);
        }
        for f in &s.faults {
            if let Some(l) = f.detection_latency_s {
                out.entry(format!("D: {}", f.trace.kind.name()))
                    .or_default()
                    .push(l * 1e3);
            }
        }
    }
    out
}

pub fn reaction<DB: DrawingBackend>(input: &ReportInput, area: &DrawingArea<DB, Shift>) -> Drawn {
    let title = "Monitor reaction (breach to command) and fault detection latency";
    let per_run: Vec<BTreeMap<String, Vec<f64>>> = input.runs.iter().map(latencies).collect();
    let mut keys: Vec<String> = per_run.iter().flat_map(|m| m.keys().cloned()).collect();
    keys.sort();
    keys.dedup();
    let top = per_run
        .iter()
        .flat_map(|m| m.values().flatten().copied())
        .fold(0.0, f64::max);
    if keys.is_empty() {
        return note(
            area,
            title,
            "no retract, stop or detected fault in any trial: nothing to time",
        );
    }
    area.fill(&WHITE)?;
    let area = &with_legend(area, &run_entries(input))?;
    // Room per category on a 960 px axis at ~7 px a character.
    let room = (130 / keys.len().max(1)).clamp(8, 26);
    let labels: Vec<String> = keys.iter().map(|k| short(k, room)).collect();
    let mut chart = category_chart(
        area,
        title,
        &labels,
        None,
        YAxis {
            desc: "milliseconds",
            range: 0.0..top.max(1.0) * 1.1,
            percent: false,
        },
    )?;
    let n_runs = input.runs.len();
    let group = 0.8;
    let width = (group / n_runs as f64).min(0.3);
    for (r, m) in per_run.iter().enumerate() {
        let c = colour(r);
        for (k, key) in keys.iter().enumerate() {
            let x = k as f64 - group / 2.0 + width * (r as f64 + 0.5);
            if let Some(five) = m.get(key).and_then(|v| five_numbers(v)) {
                draw_box(&mut chart, x, width * 0.38, five, c)?;
            }
        }
    }
    Ok(())
}
