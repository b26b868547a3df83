//! Conditional Diffusion Transformer (CDiT, Bar et al. 2025 "Navigation World Models"), as the
//! paper's world model f_theta: it predicts the noise in the future latent given the diffusion
//! step, c context latents, the normalised 6-DoF action and the time offset.
//!
//! Parameter names follow NWM's `models.py` (so its PyTorch state dicts map one to one, apart from
//! the action embedder, which is the paper's, and `learn_sigma`, which is off: the output is
//! epsilon only):
//!
//! ```text
//! x_embedder.proj.{weight,bias}              patch embedding (shared by target and context)
//! pos_embed                                  [c + 1, tokens, hidden]: per-frame positions
//! t_embedder.mlp.{0,2}   time_embedder.mlp.{0,2}   y_embedder.mlp.{0,2}   (step, dt, action)
//! blocks.{i}.attn.{qkv,proj}                 self-attention over the future tokens
//! blocks.{i}.cttn.{in_proj_weight,in_proj_bias,bias_k,bias_v,out_proj}   cross-attention
//!                                            (torch.nn.MultiheadAttention, add_bias_kv=True)
//! blocks.{i}.mlp.{fc1,fc2}                   blocks.{i}.adaLN_modulation.1   (11 x hidden)
//! final_layer.adaLN_modulation.1   final_layer.linear
//! ```
//!
//! adaLN-Zero: every block's modulation and the final layer start at zero, so an untrained model
//! outputs exactly zero and each block starts as the identity (DiT section 3.2).

use tch::{nn, Kind, Tensor};

use crate::config::CditConfig;
use crate::embed::{xavier_linear, zero_linear, ActionEmbedder, ScalarEmbedder};

fn layer_norm(x: &Tensor, hidden: i64) -> Tensor {
    x.layer_norm([hidden], None::<Tensor>, None::<Tensor>, 1e-6, false)
}

/// `x * (1 + scale) + shift` with per-sample `[B, H]` shift/scale over `[B, N, H]` tokens.
fn modulate(x: &Tensor, shift: &Tensor, scale: &Tensor) -> Tensor {
    x * (scale.unsqueeze(1) + 1.0) + shift.unsqueeze(1)
}

fn split_heads(x: &Tensor, heads: i64) -> Tensor {
    let (b, n, h) = x.size3().expect("[B, N, H]");
    x.view([b, n, heads, h / heads]).transpose(1, 2)
}

fn merge_heads(x: &Tensor) -> Tensor {
    let (b, heads, n, d) = x.size4().expect("[B, heads, N, d]");
    x.transpose(1, 2).reshape([b, n, heads * d])
}

fn attention(q: &Tensor, k: &Tensor, v: &Tensor) -> Tensor {
    Tensor::scaled_dot_product_attention(q, k, v, None::<Tensor>, 0.0, false, None, false)
}

#[derive(Debug)]
struct SelfAttention {
    qkv: nn::Linear,
    proj: nn::Linear,
    heads: i64,
}

impl SelfAttention {
    fn new(p: nn::Path, hidden: i64, heads: i64) -> Self {
        Self {
            qkv: xavier_linear(&p / "qkv", hidden, 3 * hidden),
            proj: xavier_linear(&p / "proj", hidden, hidden),
            heads,
        }
    }

    fn forward(&self, x: &Tensor) -> Tensor {
        let qkv = x.apply(&self.qkv).chunk(3, -1);
        let q = split_heads(&qkv[0], self.heads);
        let k = split_heads(&qkv[1], self.heads);
        let v = split_heads(&qkv[2], self.heads);
        merge_heads(&attention(&q, &k, &v)).apply(&self.proj)
    }
}

/// torch.nn.MultiheadAttention(batch_first=True, bias=True, add_bias_kv=True).
#[derive(Debug)]
struct CrossAttention {
    in_proj_weight: Tensor,
    in_proj_bias: Tensor,
    bias_k: Tensor,
    bias_v: Tensor,
    out_proj: nn::Linear,
    heads: i64,
    hidden: i64,
}

impl CrossAttention {
    fn new(p: nn::Path, hidden: i64, heads: i64) -> Self {
        let bound = (6.0 / (4 * hidden) as f64).sqrt();
        let kv_std = (2.0 / (2 * hidden) as f64).sqrt();
        Self {
            in_proj_weight: p.var(
                "in_proj_weight",
                &[3 * hidden, hidden],
                nn::Init::Uniform {
                    lo: -bound,
                    up: bound,
                },
            ),
            in_proj_bias: p.var("in_proj_bias", &[3 * hidden], nn::Init::Const(0.0)),
            bias_k: p.var(
                "bias_k",
                &[1, 1, hidden],
                nn::Init::Randn {
                    mean: 0.0,
                    stdev: kv_std,
                },
            ),
            bias_v: p.var(
                "bias_v",
                &[1, 1, hidden],
                nn::Init::Randn {
                    mean: 0.0,
                    stdev: kv_std,
                },
            ),
            out_proj: xavier_linear(&p / "out_proj", hidden, hidden),
            heads,
            hidden,
        }
    }

