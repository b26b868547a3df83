//! Policy configuration (paper section II-C): network sizes, the stage-1 supervised objective and
//! the stage-2 world-model actor-critic. Every coefficient of the paper is a field here with the
//! paper's name in its doc comment; the defaults are the paper's where it gives a value, and say
//! so where it does not.

use std::path::Path;

use serde::{Deserialize, Serialize};

use super::PolicyError;

/// The whole policy configuration, stored next to every checkpoint.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PolicyConfig {
    pub net: NetConfig,
    pub stage1: Stage1Config,
    pub stage2: Stage2Config,
}

/// Sizes of [`super::PolicyNet`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NetConfig {
    /// c: number of context frames (and previous relative actions). Paper: 4.
    pub context_frames: usize,
    /// H: prediction horizon (steps). The paper does not give it.
    pub horizon: usize,
    /// Latent channels of the frozen VAE (4).
    pub latent_channels: usize,
    /// Latent side h = w (image side / 8).
    pub latent_px: usize,
    /// Channels of the per-frame convolutional latent encoder.
    pub conv_channels: usize,
    /// Token width of the temporal transformer.
    pub d_model: usize,
    /// Transformer blocks.
    pub depth: usize,
    /// Attention heads (must divide `d_model`).
    pub heads: usize,
    /// Hidden width of the transformer MLP as a multiple of `d_model`.
    pub mlp_ratio: usize,
    /// Dropout in the transformer (training only).
    pub dropout: f64,
    /// J: latent samples per goal in the goal bank.
    pub goal_samples: usize,
    /// Goal conditioning on (the paper's method) or off (the paper's "no goal plane" ablation:
    /// no goal encoder, the step feature sees only the context).
    pub goal_conditioning: bool,
    /// Feed the previous relative actions as tokens (the paper's inputs). Off, the policy sees
    /// only frames and goals: cloned from demonstrations whose actions persist from step to
    /// step, a policy that sees its own previous actions learns to repeat them (offline that is
    /// accurate, in the closed loop it locks onto one axis until a limit).
    #[serde(default = "default_true")]
    pub action_history: bool,
}

fn default_true() -> bool {
    true
}

/// Stage 1: supervised imitation, L_sup = l_axis CE_axis + l_bin CE_bin + l_stop CE_stop.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Stage1Config {
    /// lambda_axis.
    pub l_axis: f64,
    /// lambda_bin.
    pub l_bin: f64,
    /// lambda_stop.
    pub l_stop: f64,
    /// Weight of positive stop labels in the binary cross entropy (stops are rare: one frame per
    /// goal). Not in the paper; 1.0 is the plain cross entropy.
    pub stop_pos_weight: f64,
    /// AdamW learning rate. Paper: 1e-5.
    pub lr: f64,
    /// Effective batch size. Paper: 48.
    pub batch_size: usize,
    /// Samples per forward pass; gradients are accumulated over `batch_size / micro_batch` passes.
    pub micro_batch: usize,
    /// AdamW weight decay. Paper: 1e-4.
    pub weight_decay: f64,
    /// Epochs over the training windows. Paper: 50.
    pub epochs: usize,
    /// Gradient-norm clip (0 = none). Not in the paper.
    pub grad_clip_norm: f64,
    /// Frames between policy steps in the recordings (1 when the dataset runs at the policy rate).
    pub stride_frames: usize,
    /// Seed for parameter initialisation and batch order.
    pub seed: u64,
}

/// Stage 2: actor-critic with the frozen world model,
/// R = alpha (d_t - d_{t+1}) - beta d_{t+1} + R_stop - lambda_a |a|_1 - lambda_s |a - a_prev|_1.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Stage2Config {
    /// alpha: weight of the progress d_t - d_{t+1} toward the active goal.
    pub alpha: f64,
    /// beta: weight of the proximity penalty d_{t+1}.
    pub beta: f64,
    /// r_succ: reward for stopping with d_t < tau_k.
    pub r_succ: f64,
    /// r_prem: penalty for stopping with d_t >= tau_k.
    pub r_prem: f64,
    /// lambda_a: penalty on |a|_1, with `a` normalised by the calibration scales (a_d / s_d) so
    /// that metres and radians weigh alike.
    pub lambda_a: f64,
    /// lambda_s: penalty on |a - a_prev|_1 (normalised like `lambda_a`).
    pub lambda_s: f64,
    /// gamma: discount in the advantage R + gamma V(x_{t+1}) - V(x_t).
    pub gamma: f64,
    /// Whether a premature stop ends the rollout (as it ends a trial in the closed loop). The
    /// paper only penalises it; ending the rollout makes an early stop a way out of the
    /// per-step -beta d penalty, so the default keeps the rollout going (probe held, same goal).
    pub premature_stop_ends_rollout: bool,
    /// tau_k per goal of the bank; empty = use the thresholds calibrated into the goal bank.
    pub tau_k: Vec<f64>,
    /// AdamW learning rate. Paper: 3e-6.
    pub lr: f64,
    /// Effective batch (parallel rollouts). Paper: 24.
    pub batch_size: usize,
    /// AdamW weight decay. Paper: 1e-4.
    pub weight_decay: f64,
    /// Epochs; one epoch runs ceil(start windows / batch) rollouts. Paper: 50.
    pub epochs: usize,
    /// Steps per rollout before its environments restart from data windows.
    pub rollout_steps: usize,
    /// Time offset dt of one simulated step, seconds (one policy step).
    pub dt_s: f64,
    /// Weight of the value regression loss against the policy-gradient loss.
    pub value_coef: f64,
    /// Entropy bonus on the axis/bin/stop distributions (not in the paper; 0 = off).
    pub entropy_coef: f64,
    /// Gradient-norm clip (0 = none, the default: the paper does not clip, and a tight clip lets
    /// the value regression crowd out the policy gradient in the shared trunk).
    pub grad_clip_norm: f64,
    /// Seed for action sampling and start windows.
    pub seed: u64,
}

