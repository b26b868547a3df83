//! The trained policy as one object ([`PolicyModel`]: configuration, action calibration, goal
//! bank, weights) and its checkpoint: `<name>.safetensors` holds the network under `net.` and the
//! bank's latent samples as `goal_bank.samples`; `<name>.toml` holds the kind, version,
//! configuration, calibration and tau_k. Loading checks every name and shape (via
//! [`crate::checkpoint`]) and says which parameter is wrong.

use std::path::Path;

use controllers::primitives::ActionCalibration;
use serde::{Deserialize, Serialize};
use tch::{nn, Device, Tensor};

use super::config::PolicyConfig;
use super::dataset::PolicyBatch;
use super::goal_bank::GoalBank;
use super::net::{PolicyNet, PolicyOutput};
use super::PolicyError;
use crate::checkpoint::{
    checkpoint_paths, copy_into, kind_version_mismatch, named_variables, read_config, read_tensors,
    write_config, write_tensors,
};

/// Kind tag of policy checkpoints.
pub const KIND: &str = "policy";
/// Layout version of policy checkpoints.
pub const VERSION: u32 = 1;
const BANK_TENSOR: &str = "goal_bank.samples";

/// The policy network with everything needed to run it.
pub struct PolicyModel {
    pub config: PolicyConfig,
    /// The action calibration its labels and inverse map use.
    pub calibration: ActionCalibration,
    pub bank: GoalBank,
    pub vs: nn::VarStore,
    pub net: PolicyNet,
    /// What trained it so far (written to the checkpoint).
    pub history: Vec<String>,
}

#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct CheckpointToml {
    kind: String,
    version: u32,
    goal_count: usize,
    goal_samples: usize,
    tau_k: Vec<f64>,
    history: Vec<String>,
    config: PolicyConfig,
    calibration: ActionCalibration,
}

impl PolicyModel {
    /// A freshly initialised policy (parameters drawn from `config.stage1.seed`).
    pub fn new(
        config: PolicyConfig,
        calibration: ActionCalibration,
        bank: GoalBank,
        device: Device,
    ) -> Result<Self, PolicyError> {
        config.validate()?;
        calibration
            .validate()
            .map_err(|e| PolicyError::Data(format!("action calibration: {e}")))?;
        let s = bank.samples().size();
        let n = &config.net;
        if s[2] != n.latent_channels as i64
            || s[3] != n.latent_px as i64
            || s[4] != n.latent_px as i64
        {
            return Err(PolicyError::Data(format!(
                "goal bank latents are {:?} per sample, the network expects [{}, {}, {}]",
                &s[2..],
                n.latent_channels,
                n.latent_px,
                n.latent_px
            )));
        }
        // Initial weights from the seed alone (not libtorch's process-global generator).
        let vs = nn::VarStore::new(device);
        let net = PolicyNet::new(
            &vs.root(),
            &config.net,
            controllers::seed::stream_seed(config.stage1.seed, "policy_init"),
        );
        Ok(PolicyModel {
            config,
            calibration,
            bank: bank.to_device(device),
            vs,
            net,
            history: Vec::new(),
        })
    }

    pub fn device(&self) -> Device {
        self.vs.device()
    }

    /// The network on a batch (goal features recomputed: gradients reach the goal encoder).
    pub fn forward(&self, batch: &PolicyBatch, train: bool) -> PolicyOutput {
        self.net.forward_t(
            &batch.latents,
            &batch.prev_actions,
            &self.bank,
            &batch.goal_index,
            train,
        )
    }

    /// The network on a policy state: context latents `[B, c, C, h, w]`, normalised previous
    /// actions `[B, c, 6]`, scheduled bank goals `[B, H]`.
    pub fn forward_state(
        &self,
        latents: &Tensor,
        prev_actions: &Tensor,
        goal_index: &Tensor,
        train: bool,
    ) -> PolicyOutput {
        self.net
            .forward_t(latents, prev_actions, &self.bank, goal_index, train)
    }