    fn forward(&self, x: &Tensor, cond: &Tensor) -> Tensor {
        let h = self.hidden;
        let w = self.in_proj_weight.chunk(3, 0);
        let bias = self.in_proj_bias.chunk(3, 0);
        let q = x.linear(&w[0], Some(&bias[0]));
        let k = cond.linear(&w[1], Some(&bias[1]));
        let v = cond.linear(&w[2], Some(&bias[2]));
        let b = x.size()[0];
        let k = Tensor::cat(&[k, self.bias_k.expand([b, 1, h], false)], 1);
        let v = Tensor::cat(&[v, self.bias_v.expand([b, 1, h], false)], 1);
        let o = attention(
            &split_heads(&q, self.heads),
            &split_heads(&k, self.heads),
            &split_heads(&v, self.heads),
        );
        merge_heads(&o).apply(&self.out_proj)
    }
}

#[derive(Debug)]
struct Block {
    attn: SelfAttention,
    cttn: CrossAttention,
    fc1: nn::Linear,
    fc2: nn::Linear,
    ada_ln: nn::Linear,
    hidden: i64,
}

impl Block {
    fn new(p: nn::Path, c: &CditConfig) -> Self {
        let h = c.hidden;
        let mlp_hidden = (h as f64 * c.mlp_ratio) as i64;
        Self {
            attn: SelfAttention::new(&p / "attn", h, c.heads),
            cttn: CrossAttention::new(&p / "cttn", h, c.heads),
            fc1: xavier_linear(&p / "mlp" / "fc1", h, mlp_hidden),
            fc2: xavier_linear(&p / "mlp" / "fc2", mlp_hidden, h),
            ada_ln: zero_linear(&p / "adaLN_modulation" / "1", h, 11 * h),
            hidden: h,
        }
    }

    /// NWM's CDiTBlock.forward: `c` `[B, H]` conditioning, `cond` `[B, Nc, H]` context tokens.
    fn forward(&self, x: &Tensor, c: &Tensor, cond: &Tensor) -> Tensor {
        let h = self.hidden;
        let m = c.silu().apply(&self.ada_ln).chunk(11, 1);
        let (shift_msa, scale_msa, gate_msa) = (&m[0], &m[1], &m[2]);
        let (shift_cond, scale_cond) = (&m[3], &m[4]);
        let (shift_ca, scale_ca, gate_ca) = (&m[5], &m[6], &m[7]);
        let (shift_mlp, scale_mlp, gate_mlp) = (&m[8], &m[9], &m[10]);
        let x = x + gate_msa.unsqueeze(1)
            * self
                .attn
                .forward(&modulate(&layer_norm(x, h), shift_msa, scale_msa));
        let cond = modulate(&layer_norm(cond, h), shift_cond, scale_cond);
        let x = &x
            + gate_ca.unsqueeze(1)
                * self
                    .cttn
                    .forward(&modulate(&layer_norm(&x, h), shift_ca, scale_ca), &cond);
        let mlp = modulate(&layer_norm(&x, h), shift_mlp, scale_mlp)
            .apply(&self.fc1)
            .gelu("tanh")
            .apply(&self.fc2);
        &x + gate_mlp.unsqueeze(1) * mlp
    }
}

/// The CDiT network.
#[derive(Debug)]
pub struct Cdit {
    pub config: CditConfig,
    x_embedder: nn::Conv2D,
    pos_embed: Tensor,
    t_embedder: ScalarEmbedder,
    time_embedder: ScalarEmbedder,
    y_embedder: ActionEmbedder,
    blocks: Vec<Block>,
    final_ada_ln: nn::Linear,
    final_linear: nn::Linear,
}

