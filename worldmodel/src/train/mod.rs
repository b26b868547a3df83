//! Training loops: the VAE (`vae`) and the world model's CDiT on cached latents (`wm`).
//!
//! Data comes in through small traits ([`vae::ImageBatchSource`], [`wm::WmBatchSource`]) so the
//! loops do not depend on the dataset format; progress goes out through a closure (the CLI draws a
//! progress bar with loss and samples/s). All randomness (batches, diffusion steps, noise) comes
//! from ChaCha8 streams seeded by the config's seed and the step a run starts at, so a run and a
//! resumed run draw the same numbers.

pub mod vae;
pub mod wm;

use crate::checkpoint::CheckpointError;
use crate::world_model::WorldModelError;

/// Why training stopped.
#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    #[error(transparent)]
    Checkpoint(#[from] CheckpointError),
    #[error(transparent)]
    WorldModel(#[from] WorldModelError),
    #[error("training data: {0}")]
    Data(String),
    #[error("training config: {0}")]
    Config(String),
    #[error("loss is not finite at step {step} ({loss})")]
    Diverged { step: u64, loss: f64 },
    #[error("torch: {0}")]
    Torch(#[from] tch::TchError),
}

/// Reported after every optimiser step.
#[derive(Debug, Clone, PartialEq)]
pub struct Progress {
    /// Steps done so far (including resumed ones).
    pub step: u64,
    pub total_steps: u64,
    /// This step's loss.
    pub loss: f64,
    /// Exponential moving average of the loss (smoothing 0.98), for display.
    pub loss_smooth: f64,
    /// Training samples per second over this run.
    pub samples_per_s: f64,
    pub lr: f64,
}

/// Seed of the stream a run starting at `step` uses (SplitMix64 of both).
pub(crate) fn run_seed(seed: u64, step: u64) -> u64 {
    controllers::seed::finalise64(seed ^ step.wrapping_mul(controllers::seed::GOLDEN))
}

/// Linear warm-up to `lr` over `warmup` steps, then constant.
pub(crate) fn lr_at(lr: f64, warmup: u64, step: u64) -> f64 {
    if warmup == 0 {
        lr
    } else {
        lr * ((step + 1) as f64 / warmup as f64).min(1.0)
    }
}
