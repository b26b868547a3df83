//! The action-conditioned world model W (paper section II-B): a frozen VAE, the CDiT noise
//! predictor and the diffusion schedule. `predict_latent` samples S_{t+dt} from c context latents,
//! the relative probe motion and the time offset; `decode_frames` turns latents into u8 images.
//!
//! Checkpoint: `<name>.safetensors` holds `vae.*` (diffusers names) and `cdit.*` (NWM names, the
//! EMA weights used for inference); `<name>.toml` is the [`WorldModelConfig`] plus a
//! `[training]` table. Training keeps the raw (non-EMA) weights in `<name>.train.safetensors`.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

use serde::{Deserialize, Serialize};
use tch::{nn, Device, Kind, Tensor};

use crate::cdit::Cdit;
use crate::checkpoint::{self, CheckpointError};
use crate::config::WorldModelConfig;
use crate::diffusion::{Diffusion, Sampler};
use crate::embed::action_tensor;
use crate::vae::VaeModel;

/// Why a world-model call failed.
#[derive(Debug, thiserror::Error)]
pub enum WorldModelError {
    #[error(transparent)]
    Checkpoint(#[from] CheckpointError),
    #[error("world model input: {0}")]
    Input(String),
    #[error("torch: {0}")]
    Torch(#[from] tch::TchError),
}

/// Training bookkeeping stored in the checkpoint's TOML.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainInfo {
    /// Optimiser steps done.
    pub step: u64,
    /// Training samples seen.
    pub samples: u64,
    /// Wall time spent training, seconds (all sessions).
    pub wall_s: f64,
    /// Hash of the frozen VAE weights (hex), the latent cache key.
    #[serde(default)]
    pub vae_hash: String,
}

/// What a world-model checkpoint's TOML holds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WorldModelFile {
    pub model: WorldModelConfig,
    #[serde(default)]
    pub training: TrainInfo,
}

/// The world model with its weights on one device.
pub struct WorldModel {
    pub config: WorldModelConfig,
    pub training: TrainInfo,
    /// Frozen VAE (its var store does not require gradients).
    pub vae: VaeModel,
    /// CDiT parameters (the EMA weights when trained by `train::wm`).
    pub cdit_vs: nn::VarStore,
    pub cdit: Cdit,
    pub diffusion: Diffusion,
    pub device: Device,
    /// Sampler used by [`WorldModel::step_latent`] (the policy's simulator calls).
    pub sampler: Sampler,
    /// Base seed and call counter of [`WorldModel::step_latent`]: call i uses seed mix(base, i).
    pub sim_seed: u64,
    sim_calls: AtomicU64,
}

impl std::fmt::Debug for WorldModel {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("WorldModel")
            .field("config", &self.config)
            .field("training", &self.training)
            .field("device", &self.device)
            .field("sampler", &self.sampler)
            .finish()
    }
}

use controllers::seed::mix64;

/// Where a prediction's noise comes from.
#[derive(Clone, Copy)]
enum Seeds<'a> {
    /// One stream for the whole batch.
    Batch(u64),
    /// One stream per element.
    PerElement(&'a [u64]),
}

/// `<name>.train.safetensors` next to a checkpoint.
pub fn train_weights_path(path: &Path) -> PathBuf {
    let (w, _) = checkpoint::checkpoint_paths(path);
    w.with_extension("train.safetensors")
}

impl WorldModel {
    /// A world model with a given (e.g. trained, loaded) VAE and a fresh CDiT.
    pub fn new(
        config: WorldModelConfig,
        mut vae: VaeModel,
        device: Device,
    ) -> Result<Self, WorldModelError> {
        let mut config = config;
        config.vae = vae.config.clone();
        config
            .validate()
            .map_err(|message| CheckpointError::Config {
                path: "<world model config>".into(),
                message,
            })?;
        vae.vs.set_device(device);
        vae.vs.freeze();
        let cdit_vs = nn::VarStore::new(device);
        let cdit = Cdit::new(&cdit_vs.root(), &config.cdit);
        let diffusion = Diffusion::new(&config.diffusion);
        Ok(Self {
            config,
            training: TrainInfo::default(),
            vae,
            cdit_vs,
            cdit,
            diffusion,
            device,
            sampler: Sampler::default(),
            sim_seed: 0,
            sim_calls: AtomicU64::new(0),
        })
    }

    /// Fresh random VAE and CDiT (tests, benchmarks).
    pub fn random(config: WorldModelConfig, device: Device) -> Result<Self, WorldModelError> {
        let vae = VaeModel::new(&config.vae, device)?;
        Self::new(config, vae, device)
    }

