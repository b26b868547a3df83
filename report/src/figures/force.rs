//! Contact force on the twin's ground truth: per-trial max and p99, the histogram of the true
//! force with the limits, time above warn, and the worst trials' traces.

use plotters::coord::types::RangedCoordf64;
use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use scenarios::report::TrialRecord;

use super::draw::{
    category_chart, colour, draw_box, draw_hline, five_numbers, legend_square, note, run_entries,
    short, text, with_legend, Drawn, YAxis, GREY, HARD, WARN,
};
use super::goals::grid;
use crate::input::{ReportInput, ReportRun};
use scenarios::results::{ContactTruth, FORCE_HISTOGRAM_BIN_N, FORCE_TRACE_DT_S};

/// The warn and hard force limits the run was judged by.
pub fn limits(run: &ReportRun) -> (Option<f64>, f64) {
    (
        run.results.safety_report.as_ref().map(|s| s.force_warn_n),
        run.results.force_hard_limit_n,
    )
}

fn truths(run: &ReportRun) -> impl Iterator<Item = (&TrialRecord, &ContactTruth)> {
    run.results
        .trials
        .iter()
        .filter_map(|t| t.safety.as_ref().map(|s| (t, &s.truth)))
}

fn has_truth(input: &ReportInput) -> bool {
    input.runs.iter().any(|r| truths(r).next().is_some())
}

const NO_TRUTH: &str = "these results hold no ground-truth contact force";

/// Run names short enough to sit side by side under their boxes.
pub fn run_labels(input: &ReportInput) -> Vec<String> {
    let max = (110 / input.runs.len().max(1)).clamp(6, 40);
    input.runs.iter().map(|r| short(&r.label, max)).collect()
}

/// Draws the warn and hard limits of the first run across `x`.
fn limit_lines<DB: DrawingBackend>(
    chart: &mut ChartContext<'_, DB, Cartesian2d<RangedCoordf64, RangedCoordf64>>,
    input: &ReportInput,
    x: (f64, f64),
) -> Drawn {
    let (warn, hard) = limits(&input.runs[0]);
    if let Some(w) = warn {
        draw_hline(chart, x, w, WARN, &format!("warn {w:.0} N"))?;
    }
    draw_hline(chart, x, hard, HARD, &format!("hard limit {hard:.0} N"))
}

pub fn max_and_p99<DB: DrawingBackend>(
    input: &ReportInput,
    area: &DrawingArea<DB, Shift>,
) -> Drawn {
    let title = "True contact force per trial: maximum and 99th percentile";
    if !has_truth(input) {
        return note(area, title, NO_TRUTH);
    }
    area.fill(&WHITE)?;
    let area = &with_legend(
        area,
        &[
            ("per-trial maximum".into(), colour(0)),
            ("per-trial 99th percentile".into(), colour(2)),
        ],
    )?;
    let names = run_labels(input);
    let n = input.runs.len();
    let top = input
        .runs
        .iter()
        .flat_map(|r| truths(r).map(|(_, t)| t.max_force_n))
        .fold(limits(&input.runs[0]).1, f64::max);
    let mut chart = category_chart(
        area,
        title,
        &names,
        None,
        YAxis {
            desc: "force (N)",
            range: 0.0..top * 1.12,
            percent: false,
        },
    )?;
    for (r, run) in input.runs.iter().enumerate() {
        let max: Vec<f64> = truths(run).map(|(_, t)| t.max_force_n).collect();
        let p99: Vec<f64> = truths(run).map(|(_, t)| t.p99_force_n).collect();
        if let Some(f) = five_numbers(&max) {
            draw_box(&mut chart, r as f64 - 0.18, 0.14, f, colour(0))?;
        }
        if let Some(f) = five_numbers(&p99) {
            draw_box(&mut chart, r as f64 + 0.18, 0.14, f, colour(2))?;
        }
    }
    limit_lines(&mut chart, input, (-0.5, n as f64 - 0.5))?;
    Ok(())
}

