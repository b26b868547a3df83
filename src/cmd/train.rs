//! `sonotwin train vae|wm|policy`: the learned models, from a trajectory dataset.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{bail, Context, Result};
use clap::{Args, Subcommand};
use indicatif::ProgressBar;
use worldmodel::config::{CditConfig, VaeConfig};
use worldmodel::pipeline::{self, OffsetMix, WmStart};
use worldmodel::train::vae::VaeTrainConfig;
use worldmodel::train::wm::WmTrainConfig;
use worldmodel::train::Progress;

use super::training::{bar, load_dataset, set_threads};

#[derive(Args, Debug)]
pub struct TrainArgs {
    #[command(subcommand)]
    pub what: TrainWhat,
}

#[derive(Subcommand, Debug)]
pub enum TrainWhat {
    /// The VAE (AutoencoderKL-style, 8x down-sampling, 4 latent channels) on the dataset's frames.
    Vae(VaeArgs),
    /// The world model's CDiT on latents of a frozen VAE.
    Wm(WmArgs),
    /// The goal-conditioned policy (stage 1 supervised, stage 2 actor-critic in the world model).
    Policy(super::train_policy::PolicyArgs),
    /// The visual policy (a CNN on the pixels) on labelled decisions (`dataset visual`).
    Visual(super::visual::TrainVisualArgs),
}

#[derive(Args, Debug)]
pub struct VaeArgs {
    /// Dataset folder (`sonotwin dataset generate`).
    #[arg(long)]
    pub data: PathBuf,
    /// Checkpoint to write (`<out>.safetensors` + `<out>.toml`); an existing one is resumed.
    #[arg(long)]
    pub out: PathBuf,
    #[arg(long, default_value_t = 2000)]
    pub steps: u64,
    #[arg(long, default_value_t = 16)]
    pub batch: usize,
    #[arg(long, default_value_t = 1e-3)]
    pub lr: f64,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Channels of the encoder's blocks (decoder mirrored); 4 blocks = 8x down-sampling.
    #[arg(long, value_delimiter = ',', default_value = "16,32,64,64")]
    pub widths: Vec<i64>,
    /// Intra-op threads of libtorch. 1 by default: on a loaded 2-core machine libtorch's
    /// threads spin against each other (5-20x slower measured with 2).
    #[arg(long, default_value_t = 1)]
    pub torch_threads: i32,
}

#[derive(Args, Debug)]
pub struct WmArgs {
    #[arg(long)]
    pub data: PathBuf,
    /// The frozen VAE (ignored with --resume).
    #[arg(long)]
    pub vae: Option<PathBuf>,
    /// Checkpoint to write; with --resume, the one to continue.
    #[arg(long)]
    pub out: PathBuf,
    /// CDiT size: tiny (CPU), s, b, l, xl (NWM's).
    #[arg(long, default_value = "tiny")]
    pub config: String,
    #[arg(long)]
    pub resume: bool,
    /// Total optimiser steps (a resumed run continues up to this).
    #[arg(long, default_value_t = 10_000)]
    pub steps: u64,
    #[arg(long, default_value_t = 32)]
    pub batch: usize,
    #[arg(long, default_value_t = 3e-4)]
    pub lr: f64,
    #[arg(long, default_value_t = 0.999)]
    pub ema: f64,
    #[arg(long, default_value_t = 1.0)]
    pub grad_clip: f64,
    #[arg(long, default_value_t = 500)]
    pub checkpoint_every: u64,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Context frames c.
    #[arg(long, default_value_t = 4)]
    pub context: usize,
    /// Largest time offset trained on, seconds.
    #[arg(long, default_value_t = 30.0)]
    pub max_offset_s: f64,
    /// Latent cache folder (default: `<data>/latent_cache`).
    #[arg(long)]
    pub cache: Option<PathBuf>,
    /// Intra-op threads of libtorch. 1 by default: on a loaded 2-core machine libtorch's
    /// threads spin against each other (5-20x slower measured with 2).
    #[arg(long, default_value_t = 1)]
    pub torch_threads: i32,
}

