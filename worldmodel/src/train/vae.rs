//! VAE training: L1 + L2 reconstruction of a posterior sample plus a small KL term, AdamW,
//! gradient clipping; at the end the latent scale factor is set to 1 / std of the posterior means
//! so the diffusion sees unit-variance latents (what SD's 0.18215 does for its VAE).

use std::time::Instant;

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use tch::{nn, nn::OptimizerConfig, Kind, Tensor};

use super::{lr_at, run_seed, Progress, TrainError};
use crate::diffusion::gaussian;
use crate::vae::VaeModel;

/// Image batches `[B, 1, H, W]` in [-1, 1] (any device; moved to the model's).
pub trait ImageBatchSource {
    fn next_images(&mut self, rng: &mut ChaCha8Rng, batch: usize) -> Result<Tensor, String>;
}

impl<F: FnMut(&mut ChaCha8Rng, usize) -> Result<Tensor, String>> ImageBatchSource for F {
    fn next_images(&mut self, rng: &mut ChaCha8Rng, batch: usize) -> Result<Tensor, String> {
        self(rng, batch)
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct VaeTrainConfig {
    /// Total optimiser steps (a resumed model continues from its step count).
    pub steps: u64,
    pub batch_size: usize,
    pub lr: f64,
    pub warmup_steps: u64,
    pub weight_decay: f64,
    pub l1_weight: f64,
    pub l2_weight: f64,
    /// Weight of the mean per-element KL(q(z|x) || N(0, I)).
    pub kl_weight: f64,
    pub grad_clip: f64,
    pub seed: u64,
    /// Batches used to estimate the latent scale factor at the end (0 keeps it).
    pub scale_batches: usize,
}

impl Default for VaeTrainConfig {
    fn default() -> Self {
        Self {
            steps: 2000,
            batch_size: 16,
            lr: 1e-3,
            warmup_steps: 100,
            weight_decay: 0.0,
            l1_weight: 1.0,
            l2_weight: 1.0,
            kl_weight: 1e-4,
            grad_clip: 1.0,
            seed: 0,
            scale_batches: 8,
        }
    }
}

#[derive(Debug, Clone, PartialEq)]
pub struct VaeTrainReport {
    /// (step, loss) of every step of this run.
    pub losses: Vec<(u64, f64)>,
    pub scaling_factor: f64,
    pub wall_s: f64,
}

/// Reconstruction + KL loss of one batch (posterior sample drawn from `rng`).
pub fn vae_loss(
    model: &VaeModel,
    x: &Tensor,
    cfg: &VaeTrainConfig,
    rng: &mut ChaCha8Rng,
) -> Tensor {
    let (mean, logvar) = model.vae.encode(x);
    let eps = gaussian(rng, &mean.size(), mean.device());
    let z = &mean + (&logvar * 0.5).exp() * eps;
    let r = model.vae.decode_raw(&z);
    let diff = &r - x;
    let kl = ((mean.square() + logvar.exp() - 1.0 - &logvar) * 0.5).mean(Kind::Float);
    diff.abs().mean(Kind::Float) * cfg.l1_weight
        + diff.square().mean(Kind::Float) * cfg.l2_weight
        + kl * cfg.kl_weight
}

/// Trains `model` up to `cfg.steps` (continuing from `model.step`).
pub fn train_vae(
    model: &mut VaeModel,
    source: &mut dyn ImageBatchSource,
    cfg: &VaeTrainConfig,
    progress: &mut dyn FnMut(&Progress),
) -> Result<VaeTrainReport, TrainError> {
    if cfg.batch_size == 0 || cfg.lr.is_nan() || cfg.lr <= 0.0 {
        return Err(TrainError::Config(
            "vae training needs batch_size >= 1 and lr > 0".into(),
        ));
    }
    let device = model.vs.device();
    model.vs.unfreeze();
    let mut opt = nn::AdamW {
        wd: cfg.weight_decay,
        ..Default::default()
    }
    .build(&model.vs, cfg.lr)?;
    let start = model.step;
    let mut rng = ChaCha8Rng::seed_from_u64(run_seed(cfg.seed, start));
    let t0 = Instant::now();
    let mut losses = Vec::new();
    let mut smooth = f64::NAN;
    for step in start..cfg.steps {
        let lr = lr_at(cfg.lr, cfg.warmup_steps, step);
        opt.set_lr(lr);
        let x = source
            .next_images(&mut rng, cfg.batch_size)
            .map_err(TrainError::Data)?
            .to_device(device)
            .to_kind(Kind::Float);
        let loss = vae_loss(model, &x, cfg, &mut rng);
        opt.zero_grad();
        loss.backward();
        if cfg.grad_clip > 0.0 {
            opt.clip_grad_norm(cfg.grad_clip);
        }
        opt.step();
        let l = loss.double_value(&[]);
        if !l.is_finite() {
            return Err(TrainError::Diverged { step, loss: l });
        }
        model.step = step + 1;
        smooth = if smooth.is_nan() {
            l
        } else {
            0.98 * smooth + 0.02 * l
        };
        losses.push((step, l));
        let done = (step + 1 - start) as f64;
        progress(&Progress {
            step: step + 1,
            total_steps: cfg.steps,
            loss: l,
            loss_smooth: smooth,
            samples_per_s: done * cfg.batch_size as f64 / t0.elapsed().as_secs_f64().max(1e-9),
            lr,
        });
    }
    if cfg.scale_batches > 0 {
        let mut sq = 0.0;
        let mut n = 0.0;
        for _ in 0..cfg.scale_batches {
            let x = source
                .next_images(&mut rng, cfg.batch_size)
                .map_err(TrainError::Data)?
                .to_device(device)
                .to_kind(Kind::Float);
            let m = tch::no_grad(|| model.vae.encode(&x).0);
            sq += m.square().sum(Kind::Double).double_value(&[]);
            n += m.numel() as f64;
        }
        let std = (sq / n).sqrt();
        if std.is_finite() && std > 0.0 {
            model.set_scaling_factor(1.0 / std);
        }
    }
    model.vs.freeze();
    Ok(VaeTrainReport {
        losses,
        scaling_factor: model.config.scaling_factor,
        wall_s: t0.elapsed().as_secs_f64(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::VaeConfig;
    use rand::Rng;
    use tch::Device;

    /// Bright discs on a dark background at random places.
    fn blobs(rng: &mut ChaCha8Rng, b: usize, px: i64) -> Tensor {
        let mut v = vec![-1.0f32; b * (px * px) as usize];
        for k in 0..b {
            let (cx, cy) = (
                rng.gen_range(4.0..px as f32 - 4.0),
                rng.gen_range(4.0..px as f32 - 4.0),
            );
            for y in 0..px {
                for x in 0..px {
                    let d2 = (x as f32 - cx).powi(2) + (y as f32 - cy).powi(2);
                    v[k * (px * px) as usize + (y * px + x) as usize] =
                        (2.0 * (-d2 / 8.0).exp()) - 1.0;
                }
            }
        }
        Tensor::from_slice(&v).view([b as i64, 1, px, px])
    }

    #[test]
    fn vae_training_reduces_reconstruction_loss_and_sets_the_scale() {
        tch::set_num_threads(1);
        tch::manual_seed(0);
        let mut c = VaeConfig::tiny();
        c.block_out_channels = vec![8, 8, 16, 16];
        c.norm_num_groups = 4;
        let mut m = VaeModel::new(&c, Device::Cpu).unwrap();
        let cfg = VaeTrainConfig {
            steps: 120,
            batch_size: 8,
            lr: 2e-3,
            warmup_steps: 10,
            scale_batches: 2,
            ..Default::default()
        };
        let mut src = |rng: &mut ChaCha8Rng, b: usize| Ok(blobs(rng, b, 32));
        let mut n = 0;
        let r = train_vae(&mut m, &mut src, &cfg, &mut |_| n += 1).unwrap();
        assert_eq!(n, 120);
        assert_eq!(m.step, 120);
        let first: f64 = r.losses[..10].iter().map(|x| x.1).sum::<f64>() / 10.0;
        let last: f64 = r.losses[110..].iter().map(|x| x.1).sum::<f64>() / 10.0;
        assert!(last < 0.5 * first, "loss {first} -> {last}");
        assert!(r.scaling_factor != 1.0 && r.scaling_factor.is_finite());
    }
}
