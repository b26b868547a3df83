//! Success per goal (runs side by side, Wilson intervals, the paper's rates) and its trend over
//! the stored runs of the scenario.

use plotters::coord::Shift;
use plotters::prelude::*;
use scenarios::results::TaskKind;

use super::draw::{
    category_chart, category_label, colour, draw_interval, draw_rate_line, note, run_entries, text,
    with_legend, Drawn, YAxis,
};
use crate::input::ReportInput;

/// The paper's cumulative success rates (Table "Cumulative success rates from the real world
/// ultrasound scan", 20 trials per task), per goal.
pub fn paper_rates(task: TaskKind) -> &'static [f64] {
    match task {
        TaskKind::Carotid => &[0.900, 0.700],
        TaskKind::Thyroid => &[0.850, 0.800, 0.750, 0.650],
    }
}

/// Goal names of the first run (every run of a report has the same task).
pub fn goal_names(input: &ReportInput) -> Vec<String> {
    input.runs[0]
        .results
        .goals
        .iter()
        .map(|g| format!("Goal {} ({})", g.index + 1, g.name))
        .collect()
}

pub fn success<DB: DrawingBackend>(input: &ReportInput, area: &DrawingArea<DB, Shift>) -> Drawn {
    area.fill(&WHITE)?;
    let paper = paper_rates(input.runs[0].results.task);
    let mut entries = run_entries(input);
    let goals = goal_names(input);
    if paper.len() == goals.len() {
        entries.push(("paper, real arm (20 trials)".into(), BLACK));
    }
    let area = &with_legend(area, &entries)?;
    let n_runs = input.runs.len();
    let mut chart = category_chart(
        area,
        "Cumulative success per goal (95 % Wilson intervals)",
        &goals,
        None,
        YAxis {
            desc: "success rate",
            range: 0.0..1.05,
            percent: true,
        },
    )?;
    let group = 0.8;
    let width = (group / n_runs as f64).min(0.3);
    for (r, run) in input.runs.iter().enumerate() {
        let c = colour(r);
        let x_of = |k: usize| k as f64 - group / 2.0 + width * (r as f64 + 0.5);
        chart.draw_series(run.results.goals.iter().map(|g| {
            let x = x_of(g.index);
            Rectangle::new(
                [(x - width * 0.42, 0.0), (x + width * 0.42, g.success_rate)],
                c.filled(),
            )
        }))?;
        for g in &run.results.goals {
            draw_interval(&mut chart, x_of(g.index), width * 0.2, g.ci95[0], g.ci95[1])?;
        }
    }
    if paper.len() == goals.len() {
        chart.draw_series(paper.iter().enumerate().map(|(k, &p)| {
            PathElement::new(
                vec![(k as f64 - 0.45, p), (k as f64 + 0.45, p)],
                BLACK.stroke_width(3),
            )
        }))?;
    }
    Ok(())
}

pub fn trend<DB: DrawingBackend>(input: &ReportInput, area: &DrawingArea<DB, Shift>) -> Drawn {
    let title = "Success per goal over the stored runs of this scenario";
    if input.trend.len() < 2 {
        let why = match input.trend.len() {
            0 => format!("no stored runs of this scenario ({})", input.trend_source),
            _ => format!(
                "one stored run of this scenario so far ({}): a trend needs two",
                input.trend_source
            ),
        };
        return note(area, title, &why);
    }
    area.fill(&WHITE)?;
    let entries: Vec<(String, RGBColor)> = trend_goals(input)
        .into_iter()
        .enumerate()
        .map(|(k, name)| (name, colour(k)))
        .collect();
    let area = &with_legend(area, &entries)?;
    let n = input.trend.len();
    let ids: Vec<String> = input.trend.iter().map(|r| format!("#{}", r.id)).collect();
    let goal_count = input.trend.iter().map(|r| r.goals.len()).max().unwrap_or(0);
    let mut chart = ChartBuilder::on(area)
        .caption(title, text(18))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(52)
        .build_cartesian_2d(-0.5..(n as f64 - 0.5), 0.0..1.05)?;
    chart
        .configure_mesh()
        .light_line_style(WHITE)
        .bold_line_style(RGBColor(225, 225, 225))
        .x_labels((n + 1).min(24))
        .x_label_formatter(&|x| category_label(&ids, *x))
        .x_desc("stored run (oldest left)")
        .y_desc("success rate")
        .y_label_formatter(&|y| format!("{:.0} %", y * 100.0))
        .label_style(text(13))
        .draw()?;
    for k in 0..goal_count {
        let c = colour(k);
        let points: Vec<(f64, f64, [f64; 2])> = input
            .trend
            .iter()
            .enumerate()
            .filter_map(|(i, r)| {
                r.goals
                    .get(k)
                    .map(|g| (i as f64 + 0.04 * k as f64, g.success_rate, g.ci95))
            })
            .collect();
        draw_rate_line(&mut chart, &points, c, 0.05)?;
    }
    Ok(())
}

/// The goals of the stored runs, named by the first run that has each.
fn trend_goals(input: &ReportInput) -> Vec<String> {
    let count = input.trend.iter().map(|r| r.goals.len()).max().unwrap_or(0);
    (0..count)
        .map(|k| {
            input
                .trend
                .iter()
                .find_map(|r| {
                    r.goals
                        .get(k)
                        .map(|g| format!("Goal {} ({})", k + 1, g.name))
                })
                .unwrap_or_default()
        })
        .collect()
}
