//! `sonotwin eval wm|policy|visual|rollout|rank`: the learned models measured the way the paper does,
//! and the world-model imager's closed-loop rollout against the twin.

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::{Args, Subcommand};
use worldmodel::data::Split;
use worldmodel::diffusion::Sampler;
use worldmodel::eval_wm::{evaluate_wm, WmEvalConfig};
use worldmodel::world_model::WorldModel;

use super::training::{bar, load_dataset, set_threads};
use crate::output::OutputPath;

#[derive(Args, Debug)]
pub struct EvalArgs {
    #[command(subcommand)]
    pub what: EvalWhat,
}

#[derive(Subcommand, Debug)]
pub enum EvalWhat {
    /// World model: SSIM/PSNR at time offsets per trajectory group, forward-inverse recovery and
    /// the zero-action control (paper section IV-B).
    Wm(EvalWmArgs),
    /// Policy: axis accuracy and per-dimension bin accuracy on the held-out trajectories, one
    /// row per checkpoint (paper Table II layout).
    Policy(EvalPolicyArgs),
    /// Visual policy: axis / action accuracy next to the majority rate, share of decisions that
    /// reduce the true distance next to random, stop precision and recall.
    Visual(super::visual::EvalVisualArgs),
    /// World-model imager in the closed loop: SSIM/PSNR of every world-model frame against the
    /// twin's B-mode frame at the same pose, per second of trial time, next to the frozen-frame
    /// control; a table, and with --figures a curve and a frame strip.
    Rollout(super::rollout::RolloutArgs),
    /// World model as an evaluator: the scenario's policy and its baselines (and --with
    /// scenarios' policies), each campaign once with the B-mode imager and once with the world
    /// model, success per policy both ways and their Pearson / Spearman correlation.
    Rank(super::rank::EvalRankArgs),
}

#[derive(Args, Debug)]
pub struct EvalPolicyArgs {
    /// Policy checkpoints (repeat the flag): supervised-only and +RL, with and without goal bank.
    #[arg(long = "model", required = true)]
    pub models: Vec<PathBuf>,
    /// The world model whose VAE made the policy's latents.
    #[arg(long)]
    pub wm: PathBuf,
    #[arg(long)]
    pub data: PathBuf,
    #[arg(long)]
    pub task: String,
    /// Count only the first horizon step (what the closed loop executes).
    #[arg(long)]
    pub first_step: bool,
    #[arg(long)]
    pub out: Option<PathBuf>,
    #[arg(long)]
    pub cache: Option<PathBuf>,
    #[arg(long, default_value_t = 1)]
    pub torch_threads: i32,
}

#[derive(Args, Debug)]
pub struct EvalWmArgs {
    /// World-model checkpoint.
    #[arg(long)]
    pub model: PathBuf,
    #[arg(long)]
    pub data: PathBuf,
    /// Time offsets, seconds.
    #[arg(long, value_delimiter = ',', default_value = "0.5,1,5,10,20,30")]
    pub horizons: Vec<f64>,
    /// Windows per group and offset.
    #[arg(long, default_value_t = 16)]
    pub windows: usize,
    /// DDIM steps (0: DDPM with --ddpm-steps).
    #[arg(long, default_value_t = 10)]
    pub ddim_steps: usize,
    #[arg(long, default_value_t = 0)]
    pub ddpm_steps: usize,
    /// Evaluate on the training split instead of the held-out one.
    #[arg(long)]
    pub train_split: bool,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// LPIPS (AlexNet) weights as safetensors in the `lpips` package's layout (see
    /// `worldmodel::lpips`); adds LPIPS to the report.
    #[arg(long)]
    pub lpips: Option<PathBuf>,
    /// Action ranking: candidates per window, the true action among them (0 leaves the
    /// ranking out; chance top-1 is 1/K).
    #[arg(long, default_value_t = 8)]
    pub candidates: usize,
    /// Action ranking: diffusion steps (one noise draw each) averaged per candidate.
    #[arg(long, default_value_t = 8)]
    pub ranking_draws: usize,
    /// Write the report as JSON here.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Intra-op threads of libtorch. 1 by default: on a loaded 2-core machine libtorch's
    /// threads spin against each other (5-20x slower measured with 2).
    #[arg(long, default_value_t = 1)]
    pub torch_threads: i32,
}

