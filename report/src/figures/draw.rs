//! What every figure draws with: the colours, the font, boxes, notes and named category axes.

use plotters::coord::types::RangedCoordf64;
use plotters::coord::Shift;
use plotters::prelude::*;

use crate::input::ReportInput;
use plotters::style::text_anchor::{HPos, Pos, VPos};

/// A drawing failed (a backend error, which names what went wrong).
#[derive(Debug)]
pub struct DrawError(pub String);

impl<E: std::error::Error + Send + Sync> From<DrawingAreaErrorKind<E>> for DrawError {
    fn from(e: DrawingAreaErrorKind<E>) -> Self {
        DrawError(e.to_string())
    }
}

pub type Drawn = Result<(), DrawError>;

/// The Okabe-Ito palette (distinguishable with the common colour-vision deficiencies), in the
/// order runs take it; its yellow is left out (too faint on white and in print), and a brown
/// and a grey make room for the nine runs of a `--baselines --with` table.
const PALETTE: [RGBColor; 9] = [
    RGBColor(0, 114, 178),
    RGBColor(230, 159, 0),
    RGBColor(0, 158, 115),
    RGBColor(213, 94, 0),
    RGBColor(204, 121, 167),
    RGBColor(86, 180, 233),
    RGBColor(0, 0, 0),
    RGBColor(153, 102, 51),
    RGBColor(140, 140, 140),
];

/// The colour of run (or series) `i`.
pub fn colour(i: usize) -> RGBColor {
    PALETTE[i % PALETTE.len()]
}

/// The warn and hard force limits' colours: orange dashes and vermillion.
pub const WARN: RGBColor = RGBColor(230, 159, 0);
pub const HARD: RGBColor = RGBColor(213, 94, 0);
pub const GREY: RGBColor = RGBColor(110, 110, 110);

pub const FONT: &str = "sans-serif";

pub fn text(size: u32) -> TextStyle<'static> {
    (FONT, size).into_font().color(&BLACK)
}

/// A centred note where a figure has nothing to plot (the figure is still there, and says why).
pub fn note<DB: DrawingBackend>(area: &DrawingArea<DB, Shift>, title: &str, why: &str) -> Drawn {
    area.fill(&WHITE)?;
    let (w, h) = area.dim_in_pixel();
    area.draw(&Text::new(title.to_string(), (16, 12), text(18)))?;
    area.draw(&Text::new(
        why.to_string(),
        (w as i32 / 2, h as i32 / 2),
        text(16).pos(Pos::new(HPos::Center, VPos::Center)),
    ))?;
    Ok(())
}

/// min, lower quartile, median, upper quartile, max (nearest-rank), or `None` for no values.
pub fn five_numbers(values: &[f64]) -> Option<[f64; 5]> {
    let mut v: Vec<f64> = values.iter().copied().filter(|x| x.is_finite()).collect();
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    let q = |p: f64| v[((v.len() - 1) as f64 * p).round() as usize];
    Some([v[0], q(0.25), q(0.5), q(0.75), v[v.len() - 1]])
}

/// A box (quartiles), its median line and whiskers to min and max, centred on `x`.
pub fn draw_box<DB: DrawingBackend>(
    chart: &mut ChartContext<'_, DB, Cartesian2d<RangedCoordf64, RangedCoordf64>>,
    x: f64,
    half_width: f64,
    five: [f64; 5],
    c: RGBColor,
) -> Drawn {
    let [lo, q1, med, q3, hi] = five;
    chart.draw_series(std::iter::once(Rectangle::new(
        [(x - half_width, q1), (x + half_width, q3)],
        c.mix(0.35).filled(),
    )))?;
    chart.draw_series(std::iter::once(Rectangle::new(
        [(x - half_width, q1), (x + half_width, q3)],
        c.stroke_width(1),
    )))?;
    let line =
        |a: (f64, f64), b: (f64, f64), w: u32| PathElement::new(vec![a, b], c.stroke_width(w));
    chart.draw_series([
        line((x - half_width, med), (x + half_width, med), 3),
        line((x, q3), (x, hi), 1),
        line((x, q1), (x, lo), 1),
        line((x - half_width / 2.0, hi), (x + half_width / 2.0, hi), 1),
        line((x - half_width / 2.0, lo), (x + half_width / 2.0, lo), 1),
    ])?;
    Ok(())
}