impl Cdit {
    pub fn new(p: &nn::Path, c: &CditConfig) -> Self {
        let h = c.hidden;
        let ps = c.patch_size;
        let fan_in = c.latent_channels * ps * ps;
        let bound = (6.0 / (fan_in + h) as f64).sqrt();
        let x_embedder = nn::conv2d(
            p / "x_embedder" / "proj",
            c.latent_channels,
            h,
            ps,
            nn::ConvConfig {
                stride: ps,
                ws_init: nn::Init::Uniform {
                    lo: -bound,
                    up: bound,
                },
                bs_init: nn::Init::Const(0.0),
                ..Default::default()
            },
        );
        let pos_embed = p.var(
            "pos_embed",
            &[c.context_frames + 1, c.tokens_per_frame(), h],
            nn::Init::Randn {
                mean: 0.0,
                stdev: 0.02,
            },
        );
        let blocks = (0..c.depth)
            .map(|i| Block::new(p / "blocks" / i, c))
            .collect();
        let fl = p / "final_layer";
        Self {
            config: c.clone(),
            x_embedder,
            pos_embed,
            t_embedder: ScalarEmbedder::new(&(p / "t_embedder"), h, c.frequency_embedding),
            time_embedder: ScalarEmbedder::new(&(p / "time_embedder"), h, c.frequency_embedding),
            y_embedder: ActionEmbedder::new(&(p / "y_embedder"), h, c.action_frequencies),
            blocks,
            final_ada_ln: zero_linear(&fl / "adaLN_modulation" / "1", h, 2 * h),
            final_linear: zero_linear(&fl / "linear", h, ps * ps * c.latent_channels),
        }
    }

    fn patchify(&self, x: &Tensor) -> Tensor {
        x.apply(&self.x_embedder).flatten(2, 3).transpose(1, 2)
    }

    /// Context latents `[B, c, C, h, w]` -> context tokens `[B, c * N, H]` (patch embedding plus
    /// the per-frame position embeddings). Constant over the denoising steps of one prediction.
    pub fn embed_context(&self, context: &Tensor) -> Tensor {
        let s = context.size();
        let (b, c) = (s[0], s[1]);
        assert_eq!(
            c, self.config.context_frames,
            "context has {c} frames, the model takes {}",
            self.config.context_frames
        );
        let tok = self.patchify(&context.flatten(0, 1)).unflatten(0, [b, c])
            + self.pos_embed.narrow(0, 0, c).unsqueeze(0);
        tok.flatten(1, 2)
    }

    /// The conditioning vector: diffusion-step + time-offset + action embeddings `[B, H]`.
    pub fn conditioning(&self, t: &Tensor, action: &Tensor, dt_s: &Tensor) -> Tensor {
        let dt = dt_s.to_kind(Kind::Float) / self.config.dt_unit_s;
        self.t_embedder.forward(t)
            + self.time_embedder.forward(&dt)
            + self.y_embedder.forward(&action.to_kind(Kind::Float))
    }

    /// Predicted noise for `x_t` `[B, C, h, w]` with pre-embedded context tokens.
    pub fn forward_embedded(
        &self,
        x_t: &Tensor,
        t: &Tensor,
        context_tokens: &Tensor,
        action: &Tensor,
        dt_s: &Tensor,
    ) -> Tensor {
        let cfg = &self.config;
        let (b, ch, hh, ww) = x_t.size4().expect("x_t is [B, C, h, w]");
        let c = self.conditioning(t, action, dt_s);
        let mut x = self.patchify(x_t) + self.pos_embed.get(cfg.context_frames).unsqueeze(0);
        for blk in &self.blocks {
            x = blk.forward(&x, &c, context_tokens);
        }
        let m = c.silu().apply(&self.final_ada_ln).chunk(2, 1);
        let x = modulate(&layer_norm(&x, cfg.hidden), &m[0], &m[1]).apply(&self.final_linear);
        let p = cfg.patch_size;
        let (gh, gw) = (hh / p, ww / p);
        x.view([b, gh, gw, p, p, ch])
            .permute([0, 5, 1, 3, 2, 4])
            .reshape([b, ch, hh, ww])
    }

    /// eps_theta(x_t, t, context, action, dt): `[B, C, h, w]`, `[B]` int64 steps,
    /// `[B, c, C, h, w]`, `[B, 6]` normalised, `[B]` seconds -> `[B, C, h, w]`.
    pub fn forward(
        &self,
        x_t: &Tensor,
        t: &Tensor,
        context: &Tensor,
        action: &Tensor,
        dt_s: &Tensor,
    ) -> Tensor {
        let ctx = self.embed_context(context);
        self.forward_embedded(x_t, t, &ctx, action, dt_s)
    }
}

