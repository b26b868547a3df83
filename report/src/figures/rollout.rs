//! The rollout-fidelity figures of `sonotwin eval rollout` ([`scenarios::rollout`]): SSIM per
//! second of the world-model frames and of the frozen-frame control, with the Done-when floor,
//! and the strip of world-model frames above the twin's B-mode frames at the same moments.

use base64::Engine as _;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use scenarios::rollout::{RolloutReport, StripCell};

use super::draw::{colour, draw_hline, note, register_font, text, with_legend, DrawError, GREY};

/// Pixels per side of a strip cell (the 64 px frames scaled up by whole pixels).
pub const STRIP_CELL_PX: u32 = 128;
/// Gap between cells, and the height of the time labels above the columns.
pub const STRIP_GAP_PX: u32 = 6;
pub const STRIP_HEADER_PX: u32 = 24;
/// The row labels' column on the left.
pub const STRIP_LABEL_PX: u32 = 96;

/// Size of the strip of `columns` columns: the labels' column, the cells with gaps between
/// them; the header, two rows with a gap.
pub fn strip_size(columns: usize) -> (u32, u32) {
    let n = columns.max(1) as u32;
    (
        STRIP_LABEL_PX + n * STRIP_CELL_PX + (n - 1) * STRIP_GAP_PX,
        STRIP_HEADER_PX + 2 * STRIP_CELL_PX + STRIP_GAP_PX,
    )
}

const SSIM_SIZE: (u32, u32) = (960, 480);

/// SSIM per second (bin means) of the world model and the frozen control, as SVG.
pub fn ssim_svg(report: &RolloutReport) -> Result<String, DrawError> {
    register_font();
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, SSIM_SIZE).into_drawing_area();
        ssim_chart(report, &root)?;
        root.present()?;
    }
    Ok(svg)
}

fn ssim_chart<DB: DrawingBackend>(
    report: &RolloutReport,
    area: &DrawingArea<DB, plotters::coord::Shift>,
) -> Result<(), DrawError> {
    let title = format!(
        "Rollout fidelity: SSIM against the twin's B-mode at the same pose ({} trials, {})",
        report.trials.len(),
        report.scenario
    );
    if report.bins.is_empty() {
        return note(area, &title, "no generated frames to score");
    }
    area.fill(&WHITE)?;
    let entries = [
        ("world model (mean per second)".to_string(), colour(0)),
        ("frozen frame (last true frame)".to_string(), colour(1)),
        (format!("Done-when floor {:.1}", report.ssim_floor), GREY),
    ];
    let area = with_legend(area, &entries)?;
    let right = report
        .bins
        .last()
        .map_or(1.0, |b| f64::from(b.second) + 1.0)
        .max(report.max_time_s.ceil());
    // SSIM can go below 0 (anti-correlated frames): the axis then reaches down to show it.
    let lowest = report
        .bins
        .iter()
        .flat_map(|b| [b.wm_ssim, b.frozen_ssim])
        .fold(0.0, f64::min);
    let bottom = (lowest * 10.0).floor() / 10.0;
    let mut chart = ChartBuilder::on(&area)
        .caption(title, text(18))
        .margin(12)
        .x_label_area_size(44)
        .y_label_area_size(60)
        .build_cartesian_2d(0.0..right, bottom..1.0)?;
    chart
        .configure_mesh()
        .light_line_style(WHITE)
        .bold_line_style(RGBColor(225, 225, 225))
        .x_desc("trial time (s since the first frame); each point is the mean of its second")
        .y_desc("SSIM")
        .label_style(text(12))
        .draw()?;
    let series = |f: fn(&scenarios::rollout::RolloutBin) -> f64| -> Vec<(f64, f64)> {
        report
            .bins
            .iter()
            .map(|b| (f64::from(b.second) + 0.5, f(b)))
            .collect()
    };
    for (k, points) in [series(|b| b.wm_ssim), series(|b| b.frozen_ssim)]
        .into_iter()
        .enumerate()
    {
        let c = colour(k);
        chart.draw_series(LineSeries::new(points.clone(), c.stroke_width(2)))?;
        chart.draw_series(points.iter().map(|p| Circle::new(*p, 3, c.filled())))?;
    }
    // Seconds that fewer trials reach (trials that ended early) are marked with their count.
    let all = report.trial_count;
    chart.draw_series(report.bins.iter().filter(|b| b.trials < all).map(|b| {
        Text::new(
            format!("n={}", b.trials),
            (f64::from(b.second) + 0.5, bottom + 0.02),
            text(10)
                .color(&GREY)
                .pos(Pos::new(HPos::Center, VPos::Bottom)),
        )
    }))?;
    draw_hline(
        &mut chart,
        (0.0, right),
        report.ssim_floor,
        GREY,
        &format!("{:.1}", report.ssim_floor),
    )?;
    Ok(())
}