/// Share of physics steps per histogram bin, summed over a run's trials.
fn histogram(run: &ReportRun) -> Vec<(f64, f64)> {
    let mut counts: std::collections::BTreeMap<u32, u64> = Default::default();
    for (_, t) in truths(run) {
        for [bin, n] in &t.force_histogram {
            *counts.entry(*bin).or_default() += u64::from(*n);
        }
    }
    let total: u64 = counts.values().sum();
    if total == 0 {
        return Vec::new();
    }
    counts
        .into_iter()
        .map(|(b, n)| {
            (
                f64::from(b) * FORCE_HISTOGRAM_BIN_N,
                n as f64 / total as f64,
            )
        })
        .collect()
}

pub fn force_histogram<DB: DrawingBackend>(
    input: &ReportInput,
    area: &DrawingArea<DB, Shift>,
) -> Drawn {
    let title = "Histogram of the true contact force (share of physics steps, log scale)";
    let hists: Vec<Vec<(f64, f64)>> = input.runs.iter().map(histogram).collect();
    if hists.iter().all(|h| h.is_empty()) {
        return note(area, title, NO_TRUTH);
    }
    area.fill(&WHITE)?;
    let (warn, hard) = limits(&input.runs[0]);
    let mut entries = run_entries(input);
    if let Some(w) = warn {
        entries.push((format!("warn {w:.0} N"), WARN));
    }
    entries.push((format!("hard limit {hard:.0} N"), HARD));
    let area = &with_legend(area, &entries)?;
    let right = hists
        .iter()
        .flatten()
        .map(|p| p.0 + FORCE_HISTOGRAM_BIN_N)
        .fold(hard * 1.1, f64::max);
    let floor = hists
        .iter()
        .flatten()
        .map(|p| p.1)
        .fold(1.0, f64::min)
        .max(1e-7)
        * 0.5;
    let mut chart = ChartBuilder::on(area)
        .caption(title, text(18))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(64)
        .build_cartesian_2d(0.0..right, (floor..1.0).log_scale())?;
    chart
        .configure_mesh()
        .light_line_style(WHITE)
        .bold_line_style(RGBColor(225, 225, 225))
        .x_desc("true contact force (N)")
        .y_desc("share of steps")
        .y_label_formatter(&|y| format!("{y:.0e}"))
        .label_style(text(12))
        .draw()?;
    let bin = FORCE_HISTOGRAM_BIN_N;
    for (r, h) in hists.iter().enumerate() {
        let c = colour(r);
        // A step outline per run (empty bins at the floor), so overlapping runs stay readable.
        let mut outline = Vec::with_capacity(h.len() * 2 + 2);
        if let (Some(first), Some(last)) = (h.first(), h.last()) {
            let bins = ((last.0 - first.0) / bin).round() as usize + 1;
            let mut dense = vec![floor; bins];
            for &(x, share) in h {
                dense[((x - first.0) / bin).round() as usize] = share;
            }
            outline.push((first.0, floor));
            for (i, v) in dense.iter().enumerate() {
                let x = first.0 + i as f64 * bin;
                outline.push((x, *v));
                outline.push((x + bin, *v));
            }
            outline.push((last.0 + bin, floor));
        }
        chart.draw_series(LineSeries::new(outline, c.stroke_width(2)))?;
    }
    let vline = |x: f64, c: RGBColor| {
        DashedLineSeries::new(vec![(x, floor), (x, 1.0)], 6, 4, c.stroke_width(2))
    };
    if let Some(w) = warn {
        chart.draw_series(vline(w, WARN))?;
    }
    chart.draw_series(vline(hard, HARD))?;
    Ok(())
}

