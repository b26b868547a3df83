//! The trained visual policy as one object ([`VisualModel`]: configuration, the action
//! calibration its labels were made with, weights) and its checkpoint: `<name>.safetensors`
//! (the network under `net.`) and `<name>.toml` (kind, version, task, configuration,
//! calibration, what trained it).

use std::path::Path;

use controllers::primitives::ActionCalibration;
use serde::{Deserialize, Serialize};
use tch::{nn, Device, Tensor};

use super::features::FeatureConfig;
use super::net::{VisualNet, VisualNetConfig, VisualOutput};
use super::VisualError;
use crate::checkpoint::{
    checkpoint_paths, copy_into, kind_version_mismatch, named_variables, read_config, read_tensors,
    write_config, write_tensors,
};

/// Kind tag of visual-policy checkpoints.
pub const KIND: &str = "visual_policy";
/// Layout version of visual-policy checkpoints.
pub const VERSION: u32 = 1;

/// Everything that defines the network and its inputs.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct VisualConfig {
    pub net: VisualNetConfig,
    pub features: FeatureConfig,
    /// Seed of the initial parameters.
    pub seed: u64,
}

impl Default for VisualConfig {
    fn default() -> Self {
        VisualConfig {
            net: VisualNetConfig::default(),
            features: FeatureConfig::default(),
            seed: 2026,
        }
    }
}

impl VisualConfig {
    pub fn validate(&self) -> Result<(), VisualError> {
        self.net.validate().map_err(VisualError::Config)?;
        self.features.validate().map_err(VisualError::Config)
    }
}

pub struct VisualModel {
    pub config: VisualConfig,
    /// The task and goal count it was trained for.
    pub task: String,
    pub goal_count: usize,
    /// The action calibration whose steps its labels were scored with: the loop must command
    /// the same motions.
    pub calibration: ActionCalibration,
    pub vs: nn::VarStore,
    pub net: VisualNet,
    /// What trained it, one line per run.
    pub history: Vec<String>,
}

#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct CheckpointToml {
    kind: String,
    version: u32,
    task: String,
    goal_count: usize,
    history: Vec<String>,
    config: VisualConfig,
    calibration: ActionCalibration,
}

impl VisualModel {
    pub fn new(
        config: VisualConfig,
        task: &str,
        goal_count: usize,
        calibration: ActionCalibration,
        device: Device,
    ) -> Result<Self, VisualError> {
        config.validate()?;
        calibration
            .validate()
            .map_err(|e| VisualError::Config(format!("action calibration: {e}")))?;
        if goal_count == 0 || goal_count > super::features::MAX_GOALS {
            return Err(VisualError::Config(format!(
                "goal_count = {goal_count}: expected 1..={}",
                super::features::MAX_GOALS
            )));
        }
        let vs = nn::VarStore::new(device);
        let net = VisualNet::new(&(vs.root() / "net"), &config.net, config.seed);
        Ok(VisualModel {
            config,
            task: task.to_string(),
            goal_count,
            calibration,
            vs,
            net,
            history: Vec::new(),
        })
    }

    pub fn device(&self) -> Device {
        self.vs.device()
    }

    pub fn forward(&self, image: &Tensor, vector: &Tensor, train: bool) -> VisualOutput {
        self.net.forward_t(image, vector, train)
    }

    /// Number of parameters.
    pub fn parameters(&self) -> i64 {
        self.vs
            .trainable_variables()
            .iter()
            .map(Tensor::numel)
            .sum::<usize>() as i64
    }

    /// Writes `<path>.safetensors` and `<path>.toml`.
    pub fn save(&self, path: &Path) -> Result<(), VisualError> {
        let (weights, cfg) = checkpoint_paths(path);
        // The store's variables are named `net.<layer>...` already.
        write_tensors(&weights, &named_variables(&[("", &self.vs)]))?;
        write_config(
            &cfg,
            &CheckpointToml {
                kind: KIND.into(),
                version: VERSION,
                task: self.task.clone(),
                goal_count: self.goal_count,
                history: self.history.clone(),
                config: self.config.clone(),
                calibration: self.calibration.clone(),
            },
        )?;
        Ok(())
    }

    /// Reads a checkpoint written by [`VisualModel::save`].
    pub fn load(path: &Path, device: Device) -> Result<Self, VisualError> {
        let (weights, cfg_path) = checkpoint_paths(path);
        let toml: CheckpointToml = read_config(&cfg_path)?;
        let bad = |detail: String| VisualError::Checkpoint {
            path: cfg_path.display().to_string(),
            detail,
        };
        if let Some(detail) = kind_version_mismatch(&toml.kind, toml.version, KIND, VERSION) {
            return Err(bad(detail));
        }
        let mut model = VisualModel::new(
            toml.config,
            &toml.task,
            toml.goal_count,
            toml.calibration,
            device,
        )
        .map_err(|e| bad(e.to_string()))?;
        let tensors = read_tensors(&weights)?;
        copy_into(&[("", &model.vs)], tensors, &weights)?;
        model.history = toml.history;
        Ok(model)
    }
}
