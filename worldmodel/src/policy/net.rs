//! The actor-critic network (paper section II-C, Fig. predictor a).
//!
//! Each context latent becomes a token through a small convolutional encoder; each previous
//! relative action through a linear map. A class token plus the interleaved frame/action tokens go
//! through a bidirectional temporal transformer whose class output is the context feature. Goal
//! samples go through the same frame encoder, a projection, and a softmax-weighted pooling over
//! the J samples (learned sample weights). For each horizon step the scheduled goal's feature is
//! fused with the context feature (plus a learned step embedding) into the step feature, which
//! feeds the axis (6), bin (6 x 5) and stop (1) heads; the value head reads the context and the
//! current goal.

use tch::nn;
use tch::{Kind, Tensor};

use super::config::NetConfig;
use super::goal_bank::GoalBank;
use super::{AXES, BINS};
use crate::seeded::{SeededDropout, SeededInit};

/// What [`PolicyNet::forward_t`] returns.
#[derive(Debug)]
pub struct PolicyOutput {
    /// `[B, H, 6]`.
    pub axis_logits: Tensor,
    /// `[B, H, 6, 5]`: bin logits per axis; the bin of the chosen (or labelled) axis is used.
    pub bin_logits: Tensor,
    /// `[B, H]` logits of stop.
    pub stop_logits: Tensor,
    /// `[B]` V(x_t) under the goal at step 0.
    pub value: Tensor,
}

#[derive(Debug)]
struct Block {
    ln1: nn::LayerNorm,
    qkv: nn::Linear,
    proj: nn::Linear,
    ln2: nn::LayerNorm,
    fc1: nn::Linear,
    fc2: nn::Linear,
    heads: i64,
    dropout: f64,
}

impl Block {
    fn new(p: &nn::Path, d: i64, heads: i64, mlp: i64, dropout: f64, init: &SeededInit) -> Self {
        Block {
            ln1: nn::layer_norm(p / "ln1", vec![d], Default::default()),
            qkv: init.linear(&(p / "qkv"), d, 3 * d),
            proj: init.linear(&(p / "proj"), d, d),
            ln2: nn::layer_norm(p / "ln2", vec![d], Default::default()),
            fc1: init.linear(&(p / "fc1"), d, mlp * d),
            fc2: init.linear(&(p / "fc2"), mlp * d, d),
            heads,
            dropout,
        }
    }

    fn forward_t(&self, x: &Tensor, drop: &SeededDropout, train: bool) -> Tensor {
        let (b, t, d) = x.size3().expect("tokens are [B, T, d]");
        let hd = d / self.heads;
        let qkv = x
            .apply(&self.ln1)
            .apply(&self.qkv)
            .view([b, t, 3, self.heads, hd]);
        let q = qkv.select(2, 0).transpose(1, 2);
        let k = qkv.select(2, 1).transpose(1, 2);
        let v = qkv.select(2, 2).transpose(1, 2);
        let att = (q.matmul(&k.transpose(-2, -1)) / (hd as f64).sqrt()).softmax(-1, Kind::Float);
        let att = drop.apply(&att, self.dropout, train);
        let y = att.matmul(&v).transpose(1, 2).contiguous().view([b, t, d]);
        let x = x + drop.apply(&y.apply(&self.proj), self.dropout, train);
        let y = x
            .apply(&self.ln2)
            .apply(&self.fc1)
            .gelu("none")
            .apply(&self.fc2);
        let y = drop.apply(&y, self.dropout, train);
        x + y
    }
}

#[derive(Debug)]
struct FrameEncoder {
    c1: nn::Conv2D,
    c2: nn::Conv2D,
    c3: nn::Conv2D,
    proj: nn::Linear,
}

