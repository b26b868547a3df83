//! World-model training: the CDiT learns eq. 3 (epsilon MSE) on latents of a frozen VAE.
//! AdamW, linear warm-up, gradient-norm clipping, EMA weights (the ones saved for inference),
//! resume (step count and EMA and raw weights kept; the optimiser moments start afresh).
//!
//! Latents are computed once per dataset and VAE ([`LatentCache`]): the cache file name carries
//! the VAE weights hash and a hash of the frames, so a retrained VAE or changed data never reuses a
//! stale cache.

use std::path::{Path, PathBuf};
use std::time::Instant;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use tch::{nn, nn::OptimizerConfig, Device, Kind, Tensor};

use super::{lr_at, run_seed, Progress, TrainError};
use crate::cdit::Cdit;
use crate::checkpoint;
use crate::diffusion::gaussian;
use crate::embed::action_tensor;
use crate::world_model::{train_weights_path, WorldModel};

/// One training batch (any device; moved to the model's).
#[derive(Debug)]
pub struct WmBatch {
    /// `[B, c, 4, h, w]` context latents, oldest first.
    pub context: Tensor,
    /// `[B, 4, h, w]` target latent S_{t+dt}.
    pub target: Tensor,
    /// `[B, 6]` normalised actions (divided by the model's action scales).
    pub action: Tensor,
    /// `[B]` time offsets, seconds.
    pub dt_s: Tensor,
}

/// Where training batches come from.
pub trait WmBatchSource {
    fn next_batch(&mut self, rng: &mut ChaCha8Rng, batch_size: usize) -> Result<WmBatch, String>;
}

impl<F: FnMut(&mut ChaCha8Rng, usize) -> Result<WmBatch, String>> WmBatchSource for F {
    fn next_batch(&mut self, rng: &mut ChaCha8Rng, batch_size: usize) -> Result<WmBatch, String> {
        self(rng, batch_size)
    }
}

/// One trajectory's frames for the latent cache: `count` frames of `px x px` u8, concatenated.
#[derive(Debug, Clone, Copy)]
pub struct FramesRef<'a> {
    pub id: &'a str,
    pub frames: &'a [u8],
    pub count: usize,
}

/// One window into the cached latents (what `data::WindowSampler::sample_wm` draws).
#[derive(Debug, Clone, PartialEq)]
pub struct LatentWindow {
    pub trajectory: usize,
    /// Frame indices of the context, oldest first.
    pub context: Vec<usize>,
    pub target: usize,
    pub dt_s: f64,
    /// a(t -> target) in SI units (m, rad), not normalised.
    pub action: [f64; 6],
}

/// VAE latents of every frame of every trajectory (CPU, `[N, 4, h, w]` each).
#[derive(Debug)]
pub struct LatentCache {
    pub latents: Vec<Tensor>,
    pub vae_hash: u64,
    pub data_hash: u64,
}

fn fnv(h: &mut u64, bytes: &[u8]) {
    for b in bytes {
        *h ^= *b as u64;
        *h = h.wrapping_mul(0x0100_0000_01b3);
    }
}