pub fn time_above_warn<DB: DrawingBackend>(
    input: &ReportInput,
    area: &DrawingArea<DB, Shift>,
) -> Drawn {
    let title = "Time above the warn force per trial";
    if !has_truth(input) {
        return note(area, title, NO_TRUTH);
    }
    area.fill(&WHITE)?;
    let names = run_labels(input);
    let top = input
        .runs
        .iter()
        .flat_map(|r| truths(r).map(|(_, t)| t.time_above_warn_s))
        .fold(0.1, f64::max);
    let mut chart = category_chart(
        area,
        title,
        &names,
        None,
        YAxis {
            desc: "seconds above warn",
            range: 0.0..top * 1.15,
            percent: false,
        },
    )?;
    for (r, run) in input.runs.iter().enumerate() {
        let v: Vec<f64> = truths(run).map(|(_, t)| t.time_above_warn_s).collect();
        let over = v.iter().filter(|&&s| s > 0.0).count();
        if let Some(f) = five_numbers(&v) {
            draw_box(&mut chart, r as f64, 0.25, f, colour(r))?;
        }
        chart.draw_series(std::iter::once(Text::new(
            format!("{over} of {} trials", v.len()),
            (r as f64, top * 1.1),
            text(12).pos(Pos::new(HPos::Center, VPos::Center)),
        )))?;
    }
    Ok(())
}

/// The run's kept traces, worst first: (trial, max force, trace).
fn traces(run: &ReportRun) -> Vec<(u32, f64, &[f32])> {
    let mut v: Vec<(u32, f64, &[f32])> = run
        .results
        .force_traces
        .iter()
        .map(|t| (t.trial, t.max_force_n, t.force_n.as_slice()))
        .collect();
    v.sort_by(|a, b| b.1.total_cmp(&a.1).then(a.0.cmp(&b.0)));
    v
}

/// Pixel height of the traces figure for this input.
pub fn traces_height(input: &ReportInput) -> u32 {
    let (_, rows) = grid(input.runs.len());
    300 * rows as u32 + 40
}

pub fn worst_traces<DB: DrawingBackend>(
    input: &ReportInput,
    area: &DrawingArea<DB, Shift>,
) -> Drawn {
    let title = "True contact force over time in the trials with the largest force";
    if input.runs.iter().all(|r| traces(r).is_empty()) {
        return note(area, title, "these results hold no force traces");
    }
    area.fill(&WHITE)?;
    let (title_area, body) = area.split_vertically(34);
    title_area.draw(&Text::new(title, (12, 8), text(18)))?;
    let (cols, rows) = grid(input.runs.len());
    let panels = body.split_evenly((rows, cols));
    let dt = FORCE_TRACE_DT_S;
    for (run, panel) in input.runs.iter().zip(panels.iter()) {
        let tr = traces(run);
        let (warn, hard) = limits(run);
        let t_end = tr.iter().map(|t| t.2.len() as f64 * dt).fold(1.0, f64::max);
        let top = tr.iter().map(|t| t.1).fold(hard, f64::max) * 1.1;
        let mut chart = ChartBuilder::on(panel)
            .caption(short(&run.label, 40), text(14))
            .margin(8)
            .x_label_area_size(30)
            .y_label_area_size(44)
            .build_cartesian_2d(0.0..t_end, 0.0..top)?;
        chart
            .configure_mesh()
            .light_line_style(WHITE)
            .bold_line_style(RGBColor(225, 225, 225))
            .x_desc("trial time (s)")
            .y_desc("force (N)")
            .label_style(text(11))
            .draw()?;
        for (i, (trial, max, trace)) in tr.iter().enumerate() {
            let c = colour(i);
            chart
                .draw_series(LineSeries::new(
                    trace
                        .iter()
                        .enumerate()
                        .map(|(k, &f)| ((k as f64 + 0.5) * dt, f64::from(f))),
                    c.stroke_width(1),
                ))?
                .label(format!("trial {trial}: max {max:.1} N"))
                .legend(legend_square(c));
        }
        if let Some(w) = warn {
            draw_hline(&mut chart, (0.0, t_end), w, WARN, "warn")?;
        }
        draw_hline(&mut chart, (0.0, t_end), hard, HARD, "hard")?;
        if tr.is_empty() {
            chart.draw_series(std::iter::once(Text::new(
                "no traces",
                (t_end / 2.0, top / 2.0),
                text(12).color(&GREY),
            )))?;
        }
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperLeft)
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK.mix(0.4))
            .label_font(text(11))
            .draw()?;
    }
    Ok(())
}