impl FrameEncoder {
    fn new(p: &nn::Path, cfg: &NetConfig, init: &SeededInit) -> Self {
        let ch = cfg.conv_channels as i64;
        let s1 = nn::ConvConfig {
            padding: 1,
            ..Default::default()
        };
        let s2 = nn::ConvConfig {
            padding: 1,
            stride: 2,
            ..Default::default()
        };
        FrameEncoder {
            c1: init.conv2d(&(p / "c1"), cfg.latent_channels as i64, ch, 3, s1),
            c2: init.conv2d(&(p / "c2"), ch, ch, 3, s2),
            c3: init.conv2d(&(p / "c3"), ch, ch, 3, s2),
            proj: init.linear(&(p / "proj"), 4 * ch, cfg.d_model as i64),
        }
    }

    /// `[N, C, h, w]` -> `[N, d]`.
    fn forward(&self, x: &Tensor) -> Tensor {
        x.apply(&self.c1)
            .gelu("none")
            .apply(&self.c2)
            .gelu("none")
            .apply(&self.c3)
            .gelu("none")
            .adaptive_avg_pool2d([2, 2])
            .flatten(1, -1)
            .apply(&self.proj)
    }
}

#[derive(Debug)]
struct GoalEncoder {
    proj: nn::Linear,
    weight: nn::Linear,
}

/// The goal-conditioned policy network.
#[derive(Debug)]
pub struct PolicyNet {
    cfg: NetConfig,
    frames: FrameEncoder,
    action_proj: nn::Linear,
    cls: Tensor,
    pos: Tensor,
    blocks: Vec<Block>,
    ln_f: nn::LayerNorm,
    goal: Option<GoalEncoder>,
    step_emb: Tensor,
    fuse1: nn::Linear,
    ln_step: nn::LayerNorm,
    fuse2: nn::Linear,
    axis_head: nn::Linear,
    bin_head: nn::Linear,
    stop_head: nn::Linear,
    value1: nn::Linear,
    value2: nn::Linear,
    /// The dropout masks of training ([`PolicyNet::seed_dropout`]).
    dropout: SeededDropout,
}

impl PolicyNet {
    /// Builds the parameters under `p`, drawn from `seed` (not from libtorch's process-global
    /// generator: [`crate::seeded`]). The caller validates `cfg` ([`super::PolicyConfig::validate`]).
    pub fn new(p: &nn::Path, cfg: &NetConfig, seed: u64) -> Self {
        let init = SeededInit::new(seed);
        let randn = |name: &str, dims: &[i64]| {
            init.var(
                p,
                name,
                dims,
                nn::Init::Randn {
                    mean: 0.0,
                    stdev: 0.02,
                },
            )
        };
        let d = cfg.d_model as i64;
        let c = cfg.context_frames as i64;
        let h = cfg.horizon as i64;
        let blocks = (0..cfg.depth)
            .map(|i| {
                Block::new(
                    &(p / "blocks" / i),
                    d,
                    cfg.heads as i64,
                    cfg.mlp_ratio as i64,
                    cfg.dropout,
                    &init,
                )
            })
            .collect();
        let goal = cfg.goal_conditioning.then(|| GoalEncoder {
            proj: init.linear(&(p / "goal" / "proj"), d, d),
            weight: init.linear(&(p / "goal" / "weight"), d, 1),
        });
        let fuse_in = if cfg.goal_conditioning { 2 * d } else { d };
        PolicyNet {
            cfg: cfg.clone(),
            frames: FrameEncoder::new(&(p / "frames"), cfg, &init),
            action_proj: init.linear(&(p / "action_proj"), AXES as i64, d),
            cls: randn("cls", &[1, 1, d]),
            pos: randn("pos", &[1, 2 * c + 1, d]),
            blocks,
            ln_f: nn::layer_norm(p / "ln_f", vec![d], Default::default()),
            goal,
            step_emb: randn("step_emb", &[h, d]),
            fuse1: init.linear(&(p / "fuse1"), fuse_in, d),
            ln_step: nn::layer_norm(p / "ln_step", vec![d], Default::default()),
            fuse2: init.linear(&(p / "fuse2"), d, d),
            axis_head: init.linear(&(p / "axis_head"), d, AXES as i64),
            bin_head: init.linear(&(p / "bin_head"), d, (AXES * BINS) as i64),
            stop_head: init.linear(&(p / "stop_head"), d, 1),
            value1: init.linear(&(p / "value1"), fuse_in, d),
            value2: init.linear(&(p / "value2"), d, 1),
            dropout: SeededDropout::new(controllers::seed::stream_seed(seed, "dropout")),
        }
    }

