//! Datasets to trained models: the glue between [`crate::data`] and the training loops, so the
//! CLI (`sonotwin train vae|wm`) and the tests run the same code.
//!
//! World-model windows mix short and long time offsets: a uniform draw over 0..30 s would spend
//! most of a small model's capacity on 15 s jumps, while the loop (one frame after another) and
//! the short-horizon evaluation need offsets of a few frames. Half the windows have offsets up
//! to `short_offset_s`, a third up to `medium_offset_s`, the rest up to `max_offset_s`.
//!
//! The model's action scales are the RMS of the actions of those windows over the training
//! split (paper eq. 5's dataset scales), so normalised actions are of order one at every
//! offset the model is trained on.

use std::path::Path;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use tch::{Device, Kind, Tensor};

use crate::config::{CditConfig, VaeConfig, WorldModelConfig};
use crate::data::{Dataset, Group, Split, WindowSampler, WmWindowSpec};
use crate::train::vae::{train_vae, VaeTrainConfig, VaeTrainReport};
use crate::train::wm::{
    CachedWindows, FramesRef, LatentCache, LatentWindow, WmTrainConfig, WmTrainer,
};
use crate::train::{Progress, TrainError};
use crate::vae::VaeModel;
use crate::world_model::WorldModel;

/// Which windows the world model trains on.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OffsetMix {
    pub context_frames: usize,
    pub short_offset_s: f64,
    pub medium_offset_s: f64,
    pub max_offset_s: f64,
}

impl Default for OffsetMix {
    fn default() -> Self {
        OffsetMix {
            context_frames: 4,
            short_offset_s: 1.0,
            medium_offset_s: 5.0,
            max_offset_s: 30.0,
        }
    }
}

impl OffsetMix {
    fn spec<R: Rng + ?Sized>(&self, rng: &mut R) -> WmWindowSpec {
        let u: f64 = rng.gen();
        let max = if u < 0.5 {
            self.short_offset_s
        } else if u < 0.83 {
            self.medium_offset_s
        } else {
            self.max_offset_s
        };
        WmWindowSpec {
            context_frames: self.context_frames,
            min_offset_s: 0.0,
            max_offset_s: max,
        }
    }
}

fn data_err(e: impl std::fmt::Display) -> TrainError {
    TrainError::Data(e.to_string())
}

/// Frames of the training split as `[B, 1, H, W]` batches in [-1, 1].
pub fn image_batches(
    dataset: &Dataset,
) -> Result<impl FnMut(&mut ChaCha8Rng, usize) -> Result<Tensor, String> + '_, TrainError> {
    let train = dataset.indices(Some(Split::Train), &[]);
    if train.is_empty() {
        return Err(data_err(format!(
            "{}: no trajectory in the train split",
            dataset.root.display()
        )));
    }
    let px = dataset.image_px();
    let counts: Vec<usize> = train
        .iter()
        .map(|&i| dataset.trajectories[i].len())
        .collect();
    let total: usize = counts.iter().sum();
    Ok(move |rng: &mut ChaCha8Rng, batch: usize| {
        let mut bytes = Vec::with_capacity(batch * px * px);
        for _ in 0..batch {
            let mut r = rng.gen_range(0..total);
            let mut k = 0;
            while r >= counts[k] {
                r -= counts[k];
                k += 1;
            }
            bytes.extend_from_slice(dataset.trajectories[train[k]].frame(r));
        }
        Ok(Tensor::from_slice(&bytes).to_kind(Kind::Float).view([
            batch as i64,
            1,
            px as i64,
            px as i64,
        ]) / 127.5
            - 1.0)
    })
}

/// Every trajectory's frames, for the latent cache (same order as `dataset.trajectories`).
fn frame_refs(dataset: &Dataset) -> Vec<FramesRef<'_>> {
    dataset
        .trajectories
        .iter()
        .map(|t| FramesRef {
            id: &t.meta.id,
            frames: &t.frames,
            count: t.len(),
        })
        .collect()
}

