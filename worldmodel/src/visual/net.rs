//! The visual policy network: a small CNN over the frame and its motion difference, fused with
//! the motion cue and the goal, into the paper's axis (6), bin (6 x 5) and stop heads, plus an
//! auxiliary regression of the goal's signed error terms (it makes the trunk encode where the
//! goal is, not only which button the expert pressed).

use serde::{Deserialize, Serialize};
use tch::nn::{self, ModuleT};
use tch::Tensor;

use crate::seeded::{SeededDropout, SeededInit};

use super::features::{IMAGE_CHANNELS, IMAGE_PX, VECTOR_DIM};

/// Auxiliary targets: the active goal's first four error terms over their tolerances.
pub const AUX_DIM: usize = 4;

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct VisualNetConfig {
    /// Channels of the four stride-2 convolutions (64 -> 32 -> 16 -> 8 -> 4 px).
    pub channels: [i64; 4],
    /// Width of the fused hidden layer.
    pub hidden: i64,
    /// Dropout before the heads while training.
    pub dropout: f64,
}

impl Default for VisualNetConfig {
    fn default() -> Self {
        VisualNetConfig {
            channels: [16, 32, 64, 96],
            hidden: 256,
            dropout: 0.1,
        }
    }
}

impl VisualNetConfig {
    /// A very small network for tests.
    pub fn tiny() -> Self {
        VisualNetConfig {
            channels: [4, 8, 8, 8],
            hidden: 32,
            dropout: 0.0,
        }
    }

    pub fn validate(&self) -> Result<(), String> {
        if self.channels.iter().any(|c| *c < 1 || *c > 1024) {
            return Err(format!(
                "net.channels = {:?}: expected 1..=1024 each",
                self.channels
            ));
        }
        if self.hidden < 1 || self.hidden > 8192 {
            return Err(format!("net.hidden = {}: expected 1..=8192", self.hidden));
        }
        if !(0.0..1.0).contains(&self.dropout) {
            return Err(format!("net.dropout = {}: expected [0, 1)", self.dropout));
        }
        Ok(())
    }
}

/// What the network says about a batch.
#[derive(Debug)]
pub struct VisualOutput {
    /// `[B, 6]`.
    pub axis_logits: Tensor,
    /// `[B, 6, 5]`.
    pub bin_logits: Tensor,
    /// `[B]`.
    pub stop_logits: Tensor,
    /// `[B, AUX_DIM]`.
    pub aux: Tensor,
}

#[derive(Debug)]
pub struct VisualNet {
    convs: Vec<nn::Conv2D>,
    fuse: nn::Linear,
    axis: nn::Linear,
    bin: nn::Linear,
    stop: nn::Linear,
    aux: nn::Linear,
    dropout: f64,
    /// Dropout masks from a ChaCha8 stream, not libtorch's process-global generator.
    masks: SeededDropout,
}

impl VisualNet {
    /// A network whose weights are a function of `seed` alone (`crate::seeded`: libtorch's
    /// global generator would give other weights whenever another thread draws meanwhile).
    pub fn new(p: &nn::Path, cfg: &VisualNetConfig, seed: u64) -> Self {
        let init = SeededInit::new(seed);
        let mut convs = Vec::new();
        let mut c_in = IMAGE_CHANNELS as i64;
        for (i, &c) in cfg.channels.iter().enumerate() {
            let conv = init.conv2d(
                &(p / format!("conv{i}")),
                c_in,
                c,
                4,
                nn::ConvConfig {
                    stride: 2,
                    padding: 1,
                    ..Default::default()
                },
            );
            convs.push(conv);
            c_in = c;
        }
        let side = (IMAGE_PX / 16) as i64;
        let flat = c_in * side * side + VECTOR_DIM as i64;
        let h = cfg.hidden;
        VisualNet {
            convs,
            fuse: init.linear(&(p / "fuse"), flat, h),
            axis: init.linear(&(p / "axis"), h, 6),
            bin: init.linear(&(p / "bin"), h, 30),
            stop: init.linear(&(p / "stop"), h, 1),
            aux: init.linear(&(p / "aux"), h, AUX_DIM as i64),
            dropout: cfg.dropout,
            masks: SeededDropout::new(controllers::seed::stream_seed(seed, "dropout")),
        }
    }

    /// Restarts the dropout masks from `seed` (at the start of a training run).
    pub fn seed_dropout(&self, seed: u64) {
        self.masks.reseed(seed);
    }

    /// `image`: `[B, IMAGE_CHANNELS, IMAGE_PX, IMAGE_PX]`, `vector`: `[B, VECTOR_DIM]`.
    pub fn forward_t(&self, image: &Tensor, vector: &Tensor, train: bool) -> VisualOutput {
        let mut x = image.shallow_clone();
        for conv in &self.convs {
            x = conv.forward_t(&x, train).relu();
        }
        let x = Tensor::cat(&[x.flatten(1, -1), vector.shallow_clone()], 1);
        let h = self.fuse.forward_t(&x, train).relu();
        let h = self.masks.apply(&h, self.dropout, train);
        let b = h.size()[0];
        VisualOutput {
            axis_logits: self.axis.forward_t(&h, train),
            bin_logits: self.bin.forward_t(&h, train).view([b, 6, 5]),
            stop_logits: self.stop.forward_t(&h, train).squeeze_dim(1),
            aux: self.aux.forward_t(&h, train),
        }
    }
}

/// Log-probabilities of every `(axis, bin)` pair, `[B, 30]` (row-major axis x bin):
/// log p(axis) + log p(bin | axis).
pub fn joint_log_probs(out: &VisualOutput) -> Tensor {
    let la = out
        .axis_logits
        .log_softmax(-1, tch::Kind::Float)
        .unsqueeze(2);
    let lb = out.bin_logits.log_softmax(-1, tch::Kind::Float);
    (la + lb).flatten(1, 2)
}