    /// Restarts the stream of dropout masks (a training run calls this with its own seed, so
    /// its masks, like the initial weights, do not depend on anything else in the process).
    pub fn seed_dropout(&self, seed: u64) {
        self.dropout.reseed(seed);
    }

    pub fn config(&self) -> &NetConfig {
        &self.cfg
    }

    /// Pooled goal features `[K, d]`, or `None` without goal conditioning. Constant while the
    /// weights are: callers that run many forwards (the closed loop) compute it once.
    pub fn goal_features(&self, bank: &GoalBank) -> Option<Tensor> {
        let g = self.goal.as_ref()?;
        let s = bank.samples().to_device(self.cls.device());
        let size = s.size();
        let (k, j) = (size[0], size[1]);
        let feats = self
            .frames
            .forward(&s.flatten(0, 1))
            .apply(&g.proj)
            .gelu("none")
            .view([k, j, -1]);
        let w = feats.apply(&g.weight).softmax(1, Kind::Float); // [K, J, 1]
        Some((feats * w).sum_dim_intlist([1i64].as_slice(), false, Kind::Float))
    }

    /// The policy on a batch: `latents [B, c, C, h, w]`, `prev_actions [B, c, 6]` (normalised by
    /// the calibration scales), `goal_index [B, H]` (bank indices of the scheduled goals).
    pub fn forward_t(
        &self,
        latents: &Tensor,
        prev_actions: &Tensor,
        bank: &GoalBank,
        goal_index: &Tensor,
        train: bool,
    ) -> PolicyOutput {
        let g = self.goal_features(bank);
        self.forward_with_goals(latents, prev_actions, g.as_ref(), goal_index, train)
    }