impl PolicyConfig {
    /// The paper's settings (Section II-C): c = 4, lr 1e-5 / batch 48 / 50 epochs in stage 1,
    /// lr 3e-6 / batch 24 / 50 epochs in stage 2, AdamW with weight decay 1e-4, for 256 px images
    /// (32 x 32 latents). Widths, horizon and the reward coefficients are not given by the paper.
    pub fn paper() -> Self {
        PolicyConfig {
            net: NetConfig {
                context_frames: 4,
                horizon: 8,
                latent_channels: 4,
                latent_px: 32,
                conv_channels: 64,
                d_model: 256,
                depth: 4,
                heads: 8,
                mlp_ratio: 4,
                dropout: 0.1,
                goal_samples: 8,
                goal_conditioning: true,
                action_history: true,
            },
            stage1: Stage1Config {
                l_axis: 1.0,
                l_bin: 1.0,
                l_stop: 1.0,
                stop_pos_weight: 10.0,
                lr: 1e-5,
                batch_size: 48,
                micro_batch: 48,
                weight_decay: 1e-4,
                epochs: 50,
                grad_clip_norm: 1.0,
                stride_frames: 1,
                seed: 0,
            },
            stage2: Stage2Config {
                alpha: 100.0,
                beta: 10.0,
                r_succ: 1.0,
                r_prem: 1.0,
                lambda_a: 0.01,
                lambda_s: 0.01,
                gamma: 0.95,
                premature_stop_ends_rollout: false,
                tau_k: Vec::new(),
                lr: 3e-6,
                batch_size: 24,
                weight_decay: 1e-4,
                epochs: 50,
                rollout_steps: 16,
                dt_s: 1.0 / 30.0,
                value_coef: 0.5,
                entropy_coef: 0.0,
                grad_clip_norm: 0.0,
                seed: 0,
            },
        }
    }

    /// A CPU-sized configuration for 64 px images (8 x 8 latents) and tests: small widths, larger
    /// learning rates and few epochs so that minutes of CPU show learning.
    pub fn tiny() -> Self {
        let mut c = Self::paper();
        c.net = NetConfig {
            context_frames: 4,
            horizon: 4,
            latent_channels: 4,
            latent_px: 8,
            conv_channels: 16,
            d_model: 32,
            depth: 2,
            heads: 2,
            mlp_ratio: 2,
            dropout: 0.0,
            goal_samples: 4,
            goal_conditioning: true,
            action_history: true,
        };
        c.stage1.lr = 1e-3;
        c.stage1.batch_size = 16;
        c.stage1.micro_batch = 16;
        c.stage1.epochs = 5;
        c.stage2.lr = 3e-4;
        c.stage2.batch_size = 8;
        c.stage2.epochs = 3;
        c.stage2.rollout_steps = 8;
        c
    }

    /// Reads and validates a TOML file.
    pub fn load(path: &Path) -> Result<Self, PolicyError> {
        let text = std::fs::read_to_string(path).map_err(|e| PolicyError::Io {
            path: path.display().to_string(),
            detail: e.to_string(),
        })?;
        let c: PolicyConfig = toml::from_str(&text).map_err(|e| PolicyError::Parse {
            path: path.display().to_string(),
            detail: e.to_string(),
        })?;
        c.validate()?;
        Ok(c)
    }

    /// Writes the configuration as TOML.
    pub fn save(&self, path: &Path) -> Result<(), PolicyError> {
        let text = toml::to_string_pretty(self).map_err(|e| PolicyError::Parse {
            path: path.display().to_string(),
            detail: e.to_string(),
        })?;
        std::fs::write(path, text).map_err(|e| PolicyError::Io {
            path: path.display().to_string(),
            detail: e.to_string(),
        })
    }