    pub fn save(&self, path: &Path) -> Result<(), WorldModelError> {
        let (w, c) = checkpoint::checkpoint_paths(path);
        checkpoint::save_stores(&[("vae.", &self.vae.vs), ("cdit.", &self.cdit_vs)], &w)?;
        checkpoint::write_config(
            &c,
            &WorldModelFile {
                model: self.config.clone(),
                training: self.training.clone(),
            },
        )?;
        Ok(())
    }

    pub fn load(path: &Path, device: Device) -> Result<Self, WorldModelError> {
        let (w, c) = checkpoint::checkpoint_paths(path);
        let file: WorldModelFile = checkpoint::read_config(&c)?;
        file.model
            .validate()
            .map_err(|message| CheckpointError::Config {
                path: c.clone(),
                message,
            })?;
        let vae = VaeModel::new(&file.model.vae, device)?;
        let mut m = Self::new(file.model, vae, device)?;
        checkpoint::load_stores(&[("vae.", &m.vae.vs), ("cdit.", &m.cdit_vs)], &w)?;
        m.training = file.training;
        Ok(m)
    }

    pub fn context_frames(&self) -> usize {
        self.config.cdit.context_frames as usize
    }

    pub fn image_px(&self) -> usize {
        self.config.image_px as usize
    }

    /// u8 frames (`count` of `px x px`, row-major, concatenated) -> `[N, 1, px, px]` in [-1, 1].
    pub fn frames_to_tensor(&self, frames: &[u8], count: usize) -> Result<Tensor, WorldModelError> {
        let px = self.image_px();
        if frames.len() != count * px * px {
            return Err(WorldModelError::Input(format!(
                "{} bytes for {count} frames of {px}x{px}: expected {}",
                frames.len(),
                count * px * px
            )));
        }
        Ok(Tensor::from_slice(frames)
            .to_device(self.device)
            .to_kind(Kind::Float)
            .view([count as i64, 1, px as i64, px as i64])
            / 127.5
            - 1.0)
    }

    /// Encodes u8 frames to scaled latents `[N, 4, px/8, px/8]`, `batch` frames at a time.
    pub fn encode_frames(&self, frames: &[u8], count: usize) -> Result<Tensor, WorldModelError> {
        let px = self.image_px();
        let batch = 64usize;
        let mut parts = Vec::new();
        let mut i = 0;
        while i < count {
            let n = batch.min(count - i);
            let x = self.frames_to_tensor(&frames[i * px * px..(i + n) * px * px], n)?;
            parts.push(tch::no_grad(|| self.vae.vae.encode_latent(&x)));
            i += n;
        }
        if parts.is_empty() {
            let s = self.config.cdit.latent_px;
            return Ok(Tensor::zeros(
                [0, self.config.cdit.latent_channels, s, s],
                (Kind::Float, self.device),
            ));
        }
        Ok(Tensor::cat(&parts, 0))
    }

    /// Scaled latents `[N, 4, h, w]` -> N u8 frames (row-major).
    pub fn decode_frames(&self, z: &Tensor) -> Vec<Vec<u8>> {
        let img = tch::no_grad(|| self.vae.vae.decode_latent(&z.to_device(self.device)));
        let u = ((img.clamp(-1.0, 1.0) + 1.0) * 127.5)
            .round()
            .to_kind(Kind::Uint8)
            .to_device(Device::Cpu);
        let n = u.size()[0];
        (0..n)
            .map(|i| Vec::<u8>::try_from(u.get(i).flatten(0, -1)).unwrap_or_default())
            .collect()
    }

    /// Samples the future latent for each batch element: `context` `[B, c, 4, h, w]` (oldest
    /// first), one SI action a(t -> t+dt) and one `dt_s` per element. Same seed, same result.
    pub fn predict_latent(
        &self,
        context: &Tensor,
        actions: &[[f64; 6]],
        dt_s: &[f64],
        sampler: Sampler,
        seed: u64,
    ) -> Result<Tensor, WorldModelError> {
        self.predict_impl(context, actions, dt_s, sampler, Seeds::Batch(seed))
    }

