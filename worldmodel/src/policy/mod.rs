//! Goal-conditioned action predictor (paper section II-C): a temporal transformer over the latent
//! context and previous actions, conditioned on a goal bank, with axis / bin / stop / value heads;
//! stage-1 supervised training, stage-2 actor-critic on a frozen world model, the Table II metrics,
//! checkpoints, and the [`LearnedPolicy`] that plugs into the closed loop.
//!
//! Data flow: the integrator encodes frames with the frozen VAE into latents `[N, 4, h, w]` and
//! builds [`PolicyTrajectory`]s (latents + per-step relative motions + goal arrivals); a
//! [`PolicyDataset`] cuts them into labelled windows; [`GoalBank::from_trajectories`] takes the
//! latents at goal arrivals. Nothing here reads images or the dataset format directly, so the
//! policy trains on whatever produced the latents.

pub mod checkpoint;
pub mod config;
pub mod dataset;
pub mod eval;
pub mod goal_bank;
pub mod labels;
pub mod learned;
pub mod net;
pub mod train;

pub use checkpoint::PolicyModel;
pub use config::{NetConfig, PolicyConfig, Stage1Config, Stage2Config};
pub use dataset::{PolicyBatch, PolicyDataset, PolicyTrajectory};
pub use eval::{evaluate, PolicyMetrics};
pub use goal_bank::{GoalBank, TauCalibration};
pub use labels::{goal_schedule, StepLabel};
pub use learned::{ActionSource, LatentEncoder, LearnedPolicy, LearnedPolicyOptions};
pub use net::{PolicyNet, PolicyOutput};
pub use train::{
    train_stage1, train_stage2, LatentSimulator, Stage1Progress, Stage1Report, Stage2Progress,
    Stage2Report,
};

/// Number of motion axes (x, y, z, rx, ry, rz).
pub const AXES: usize = 6;
/// Number of motion bins per axis.
pub const BINS: usize = 5;

/// Why a policy operation failed.
#[derive(Debug, thiserror::Error)]
pub enum PolicyError {
    #[error("policy config `{field}` = {value}: {expected}")]
    Config {
        field: &'static str,
        value: String,
        expected: &'static str,
    },
    #[error("policy data: {0}")]
    Data(String),
    #[error("{path}: {detail}")]
    Io { path: String, detail: String },
    #[error("{path}: cannot parse: {detail}")]
    Parse { path: String, detail: String },
    #[error("policy checkpoint {path}: {detail}")]
    Checkpoint { path: String, detail: String },
    #[error(transparent)]
    Files(#[from] crate::checkpoint::CheckpointError),
    #[error("torch: {0}")]
    Torch(#[from] tch::TchError),
}

impl PolicyError {
    pub(crate) fn config(
        field: &'static str,
        value: impl ToString,
        expected: &'static str,
    ) -> Self {
        PolicyError::Config {
            field,
            value: value.to_string(),
            expected,
        }
    }
}

#[cfg(test)]
pub(crate) mod testutil;

#[cfg(test)]
mod recipe;