    /// Checks every field against its allowed range.
    pub fn validate(&self) -> Result<(), PolicyError> {
        let n = &self.net;
        let pos = |field: &'static str, v: usize| {
            if v == 0 {
                Err(PolicyError::config(field, v, "expected >= 1"))
            } else {
                Ok(())
            }
        };
        pos("net.context_frames", n.context_frames)?;
        pos("net.horizon", n.horizon)?;
        pos("net.latent_channels", n.latent_channels)?;
        pos("net.latent_px", n.latent_px)?;
        pos("net.conv_channels", n.conv_channels)?;
        pos("net.d_model", n.d_model)?;
        pos("net.heads", n.heads)?;
        pos("net.mlp_ratio", n.mlp_ratio)?;
        pos("net.goal_samples", n.goal_samples)?;
        if n.d_model % n.heads != 0 {
            return Err(PolicyError::config(
                "net.heads",
                n.heads,
                "expected a divisor of net.d_model",
            ));
        }
        if !(0.0..1.0).contains(&n.dropout) {
            return Err(PolicyError::config(
                "net.dropout",
                n.dropout,
                "expected 0 <= p < 1",
            ));
        }
        let s1 = &self.stage1;
        let nonneg = |field: &'static str, v: f64| {
            if v.is_finite() && v >= 0.0 {
                Ok(())
            } else {
                Err(PolicyError::config(
                    field,
                    v,
                    "expected a finite value >= 0",
                ))
            }
        };
        let positive = |field: &'static str, v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(PolicyError::config(field, v, "expected a finite value > 0"))
            }
        };
        nonneg("stage1.l_axis", s1.l_axis)?;
        nonneg("stage1.l_bin", s1.l_bin)?;
        nonneg("stage1.l_stop", s1.l_stop)?;
        positive("stage1.stop_pos_weight", s1.stop_pos_weight)?;
        positive("stage1.lr", s1.lr)?;
        nonneg("stage1.weight_decay", s1.weight_decay)?;
        nonneg("stage1.grad_clip_norm", s1.grad_clip_norm)?;
        pos("stage1.batch_size", s1.batch_size)?;
        pos("stage1.micro_batch", s1.micro_batch)?;
        pos("stage1.stride_frames", s1.stride_frames)?;
        if s1.micro_batch > s1.batch_size {
            return Err(PolicyError::config(
                "stage1.micro_batch",
                s1.micro_batch,
                "expected <= stage1.batch_size",
            ));
        }
        let s2 = &self.stage2;
        nonneg("stage2.alpha", s2.alpha)?;
        nonneg("stage2.beta", s2.beta)?;
        nonneg("stage2.r_succ", s2.r_succ)?;
        nonneg("stage2.r_prem", s2.r_prem)?;
        nonneg("stage2.lambda_a", s2.lambda_a)?;
        nonneg("stage2.lambda_s", s2.lambda_s)?;
        if !(s2.gamma.is_finite() && (0.0..=1.0).contains(&s2.gamma)) {
            return Err(PolicyError::config(
                "stage2.gamma",
                s2.gamma,
                "expected 0 <= gamma <= 1",
            ));
        }
        for (k, t) in s2.tau_k.iter().enumerate() {
            if !(t.is_finite() && *t > 0.0) {
                return Err(PolicyError::config(
                    "stage2.tau_k",
                    format!("[{k}] = {t}"),
                    "expected finite thresholds > 0",
                ));
            }
        }
        positive("stage2.lr", s2.lr)?;
        pos("stage2.batch_size", s2.batch_size)?;
        nonneg("stage2.weight_decay", s2.weight_decay)?;
        pos("stage2.rollout_steps", s2.rollout_steps)?;
        positive("stage2.dt_s", s2.dt_s)?;
        nonneg("stage2.value_coef", s2.value_coef)?;
        nonneg("stage2.entropy_coef", s2.entropy_coef)?;
        nonneg("stage2.grad_clip_norm", s2.grad_clip_norm)?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn toml_round_trip_and_paper_values() {
        let c = PolicyConfig::paper();
        c.validate().unwrap();
        assert_eq!(c.net.context_frames, 4);
        assert_eq!(c.stage1.lr, 1e-5);
        assert_eq!(c.stage1.batch_size, 48);
        assert_eq!(c.stage1.weight_decay, 1e-4);
        assert_eq!(c.stage1.epochs, 50);
        assert_eq!(c.stage2.lr, 3e-6);
        assert_eq!(c.stage2.batch_size, 24);
        let text = toml::to_string_pretty(&PolicyConfig::tiny()).unwrap();
        let back: PolicyConfig = toml::from_str(&text).unwrap();
        assert_eq!(back, PolicyConfig::tiny());
    }

    #[test]
    fn bad_values_name_the_field() {
        let mut c = PolicyConfig::tiny();
        c.net.heads = 3;
        let e = c.validate().unwrap_err().to_string();
        assert!(e.contains("net.heads"), "{e}");
        let mut c = PolicyConfig::tiny();
        c.stage2.gamma = 1.5;
        let e = c.validate().unwrap_err().to_string();
        assert!(e.contains("stage2.gamma"), "{e}");
        let e = toml::from_str::<PolicyConfig>("[net]\nfoo = 1").unwrap_err();
        assert!(e.to_string().contains("foo") || e.to_string().contains("missing"));
    }
}
