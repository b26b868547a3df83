//! The learned parts of a trial: the world model as the imager and the learned policy, loaded
//! once per campaign and handed to each trial.
//!
//! libtorch runs one intra-op thread per trial thread here: campaigns already run one trial per
//! core, and libtorch's own pool on top would oversubscribe the cores.

use std::path::{Path, PathBuf};

use anyhow::{anyhow, Context, Result};
use controllers::primitives::ActionCalibration;
use controllers::{Frame, Imager, Policy, PortError};
use nalgebra::Isometry3;
use sim::SharedTwin;
use tch::{Device, Tensor};
use worldmodel::diffusion::Sampler;
use worldmodel::imager::{
    resize_frame, ImagerConfig, ProbePoseSource, ServerConfig, WorldModelImager, WorldModelServer,
};
use worldmodel::policy::{
    LatentEncoder, LearnedPolicy, LearnedPolicyOptions, PolicyError, PolicyModel,
};
use worldmodel::torchscript::{TorchScriptOptions, TorchScriptPolicy};
use worldmodel::visual::{VisualModel, VisualPolicy, VisualPolicyOptions};
use worldmodel::world_model::WorldModel;

use crate::scenario::{ImagerSpec, PolicySpec, Scenario};

/// What every trial of a campaign shares of the learned models.
#[derive(Default)]
pub struct LearnedAssets {
    /// The world model behind the imager (`imager = { kind = "world_model" }`).
    pub world_model: Option<WorldModelImaging>,
    /// The learned policy's files (`[policy] kind = "learned"`), loaded once per trial.
    pub policy: Option<LearnedPolicyFiles>,
    /// The visual policy's checkpoint (`kind = "visual"`, or a baseline with a learned part).
    pub visual: Option<PathBuf>,
    /// A TorchScript policy's module and how to call it (`kind = "torchscript"`).
    pub torchscript: Option<(PathBuf, TorchScriptOptions)>,
}

pub struct LearnedPolicyFiles {
    pub checkpoint: PathBuf,
    pub world_model: PathBuf,
    pub stop_threshold: f64,
    pub sample: bool,
}

pub struct WorldModelImaging {
    pub server: WorldModelServer,
    pub frame_interval_s: f64,
}

impl LearnedAssets {
    pub fn load(scenario: &Scenario) -> Result<Self> {
        let mut assets = LearnedAssets::default();
        if let ImagerSpec::WorldModel {
            checkpoint,
            frame_rate_hz,
            ddim_steps,
            workers,
        } = &scenario.imager
        {
            if !(frame_rate_hz.is_finite() && *frame_rate_hz > 0.0) {
                anyhow::bail!("imager.frame_rate_hz = {frame_rate_hz}: expected > 0");
            }
            if *ddim_steps == 0 {
                anyhow::bail!("imager.ddim_steps = 0: expected at least 1");
            }
            let path = scenario.resolve(checkpoint);
            tch::set_num_threads(1);
            crate::validate::validate_threads("imager.workers", *workers)?;
            let workers = match *workers {
                0 => std::thread::available_parallelism().map_or(1, |n| n.get()),
                n => n,
            };
            let models = (0..workers)
                .map(|_| load_world_model(&path))
                .collect::<Result<Vec<_>>>()?;
            let server = WorldModelServer::start(
                models,
                ServerConfig {
                    sampler: Sampler::Ddim {
                        steps: *ddim_steps,
                        eta: 0.0,
                    },
                },
            )
            .map_err(|e| anyhow!("{e}"))?;
            assets.world_model = Some(WorldModelImaging {
                server,
                frame_interval_s: 1.0 / frame_rate_hz,
            });
        }
        if let PolicySpec::Learned {
            checkpoint,
            world_model,
            stop_threshold,
            sample,
        } = &scenario.policy
        {
            tch::set_num_threads(1);
            let files = LearnedPolicyFiles {
                checkpoint: scenario.resolve(checkpoint),
                world_model: scenario.resolve(world_model),
                stop_threshold: *stop_threshold,
                sample: *sample,
            };
            // Load once here so a bad file fails the campaign before any trial starts.
            PolicyModel::load(&files.checkpoint, Device::Cpu).with_context(|| {
                format!("policy.checkpoint: loading {}", files.checkpoint.display())
            })?;
            load_world_model(&files.world_model)
                .with_context(|| "policy.world_model".to_string())?;
            assets.policy = Some(files);
        }
        let visual = match &scenario.policy {
            PolicySpec::Visual { checkpoint, .. } => Some(checkpoint),
            PolicySpec::Baseline {
                checkpoint: Some(c),
                ..
            } => Some(c),
            _ => None,
        };
        if let Some(checkpoint) = visual {
            tch::set_num_threads(1);
            let path = scenario.resolve(checkpoint);
            // Load once here so a bad file fails the campaign before any trial starts.
            let model = VisualModel::load(&path, Device::Cpu)
                .with_context(|| format!("policy.checkpoint: loading {}", path.display()))?;
            let task = scenario.task.phantom_task();
            if model.task != task.name() || model.goal_count != task.goal_count() {
                anyhow::bail!(
                    "policy.checkpoint {}: trained for {} ({} goals), the scenario is {}",
                    path.display(),
                    model.task,
                    model.goal_count,
                    task.name()
                );
            }
            assets.visual = Some(path);
        }
        if let PolicySpec::Torchscript {
            file,
            context_frames,
            image_px,
            stop_threshold,
        } = &scenario.policy
        {
            tch::set_num_threads(1);
            let path = scenario.resolve(file);
            let options = TorchScriptOptions {
                context_frames: *context_frames,
                image_px: *image_px,
                stop_threshold: *stop_threshold,
            };
            // Load and call it once here: a module off the interface fails before any trial.
            TorchScriptPolicy::load(&path, options).context("policy.file")?;
            assets.torchscript = Some((path, options));
        }
        Ok(assets)
    }