/// The strip as PNG: the world model's frames above, the twin's B-mode frames below, one column
/// per strip time the first trial reached.
pub fn strip_png(report: &RolloutReport) -> Result<Vec<u8>, DrawError> {
    register_font();
    let cells = &report.strip;
    if cells.is_empty() {
        return Err(DrawError("the report has no strip frames".into()));
    }
    let size = strip_size(cells.len());
    let (w, h) = (size.0 as usize, size.1 as usize);
    let mut rgb = vec![255u8; w * h * 3];
    {
        let root = BitMapBackend::with_buffer(&mut rgb, size).into_drawing_area();
        let row_label = |label: &str, row: u32| {
            Text::new(
                label.to_string(),
                (
                    8,
                    (STRIP_HEADER_PX + row * (STRIP_CELL_PX + STRIP_GAP_PX) + STRIP_CELL_PX / 2)
                        as i32,
                ),
                text(14).pos(Pos::new(HPos::Left, VPos::Center)),
            )
        };
        root.draw(&row_label("world model", 0))?;
        root.draw(&row_label("B-mode", 1))?;
        for (k, c) in cells.iter().enumerate() {
            let x = column_x(k) + STRIP_CELL_PX / 2;
            let label = if c.generated {
                format!("{:.1} s", c.time_s)
            } else {
                format!("{:.1} s (true frame)", c.time_s)
            };
            root.draw(&Text::new(
                label,
                (x as i32, (STRIP_HEADER_PX / 2) as i32),
                text(13).pos(Pos::new(HPos::Center, VPos::Center)),
            ))?;
        }
        root.present()?;
    }
    for (k, c) in cells.iter().enumerate() {
        for (row, png) in [&c.wm_png_base64, &c.bmode_png_base64]
            .into_iter()
            .enumerate()
        {
            let pixels = decode_grey(c, png)?;
            let (x0, y0) = (
                column_x(k) as usize,
                (STRIP_HEADER_PX + row as u32 * (STRIP_CELL_PX + STRIP_GAP_PX)) as usize,
            );
            let cell = STRIP_CELL_PX as usize;
            for y in 0..cell {
                for x in 0..cell {
                    let v = pixels[(y * c.height / cell) * c.width + x * c.width / cell];
                    let i = ((y0 + y) * w + x0 + x) * 3;
                    rgb[i..i + 3].fill(v);
                }
            }
        }
    }
    super::draw::encode_png(&rgb, size)
}

fn column_x(k: usize) -> u32 {
    STRIP_LABEL_PX + k as u32 * (STRIP_CELL_PX + STRIP_GAP_PX)
}

/// A strip frame's pixels (8-bit grey, `width x height`).
fn decode_grey(cell: &StripCell, png_base64: &str) -> Result<Vec<u8>, DrawError> {
    let bad = |why: String| DrawError(format!("strip frame at {:.2} s: {why}", cell.time_s));
    let bytes = base64::engine::general_purpose::STANDARD
        .decode(png_base64)
        .map_err(|e| bad(format!("base64: {e}")))?;
    let mut reader = png::Decoder::new(std::io::Cursor::new(bytes))
        .read_info()
        .map_err(|e| bad(format!("PNG: {e}")))?;
    let mut buf = vec![0; reader.output_buffer_size()];
    let info = reader
        .next_frame(&mut buf)
        .map_err(|e| bad(format!("PNG: {e}")))?;
    if info.color_type != png::ColorType::Grayscale
        || info.bit_depth != png::BitDepth::Eight
        || (info.width as usize, info.height as usize) != (cell.width, cell.height)
    {
        return Err(bad(format!(
            "expected {}x{} 8-bit grey, found {}x{} {:?} {:?}",
            cell.width, cell.height, info.width, info.height, info.color_type, info.bit_depth
        )));
    }
    buf.truncate(cell.width * cell.height);
    Ok(buf)
}