/// Trains a VAE of `config` on the dataset's training frames and saves it to `out`.
pub fn train_vae_on(
    dataset: &Dataset,
    config: &VaeConfig,
    train: &VaeTrainConfig,
    out: &Path,
    device: Device,
    progress: &mut dyn FnMut(&Progress),
) -> Result<(VaeModel, VaeTrainReport), TrainError> {
    let mut model = if out.with_extension("safetensors").is_file() || out.is_file() {
        // Resume: a saved VAE continues from its step count.
        VaeModel::load(out, device)?
    } else {
        VaeModel::new(config, device)?
    };
    let mut source = image_batches(dataset)?;
    let report = train_vae(&mut model, &mut source, train, progress)?;
    model.save(out)?;
    Ok((model, report))
}

/// RMS per dimension of the actions of `n` training windows drawn with `mix`.
pub fn window_action_scales(
    dataset: &Dataset,
    mix: &OffsetMix,
    n: usize,
    seed: u64,
) -> Result<[f64; 6], TrainError> {
    let sampler = WindowSampler::new(dataset, Split::Train, &[]).map_err(data_err)?;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut sq = [0.0f64; 6];
    for _ in 0..n.max(1) {
        let spec = mix.spec(&mut rng);
        let w = sampler.sample_wm(&mut rng, &spec).map_err(data_err)?;
        for (s, a) in sq.iter_mut().zip(w.action) {
            *s += a * a;
        }
    }
    Ok(sq.map(|s| (s / n.max(1) as f64).sqrt().max(1e-6)))
}

/// What [`train_wm_on`] starts from.
pub enum WmStart<'a> {
    /// A fresh CDiT of `cdit` on the VAE at this path.
    Fresh { vae: &'a Path, cdit: CditConfig },
    /// Continue the checkpoint at the output path.
    Resume,
}

/// Trains (or resumes) a world model on the dataset's training split and saves it to `out`
/// (every `train.checkpoint_every` steps and at the end). Latents are cached in `cache_dir`.
#[allow(clippy::too_many_arguments)]
pub fn train_wm_on(
    dataset: &Dataset,
    start: WmStart<'_>,
    mix: &OffsetMix,
    train: &WmTrainConfig,
    out: &Path,
    cache_dir: &Path,
    device: Device,
    progress: &mut dyn FnMut(&Progress),
    cache_progress: &mut dyn FnMut(usize, usize),
) -> Result<(WorldModel, Vec<(u64, f64)>), TrainError> {
    let mut trainer = match start {
        WmStart::Resume => WmTrainer::resume(out, train.clone(), device)?,
        WmStart::Fresh { vae, cdit } => {
            let vae = VaeModel::load(vae, device)?;
            let scales = window_action_scales(dataset, mix, 4000, train.seed)?;
            let mut config = WorldModelConfig::tiny(scales);
            config.image_px = dataset.image_px() as i64;
            config.cdit = cdit;
            config.cdit.context_frames = mix.context_frames as i64;
            config.cdit.latent_px = config.image_px / config.vae.downsample_factor();
            let model = WorldModel::new(config, vae, device)?;
            WmTrainer::new(model, train.clone())?
        }
    };
    if trainer.model.image_px() != dataset.image_px() {
        return Err(data_err(format!(
            "{}: frames are {} px, the model's {} px",
            dataset.root.display(),
            dataset.image_px(),
            trainer.model.image_px()
        )));
    }
    let refs = frame_refs(dataset);
    std::fs::create_dir_all(cache_dir)
        .map_err(|e| data_err(format!("latent cache folder {}: {e}", cache_dir.display())))?;
    let cache = LatentCache::load_or_build(cache_dir, &trainer.model, &refs, cache_progress)?;
    trainer.model.training.vae_hash = format!("{:016x}", cache.vae_hash);
    let sampler = WindowSampler::new(dataset, Split::Train, &[]).map_err(data_err)?;
    let mix = *mix;
    let draw = move |rng: &mut ChaCha8Rng| -> Result<LatentWindow, String> {
        let spec = mix.spec(rng);
        let w = sampler.sample_wm(rng, &spec).map_err(|e| e.to_string())?;
        Ok(LatentWindow {
            trajectory: w.trajectory,
            context: w.context,
            target: w.target,
            dt_s: w.dt_s,
            action: w.action,
        })
    };
    let mut source = CachedWindows {
        cache: &cache,
        draw,
        action_scales: trainer.model.config.action_scales,
    };
    let losses = trainer.run(&mut source, Some(out), progress)?;
    Ok((trainer.model, losses))
}

/// Groups in the order the paper's figures use.
pub const GROUPS: [Group; 3] = [Group::Carotid, Group::Thyroid, Group::Random];

