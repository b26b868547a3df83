//! The visual policy: a small CNN on raw B-mode pixels that guides the probe with the paper's
//! axis / bin / stop outputs, trained on decisions labelled by a greedy-descent expert
//! (`controllers::descent`) on the learner's own states (DART, DAgger).
//!
//! Why it exists next to the paper's latent policy (`crate::policy`): on the twin the paper's
//! design could not beat a random policy (labels dominated by few-degree rotations a 64 px frame
//! cannot show, an 8x8 latent pooled to 2x2 that loses the 3 mm the goal needs, a 133 ms context
//! with no motion in it). This one keeps the pixels, adds a motion cue (frame difference over
//! 0.5 s, summed measured motion over 1 s) and the goal index, and learns stop from a region
//! around the goal instead of its boundary.
//!
//! - [`features`]: the inputs, built by one `History` online and offline;
//! - [`net`]: the network; [`model`]: it with its configuration and checkpoint;
//! - [`data`]: datasets of labelled decisions and the stop-label bands;
//! - [`train`]: supervised training and offline metrics with their baselines;
//! - [`policy`]: the `Policy` port implementation.

pub mod data;
pub mod features;
pub mod model;
pub mod net;
pub mod policy;
pub mod train;

pub use data::{Step, StopBand, StopLabel, VisualDataset};
pub use features::{FeatureConfig, IMAGE_PX};
pub use model::{VisualConfig, VisualModel};
pub use policy::{step_motion, VisualDecision, VisualPolicy, VisualPolicyOptions};
pub use train::{evaluate, train, OfflineMetrics, TrainConfig, TrainReport};

#[derive(Debug, thiserror::Error)]
pub enum VisualError {
    #[error("visual policy config: {0}")]
    Config(String),
    #[error("visual policy data: {0}")]
    Data(String),
    #[error("visual dataset {path}: {detail}")]
    Dataset { path: String, detail: String },
    #[error("visual policy checkpoint {path}: {detail}")]
    Checkpoint { path: String, detail: String },
    #[error(transparent)]
    Files(#[from] crate::checkpoint::CheckpointError),
    #[error("torch: {0}")]
    Torch(#[from] tch::TchError),
}

#[cfg(test)]
mod tests;