#[cfg(test)]
mod tests {
    use super::*;
    use scenarios::rollout::RolloutBin;

    fn grey_png(px: usize, v: u8) -> String {
        let mut bytes = Vec::new();
        {
            let mut enc = png::Encoder::new(&mut bytes, px as u32, px as u32);
            enc.set_color(png::ColorType::Grayscale);
            enc.set_depth(png::BitDepth::Eight);
            let mut w = enc.write_header().unwrap();
            w.write_image_data(&vec![v; px * px]).unwrap();
        }
        base64::engine::general_purpose::STANDARD.encode(bytes)
    }

    fn report() -> RolloutReport {
        let bin = |second, wm_ssim| RolloutBin {
            second,
            trials: if second < 2 { 2 } else { 1 },
            frames: 30,
            wm_ssim,
            frozen_ssim: 0.25,
            wm_psnr_db: 18.0,
            frozen_psnr_db: 15.0,
        };
        let cell = |t: f64, generated| StripCell {
            target_s: t,
            time_s: t,
            generated,
            width: 64,
            height: 64,
            wm_png_base64: grey_png(64, 40),
            bmode_png_base64: grey_png(64, 200),
        };
        RolloutReport {
            scenario: "t".into(),
            scenario_file: None,
            checkpoint: "wm".into(),
            seed: 1,
            trial_count: 2,
            max_time_s: 3.0,
            keep_moving: false,
            image_px: 64,
            context_frames: 4,
            frame_interval_s: 1.0 / 30.0,
            ddim_steps: 5,
            bins: vec![bin(0, 0.5), bin(1, 0.4), bin(2, 0.35)],
            beats_frozen_every_second: true,
            min_wm_ssim: Some(0.35),
            ssim_floor: 0.3,
            above_floor_every_second: true,
            generated_frames: 90,
            wall_time_s: 1.0,
            wm_frames_per_s: 90.0,
            threads: 1,
            strip: vec![cell(0.0, false), cell(1.0, true)],
            trials: Vec::new(),
        }
    }

    #[test]
    fn the_ssim_figure_draws_both_series_and_the_floor() {
        let svg = ssim_svg(&report()).expect("draws");
        assert!(svg.starts_with("<svg"), "{}", &svg[..40]);
        assert!(svg.contains("frozen frame"));
        assert!(svg.contains("n=1"), "the partly covered second is marked");
    }

    #[test]
    fn the_strip_puts_the_world_model_above_the_b_mode_at_the_cell_size() {
        let r = report();
        let png = strip_png(&r).expect("draws");
        let mut reader = png::Decoder::new(std::io::Cursor::new(png))
            .read_info()
            .unwrap();
        let mut buf = vec![0; reader.output_buffer_size()];
        let info = reader.next_frame(&mut buf).unwrap();
        let (w, h) = strip_size(2);
        assert_eq!((info.width, info.height), (w, h));
        let at = |x: u32, y: u32| buf[((y * w + x) * 3) as usize];
        let x = STRIP_LABEL_PX + STRIP_CELL_PX / 2;
        assert_eq!(at(x, STRIP_HEADER_PX + 10), 40, "world model row on top");
        assert_eq!(
            at(x, STRIP_HEADER_PX + STRIP_CELL_PX + STRIP_GAP_PX + 10),
            200,
            "B-mode row below"
        );
        assert_eq!(at(x, STRIP_HEADER_PX + STRIP_CELL_PX + 2), 255, "the gap");
    }
}