fn data_hash(trajectories: &[FramesRef<'_>]) -> u64 {
    let mut h = 0xcbf2_9ce4_8422_2325u64;
    for t in trajectories {
        fnv(&mut h, t.id.as_bytes());
        fnv(&mut h, &(t.count as u64).to_le_bytes());
        fnv(&mut h, t.frames);
    }
    h
}

impl LatentCache {
    /// Hash of the model's VAE weights.
    pub fn vae_hash(model: &WorldModel) -> u64 {
        checkpoint::weights_hash(&[("", &model.vae.vs)])
    }

    /// Encodes every frame (no file).
    pub fn build(
        model: &WorldModel,
        trajectories: &[FramesRef<'_>],
        progress: &mut dyn FnMut(usize, usize),
    ) -> Result<Self, TrainError> {
        let mut latents = Vec::with_capacity(trajectories.len());
        for (i, t) in trajectories.iter().enumerate() {
            latents.push(
                model
                    .encode_frames(t.frames, t.count)?
                    .to_device(Device::Cpu),
            );
            progress(i + 1, trajectories.len());
        }
        Ok(Self {
            latents,
            vae_hash: Self::vae_hash(model),
            data_hash: data_hash(trajectories),
        })
    }

    /// The cache file for this VAE and data in `dir`.
    pub fn path_in(dir: &Path, vae_hash: u64, data_hash: u64) -> PathBuf {
        dir.join(format!(
            "latents-vae{vae_hash:016x}-data{data_hash:016x}.safetensors"
        ))
    }

    /// Loads `dir/latents-vae<hash>-data<hash>.safetensors` when present, else encodes and
    /// writes it.
    pub fn load_or_build(
        dir: &Path,
        model: &WorldModel,
        trajectories: &[FramesRef<'_>],
        progress: &mut dyn FnMut(usize, usize),
    ) -> Result<Self, TrainError> {
        let vh = Self::vae_hash(model);
        let dh = data_hash(trajectories);
        let path = Self::path_in(dir, vh, dh);
        if path.is_file() {
            let mut named = checkpoint::read_tensors(&path)?;
            named.sort_by(|a, b| a.0.cmp(&b.0));
            if named.len() == trajectories.len()
                && named
                    .iter()
                    .zip(trajectories)
                    .all(|((_, t), r)| t.size().first() == Some(&(r.count as i64)))
            {
                return Ok(Self {
                    latents: named.into_iter().map(|(_, t)| t).collect(),
                    vae_hash: vh,
                    data_hash: dh,
                });
            }
            tracing::warn!(
                "latent cache {} does not match the data; rebuilding",
                path.display()
            );
        }
        let cache = Self::build(model, trajectories, progress)?;
        let named: Vec<(String, Tensor)> = cache
            .latents
            .iter()
            .enumerate()
            .map(|(i, t)| (format!("traj{i:06}"), t.shallow_clone()))
            .collect();
        checkpoint::write_tensors(&path, &named)?;
        Ok(cache)
    }
}

/// Batches from cached latents and a window drawer (e.g. the dataset's window sampler).
pub struct CachedWindows<'a, F> {
    pub cache: &'a LatentCache,
    pub draw: F,
    pub action_scales: [f64; 6],
}

impl<F: FnMut(&mut ChaCha8Rng) -> Result<LatentWindow, String>> WmBatchSource
    for CachedWindows<'_, F>
{
    fn next_batch(&mut self, rng: &mut ChaCha8Rng, batch_size: usize) -> Result<WmBatch, String> {
        let mut ctx = Vec::with_capacity(batch_size);
        let mut tgt = Vec::with_capacity(batch_size);
        let mut acts = Vec::with_capacity(batch_size);
        let mut dts = Vec::with_capacity(batch_size);
        for _ in 0..batch_size {
            let w = (self.draw)(rng)?;
            let lat = self.cache.latents.get(w.trajectory).ok_or_else(|| {
                format!(
                    "window names trajectory {} of {}",
                    w.trajectory,
                    self.cache.latents.len()
                )
            })?;
            let n = lat.size()[0] as usize;
            if let Some(bad) = w.context.iter().chain([&w.target]).find(|&&i| i >= n) {
                return Err(format!(
                    "window frame {bad} is past trajectory {}'s {n} frames",
                    w.trajectory
                ));
            }
            let idx: Vec<i64> = w.context.iter().map(|&i| i as i64).collect();
            ctx.push(lat.index_select(0, &Tensor::from_slice(&idx)));
            tgt.push(lat.get(w.target as i64));
            acts.push(w.action);
            dts.push(w.dt_s as f32);
        }
        Ok(WmBatch {
            context: Tensor::stack(&ctx, 0),
            target: Tensor::stack(&tgt, 0),
            action: action_tensor(&acts, &self.action_scales, Device::Cpu),
            dt_s: Tensor::from_slice(&dts),
        })
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct WmTrainConfig {
    /// Total optimiser steps (a resumed run continues from the checkpoint's step).
    pub steps: u64,
    pub batch_size: usize,
    pub lr: f64,
    pub warmup_steps: u64,
    pub weight_decay: f64,
    /// EMA decay; the effective decay is min(decay, (1 + n) / (10 + n)) so short runs' EMA is
    /// not dominated by the initialisation.
    pub ema_decay: f64,
    /// Max global gradient norm (0 disables).
    pub grad_clip: f64,
    pub seed: u64,
    /// Save every this many steps (0: only at the end) when a checkpoint path is given.
    pub checkpoint_every: u64,
}

impl Default for WmTrainConfig {
    fn default() -> Self {
        Self {
            steps: 10_000,
            batch_size: 32,
            lr: 1e-4,
            warmup_steps: 200,
            weight_decay: 0.0,
            ema_decay: 0.999,
            grad_clip: 1.0,
            seed: 0,
            checkpoint_every: 1000,
        }
    }
}

/// Trains a world model's CDiT; `model.cdit` holds the EMA weights, the trainer the raw ones.
pub struct WmTrainer {
    pub model: WorldModel,
    pub config: WmTrainConfig,
    raw_vs: nn::VarStore,
    raw: Cdit,
    opt: nn::Optimizer,
    /// (ema, raw) parameter pairs.
    pairs: Vec<(Tensor, Tensor)>,
    rng: ChaCha8Rng,
}

impl WmTrainer {
    /// Starts (or continues) training `model`; the raw weights start as a copy of its CDiT.
    pub fn new(model: WorldModel, config: WmTrainConfig) -> Result<Self, TrainError> {
        Self::with_raw(model, config, None)
    }

    fn with_raw(
        mut model: WorldModel,
        config: WmTrainConfig,
        raw_weights: Option<&Path>,
    ) -> Result<Self, TrainError> {
        if config.batch_size == 0
            || config.lr.is_nan()
            || config.lr <= 0.0
            || !(0.0..1.0).contains(&config.ema_decay)
        {
            return Err(TrainError::Config(
                "world-model training needs batch_size >= 1, lr > 0 and 0 <= ema_decay < 1".into(),
            ));
        }
        let raw_vs = nn::VarStore::new(model.device);
        let raw = Cdit::new(&raw_vs.root(), &model.config.cdit);
        let mut raw_vs = raw_vs;
        match raw_weights {
            Some(p) => checkpoint::load_stores(&[("cdit.", &raw_vs)], p)?,
            None => raw_vs.copy(&model.cdit_vs)?,
        }
        model.cdit_vs.freeze();
        let opt = nn::AdamW {
            wd: config.weight_decay,
            ..Default::default()
        }
        .build(&raw_vs, config.lr)?;
        let ema = model.cdit_vs.variables();
        let mut pairs: Vec<(Tensor, Tensor)> = raw_vs
            .variables()
            .into_iter()
            .map(|(n, r)| (ema[&n].shallow_clone(), r))
            .collect();
        pairs.sort_by_key(|(e, _)| e.numel());
        let rng = ChaCha8Rng::seed_from_u64(run_seed(config.seed, model.training.step));
        Ok(Self {
            model,
            config,
            raw_vs,
            raw,
            opt,
            pairs,
            rng,
        })
    }

    /// Resumes from a checkpoint written by [`WmTrainer::save`] (raw weights from
    /// `<name>.train.safetensors` when present, else the EMA weights).
    pub fn resume(path: &Path, config: WmTrainConfig, device: Device) -> Result<Self, TrainError> {
        let model = WorldModel::load(path, device)?;
        let raw = train_weights_path(path);
        Self::with_raw(model, config, raw.is_file().then_some(raw.as_path()))
    }

    pub fn step(&self) -> u64 {
        self.model.training.step
    }

    /// Raw (non-EMA) CDiT, e.g. for a validation loss of the current weights.
    pub fn raw_cdit(&self) -> &Cdit {
        &self.raw
    }

    /// Saves the EMA model (`<path>`) and the raw weights (`<path>.train.safetensors`).
    pub fn save(&mut self, path: &Path) -> Result<(), TrainError> {
        self.model.training.vae_hash = format!("{:016x}", LatentCache::vae_hash(&self.model));
        self.model.save(path)?;
        checkpoint::save_stores(&[("cdit.", &self.raw_vs)], &train_weights_path(path))?;
        Ok(())
    }

    /// One optimiser step on `batch`; returns the loss.
    pub fn train_step(&mut self, batch: &WmBatch) -> Result<f64, TrainError> {
        let d = self.model.device;
        let ctx = batch.context.to_device(d).to_kind(Kind::Float);
        let target = batch.target.to_device(d).to_kind(Kind::Float);
        let action = batch.action.to_device(d).to_kind(Kind::Float);
        let dt = batch.dt_s.to_device(d).to_kind(Kind::Float);
        let b = target.size()[0];
        let steps = self.model.diffusion.train_steps() as i64;
        let t: Vec<i64> = (0..b).map(|_| self.rng.gen_range(0..steps)).collect();
        let t = Tensor::from_slice(&t).to_device(d);
        let noise = gaussian(&mut self.rng, &target.size(), d);
        let step = self.model.training.step;
        let lr = lr_at(self.config.lr, self.config.warmup_steps, step);
        self.opt.set_lr(lr);
        let tokens = self.raw.embed_context(&ctx);
        let raw = &self.raw;
        let loss = self.model.diffusion.training_loss(
            |x, tt| raw.forward_embedded(x, tt, &tokens, &action, &dt),
            &target,
            &t,
            &noise,
        );
        self.opt.zero_grad();
        loss.backward();
        if self.config.grad_clip > 0.0 {
            self.opt.clip_grad_norm(self.config.grad_clip);
        }
        self.opt.step();
        let l = loss.double_value(&[]);
        if !l.is_finite() {
            return Err(TrainError::Diverged { step, loss: l });
        }
        let n = step as f64;
        let decay = self.config.ema_decay.min((1.0 + n) / (10.0 + n));
        tch::no_grad(|| {
            for (e, r) in &mut self.pairs {
                let _ = e.g_mul_scalar_(decay).g_add_(&(&*r * (1.0 - decay)));
            }
        });
        self.model.training.step += 1;
        self.model.training.samples += b as u64;
        Ok(l)
    }

    /// Trains up to `config.steps`, saving to `checkpoint` every `checkpoint_every` steps and at
    /// the end. Returns (step, loss) of every step of this run.
    pub fn run(
        &mut self,
        source: &mut dyn WmBatchSource,
        checkpoint: Option<&Path>,
        progress: &mut dyn FnMut(&Progress),
    ) -> Result<Vec<(u64, f64)>, TrainError> {
        let t0 = Instant::now();
        let start = self.step();
        let mut smooth = f64::NAN;
        let mut losses = Vec::new();
        let mut wall_saved = 0.0;
        while self.step() < self.config.steps {
            let batch = source
                .next_batch(&mut self.rng, self.config.batch_size)
                .map_err(TrainError::Data)?;
            let l = self.train_step(&batch)?;
            let step = self.step();
            losses.push((step, l));
            smooth = if smooth.is_nan() {
                l
            } else {
                0.98 * smooth + 0.02 * l
            };
            let elapsed = t0.elapsed().as_secs_f64();
            progress(&Progress {
                step,
                total_steps: self.config.steps,
                loss: l,
                loss_smooth: smooth,
                samples_per_s: (step - start) as f64 * self.config.batch_size as f64
                    / elapsed.max(1e-9),
                lr: lr_at(self.config.lr, self.config.warmup_steps, step - 1),
            });
            if let Some(p) = checkpoint {
                let every = self.config.checkpoint_every;
                if (every > 0 && step % every == 0) || step == self.config.steps {
                    self.model.training.wall_s += elapsed - wall_saved;
                    wall_saved = elapsed;
                    self.save(p)?;
                }
            }
        }
        self.model.training.wall_s += t0.elapsed().as_secs_f64() - wall_saved;
        Ok(losses)
    }

    /// Epsilon-MSE of the EMA model on `batch` with diffusion steps and noise from `seed`
    /// (a fixed validation measure: same seed, same number).
    pub fn eval_loss(&self, batch: &WmBatch, seed: u64) -> f64 {
        eval_loss(&self.model, batch, seed)
    }
}

/// Epsilon-MSE of `model` (its EMA weights) on `batch`, steps and noise from `seed`.
pub fn eval_loss(model: &WorldModel, batch: &WmBatch, seed: u64) -> f64 {
    let d = model.device;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let target = batch.target.to_device(d).to_kind(Kind::Float);
    let b = target.size()[0];
    let steps = model.diffusion.train_steps() as i64;
    let t: Vec<i64> = (0..b).map(|_| rng.gen_range(0..steps)).collect();
    let t = Tensor::from_slice(&t).to_device(d);
    let noise = gaussian(&mut rng, &target.size(), d);
    let ctx = batch.context.to_device(d).to_kind(Kind::Float);
    let a = batch.action.to_device(d).to_kind(Kind::Float);
    let dt = batch.dt_s.to_device(d).to_kind(Kind::Float);
    tch::no_grad(|| {
        model
            .diffusion
            .training_loss(
                |x, tt| model.cdit.forward(x, tt, &ctx, &a, &dt),
                &target,
                &t,
                &noise,
            )
            .double_value(&[])
    })
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::config::{CditConfig, WorldModelConfig};

    /// Latent "frames" holding a Gaussian blob at (x, y) in an 8x8 grid (channel 0 positive,
    /// channel 1 negative, channels 2-3 a fixed texture), so the target depends on the action.
    pub(crate) fn blob(x: f64, y: f64) -> Vec<f32> {
        let mut v = vec![0.0f32; 4 * 64];
        for r in 0..8 {
            for c in 0..8 {
                let d2 = (c as f64 - x).powi(2) + (r as f64 - y).powi(2);
                let g = (2.0 * (-d2 / 2.0).exp()) as f32;
                v[r * 8 + c] = g - 0.3;
                v[64 + r * 8 + c] = -g + 0.3;
                v[128 + r * 8 + c] = if (r + c) % 2 == 0 { 0.5 } else { -0.5 };
                v[192 + r * 8 + c] = ((r as f32) - 3.5) / 4.0;
            }
        }
        v
    }

    /// Moving-blob world: context = blob moving with a random velocity, target = blob after the
    /// action (dx, dy) from the last context position. Actions are normalised by 2 latent px.
    pub(crate) fn moving_blobs(rng: &mut ChaCha8Rng, b: usize) -> WmBatch {
        let mut ctx = Vec::new();
        let mut tgt = Vec::new();
        let mut act = Vec::new();
        for _ in 0..b {
            let (x, y) = (rng.gen_range(2.0..6.0), rng.gen_range(2.0..6.0));
            let (vx, vy) = (rng.gen_range(-0.3..0.3), rng.gen_range(-0.3..0.3));
            for k in 0..4 {
                let back = (3 - k) as f64;
                ctx.extend(blob(x - vx * back, y - vy * back));
            }
            let (dx, dy): (f64, f64) = (rng.gen_range(-2.0..2.0), rng.gen_range(-2.0..2.0));
            tgt.extend(blob(x + dx, y + dy));
            act.extend([(dx / 2.0) as f32, (dy / 2.0) as f32, 0.0, 0.0, 0.0, 0.0]);
        }
        let b = b as i64;
        WmBatch {
            context: Tensor::from_slice(&ctx).view([b, 4, 4, 8, 8]),
            target: Tensor::from_slice(&tgt).view([b, 4, 8, 8]),
            action: Tensor::from_slice(&act).view([b, 6]),
            dt_s: Tensor::full([b], 0.2, (Kind::Float, Device::Cpu)),
        }
    }

    pub(crate) fn micro_config() -> WorldModelConfig {
        let mut c = WorldModelConfig::tiny([1.0; 6]);
        c.cdit = CditConfig {
            hidden: 64,
            depth: 2,
            heads: 4,
            frequency_embedding: 32,
            ..CditConfig::tiny()
        };
        c
    }

    pub(crate) fn micro_trainer(steps: u64) -> WmTrainer {
        tch::set_num_threads(1);
        tch::manual_seed(0);
        let model = WorldModel::random(micro_config(), Device::Cpu).unwrap();
        let cfg = WmTrainConfig {
            steps,
            batch_size: 16,
            lr: 1e-3,
            warmup_steps: 20,
            ema_decay: 0.99,
            checkpoint_every: 0,
            seed: 1,
            ..Default::default()
        };
        WmTrainer::new(model, cfg).unwrap()
    }

    fn mean(s: &[(u64, f64)]) -> f64 {
        s.iter().map(|x| x.1).sum::<f64>() / s.len() as f64
    }

    fn print_curve(losses: &[(u64, f64)]) {
        let w = (losses.len() / 10).max(1);
        for k in (0..losses.len()).step_by(w) {
            let e = (k + w).min(losses.len());
            eprintln!(
                "  steps {:4}-{:4}: mean loss {:.4}",
                losses[k].0,
                losses[e - 1].0,
                mean(&losses[k..e])
            );
        }
    }

    /// A few hundred steps on the moving-blob world reduce the held-out loss clearly; the
    /// checkpoint resumes with the same step count and EMA weights.
    #[test]
    fn micro_world_model_learns_moving_blobs_and_resumes() {
        let mut trainer = micro_trainer(300);
        let held_out = moving_blobs(&mut ChaCha8Rng::seed_from_u64(99), 64);
        let before = trainer.eval_loss(&held_out, 5);
        let dir = tempfile::tempdir().unwrap();
        let ck = dir.path().join("micro");
        let mut src = |rng: &mut ChaCha8Rng, b: usize| Ok(moving_blobs(rng, b));
        let losses = trainer.run(&mut src, Some(&ck), &mut |_| {}).unwrap();
        let after = trainer.eval_loss(&held_out, 5);
        let (first, last) = (mean(&losses[..30]), mean(&losses[losses.len() - 30..]));
        eprintln!("held-out loss {before:.4} -> {after:.4}; train {first:.4} -> {last:.4}");
        print_curve(&losses);
        assert!(
            before > 0.9,
            "zero-init model predicts zero noise: {before}"
        );
        assert!(after < 0.5 * before, "held-out loss {before} -> {after}");
        assert!(last < 0.6 * first, "training loss {first} -> {last}");

        let mut cfg = trainer.config.clone();
        cfg.steps = 310;
        let mut resumed = WmTrainer::resume(&ck, cfg, Device::Cpu).unwrap();
        assert_eq!(resumed.step(), 300);
        assert_eq!(
            resumed.eval_loss(&held_out, 5),
            after,
            "EMA weights kept bit for bit"
        );
        resumed.run(&mut src, None, &mut |_| {}).unwrap();
        assert_eq!(resumed.step(), 310);
    }

    /// Longer (about 40 s): after 2000 steps, sampled futures land nearer the true target with
    /// the true action than with the opposite one. Run with `cargo test -- --ignored`.
    #[test]
    #[ignore]
    fn micro_world_model_becomes_action_conditioned() {
        let mut trainer = micro_trainer(2000);
        let mut src = |rng: &mut ChaCha8Rng, b: usize| Ok(moving_blobs(rng, b));
        let losses = trainer.run(&mut src, None, &mut |_| {}).unwrap();
        print_curve(&losses);
        let probe = moving_blobs(&mut ChaCha8Rng::seed_from_u64(7), 16);
        let acts: Vec<[f64; 6]> = (0..16)
            .map(|i| {
                let a = probe.action.get(i);
                std::array::from_fn(|d| a.double_value(&[d as i64]))
            })
            .collect();
        let neg: Vec<[f64; 6]> = acts.iter().map(|a| a.map(|v| -v)).collect();
        let s = crate::diffusion::Sampler::Ddim {
            steps: 10,
            eta: 0.0,
        };
        let m = &trainer.model;
        let err = |a: &[[f64; 6]]| {
            let z = m
                .predict_latent(&probe.context, a, &[0.2; 16], s, 3)
                .unwrap();
            (z - &probe.target)
                .square()
                .mean(Kind::Float)
                .double_value(&[])
        };
        let (right, wrong) = (err(&acts), err(&neg));
        eprintln!("sample MSE to target: true action {right:.4}, negated action {wrong:.4}");
        assert!(
            right < 0.85 * wrong,
            "true action {right} vs negated {wrong}"
        );
    }

    #[test]
    fn latent_cache_is_keyed_and_reused() {
        tch::set_num_threads(1);
        tch::manual_seed(3);
        let model = WorldModel::random(micro_config(), Device::Cpu).unwrap();
        let frames: Vec<u8> = (0..3 * 64 * 64).map(|i| (i * 7 % 256) as u8).collect();
        let trajs = [
            FramesRef {
                id: "a",
                frames: &frames[..2 * 4096],
                count: 2,
            },
            FramesRef {
                id: "b",
                frames: &frames,
                count: 3,
            },
        ];
        let dir = tempfile::tempdir().unwrap();
        let mut built = 0;
        let c1 =
            LatentCache::load_or_build(dir.path(), &model, &trajs, &mut |_, _| built += 1).unwrap();
        assert_eq!(built, 2);
        let mut rebuilt = 0;
        let c2 = LatentCache::load_or_build(dir.path(), &model, &trajs, &mut |_, _| rebuilt += 1)
            .unwrap();
        assert_eq!(rebuilt, 0, "second call reads the file");
        assert!(c1.latents[1].equal(&c2.latents[1]));
        assert_eq!(c2.latents[1].size(), vec![3, 4, 8, 8]);
        let mut src = CachedWindows {
            cache: &c2,
            draw: |_: &mut ChaCha8Rng| {
                Ok(LatentWindow {
                    trajectory: 1,
                    context: vec![0, 0, 1, 1],
                    target: 2,
                    dt_s: 0.1,
                    action: [0.02, 0.0, 0.0, 0.0, 0.0, 0.0],
                })
            },
            action_scales: [0.01; 6],
        };
        let b = src
            .next_batch(&mut ChaCha8Rng::seed_from_u64(0), 3)
            .unwrap();
        assert_eq!(b.context.size(), vec![3, 4, 4, 8, 8]);
        assert_eq!(b.action.double_value(&[0, 0]), 2.0);
        assert!(b.target.get(0).equal(&c2.latents[1].get(2)));
    }
}
