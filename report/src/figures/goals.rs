//! Where and how fast goals are reached: steps and time to each goal (distributions), the
//! subject x goal matrix and success by start offset.

use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use scenarios::report::wilson95;

use super::draw::{
    category_chart, category_label, colour, draw_box, draw_rate_line, five_numbers, note,
    run_entries, short, text, with_legend, Drawn, YAxis,
};
use super::success::goal_names;
use crate::input::{ReportInput, ReportRun};

/// Which distribution [`to_goal`] draws.
#[derive(Clone, Copy)]
pub enum ToGoal {
    Steps,
    Seconds,
}

/// The values of `what` for goal `k` over the trials that reached it.
fn values(run: &ReportRun, k: usize, what: ToGoal) -> Vec<f64> {
    run.results
        .trials
        .iter()
        .filter_map(|t| t.goals.get(k))
        .filter(|g| g.reached)
        .filter_map(|g| match what {
            ToGoal::Steps => g.step.map(|s| s as f64),
            ToGoal::Seconds => g.time_s,
        })
        .collect()
}

pub fn to_goal<DB: DrawingBackend>(
    input: &ReportInput,
    area: &DrawingArea<DB, Shift>,
    what: ToGoal,
) -> Drawn {
    let (title, axis) = match what {
        ToGoal::Steps => ("Policy steps to reach each goal", "steps"),
        ToGoal::Seconds => ("Trial time to reach each goal", "seconds"),
    };
    let goals = goal_names(input);
    let all: Vec<f64> = input
        .runs
        .iter()
        .flat_map(|r| (0..goals.len()).flat_map(move |k| values(r, k, what)))
        .collect();
    let Some(top) = all.iter().copied().reduce(f64::max) else {
        return note(area, title, "no trial reached any goal");
    };
    area.fill(&WHITE)?;
    let area = &with_legend(area, &run_entries(input))?;
    let n_runs = input.runs.len();
    let mut chart = category_chart(
        area,
        title,
        &goals,
        None,
        YAxis {
            desc: axis,
            range: 0.0..top * 1.08,
            percent: false,
        },
    )?;
    let group = 0.8;
    let width = (group / n_runs as f64).min(0.3);
    for (r, run) in input.runs.iter().enumerate() {
        let c = colour(r);
        for k in 0..goals.len() {
            let x = k as f64 - group / 2.0 + width * (r as f64 + 0.5);
            if let Some(five) = five_numbers(&values(run, k, what)) {
                draw_box(&mut chart, x, width * 0.38, five, c)?;
            }
        }
    }
    Ok(())
}

/// Subjects in the first run's order of appearance, then any others.
fn subjects(input: &ReportInput) -> Vec<String> {
    let mut names: Vec<String> = Vec::new();
    for t in input.runs.iter().flat_map(|r| &r.results.trials) {
        if !names.contains(&t.subject) {
            names.push(t.subject.clone());
        }
    }
    names.sort();
    names
}

/// Panels in a grid: (columns, rows) for `n` panels.
pub fn grid(n: usize) -> (usize, usize) {
    let cols = n.clamp(1, 3);
    (cols, n.div_ceil(cols).max(1))
}

/// Pixel height of the subject matrix for this input.
pub fn subjects_height(input: &ReportInput) -> u32 {
    let (_, rows) = grid(input.runs.len());
    let per_row = 90 + 26 * subjects(input).len().clamp(1, 24) as u32;
    per_row * rows as u32 + 40
}

