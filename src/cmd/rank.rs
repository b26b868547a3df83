//! `sonotwin eval rank --scenario F`: the world model as an evaluator of policies
//! ([`scenarios::evaluator`] runs and compares; this parses, shows progress, prints and writes).

use std::path::PathBuf;

use anyhow::{bail, Context, Result};
use clap::Args;
use scenarios::campaign::CampaignOptions;
use scenarios::evaluator::run_evaluator;
use scenarios::policy_table::with_baselines;
use scenarios::scenario::{ImagerSpec, Scenario};

use super::training::bar;
use crate::output::OutputPath;

#[derive(Args, Debug)]
pub struct EvalRankArgs {
    /// The scenario whose policy and baselines (as `sonotwin run --baselines` has them) are
    /// ranked, e.g. scenarios/carotid_visual.toml.
    #[arg(long, value_name = "FILE")]
    pub scenario: PathBuf,
    /// More policies: scenarios of the same task whose own policy joins the table (repeat).
    #[arg(long = "with", value_name = "FILE")]
    pub with: Vec<PathBuf>,
    /// The world-model checkpoint of the second imager (default: the scenario's own, when its
    /// imager is the world model; required otherwise).
    #[arg(long, value_name = "CKPT")]
    pub wm: Option<PathBuf>,
    /// Frame rate the world model was trained at.
    #[arg(long, default_value_t = 30.0)]
    pub wm_frame_rate_hz: f64,
    /// DDIM steps per world-model frame.
    #[arg(long, default_value_t = 5)]
    pub ddim_steps: usize,
    /// Trials per policy and imager (default: the scenario's).
    #[arg(long)]
    pub trials: Option<u32>,
    /// Campaign seed (default: the scenario's).
    #[arg(long)]
    pub seed: Option<u64>,
    /// Overrides every policy's `episode.max_time_s` (a failing policy runs to it, and each of its
    /// world-model frames costs a prediction).
    #[arg(long)]
    pub max_time_s: Option<f64>,
    /// Worker threads (0 = one per core).
    #[arg(long, default_value_t = 0)]
    pub threads: usize,
    /// Write the table as JSON here.
    #[arg(long)]
    pub out: Option<PathBuf>,
}

pub fn run(a: EvalRankArgs) -> Result<()> {
    let out = OutputPath::check_optional("--out", a.out.as_deref())?;
    let scenario = Scenario::load(&a.scenario)?;
    let world_model = match (&a.wm, &scenario.imager) {
        (Some(p), _) => {
            // The checkpoint's config must be there before any campaign runs; the path is made
            // absolute because the scenario resolves relative paths against its own folder.
            let (_, config) = worldmodel::checkpoint::checkpoint_paths(p);
            if !config.is_file() {
                bail!(
                    "--wm {}: no checkpoint config {}",
                    p.display(),
                    config.display()
                );
            }
            let p = std::path::absolute(p)
                .with_context(|| format!("--wm {}: cannot make the path absolute", p.display()))?;
            ImagerSpec::WorldModel {
                checkpoint: p,
                frame_rate_hz: a.wm_frame_rate_hz,
                ddim_steps: a.ddim_steps,
                workers: 0,
            }
        }
        (
            None,
            ImagerSpec::WorldModel {
                checkpoint,
                frame_rate_hz,
                ddim_steps,
                workers,
            },
        ) => ImagerSpec::WorldModel {
            checkpoint: scenario.resolve(checkpoint),
            frame_rate_hz: *frame_rate_hz,
            ddim_steps: *ddim_steps,
            workers: *workers,
        },
        (None, _) => bail!(
            "{}: its imager is {}; name the world model with --wm CKPT",
            a.scenario.display(),
            scenario.imager.label()
        ),
    };
    if a.ddim_steps == 0 || !(a.wm_frame_rate_hz.is_finite() && a.wm_frame_rate_hz > 0.0) {
        bail!(
            "--ddim-steps {} --wm-frame-rate-hz {}: expected >= 1 and > 0",
            a.ddim_steps,
            a.wm_frame_rate_hz
        );
    }
    let mut policies = with_baselines(&scenario);
    for p in &a.with {
        policies.push(Scenario::load(p).with_context(|| format!("--with {}", p.display()))?);
    }
    if let Some(t) = a.max_time_s {
        if !(t.is_finite() && t > 0.0) {
            bail!("--max-time-s {t}: expected > 0 seconds");
        }
        for s in &mut policies {
            s.episode.max_time_s = t;
        }
    }
    let opts = CampaignOptions {
        trials: a.trials.unwrap_or(scenario.trials),
        seed: a.seed.unwrap_or(scenario.seed),
        progress: false,
        threads: a.threads,
        shard: None,
    };
    opts.validate()?;
    scenarios::interrupt::install();
    let pb = bar(2 * policies.len() as u64, 0, "eval rank (campaigns)");
    let report = run_evaluator(&policies, &world_model, &opts, &mut |i, _, what| {
        pb.set_position(i as u64);
        pb.set_message(what.to_string());
    })?;
    pb.finish_and_clear();
    println!(
        "{}: {} policies x {} trials, seed {}, each with the B-mode imager and with the world model {}; the twin judges the goals",
        a.scenario.display(),
        report.rows.len(),
        report.trials,
        report.seed,
        report.world_model
    );
    print!("{}", report.table());
    if let Some(out) = &out {
        out.write_json(&report)?;
        println!("wrote {}", out.path().display());
    }
    Ok(())
}