/// A vertical interval bar with caps, e.g. a Wilson interval.
pub fn draw_interval<DB: DrawingBackend>(
    chart: &mut ChartContext<'_, DB, Cartesian2d<RangedCoordf64, RangedCoordf64>>,
    x: f64,
    cap: f64,
    lo: f64,
    hi: f64,
) -> Drawn {
    let s = BLACK.stroke_width(1);
    chart.draw_series([
        PathElement::new(vec![(x, lo), (x, hi)], s),
        PathElement::new(vec![(x - cap, lo), (x + cap, lo)], s),
        PathElement::new(vec![(x - cap, hi), (x + cap, hi)], s),
    ])?;
    Ok(())
}

/// A horizontal reference line across `x0..x1` with a label at its right end.
pub fn draw_hline<DB: DrawingBackend>(
    chart: &mut ChartContext<'_, DB, Cartesian2d<RangedCoordf64, RangedCoordf64>>,
    (x0, x1): (f64, f64),
    y: f64,
    c: RGBColor,
    label: &str,
) -> Drawn {
    chart.draw_series(DashedLineSeries::new(
        vec![(x0, y), (x1, y)],
        6,
        4,
        c.stroke_width(2),
    ))?;
    chart.draw_series(std::iter::once(Text::new(
        label.to_string(),
        (x1, y),
        text(13).color(&c).pos(Pos::new(HPos::Right, VPos::Bottom)),
    )))?;
    Ok(())
}

/// Labels for a category axis drawn as `0.0, 1.0, ...`: the name at each whole number, nothing
/// between (plotters picks the key points; `categories + 1` of them land on the whole numbers).
pub fn category_label(names: &[String], x: f64) -> String {
    let i = x.round();
    if (x - i).abs() > 1e-6 || i < 0.0 {
        return String::new();
    }
    names.get(i as usize).cloned().unwrap_or_default()
}

/// A legend entry's marker: a filled square of the series colour.
pub fn legend_square(c: RGBColor) -> impl Fn((i32, i32)) -> Rectangle<(i32, i32)> {
    move |(x, y)| Rectangle::new([(x, y - 5), (x + 10, y + 5)], c.filled())
}

/// At most `max` characters, with an ellipsis where cut (labels that must fit an axis).
pub fn short(s: &str, max: usize) -> String {
    if s.chars().count() <= max {
        s.to_string()
    } else {
        let cut: String = s.chars().take(max.saturating_sub(1)).collect();
        format!("{cut}…")
    }
}

/// DejaVu Sans (Bitstream Vera licence, `report/assets/DejaVuSans-LICENSE`), compiled in: the
/// figures look the same on every machine, and none needs system fonts.
static FONT_TTF: &[u8] = include_bytes!("../../assets/DejaVuSans.ttf");

/// Makes [`FONT`] known to plotters (once per process).
pub fn register_font() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        if plotters::style::register_font(FONT, FontStyle::Normal, FONT_TTF).is_err() {
            tracing::error!("the report's compiled-in font did not load");
        }
    });
}

/// An RGB buffer as a PNG file's bytes.
pub fn encode_png(rgb: &[u8], (w, h): (u32, u32)) -> Result<Vec<u8>, DrawError> {
    let mut bytes = Vec::new();
    {
        let mut enc = png::Encoder::new(&mut bytes, w, h);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        let mut writer = enc
            .write_header()
            .map_err(|e| DrawError(format!("PNG header: {e}")))?;
        writer
            .write_image_data(rgb)
            .map_err(|e| DrawError(format!("PNG data: {e}")))?;
    }
    Ok(bytes)
}

/// Legend entries per row of a [`with_legend`] strip.
const LEGEND_COLUMNS: usize = 3;
const LEGEND_ROW_PX: u32 = 20;

/// Pixel height of the legend strip for `entries` entries.
pub fn legend_height(entries: usize) -> u32 {
    entries.div_ceil(LEGEND_COLUMNS) as u32 * LEGEND_ROW_PX + 12
}