    /// Writes `<path>.safetensors` and `<path>.toml` (`path` with or without either extension).
    pub fn save(&self, path: &Path) -> Result<(), PolicyError> {
        let (weights, cfg) = checkpoint_paths(path);
        let mut named = named_variables(&[("net.", &self.vs)]);
        named.push((BANK_TENSOR.to_string(), self.bank.samples().shallow_clone()));
        write_tensors(&weights, &named)?;
        write_config(
            &cfg,
            &CheckpointToml {
                kind: KIND.into(),
                version: VERSION,
                goal_count: self.bank.goal_count(),
                goal_samples: self.bank.samples_per_goal(),
                tau_k: self.bank.tau().to_vec(),
                history: self.history.clone(),
                config: self.config.clone(),
                calibration: self.calibration.clone(),
            },
        )?;
        Ok(())
    }

    /// Reads a checkpoint written by [`PolicyModel::save`].
    pub fn load(path: &Path, device: Device) -> Result<Self, PolicyError> {
        let (weights, cfg_path) = checkpoint_paths(path);
        let toml: CheckpointToml = read_config(&cfg_path)?;
        let bad = |detail: String| PolicyError::Checkpoint {
            path: cfg_path.display().to_string(),
            detail,
        };
        if let Some(detail) = kind_version_mismatch(&toml.kind, toml.version, KIND, VERSION) {
            return Err(bad(detail));
        }
        let mut tensors = read_tensors(&weights)?;
        let Some(pos) = tensors.iter().position(|(n, _)| n == BANK_TENSOR) else {
            return Err(PolicyError::Checkpoint {
                path: weights.display().to_string(),
                detail: format!("no tensor `{BANK_TENSOR}` (the goal bank)"),
            });
        };
        let (_, samples) = tensors.swap_remove(pos);
        let want = [toml.goal_count as i64, toml.goal_samples as i64];
        if samples.size().len() != 5 || samples.size()[..2] != want {
            return Err(PolicyError::Checkpoint {
                path: weights.display().to_string(),
                detail: format!(
                    "`{BANK_TENSOR}` has shape {:?}, expected [{}, {}, C, h, w] from the TOML",
                    samples.size(),
                    want[0],
                    want[1]
                ),
            });
        }
        let bank = GoalBank::new(samples, toml.tau_k.clone()).map_err(|e| bad(e.to_string()))?;
        let mut model = PolicyModel::new(toml.config, toml.calibration, bank, device)
            .map_err(|e| bad(e.to_string()))?;
        copy_into(&[("net.", &model.vs)], tensors, &weights)?;
        model.history = toml.history;
        Ok(model)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::policy::testutil::{test_calibration, ToyWorld};

    #[test]
    fn save_load_round_trip_and_mismatch() {
        let world = ToyWorld::new(8, 4);
        let bank = world.bank(4, 1);
        let model =
            PolicyModel::new(PolicyConfig::tiny(), test_calibration(), bank, Device::Cpu).unwrap();
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("pol");
        model.save(&p).unwrap();
        let back = PolicyModel::load(&dir.path().join("pol.toml"), Device::Cpu).unwrap();
        for (n, t) in model.vs.variables() {
            assert!(t.equal(&back.vs.variables()[&n]), "{n}");
        }
        assert!(model.bank.samples().equal(back.bank.samples()));
        assert_eq!(back.bank.tau(), model.bank.tau());
        // A checkpoint of the no-goal ablation does not load as a goal-conditioned network.
        let mut cfg = PolicyConfig::tiny();
        cfg.net.goal_conditioning = false;
        let other =
            PolicyModel::new(cfg, test_calibration(), world.bank(4, 1), Device::Cpu).unwrap();
        let q = dir.path().join("nogoal");
        other.save(&q).unwrap();
        let text = std::fs::read_to_string(dir.path().join("nogoal.toml"))
            .unwrap()
            .replace("goal_conditioning = false", "goal_conditioning = true");
        std::fs::write(dir.path().join("nogoal.toml"), text).unwrap();
        let e = PolicyModel::load(&q, Device::Cpu)
            .err()
            .unwrap()
            .to_string();
        assert!(e.contains("missing") && e.contains("net.goal."), "{e}");
        assert!(e.contains("net.fuse1.weight"), "{e}");
    }
}