pub fn run(a: TrainArgs) -> Result<()> {
    match a.what {
        TrainWhat::Vae(a) => vae(a),
        TrainWhat::Wm(a) => wm(a),
        TrainWhat::Policy(a) => super::train_policy::run(a),
        TrainWhat::Visual(a) => super::visual::train_visual(a),
    }
}

fn show(pb: &ProgressBar, p: &Progress) {
    pb.set_position(p.step);
    if p.step % 10 == 0 || p.step == p.total_steps {
        pb.set_message(format!(
            "loss {:.4} ({:.4}) {:.0} samples/s",
            p.loss_smooth, p.loss, p.samples_per_s
        ));
    }
}

fn vae(a: VaeArgs) -> Result<()> {
    set_threads(a.torch_threads);
    let data = load_dataset(&a.data)?;
    let device = worldmodel::default_device();
    let mut config = VaeConfig::tiny();
    config.block_out_channels = a.widths.clone();
    if data.image_px() % config.downsample_factor() as usize != 0 {
        bail!(
            "{}: frames are {} px; the VAE down-samples by {}",
            a.data.display(),
            data.image_px(),
            config.downsample_factor()
        );
    }
    config.scaling_factor = 1.0;
    config
        .validate()
        .map_err(|e| anyhow::anyhow!("--widths {:?}: {e}", a.widths))?;
    let train = VaeTrainConfig {
        steps: a.steps,
        batch_size: a.batch,
        lr: a.lr,
        seed: a.seed,
        ..VaeTrainConfig::default()
    };
    let pb = bar(a.steps, 0, "vae");
    let t0 = Instant::now();
    let (model, report) =
        pipeline::train_vae_on(&data, &config, &train, &a.out, device, &mut |p| {
            show(&pb, p)
        })?;
    pb.finish();
    let last = report.losses.last().map_or(f64::NAN, |l| l.1);
    println!(
        "vae: {} steps on {device:?} in {:.1} s, last loss {last:.4}, latent scale {:.4}; wrote {}",
        model.step,
        t0.elapsed().as_secs_f64(),
        report.scaling_factor,
        a.out.display()
    );
    Ok(())
}

fn wm(a: WmArgs) -> Result<()> {
    set_threads(a.torch_threads);
    let data = load_dataset(&a.data)?;
    let device = worldmodel::default_device();
    let train = WmTrainConfig {
        steps: a.steps,
        batch_size: a.batch,
        lr: a.lr,
        ema_decay: a.ema,
        grad_clip: a.grad_clip,
        seed: a.seed,
        checkpoint_every: a.checkpoint_every,
        ..WmTrainConfig::default()
    };
    let mix = OffsetMix {
        context_frames: a.context,
        max_offset_s: a.max_offset_s,
        ..OffsetMix::default()
    };
    let cdit;
    let start = if a.resume {
        WmStart::Resume
    } else {
        let Some(vae) = a.vae.as_deref() else {
            bail!(
                "--vae: the frozen VAE checkpoint is needed to start a world model (or --resume)"
            );
        };
        cdit = CditConfig::preset(&a.config)
            .with_context(|| format!("--config {}: expected tiny, s, b, l or xl", a.config))?;
        WmStart::Fresh { vae, cdit }
    };
    let cache = a
        .cache
        .clone()
        .unwrap_or_else(|| a.data.join("latent_cache"));
    let pb = bar(a.steps, 0, "wm");
    let t0 = Instant::now();
    let (model, losses) = pipeline::train_wm_on(
        &data,
        start,
        &mix,
        &train,
        &a.out,
        &cache,
        device,
        &mut |p| show(&pb, p),
        &mut |i, n| pb.set_message(format!("encoding latents {i}/{n}")),
    )?;
    pb.finish();
    let n = losses.len().max(1);
    let tail = &losses[losses.len().saturating_sub(n.min(100))..];
    let mean_tail = tail.iter().map(|l| l.1).sum::<f64>() / tail.len().max(1) as f64;
    println!(
        "wm: step {} on {device:?}, {:.1} s this run ({:.1} s in all), loss over the last {} steps {mean_tail:.4}; wrote {}",
        model.training.step,
        t0.elapsed().as_secs_f64(),
        model.training.wall_s,
        tail.len(),
        a.out.display()
    );
    Ok(())
}