    fn predict_impl(
        &self,
        context: &Tensor,
        actions: &[[f64; 6]],
        dt_s: &[f64],
        sampler: Sampler,
        seeds: Seeds<'_>,
    ) -> Result<Tensor, WorldModelError> {
        let cfg = &self.config.cdit;
        let s = context.size();
        let want = [
            cfg.context_frames,
            cfg.latent_channels,
            cfg.latent_px,
            cfg.latent_px,
        ];
        if s.len() != 5 || s[1..] != want {
            return Err(WorldModelError::Input(format!(
                "context shape {s:?}: expected [B, {}, {}, {}, {}]",
                want[0], want[1], want[2], want[3]
            )));
        }
        let b = s[0] as usize;
        if actions.len() != b || dt_s.len() != b {
            return Err(WorldModelError::Input(format!(
                "batch {b}: got {} actions and {} time offsets",
                actions.len(),
                dt_s.len()
            )));
        }
        if let Some(bad) = actions
            .iter()
            .flatten()
            .chain(dt_s.iter())
            .find(|x| !x.is_finite())
        {
            return Err(WorldModelError::Input(format!(
                "non-finite action or time offset {bad}"
            )));
        }
        let a = action_tensor(actions, &self.config.action_scales, self.device);
        let dt: Vec<f32> = dt_s.iter().map(|&d| d as f32).collect();
        let dt = Tensor::from_slice(&dt).to_device(self.device);
        let ctx = context.to_device(self.device).to_kind(Kind::Float);
        let out = tch::no_grad(|| {
            let tokens = self.cdit.embed_context(&ctx);
            let model = |x: &Tensor, t: &Tensor| self.cdit.forward_embedded(x, t, &tokens, &a, &dt);
            let shape = [b as i64, want[1], want[2], want[3]];
            match seeds {
                Seeds::Batch(seed) => {
                    self.diffusion
                        .sample(model, &shape, sampler, seed, self.device)
                }
                Seeds::PerElement(seeds) => {
                    self.diffusion
                        .sample_seeded(model, &shape, sampler, seeds, self.device)
                }
            }
        });
        Ok(out)
    }

    /// [`WorldModel::predict_latent`] with one seed per element (batch-independent samples).
    pub fn predict_latent_seeded(
        &self,
        context: &Tensor,
        actions: &[[f64; 6]],
        dt_s: &[f64],
        sampler: Sampler,
        seeds: &[u64],
    ) -> Result<Tensor, WorldModelError> {
        let b = context.size().first().copied().unwrap_or(0) as usize;
        if seeds.len() != b {
            return Err(WorldModelError::Input(format!(
                "batch {b}: got {} seeds",
                seeds.len()
            )));
        }
        self.predict_impl(context, actions, dt_s, sampler, Seeds::PerElement(seeds))
    }

    /// One simulator step with [`WorldModel::sampler`] and the next seed of the internal stream
    /// (what the policy's stage-2 training calls).
    pub fn step_latent(
        &self,
        context: &Tensor,
        actions: &[[f64; 6]],
        dt_s: f64,
    ) -> Result<Tensor, WorldModelError> {
        let i = self.sim_calls.fetch_add(1, Ordering::Relaxed);
        let seed = mix64(self.sim_seed ^ mix64(i));
        let dts = vec![dt_s; actions.len()];
        self.predict_latent(context, actions, &dts, self.sampler, seed)
    }

    /// Restarts the simulator seed stream.
    pub fn reset_sim_seed(&mut self, seed: u64) {
        self.sim_seed = seed;
        self.sim_calls.store(0, Ordering::Relaxed);
    }

    /// Copies the CDiT weights of another var store (same config) into this model's.
    pub fn copy_cdit_from(&mut self, vs: &nn::VarStore) -> Result<(), WorldModelError> {
        self.cdit_vs.copy(vs)?;
        Ok(())
    }
}