/// Number of scalar parameters in a var store.
pub fn parameter_count(vs: &nn::VarStore) -> i64 {
    vs.variables().values().map(|t| t.numel() as i64).sum()
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::Device;

    fn inputs(c: &CditConfig, b: i64) -> (Tensor, Tensor, Tensor, Tensor, Tensor) {
        let opts = (Kind::Float, Device::Cpu);
        let s = c.latent_px;
        (
            Tensor::randn([b, c.latent_channels, s, s], opts),
            Tensor::from_slice(&vec![500i64; b as usize]),
            Tensor::randn([b, c.context_frames, c.latent_channels, s, s], opts),
            Tensor::randn([b, 6], opts),
            Tensor::from_slice(&vec![0.5f32; b as usize]),
        )
    }

    #[test]
    fn shapes_and_zero_output_at_init() {
        tch::set_num_threads(1);
        tch::manual_seed(0);
        let vs = nn::VarStore::new(Device::Cpu);
        let c = CditConfig::tiny();
        let m = Cdit::new(&vs.root(), &c);
        let (x, t, ctx, a, dt) = inputs(&c, 3);
        let y = m.forward(&x, &t, &ctx, &a, &dt);
        assert_eq!(y.size(), vec![3, 4, 8, 8]);
        assert_eq!(y.abs().max().double_value(&[]), 0.0, "adaLN-Zero init");
    }

    #[test]
    fn unpatchify_inverts_token_order() {
        // With the final linear set to pass a patch's own pixels through, the network is
        // the identity at zero modulation; check the (p, q, c) layout against the conv patchify.
        tch::set_num_threads(1);
        tch::manual_seed(2);
        let vs = nn::VarStore::new(Device::Cpu);
        let mut c = CditConfig::tiny();
        c.depth = 1;
        let m = Cdit::new(&vs.root(), &c);
        let (x, t, ctx, a, dt) = inputs(&c, 2);
        let p = c.patch_size;
        let ch = c.latent_channels;
        // Embedding = identity on the p*p*C patch pixels (ordered c, p, q like conv weights),
        // and the final linear maps them back in (p, q, c) order.
        let k = ch * p * p;
        tch::no_grad(|| {
            let vars = vs.variables();
            let mut w = vars["x_embedder.proj.weight"].shallow_clone();
            let e = Tensor::zeros([c.hidden, k], (Kind::Float, Device::Cpu));
            e.narrow(0, 0, k)
                .copy_(&Tensor::eye(k, (Kind::Float, Device::Cpu)));
            w.copy_(&e.view([c.hidden, ch, p, p]));
            let _ = vars["pos_embed"].shallow_clone().zero_();
            // Output index (pp, qq, cc) takes input (cc, pp, qq).
            let f = Tensor::zeros([k, c.hidden], (Kind::Float, Device::Cpu));
            for pp in 0..p {
                for qq in 0..p {
                    for cc in 0..ch {
                        let out = (pp * p + qq) * ch + cc;
                        let inp = (cc * p + pp) * p + qq;
                        let _ = f.get(out).get(inp).fill_(1.0);
                    }
                }
            }
            vars["final_layer.linear.weight"].shallow_clone().copy_(&f);
        });
        // The final layer norm rescales the tokens; undo by comparing up to a per-token affine
        // map is awkward, so check the layout via the sign pattern of a single hot pixel.
        let x = x.zeros_like();
        let _ = x.get(1).get(2).get(3).get(5).fill_(1.0);
        let y = m.forward(&x, &t, &ctx, &a, &dt);
        let hot = y.get(1).get(2).get(3).get(5).double_value(&[]);
        let flat = y.abs().flatten(0, -1).argmax(0, false).int64_value(&[]);
        let want = ((4 + 2) * 8 + 3) * 8 + 5; // index of [1, 2, 3, 5] in [2, 4, 8, 8]
        assert!(hot > 0.0);
        assert_eq!(
            flat, want,
            "unpatchify puts the hot pixel back where it was"
        );
    }

    #[test]
    fn parameter_names_follow_nwm() {
        let vs = nn::VarStore::new(Device::Cpu);
        let _ = Cdit::new(&vs.root(), &CditConfig::tiny());
        let v = vs.variables();
        for n in [
            "x_embedder.proj.weight",
            "pos_embed",
            "t_embedder.mlp.0.weight",
            "time_embedder.mlp.2.bias",
            "y_embedder.mlp.0.weight",
            "blocks.0.attn.qkv.weight",
            "blocks.3.cttn.in_proj_weight",
            "blocks.3.cttn.bias_k",
            "blocks.3.cttn.out_proj.weight",
            "blocks.1.mlp.fc2.bias",
            "blocks.2.adaLN_modulation.1.weight",
            "final_layer.adaLN_modulation.1.bias",
            "final_layer.linear.weight",
        ] {
            assert!(v.contains_key(n), "missing {n}");
        }
        assert_eq!(v["pos_embed"].size(), vec![5, 16, 128]);
    }
}