/// Draws a legend strip of `entries` along the bottom of `area` and returns the area above it
/// for the chart: outside the plot, so no legend ever hides data, however many runs there are.
pub fn with_legend<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    entries: &[(String, RGBColor)],
) -> Result<DrawingArea<DB, Shift>, DrawError> {
    let (_, total_h) = area.dim_in_pixel();
    let h = legend_height(entries.len()).min(total_h / 2);
    let (chart, legend) = area.split_vertically(total_h.saturating_sub(h));
    let (w, _) = legend.dim_in_pixel();
    let col_w = (w as i32 - 80) / LEGEND_COLUMNS as i32;
    for (i, (label, c)) in entries.iter().enumerate() {
        let (col, row) = ((i % LEGEND_COLUMNS) as i32, (i / LEGEND_COLUMNS) as i32);
        let (x, y) = (64 + col * col_w, 4 + row * LEGEND_ROW_PX as i32);
        legend.draw(&Rectangle::new([(x, y + 3), (x + 12, y + 15)], c.filled()))?;
        legend.draw(&Text::new(short(label, 44), (x + 18, y + 2), text(13)))?;
    }
    Ok(chart)
}

/// One legend entry per run, in its colour.
pub fn run_entries(input: &ReportInput) -> Vec<(String, RGBColor)> {
    input
        .runs
        .iter()
        .enumerate()
        .map(|(i, r)| (r.label.clone(), colour(i)))
        .collect()
}

/// A chart whose x axis is named categories (runs, goals, rules) at 0, 1, ... .
pub type CategoryChart<'a, DB> = ChartContext<'a, DB, Cartesian2d<RangedCoordf64, RangedCoordf64>>;

/// The y axis of a [`category_chart`].
pub struct YAxis<'a> {
    pub desc: &'a str,
    pub range: std::ops::Range<f64>,
    /// Values are shares, labelled as percentages.
    pub percent: bool,
}

/// The chart every side-by-side figure starts from: its title, `names` along x (labels on the
/// whole numbers, no vertical grid), the y axis, and the house grid.
pub fn category_chart<'a, DB: DrawingBackend>(
    area: &'a DrawingArea<DB, Shift>,
    title: &str,
    names: &[String],
    x_desc: Option<&str>,
    y: YAxis<'_>,
) -> Result<CategoryChart<'a, DB>, DrawError> {
    let mut chart = ChartBuilder::on(area)
        .caption(title, text(18))
        .margin(12)
        .x_label_area_size(if x_desc.is_some() { 44 } else { 38 })
        .y_label_area_size(60)
        .build_cartesian_2d(-0.5..(names.len() as f64 - 0.5), y.range)?;
    let x_label = |x: &f64| category_label(names, *x);
    let percent = |v: &f64| format!("{:.0} %", v * 100.0);
    let mut mesh = chart.configure_mesh();
    mesh.light_line_style(WHITE)
        .bold_line_style(RGBColor(225, 225, 225))
        .disable_x_mesh()
        .x_labels(names.len() + 1)
        .x_label_formatter(&x_label)
        .y_desc(y.desc)
        .label_style(text(12));
    if y.percent {
        mesh.y_label_formatter(&percent);
    }
    if let Some(d) = x_desc {
        mesh.x_desc(d);
    }
    mesh.draw()?;
    Ok(chart)
}

/// A line of success rates with a dot and a 95 % interval at each point: `(x, rate, [lo, hi])`.
pub fn draw_rate_line<DB: DrawingBackend>(
    chart: &mut CategoryChart<'_, DB>,
    points: &[(f64, f64, [f64; 2])],
    c: RGBColor,
    cap: f64,
) -> Drawn {
    chart.draw_series(LineSeries::new(
        points.iter().map(|p| (p.0, p.1)),
        c.stroke_width(2),
    ))?;
    chart.draw_series(
        points
            .iter()
            .map(|p| Circle::new((p.0, p.1), 4, c.filled())),
    )?;
    for p in points {
        draw_interval(chart, p.0, cap, p.2[0], p.2[1])?;
    }
    Ok(())
}