// ---------------------------------------------------------------------------------------------
// Policy: latents from the world model's frozen VAE (the same cache its training used).

use crate::policy::{
    GoalBank, PolicyConfig, PolicyDataset, PolicyError, PolicyModel, PolicyTrajectory,
};
use controllers::primitives::ActionCalibration;

/// The directed trajectories of one group as policy inputs, split by person.
pub struct PolicyData {
    pub train: Vec<PolicyTrajectory>,
    pub held_out: Vec<PolicyTrajectory>,
    /// Goals of the task (the bank's K).
    pub goal_count: usize,
}

fn policy_err(e: impl std::fmt::Display) -> PolicyError {
    PolicyError::Data(e.to_string())
}

/// Encodes (or reads from `cache_dir`) the dataset's latents with `model`'s VAE and builds the
/// policy trajectories of `group`.
pub fn policy_data(
    dataset: &Dataset,
    model: &WorldModel,
    group: Group,
    cache_dir: &Path,
    cache_progress: &mut dyn FnMut(usize, usize),
) -> Result<PolicyData, PolicyError> {
    let refs = frame_refs(dataset);
    std::fs::create_dir_all(cache_dir)
        .map_err(|e| policy_err(format!("latent cache folder {}: {e}", cache_dir.display())))?;
    let cache =
        LatentCache::load_or_build(cache_dir, model, &refs, cache_progress).map_err(policy_err)?;
    let mut data = PolicyData {
        train: Vec::new(),
        held_out: Vec::new(),
        goal_count: 0,
    };
    for (i, t) in dataset.trajectories.iter().enumerate() {
        // Labelled by an expert (DAgger), a trajectory counts even where no goal was reached.
        if t.meta.group != group || (t.meta.goal_arrivals.is_empty() && t.labels.is_none()) {
            continue;
        }
        data.goal_count = data.goal_count.max(t.meta.goal_names.len()).max(
            t.meta
                .goal_arrivals
                .iter()
                .map(|a| a.goal + 1)
                .max()
                .unwrap_or(0),
        );
        let p = PolicyTrajectory::from_data(t, cache.latents[i].shallow_clone(), 0)?;
        match t.meta.split {
            Split::Train => data.train.push(p),
            Split::Test => data.held_out.push(p),
        }
    }
    if data.train.is_empty() {
        return Err(policy_err(format!(
            "{}: no {} trajectory with goal arrivals in the train split",
            dataset.root.display(),
            group.name()
        )));
    }
    Ok(data)
}

/// Frames either side of an arrival that count as "at the goal" (bank samples, tau positives):
/// 0.2 s at the dataset's rate.
pub fn goal_window_frames(dataset: &Dataset) -> usize {
    ((0.2 * dataset.frame_rate_hz()).round() as usize).max(1)
}

/// A fresh policy for `data`: goal bank from the training split's key frames, tau_k calibrated
/// on the held-out split (or the training split when none is held out).
pub fn new_policy(
    data: &PolicyData,
    dataset: &Dataset,
    mut config: PolicyConfig,
    calibration: ActionCalibration,
    latent_px: usize,
    device: Device,
) -> Result<(PolicyModel, Vec<crate::policy::goal_bank::TauCalibration>), PolicyError> {
    config.net.latent_px = latent_px;
    let window = goal_window_frames(dataset);
    let mut bank = GoalBank::from_trajectories(
        &data.train,
        data.goal_count,
        window,
        config.net.goal_samples,
        config.stage1.seed,
    )?;
    let held = if data.held_out.is_empty() {
        &data.train
    } else {
        &data.held_out
    };
    let far = (2.0 * dataset.frame_rate_hz()).round() as usize;
    let taus = bank.calibrate_tau(held, window, far)?;
    config.stage2.tau_k = bank.tau().to_vec();
    Ok((PolicyModel::new(config, calibration, bank, device)?, taus))
}

/// Labelled windows of some trajectories for `model`'s network.
pub fn policy_windows(
    model: &PolicyModel,
    trajectories: &[PolicyTrajectory],
) -> Result<PolicyDataset, PolicyError> {
    PolicyDataset::new(
        trajectories,
        &model.calibration,
        model.config.net.context_frames,
        model.config.net.horizon,
        model.config.stage1.stride_frames,
    )
}