pub fn run(a: EvalArgs) -> Result<()> {
    match a.what {
        EvalWhat::Wm(a) => wm(a),
        EvalWhat::Policy(a) => policy(a),
        EvalWhat::Visual(a) => super::visual::eval_visual(a),
        EvalWhat::Rollout(a) => super::rollout::run(a),
        EvalWhat::Rank(a) => super::rank::run(a),
    }
}

fn wm(a: EvalWmArgs) -> Result<()> {
    let out = OutputPath::check_optional("--out", a.out.as_deref())?;
    if a.candidates == 1 || (a.candidates > 1 && a.ranking_draws == 0) {
        anyhow::bail!(
            "--candidates {} --ranking-draws {}: the ranking needs >= 2 candidates and >= 1 draw (--candidates 0 leaves it out)",
            a.candidates,
            a.ranking_draws
        );
    }
    set_threads(a.torch_threads);
    let data = load_dataset(&a.data)?;
    let model = WorldModel::load(&a.model, worldmodel::default_device())
        .with_context(|| format!("loading world model {}", a.model.display()))?;
    let sampler = if a.ddpm_steps > 0 {
        Sampler::Ddpm {
            steps: a.ddpm_steps,
        }
    } else {
        Sampler::Ddim {
            steps: a.ddim_steps.max(1),
            eta: 0.0,
        }
    };
    let config = WmEvalConfig {
        horizons_s: a.horizons.clone(),
        windows: a.windows,
        sampler,
        seed: a.seed,
        split: if a.train_split {
            Split::Train
        } else {
            Split::Test
        },
        lpips_weights: a.lpips.clone(),
        ranking: (a.candidates > 0).then(|| worldmodel::ranking::RankingConfig {
            candidates: a.candidates,
            draws: a.ranking_draws,
            seed: a.seed,
            ..Default::default()
        }),
    };
    let total = 3 * config.horizons_s.len() as u64;
    let pb = bar(total, 0, "eval wm");
    let report = evaluate_wm(&model, &data, &config, &mut |i, _| {
        pb.set_position(i as u64)
    })?;
    pb.finish_and_clear();
    println!(
        "world model {} (step {}), {} split of {}, {:?}",
        a.model.display(),
        model.training.step,
        if a.train_split { "train" } else { "held-out" },
        a.data.display(),
        sampler
    );
    print!("{}", report.table());
    if let Some(out) = &out {
        out.write_json(&report)?;
        println!("wrote {}", out.path().display());
    }
    Ok(())
}

#[derive(serde::Serialize)]
struct PolicyRow {
    checkpoint: String,
    method: String,
    goal_plane: bool,
    metrics: worldmodel::policy::PolicyMetrics,
}

fn policy(a: EvalPolicyArgs) -> Result<()> {
    let out = OutputPath::check_optional("--out", a.out.as_deref())?;
    set_threads(a.torch_threads);
    let group = super::train_policy::task_group(&a.task)?;
    let data = load_dataset(&a.data)?;
    let device = worldmodel::default_device();
    let wm = WorldModel::load(&a.wm, device)
        .with_context(|| format!("--wm: loading world model {}", a.wm.display()))?;
    let cache = a
        .cache
        .clone()
        .unwrap_or_else(|| a.data.join("latent_cache"));
    let pdata = worldmodel::pipeline::policy_data(&data, &wm, group, &cache, &mut |_, _| {})?;
    let held = if pdata.held_out.is_empty() {
        anyhow::bail!(
            "{}: no held-out {} trajectory with goal arrivals",
            a.data.display(),
            a.task
        );
    } else {
        &pdata.held_out
    };
    let mut rows = Vec::new();
    println!("{}", worldmodel::policy::PolicyMetrics::table_header());
    for path in &a.models {
        let model = worldmodel::policy::PolicyModel::load(path, device)
            .with_context(|| format!("--model {}", path.display()))?;
        let windows = worldmodel::pipeline::policy_windows(&model, held)?;
        let m = worldmodel::policy::evaluate(&model, &windows, 64, a.first_step)?;
        let method = if model.history.iter().any(|h| h.starts_with("stage 2")) {
            "Supervised + RL"
        } else {
            "Supervised only"
        };
        let goal = model.config.net.goal_conditioning;
        println!("{}", m.table_row(&a.task, method, goal));
        rows.push(PolicyRow {
            checkpoint: path.display().to_string(),
            method: method.into(),
            goal_plane: goal,
            metrics: m,
        });
    }
    if let Some(out) = &out {
        out.write_json(&rows)?;
        println!("wrote {}", out.path().display());
    }
    Ok(())
}