pub fn subject_matrix<DB: DrawingBackend>(
    input: &ReportInput,
    area: &DrawingArea<DB, Shift>,
) -> Drawn {
    area.fill(&WHITE)?;
    let subjects = subjects(input);
    let goals: Vec<String> = goal_names(input)
        .iter()
        .enumerate()
        .map(|(k, _)| format!("G{}", k + 1))
        .collect();
    let (title_area, body) = area.split_vertically(34);
    title_area.draw(&Text::new(
        "Success by subject and goal (share of the subject's trials; darker is better)",
        (12, 8),
        text(18),
    ))?;
    let (cols, rows) = grid(input.runs.len());
    let panels = body.split_evenly((rows, cols));
    for (run, panel) in input.runs.iter().zip(panels.iter()) {
        let mut chart = ChartBuilder::on(panel)
            .caption(short(&run.label, 40), text(14))
            .margin(8)
            .x_label_area_size(24)
            .y_label_area_size(64)
            .build_cartesian_2d(
                -0.5..(goals.len() as f64 - 0.5),
                -0.5..(subjects.len() as f64 - 0.5),
            )?;
        chart
            .configure_mesh()
            .light_line_style(WHITE)
            .bold_line_style(RGBColor(225, 225, 225))
            .disable_mesh()
            .x_labels(goals.len() + 1)
            .x_label_formatter(&|x| category_label(&goals, *x))
            .y_labels(subjects.len() + 1)
            .y_label_formatter(&|y| category_label(&subjects, *y))
            .label_style(text(12))
            .draw()?;
        for (s, name) in subjects.iter().enumerate() {
            let trials: Vec<_> = run
                .results
                .trials
                .iter()
                .filter(|t| &t.subject == name)
                .collect();
            for k in 0..goals.len() {
                let (x, y) = (k as f64, s as f64);
                if trials.is_empty() {
                    continue;
                }
                let hit = trials
                    .iter()
                    .filter(|t| t.goals.get(k).is_some_and(|g| g.reached))
                    .count();
                let rate = hit as f64 / trials.len() as f64;
                // Light to dark blue (one hue: readable in grey print too).
                let shade = RGBColor(
                    (235.0 - 235.0 * rate) as u8,
                    (240.0 - 126.0 * rate) as u8,
                    (250.0 - 72.0 * rate) as u8,
                );
                chart.draw_series(std::iter::once(Rectangle::new(
                    [(x - 0.48, y - 0.45), (x + 0.48, y + 0.45)],
                    shade.filled(),
                )))?;
                let ink = if rate > 0.55 { WHITE } else { BLACK };
                chart.draw_series(std::iter::once(Text::new(
                    format!("{hit}/{}", trials.len()),
                    (x, y),
                    text(12)
                        .color(&ink)
                        .pos(Pos::new(HPos::Center, VPos::Center)),
                )))?;
            }
        }
    }
    Ok(())
}

/// Success of the last goal by the start's distance from goal 1 (in goal tolerances), in
/// four equal-width bins over every run's trials.
pub fn start_offset<DB: DrawingBackend>(
    input: &ReportInput,
    area: &DrawingArea<DB, Shift>,
) -> Drawn {
    let title = "Success of the last goal by start distance from goal 1";
    let distance = |t: &scenarios::report::TrialRecord| t.start.as_ref().map(|s| s.goal_distance);
    let all: Vec<f64> = input
        .runs
        .iter()
        .flat_map(|r| r.results.trials.iter().filter_map(distance))
        .collect();
    let (Some(lo), Some(hi)) = (
        all.iter().copied().reduce(f64::min),
        all.iter().copied().reduce(f64::max),
    ) else {
        return note(
            area,
            title,
            "these results hold no start offsets (written before they were recorded)",
        );
    };
    const BINS: usize = 4;
    let width = ((hi - lo) / BINS as f64).max(1e-9);
    let bin_of = |d: f64| (((d - lo) / width) as usize).min(BINS - 1);
    let labels: Vec<String> = (0..BINS)
        .map(|b| {
            format!(
                "{:.1}-{:.1}",
                lo + width * b as f64,
                lo + width * (b + 1) as f64
            )
        })
        .collect();
    area.fill(&WHITE)?;
    let area = &with_legend(area, &run_entries(input))?;
    let mut chart = category_chart(
        area,
        title,
        &labels,
        Some("start distance from goal 1 (goal tolerances)"),
        YAxis {
            desc: "last goal reached",
            range: 0.0..1.05,
            percent: true,
        },
    )?;
    let n_runs = input.runs.len();
    for (r, run) in input.runs.iter().enumerate() {
        let c = colour(r);
        let mut counts = [(0usize, 0usize); BINS];
        for t in &run.results.trials {
            let Some(d) = distance(t) else { continue };
            let b = bin_of(d);
            counts[b].1 += 1;
            if t.goals.last().is_some_and(|g| g.reached) {
                counts[b].0 += 1;
            }
        }
        let dx = (r as f64 - (n_runs as f64 - 1.0) / 2.0) * 0.05;
        let points: Vec<(f64, f64, [f64; 2])> = counts
            .iter()
            .enumerate()
            .filter(|(_, c)| c.1 > 0)
            .map(|(b, &(k, n))| (b as f64 + dx, k as f64 / n as f64, wilson95(k, n)))
            .collect();
        draw_rate_line(&mut chart, &points, c, 0.03)?;
    }
    Ok(())
}
