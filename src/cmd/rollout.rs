//! `sonotwin eval rollout --scenario F`: closed-loop rollout fidelity of the world-model imager
//! against the twin's B-mode frames at the same poses ([`scenarios::rollout`] measures it; this
//! parses, shows progress, prints and writes).

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use clap::Args;
use scenarios::rollout::{run_rollout, RolloutOptions, RolloutReport};
use scenarios::scenario::Scenario;

use super::training::bar;
use crate::output::OutputPath;

/// The figures' file names under `--figures`.
pub const SSIM_FIGURE: &str = "rollout_ssim.svg";
pub const STRIP_FIGURE: &str = "rollout_strip.png";

#[derive(Args, Debug)]
pub struct RolloutArgs {
    /// A scenario whose imager is the world model, e.g. scenarios/carotid_wm_imager.toml.
    #[arg(long, value_name = "FILE")]
    pub scenario: PathBuf,
    /// Number of trials (default: the scenario's).
    #[arg(long)]
    pub trials: Option<u32>,
    /// Campaign seed (default: the scenario's).
    #[arg(long)]
    pub seed: Option<u64>,
    /// Episode length, seconds of policy time (default: the scenario's `episode.max_time_s`).
    /// The expert may finish its goals earlier: the table's trials column says how many trials
    /// reach each second.
    #[arg(long)]
    pub max_time_s: Option<f64>,
    /// After the policy's last goal, keep the probe moving (random moves, as the random
    /// baseline makes) until --max-time-s instead of ending the trial, so every trial covers
    /// every second.
    #[arg(long)]
    pub keep_moving: bool,
    /// DDIM steps per world-model frame, in place of the scenario's `imager.ddim_steps` (the
    /// sampler's speed against its quality).
    #[arg(long)]
    pub ddim_steps: Option<usize>,
    /// Worker threads for the trials (default: one per core).
    #[arg(long, default_value_t = 0)]
    pub threads: usize,
    /// Write the report (per-second table, per-frame series, strip frames) as JSON here.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Write rollout_ssim.svg (SSIM per second) and rollout_strip.png (world model above,
    /// B-mode below, at 0/1/5/10/30 s) into this folder (created if missing; those two files
    /// are replaced, nothing else is touched).
    #[arg(long, value_name = "DIR")]
    pub figures: Option<PathBuf>,
}

pub fn run(a: RolloutArgs) -> Result<()> {
    // Every output is checked before the first trial.
    let out = OutputPath::check_optional("--out", a.out.as_deref())?;
    let figures = a.figures.as_deref().map(figure_paths).transpose()?;
    let mut scenario = Scenario::load(&a.scenario)?;
    scenarios::rollout::check_scenario(&scenario)?;
    if let Some(n) = a.ddim_steps {
        if n == 0 {
            anyhow::bail!("--ddim-steps 0: expected at least 1");
        }
        if let scenarios::scenario::ImagerSpec::WorldModel { ddim_steps, .. } = &mut scenario.imager
        {
            *ddim_steps = n;
        }
    }
    let defaults = RolloutOptions::of(&scenario);
    let opts = RolloutOptions {
        trials: a.trials.unwrap_or(defaults.trials),
        seed: a.seed.unwrap_or(defaults.seed),
        max_time_s: a.max_time_s,
        keep_moving: a.keep_moving,
        threads: a.threads,
    };
    let pb = bar(u64::from(opts.trials), 0, "eval rollout (trials)");
    let report = run_rollout(&scenario, &opts, &|_| pb.inc(1))?;
    pb.finish_and_clear();
    println!(
        "rollout fidelity of {} ({}, {} px, {} bootstrap frames, DDIM {}) against the twin's B-mode, {} trial(s), seed {}{}",
        report.checkpoint,
        report.scenario,
        report.image_px,
        report.context_frames,
        report.ddim_steps,
        report.trials.len(),
        report.seed,
        if report.keep_moving {
            ", probe kept moving after the last goal"
        } else {
            ""
        }
    );
    print!("{}", report.table());
    print!("{}", report.summary());
    if let Some(out) = &out {
        out.write_json(&report)?;
        println!("wrote {}", out.path().display());
    }
    if let Some((svg, png)) = &figures {
        write_figures(&report, svg, png)?;
    }
    Ok(())
}

/// `--figures DIR`'s two files, checked as `--out` files are.
fn figure_paths(dir: &Path) -> Result<(OutputPath, OutputPath)> {
    if dir.is_file() {
        anyhow::bail!("--figures {}: is a file; expected a folder", dir.display());
    }
    Ok((
        OutputPath::check("--figures", &dir.join(SSIM_FIGURE))?,
        OutputPath::check("--figures", &dir.join(STRIP_FIGURE))?,
    ))
}

fn write_figures(report: &RolloutReport, svg: &OutputPath, png: &OutputPath) -> Result<()> {
    let drawn = report::figures::rollout::ssim_svg(report)
        .map_err(|e| anyhow::anyhow!("drawing {SSIM_FIGURE}: {}", e.0))?;
    svg.write_bytes(drawn.as_bytes())?;
    println!("wrote {}", svg.path().display());
    if report.strip.is_empty() {
        tracing::warn!(
            "no strip frames (the first trial had no frame near 0 s); {STRIP_FIGURE} not written"
        );
        return Ok(());
    }
    let drawn = report::figures::rollout::strip_png(report)
        .map_err(|e| anyhow::anyhow!("drawing {STRIP_FIGURE}: {}", e.0))
        .with_context(|| format!("--figures {}", png.path().display()))?;
    png.write_bytes(&drawn)?;
    println!(
        "wrote {} (world model above, B-mode below; columns at {})",
        png.path().display(),
        report
            .strip
            .iter()
            .map(|c| format!("{:.2} s", c.time_s))
            .collect::<Vec<_>>()
            .join(", ")
    );
    Ok(())
}