    /// A fresh TorchScript policy for one trial (its own module: trials run on their own
    /// threads).
    pub fn torchscript_policy(&self) -> Result<Box<dyn Policy>> {
        let Some((path, options)) = &self.torchscript else {
            anyhow::bail!("policy kind = \"torchscript\" but no module was loaded");
        };
        Ok(Box::new(
            TorchScriptPolicy::load(path, *options).context("policy.file")?,
        ))
    }

    /// A fresh visual policy for one trial (its own copy of the weights), checked against the
    /// calibration the loop commands with.
    pub fn visual_policy(
        &self,
        calibration: &ActionCalibration,
        options: VisualPolicyOptions,
    ) -> Result<VisualPolicy> {
        let Some(path) = &self.visual else {
            anyhow::bail!("the policy needs a visual checkpoint, but none was loaded");
        };
        let model = VisualModel::load(path, Device::Cpu)
            .with_context(|| format!("policy.checkpoint {}", path.display()))?;
        if &model.calibration != calibration {
            anyhow::bail!(
                "policy.checkpoint {}: its labels were scored with another action calibration than the scenario's `calibration` file; the loop must command the motions it learned",
                path.display()
            );
        }
        Ok(VisualPolicy::new(model, options))
    }

    /// A fresh learned policy for one trial (its own copy of the weights: trials run on their
    /// own threads, and a policy holds per-trial state).
    pub fn policy(&self, seed: u64) -> Result<Box<dyn Policy>> {
        let Some(files) = &self.policy else {
            anyhow::bail!("policy kind = \"learned\" but no learned policy was loaded");
        };
        let model = PolicyModel::load(&files.checkpoint, Device::Cpu)
            .with_context(|| format!("policy.checkpoint {}", files.checkpoint.display()))?;
        let wm = load_world_model(&files.world_model)?;
        let encoder = VaeEncoder(wm);
        let options = LearnedPolicyOptions {
            stop_threshold: files.stop_threshold,
            sample_seed: files.sample.then_some(seed),
            ..LearnedPolicyOptions::default()
        };
        Ok(Box::new(LearnedPolicy::new(
            model,
            Box::new(encoder),
            options,
        )))
    }
}

fn load_world_model(path: &Path) -> Result<WorldModel> {
    WorldModel::load(path, worldmodel::default_device())
        .with_context(|| format!("imager.checkpoint: loading world model {}", path.display()))
}

/// The world model's frozen VAE as the learned policy's frame encoder (frames resized to the
/// model's size the way the training frames were).
struct VaeEncoder(WorldModel);

impl LatentEncoder for VaeEncoder {
    fn encode(&self, pixels: &[u8], width: usize, height: usize) -> Result<Tensor, PolicyError> {
        let frame = Frame {
            time_s: 0.0,
            width,
            height,
            pixels: pixels.to_vec(),
        };
        let small = resize_frame(&frame, self.0.image_px());
        let z = self
            .0
            .encode_frames(&small, 1)
            .map_err(|e| PolicyError::Data(format!("learned policy encoder: {e}")))?;
        Ok(z.get(0))
    }
}

/// The twin's true probe pose, as the world model's motion input.
pub struct TwinProbePose(pub SharedTwin);

impl ProbePoseSource for TwinProbePose {
    fn probe_pose(&mut self) -> Result<(f64, Isometry3<f64>), PortError> {
        let t = self.0.borrow();
        Ok((t.time_s(), t.true_probe_pose()))
    }
}

/// Any imager behind one type (the fault decorators take a concrete one).
pub struct AnyImager(pub Box<dyn Imager>);

impl Imager for AnyImager {
    fn capture(&mut self) -> Result<Frame, PortError> {
        self.0.capture()
    }
}

/// The trial's imager: the B-mode renderer, or the world model bootstrapped from it.
pub fn trial_imager(
    assets: &LearnedAssets,
    twin: &SharedTwin,
    bmode: sim::BModeImager,
    seed: u64,
) -> Result<AnyImager> {
    let Some(wm) = &assets.world_model else {
        return Ok(AnyImager(Box::new(bmode)));
    };
    let imager = WorldModelImager::new(
        wm.server.client(),
        Box::new(TwinProbePose(twin.clone())),
        Box::new(bmode),
        ImagerConfig {
            frame_interval_s: wm.frame_interval_s,
            seed,
        },
    )
    .map_err(|e| anyhow!("{e}"))?;
    Ok(AnyImager(Box::new(imager)))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_unbounded_worker_count_is_refused_before_any_model_loads() {
        // The checkpoint does not exist: the bound must be checked before it is read.
        let s = Scenario::parse(
            "name = \"t\"\ntask = \"carotid\"\nseed = 1\nimager = { kind = \"world_model\", \
             checkpoint = \"/nonexistent/wm\", workers = 1000000 }\n",
        )
        .expect("scenario");
        let e = format!("{:#}", LearnedAssets::load(&s).err().expect("refused"));
        assert!(e.contains("imager.workers = 1000000: expected 0"), "{e}");
    }
}