/// The policy's stage-2 simulator: [`WorldModel::step_latent`] with the model's sampler and
/// seed stream. The policy builds its inputs itself, so a shape error here is a bug there.
impl crate::policy::LatentSimulator for WorldModel {
    fn step(&self, context: &Tensor, actions: &[[f64; 6]], dt_s: f64) -> Tensor {
        match self.step_latent(context, actions, dt_s) {
            Ok(t) => t,
            Err(e) => panic!("world model as policy simulator: {e}"),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::WorldModelConfig;

    fn tiny() -> WorldModel {
        tch::set_num_threads(1);
        tch::manual_seed(5);
        WorldModel::random(
            WorldModelConfig::tiny([0.01, 0.01, 0.01, 0.1, 0.1, 0.1]),
            Device::Cpu,
        )
        .unwrap()
    }

    /// Gives the CDiT non-zero output (the zero-init model predicts 0 noise for everything).
    fn perturb(m: &WorldModel) {
        tch::no_grad(|| {
            for (n, mut t) in m.cdit_vs.variables() {
                if n.contains("adaLN") || n.contains("final_layer") {
                    let r = t.randn_like() * 0.02;
                    t.copy_(&r);
                }
            }
        });
    }

    #[test]
    fn encode_predict_decode_shapes_and_determinism() {
        let m = tiny();
        perturb(&m);
        let frames: Vec<u8> = (0..5 * 64 * 64).map(|i| (i % 251) as u8).collect();
        let z = m.encode_frames(&frames, 5).unwrap();
        assert_eq!(z.size(), vec![5, 4, 8, 8]);
        let ctx = Tensor::stack(&[z.narrow(0, 0, 4), z.narrow(0, 1, 4)], 0);
        let acts = [[0.001, 0.0, 0.0, 0.0, 0.0, 0.02], [0.0; 6]];
        let s = Sampler::Ddim { steps: 3, eta: 0.0 };
        let a = m.predict_latent(&ctx, &acts, &[0.1, 0.5], s, 11).unwrap();
        let b = m.predict_latent(&ctx, &acts, &[0.1, 0.5], s, 11).unwrap();
        assert_eq!(a.size(), vec![2, 4, 8, 8]);
        assert!(a.equal(&b), "DDIM with the same seed is deterministic");
        let c = m.predict_latent(&ctx, &acts, &[0.1, 0.5], s, 12).unwrap();
        assert!(!a.equal(&c));
        let imgs = m.decode_frames(&a);
        assert_eq!(imgs.len(), 2);
        assert_eq!(imgs[0].len(), 64 * 64);
        let e = m
            .predict_latent(&ctx.narrow(1, 0, 3), &acts, &[0.1, 0.5], s, 1)
            .unwrap_err();
        assert!(e.to_string().contains("context shape"), "{e}");
        let e = m
            .predict_latent(&ctx, &acts[..1], &[0.1], s, 1)
            .unwrap_err();
        assert!(e.to_string().contains("batch 2"), "{e}");
    }

    #[test]
    fn checkpoint_round_trip_is_bit_exact() {
        let m = tiny();
        perturb(&m);
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("wm");
        m.save(&p).unwrap();
        let l = WorldModel::load(&p, Device::Cpu).unwrap();
        assert_eq!(l.config, m.config);
        for (n, t) in m.cdit_vs.variables() {
            assert!(t.equal(&l.cdit_vs.variables()[&n]), "{n}");
        }
        for (n, t) in m.vae.vs.variables() {
            assert!(t.equal(&l.vae.vs.variables()[&n]), "{n}");
        }
        let ctx = Tensor::randn([1, 4, 4, 8, 8], (Kind::Float, Device::Cpu));
        let s = Sampler::Ddim { steps: 2, eta: 0.0 };
        let a = m.predict_latent(&ctx, &[[0.0; 6]], &[0.2], s, 3).unwrap();
        let b = l.predict_latent(&ctx, &[[0.0; 6]], &[0.2], s, 3).unwrap();
        assert!(a.equal(&b));
    }

    /// A file written the way PyTorch's `safetensors.torch.save_file` writes it (f32 little
    /// endian, row-major, documented names) loads; a wrong shape and a missing name are named.
    #[test]
    fn pytorch_style_safetensors_load() {
        use safetensors::tensor::{Dtype, TensorView};
        let m = tiny();
        perturb(&m);
        let named = checkpoint::named_variables(&[("vae.", &m.vae.vs), ("cdit.", &m.cdit_vs)]);
        let bytes: Vec<(String, Vec<usize>, Vec<u8>)> = named
            .iter()
            .map(|(n, t)| {
                let v: Vec<f32> = Vec::<f32>::try_from(t.flatten(0, -1)).unwrap();
                let b: Vec<u8> = v.iter().flat_map(|x| x.to_le_bytes()).collect();
                (n.clone(), t.size().iter().map(|&d| d as usize).collect(), b)
            })
            .collect();
        let write = |path: &Path, skip: Option<&str>, reshape: Option<&str>| {
            let views: Vec<(String, TensorView)> = bytes
                .iter()
                .filter(|(n, _, _)| Some(n.as_str()) != skip)
                .map(|(n, s, b)| {
                    let shape = if Some(n.as_str()) == reshape {
                        vec![s.iter().product::<usize>()]
                    } else {
                        s.clone()
                    };
                    (n.clone(), TensorView::new(Dtype::F32, shape, b).unwrap())
                })
                .collect();
            safetensors::serialize_to_file(views, &None, path).unwrap();
        };
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("torch");
        m.save(&p).unwrap(); // for the TOML
        let (w, _) = checkpoint::checkpoint_paths(&p);
        write(&w, None, None);
        let l = WorldModel::load(&p, Device::Cpu).unwrap();
        for (n, t) in m.cdit_vs.variables() {
            assert!(t.equal(&l.cdit_vs.variables()[&n]), "{n}");
        }
        write(
            &w,
            Some("cdit.blocks.1.cttn.bias_k"),
            Some("cdit.pos_embed"),
        );
        let e = WorldModel::load(&p, Device::Cpu).unwrap_err().to_string();
        assert!(e.contains("missing 1 [cdit.blocks.1.cttn.bias_k]"), "{e}");
        assert!(
            e.contains("cdit.pos_embed: model [5, 16, 128], file [10240]"),
            "{e}"
        );
    }
}
