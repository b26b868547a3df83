//! `sonotwin eval rollout` as a user runs it: one short closed-loop trial of the shipped world
//! model against the twin, its table, its JSON report and its two figures; a B-mode scenario is
//! refused before any trial.

use std::path::Path;

mod cli_support;
use cli_support::{sonotwin, succeeds, text};

fn shipped(name: &str) -> String {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("scenarios")
        .join(name)
        .display()
        .to_string()
}

#[test]
fn a_short_rollout_prints_its_table_and_writes_the_report_and_figures() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("rollout.json");
    // A folder that does not exist yet: --figures makes it.
    let figures = dir.path().join("figures");
    let stdout = succeeds(&[
        "eval",
        "rollout",
        "--scenario",
        &shipped("carotid_wm_imager.toml"),
        "--trials",
        "1",
        "--max-time-s",
        "2",
        "--ddim-steps",
        "2",
        "--out",
        out.to_str().unwrap(),
        "--figures",
        figures.to_str().unwrap(),
    ]);
    assert!(
        stdout.contains("Second | Trials | Frames | WM SSIM"),
        "{stdout}"
    );
    assert!(
        stdout.contains("beats the frozen frame at every second: "),
        "{stdout}"
    );

    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).expect("JSON report");
    assert_eq!(report["trial_count"], 1);
    assert_eq!(report["max_time_s"], 2.0);
    assert_eq!(report["image_px"], 64);
    assert_eq!(
        report["ddim_steps"], 2,
        "--ddim-steps replaces the scenario's 5"
    );
    let trial = &report["trials"][0];
    assert_eq!(trial["bootstrap_frames"], 4);
    let frames = trial["frames"].as_array().unwrap();
    assert!(frames.len() > 40, "{} frames in 2 s at 30 Hz", frames.len());
    let bins = report["bins"].as_array().unwrap();
    let seconds: Vec<u64> = bins.iter().map(|b| b["second"].as_u64().unwrap()).collect();
    assert_eq!(seconds, vec![0, 1]);
    for b in bins {
        let s = b["wm_ssim"].as_f64().unwrap();
        assert!((-1.0..=1.0).contains(&s), "{b}");
        assert!(b["frozen_ssim"].as_f64().is_some(), "{b}");
    }
    assert!(report["beats_frozen_every_second"].is_boolean());
    let strip = report["strip"].as_array().unwrap();
    assert_eq!(strip.len(), 2, "columns at 0 s and 1 s of a 2 s trial");

    let svg = std::fs::read_to_string(figures.join("rollout_ssim.svg")).expect("SVG written");
    assert!(svg.starts_with("<svg"));
    let png = std::fs::read(figures.join("rollout_strip.png")).expect("PNG written");
    let mut reader = png::Decoder::new(std::io::Cursor::new(png))
        .read_info()
        .expect("PNG header");
    let mut buf = vec![0; reader.output_buffer_size()];
    let info = reader.next_frame(&mut buf).expect("PNG decodes");
    assert_eq!(
        (info.width, info.height),
        report::figures::rollout::strip_size(2)
    );
}

#[test]
fn a_b_mode_scenario_is_refused_naming_its_imager_kind() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("never.json");
    let r = sonotwin(&[
        "eval",
        "rollout",
        "--scenario",
        &shipped("carotid.toml"),
        "--out",
        out.to_str().unwrap(),
    ]);
    let stderr = text(&r.stderr);
    assert!(!r.status.success());
    assert!(stderr.contains("imager.kind = \"bmode\""), "{stderr}");
    assert!(stderr.contains("carotid.toml"), "{stderr}");
    assert!(!out.exists(), "nothing written");
}