    /// [`PolicyNet::forward_t`] with precomputed [`PolicyNet::goal_features`].
    pub fn forward_with_goals(
        &self,
        latents: &Tensor,
        prev_actions: &Tensor,
        goal_features: Option<&Tensor>,
        goal_index: &Tensor,
        train: bool,
    ) -> PolicyOutput {
        let size = latents.size();
        let (b, c) = (size[0], size[1]);
        let h = self.cfg.horizon as i64;
        let d = self.cfg.d_model as i64;
        let frame_tok = self.frames.forward(&latents.flatten(0, 1)).view([b, c, d]);
        let act_tok = if self.cfg.action_history {
            prev_actions.to_kind(Kind::Float).apply(&self.action_proj)
        } else {
            prev_actions
                .zeros_like()
                .to_kind(Kind::Float)
                .apply(&self.action_proj)
        };
        let tokens = Tensor::stack(&[frame_tok, act_tok], 2).view([b, 2 * c, d]);
        let mut x = Tensor::cat(&[self.cls.expand([b, 1, d], false), tokens], 1) + &self.pos;
        for blk in &self.blocks {
            x = blk.forward_t(&x, &self.dropout, train);
        }
        let ctx = x.select(1, 0).apply(&self.ln_f); // [B, d]
        let ctx_h = ctx.unsqueeze(1).expand([b, h, d], false);
        let (step_in, value_in) = match (&self.goal, goal_features) {
            (Some(_), Some(gf)) => {
                let gi = goal_index.to_device(gf.device()).to_kind(Kind::Int64);
                let goal_h = gf.index_select(0, &gi.flatten(0, -1)).view([b, h, d]);
                let value_in = Tensor::cat(&[ctx.shallow_clone(), goal_h.select(1, 0)], 1);
                (Tensor::cat(&[ctx_h, goal_h], 2), value_in)
            }
            _ => (ctx_h, ctx.shallow_clone()),
        };
        let s = (step_in.apply(&self.fuse1) + &self.step_emb).gelu("none");
        let s = &s + s.apply(&self.ln_step).apply(&self.fuse2).gelu("none");
        let value = value_in
            .apply(&self.value1)
            .gelu("none")
            .apply(&self.value2)
            .squeeze_dim(-1);
        PolicyOutput {
            axis_logits: s.apply(&self.axis_head),
            bin_logits: s
                .apply(&self.bin_head)
                .view([b, h, AXES as i64, BINS as i64]),
            stop_logits: s.apply(&self.stop_head).squeeze_dim(-1),
            value,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::policy::config::PolicyConfig;
    use tch::{nn::VarStore, Device};

    fn inputs(cfg: &NetConfig, b: i64) -> (Tensor, Tensor, GoalBank, Tensor) {
        tch::manual_seed(0);
        let px = cfg.latent_px as i64;
        let c = cfg.context_frames as i64;
        let lat = Tensor::randn([b, c, 4, px, px], (Kind::Float, Device::Cpu));
        let act = Tensor::randn([b, c, 6], (Kind::Float, Device::Cpu));
        let bank = GoalBank::new(
            Tensor::randn(
                [3, cfg.goal_samples as i64, 4, px, px],
                (Kind::Float, Device::Cpu),
            ),
            vec![1.0; 3],
        )
        .unwrap();
        let gi = Tensor::from_slice(&[0i64, 1, 2, 2]).repeat([b, 1]);
        (lat, act, bank, gi)
    }

    #[test]
    fn output_shapes() {
        let cfg = PolicyConfig::tiny().net;
        let vs = VarStore::new(Device::Cpu);
        let net = PolicyNet::new(&vs.root(), &cfg, 0);
        let (lat, act, bank, gi) = inputs(&cfg, 3);
        let out = net.forward_t(&lat, &act, &bank, &gi, false);
        assert_eq!(out.axis_logits.size(), vec![3, 4, 6]);
        assert_eq!(out.bin_logits.size(), vec![3, 4, 6, 5]);
        assert_eq!(out.stop_logits.size(), vec![3, 4]);
        assert_eq!(out.value.size(), vec![3]);
    }

    #[test]
    fn goal_switch_changes_parameters_and_outputs() {
        let mut cfg = PolicyConfig::tiny().net;
        let with = VarStore::new(Device::Cpu);
        let net = PolicyNet::new(&with.root(), &cfg, 1);
        cfg.goal_conditioning = false;
        let without = VarStore::new(Device::Cpu);
        let _ = PolicyNet::new(&without.root(), &cfg, 1);
        let names_with: Vec<String> = with.variables().into_keys().collect();
        let names_without: Vec<String> = without.variables().into_keys().collect();
        assert!(names_with.iter().any(|n| n.starts_with("goal.")));
        assert!(!names_without.iter().any(|n| n.starts_with("goal.")));
        assert_eq!(with.variables()["fuse1.weight"].size()[1], 64);
        assert_eq!(without.variables()["fuse1.weight"].size()[1], 32);
        // With goals, changing only the scheduled goal changes the outputs.
        let (lat, act, bank, _) = inputs(&PolicyConfig::tiny().net, 2);
        let g0 = Tensor::zeros([2, 4], (Kind::Int64, Device::Cpu));
        let g1 = Tensor::ones([2, 4], (Kind::Int64, Device::Cpu));
        let a = net.forward_t(&lat, &act, &bank, &g0, false);
        let b = net.forward_t(&lat, &act, &bank, &g1, false);
        let diff = (a.axis_logits - b.axis_logits)
            .abs()
            .max()
            .double_value(&[]);
        assert!(diff > 1e-6, "{diff}");
    }
}
