//! AutoencoderKL (the Stable Diffusion VAE), structured and named as diffusers'
//! `AutoencoderKL` so its safetensors files load:
//!
//! ```text
//! encoder.conv_in  encoder.down_blocks.{i}.resnets.{j}.{norm1,conv1,norm2,conv2,conv_shortcut}
//! encoder.down_blocks.{i}.downsamplers.0.conv   encoder.mid_block.resnets.{0,1}
//! encoder.mid_block.attentions.0.{group_norm,to_q,to_k,to_v,to_out.0}   (when mid_attention)
//! encoder.conv_norm_out  encoder.conv_out  quant_conv  post_quant_conv
//! decoder.conv_in  decoder.mid_block...  decoder.up_blocks.{i}.resnets.{j}  (layers_per_block + 1)
//! decoder.up_blocks.{i}.upsamplers.0.conv  decoder.conv_norm_out  decoder.conv_out
//! ```
//!
//! Using the SD VAE on single-channel ultrasound (the paper's frozen VAE): download
//! `diffusion_pytorch_model.safetensors` of e.g. `stabilityai/sd-vae-ft-mse` (3-channel) and load
//! it with [`VaeModel::load_diffusers`] and [`VaeConfig::stable_diffusion`]. Grayscale is what
//! the RGB network sees when a gray image is replicated to 3 channels, so the first convolution's
//! weights are summed over their 3 input channels (`conv(x,x,x) = (W_r+W_g+W_b) * x`), and the
//! last convolution's 3 outputs are averaged (the decoded image is the mean of R, G, B). Files
//! with the pre-0.14 attention names (`query`, `key`, `value`, `proj_attn`) are renamed.

use std::path::Path;

use serde::{Deserialize, Serialize};
use tch::{nn, nn::Module, Device, Kind, Tensor};

use crate::checkpoint::{self, CheckpointError};
use crate::config::VaeConfig;

fn conv(p: nn::Path, i: i64, o: i64, k: i64, stride: i64, padding: i64) -> nn::Conv2D {
    nn::conv2d(
        p,
        i,
        o,
        k,
        nn::ConvConfig {
            stride,
            padding,
            ..Default::default()
        },
    )
}

fn group_norm(p: nn::Path, groups: i64, c: i64) -> nn::GroupNorm {
    nn::group_norm(
        p,
        groups,
        c,
        nn::GroupNormConfig {
            eps: 1e-6,
            ..Default::default()
        },
    )
}

#[derive(Debug)]
struct ResnetBlock {
    norm1: nn::GroupNorm,
    conv1: nn::Conv2D,
    norm2: nn::GroupNorm,
    conv2: nn::Conv2D,
    shortcut: Option<nn::Conv2D>,
}

impl ResnetBlock {
    fn new(p: nn::Path, i: i64, o: i64, groups: i64) -> Self {
        Self {
            norm1: group_norm(&p / "norm1", groups, i),
            conv1: conv(&p / "conv1", i, o, 3, 1, 1),
            norm2: group_norm(&p / "norm2", groups, o),
            conv2: conv(&p / "conv2", o, o, 3, 1, 1),
            shortcut: (i != o).then(|| conv(&p / "conv_shortcut", i, o, 1, 1, 0)),
        }
    }
}

impl Module for ResnetBlock {
    fn forward(&self, x: &Tensor) -> Tensor {
        let h = x
            .apply(&self.norm1)
            .silu()
            .apply(&self.conv1)
            .apply(&self.norm2)
            .silu()
            .apply(&self.conv2);
        match &self.shortcut {
            Some(s) => x.apply(s) + h,
            None => x + h,
        }
    }
}

/// Single-head spatial self-attention of diffusers' VAE mid block.
#[derive(Debug)]
struct Attention {
    norm: nn::GroupNorm,
    q: nn::Linear,
    k: nn::Linear,
    v: nn::Linear,
    out: nn::Linear,
}

impl Attention {
    fn new(p: nn::Path, c: i64, groups: i64) -> Self {
        Self {
            norm: nn::group_norm(
                &p / "group_norm",
                groups,
                c,
                nn::GroupNormConfig {
                    eps: 1e-6,
                    ..Default::default()
                },
            ),
            q: nn::linear(&p / "to_q", c, c, Default::default()),
            k: nn::linear(&p / "to_k", c, c, Default::default()),
            v: nn::linear(&p / "to_v", c, c, Default::default()),
            out: nn::linear(&p / "to_out" / "0", c, c, Default::default()),
        }
    }
}

impl Module for Attention {
    fn forward(&self, x: &Tensor) -> Tensor {
        let (b, c, h, w) = x.size4().expect("VAE attention takes [B, C, H, W]");
        let t = x.apply(&self.norm).view([b, c, h * w]).transpose(1, 2);
        let q = t.apply(&self.q).unsqueeze(1);
        let k = t.apply(&self.k).unsqueeze(1);
        let v = t.apply(&self.v).unsqueeze(1);
        let a = Tensor::scaled_dot_product_attention(
            &q,
            &k,
            &v,
            None::<Tensor>,
            0.0,
            false,
            None,
            false,
        )
        .squeeze_dim(1)
        .apply(&self.out);
        a.transpose(1, 2).reshape([b, c, h, w]) + x
    }
}

#[derive(Debug)]
struct MidBlock {
    res0: ResnetBlock,
    attn: Option<Attention>,
    res1: ResnetBlock,
}

impl MidBlock {
    fn new(p: nn::Path, c: i64, groups: i64, attention: bool) -> Self {
        Self {
            res0: ResnetBlock::new(&p / "resnets" / "0", c, c, groups),
            attn: attention.then(|| Attention::new(&p / "attentions" / "0", c, groups)),
            res1: ResnetBlock::new(&p / "resnets" / "1", c, c, groups),
        }
    }
}

impl Module for MidBlock {
    fn forward(&self, x: &Tensor) -> Tensor {
        let x = self.res0.forward(x);
        let x = match &self.attn {
            Some(a) => a.forward(&x),
            None => x,
        };
        self.res1.forward(&x)
    }
}

#[derive(Debug)]
struct Encoder {
    conv_in: nn::Conv2D,
    /// (resnets, stride-2 conv) per level.
    down: Vec<(Vec<ResnetBlock>, Option<nn::Conv2D>)>,
    mid: MidBlock,
    norm_out: nn::GroupNorm,
    conv_out: nn::Conv2D,
}

impl Encoder {
    fn new(p: nn::Path, c: &VaeConfig) -> Self {
        let ch = &c.block_out_channels;
        let g = c.norm_num_groups;
        let mut down = Vec::new();
        let mut prev = ch[0];
        for (i, &out) in ch.iter().enumerate() {
            let bp = &p / "down_blocks" / i;
            let resnets = (0..c.layers_per_block)
                .map(|j| {
                    let inp = if j == 0 { prev } else { out };
                    ResnetBlock::new(&bp / "resnets" / j, inp, out, g)
                })
                .collect();
            let last = i + 1 == ch.len();
            let ds = (!last).then(|| conv(&bp / "downsamplers" / "0" / "conv", out, out, 3, 2, 0));
            down.push((resnets, ds));
            prev = out;
        }
        let top = *ch.last().expect("validated: non-empty");
        Self {
            conv_in: conv(&p / "conv_in", c.in_channels, ch[0], 3, 1, 1),
            down,
            mid: MidBlock::new(&p / "mid_block", top, g, c.mid_attention),
            norm_out: group_norm(&p / "conv_norm_out", g, top),
            conv_out: conv(&p / "conv_out", top, 2 * c.latent_channels, 3, 1, 1),
        }
    }
}

impl Module for Encoder {
    fn forward(&self, x: &Tensor) -> Tensor {
        let mut h = x.apply(&self.conv_in);
        for (resnets, ds) in &self.down {
            for r in resnets {
                h = r.forward(&h);
            }
            if let Some(ds) = ds {
                // diffusers' Downsample2D with padding=0 pads right/bottom by one.
                h = h.pad([0, 1, 0, 1], "constant", Some(0.0)).apply(ds);
            }
        }
        self.mid
            .forward(&h)
            .apply(&self.norm_out)
            .silu()
            .apply(&self.conv_out)
    }
}

#[derive(Debug)]
struct Decoder {
    conv_in: nn::Conv2D,
    mid: MidBlock,
    /// (resnets, upsample conv) per level, coarsest first.
    up: Vec<(Vec<ResnetBlock>, Option<nn::Conv2D>)>,
    norm_out: nn::GroupNorm,
    conv_out: nn::Conv2D,
}

impl Decoder {
    fn new(p: nn::Path, c: &VaeConfig) -> Self {
        let rev: Vec<i64> = c.block_out_channels.iter().rev().copied().collect();
        let g = c.norm_num_groups;
        let top = rev[0];
        let mut up = Vec::new();
        let mut prev = top;
        for (i, &out) in rev.iter().enumerate() {
            let bp = &p / "up_blocks" / i;
            let resnets = (0..c.layers_per_block + 1)
                .map(|j| {
                    let inp = if j == 0 { prev } else { out };
                    ResnetBlock::new(&bp / "resnets" / j, inp, out, g)
                })
                .collect();
            let last = i + 1 == rev.len();
            let us = (!last).then(|| conv(&bp / "upsamplers" / "0" / "conv", out, out, 3, 1, 1));
            up.push((resnets, us));
            prev = out;
        }
        let bottom = c.block_out_channels[0];
        Self {
            conv_in: conv(&p / "conv_in", c.latent_channels, top, 3, 1, 1),
            mid: MidBlock::new(&p / "mid_block", top, g, c.mid_attention),
            up,
            norm_out: group_norm(&p / "conv_norm_out", g, bottom),
            conv_out: conv(&p / "conv_out", bottom, c.out_channels, 3, 1, 1),
        }
    }
}

impl Module for Decoder {
    fn forward(&self, z: &Tensor) -> Tensor {
        let mut h = self.mid.forward(&z.apply(&self.conv_in));
        for (resnets, us) in &self.up {
            for r in resnets {
                h = r.forward(&h);
            }
            if let Some(us) = us {
                let (_, _, hh, ww) = h.size4().expect("[B, C, H, W]");
                h = h
                    .upsample_nearest2d([2 * hh, 2 * ww], Some(2.0), Some(2.0))
                    .apply(us);
            }
        }
        h.apply(&self.norm_out).silu().apply(&self.conv_out)
    }
}

/// The VAE network. Images are `[B, C, H, W]` in [-1, 1]; latents `[B, 4, H/8, W/8]`.
#[derive(Debug)]
pub struct Vae {
    encoder: Encoder,
    decoder: Decoder,
    quant_conv: nn::Conv2D,
    post_quant_conv: nn::Conv2D,
    /// Multiplies the posterior mean into the diffusion's latent space.
    pub scaling_factor: f64,
}

impl Vae {
    /// Builds the parameters under `p` (use the var store's root for diffusers names).
    pub fn new(p: &nn::Path, c: &VaeConfig) -> Self {
        let l = c.latent_channels;
        Self {
            encoder: Encoder::new(p / "encoder", c),
            decoder: Decoder::new(p / "decoder", c),
            quant_conv: conv(p / "quant_conv", 2 * l, 2 * l, 1, 1, 0),
            post_quant_conv: conv(p / "post_quant_conv", l, l, 1, 1, 0),
            scaling_factor: c.scaling_factor,
        }
    }

    /// Posterior (mean, log-variance), unscaled.
    pub fn encode(&self, x: &Tensor) -> (Tensor, Tensor) {
        let m = x.apply(&self.encoder).apply(&self.quant_conv);
        let parts = m.chunk(2, 1);
        (parts[0].shallow_clone(), parts[1].clamp(-30.0, 20.0))
    }

    /// Deterministic latent: posterior mean times the scale factor.
    pub fn encode_latent(&self, x: &Tensor) -> Tensor {
        self.encode(x).0 * self.scaling_factor
    }

    /// Image in about [-1, 1] from a scaled latent.
    pub fn decode_latent(&self, z: &Tensor) -> Tensor {
        self.decode_raw(&(z / self.scaling_factor))
    }

    /// Image from an unscaled latent (training path).
    pub fn decode_raw(&self, z: &Tensor) -> Tensor {
        z.apply(&self.post_quant_conv).apply(&self.decoder)
    }
}

/// What a VAE checkpoint's TOML holds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VaeFileConfig {
    /// Always "vae".
    pub kind: String,
    pub version: u32,
    pub vae: VaeConfig,
    /// Optimisation steps done (training resumes from here).
    #[serde(default)]
    pub step: u64,
}

/// A VAE with its own var store (frozen inside the world model; trained by `train::vae`).
#[derive(Debug)]
pub struct VaeModel {
    pub config: VaeConfig,
    pub vs: nn::VarStore,
    pub vae: Vae,
    pub step: u64,
}

impl VaeModel {
    pub const KIND: &'static str = "vae";
    pub const VERSION: u32 = 1;

    /// Fresh random weights.
    pub fn new(config: &VaeConfig, device: Device) -> Result<Self, CheckpointError> {
        config
            .validate()
            .map_err(|message| CheckpointError::Config {
                path: "<vae config>".into(),
                message,
            })?;
        let vs = nn::VarStore::new(device);
        let vae = Vae::new(&vs.root(), config);
        Ok(Self {
            config: config.clone(),
            vs,
            vae,
            step: 0,
        })
    }

    pub fn set_scaling_factor(&mut self, s: f64) {
        self.config.scaling_factor = s;
        self.vae.scaling_factor = s;
    }

    /// `<path>.safetensors` (diffusers names, no prefix) + `<path>.toml`.
    pub fn save(&self, path: &Path) -> Result<(), CheckpointError> {
        let (w, c) = checkpoint::checkpoint_paths(path);
        checkpoint::save_stores(&[("", &self.vs)], &w)?;
        checkpoint::write_config(
            &c,
            &VaeFileConfig {
                kind: Self::KIND.into(),
                version: Self::VERSION,
                vae: self.config.clone(),
                step: self.step,
            },
        )
    }

    pub fn load(path: &Path, device: Device) -> Result<Self, CheckpointError> {
        let (w, c) = checkpoint::checkpoint_paths(path);
        let fc: VaeFileConfig = checkpoint::read_config(&c)?;
        if fc.kind != Self::KIND || fc.version != Self::VERSION {
            return Err(CheckpointError::Config {
                path: c,
                message: format!(
                    "kind {:?} version {}, expected {:?} version {}",
                    fc.kind,
                    fc.version,
                    Self::KIND,
                    Self::VERSION
                ),
            });
        }
        let mut m = Self::new(&fc.vae, device).map_err(|e| match e {
            CheckpointError::Config { message, .. } => CheckpointError::Config {
                path: c.clone(),
                message,
            },
            e => e,
        })?;
        checkpoint::load_stores(&[("", &m.vs)], &w)?;
        m.step = fc.step;
        Ok(m)
    }

    /// Loads a diffusers `AutoencoderKL` safetensors file (no TOML) into a model of `config`,
    /// adapting 3-channel weights to the config's channel counts (see the module docs).
    pub fn load_diffusers(
        weights: &Path,
        config: &VaeConfig,
        device: Device,
    ) -> Result<Self, CheckpointError> {
        let m = Self::new(config, device)?;
        let tensors = adapt_diffusers_tensors(
            checkpoint::read_tensors(weights)?,
            config.in_channels,
            config.out_channels,
        );
        checkpoint::copy_into(&[("", &m.vs)], tensors, weights)?;
        Ok(m)
    }
}

/// Renames legacy attention names and reduces RGB in/out convolutions to `in_ch`/`out_ch`.
pub fn adapt_diffusers_tensors(
    tensors: Vec<(String, Tensor)>,
    in_ch: i64,
    out_ch: i64,
) -> Vec<(String, Tensor)> {
    tensors
        .into_iter()
        .map(|(name, t)| {
            let name = rename_legacy_attention(&name);
            let t = t.to_kind(Kind::Float);
            let t = if name == "encoder.conv_in.weight" && t.size()[1] == 3 && in_ch == 1 {
                t.sum_dim_intlist([1i64].as_slice(), true, Kind::Float)
            } else if (name == "decoder.conv_out.weight" || name == "decoder.conv_out.bias")
                && t.size()[0] == 3
                && out_ch == 1
            {
                t.mean_dim([0i64].as_slice(), true, Kind::Float)
            } else {
                t
            };
            (name, t)
        })
        .collect()
}

fn rename_legacy_attention(name: &str) -> String {
    if !name.contains(".attentions.") {
        return name.to_string();
    }
    for (old, new) in [
        (".query.", ".to_q."),
        (".key.", ".to_k."),
        (".value.", ".to_v."),
        (".proj_attn.", ".to_out.0."),
    ] {
        if name.contains(old) {
            return name.replace(old, new);
        }
    }
    name.to_string()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shapes_through_the_tiny_vae() {
        tch::set_num_threads(1);
        tch::manual_seed(0);
        let m = VaeModel::new(&VaeConfig::tiny(), Device::Cpu).unwrap();
        let x = Tensor::rand([2, 1, 64, 64], (Kind::Float, Device::Cpu)) * 2.0 - 1.0;
        let (mean, logvar) = m.vae.encode(&x);
        assert_eq!(mean.size(), vec![2, 4, 8, 8]);
        assert_eq!(logvar.size(), vec![2, 4, 8, 8]);
        let y = m.vae.decode_latent(&m.vae.encode_latent(&x));
        assert_eq!(y.size(), vec![2, 1, 64, 64]);
    }

    #[test]
    fn diffusers_names_and_attention() {
        let mut c = VaeConfig::tiny();
        c.mid_attention = true;
        c.layers_per_block = 2;
        let m = VaeModel::new(&c, Device::Cpu).unwrap();
        let vars = m.vs.variables();
        for n in [
            "encoder.conv_in.weight",
            "encoder.down_blocks.0.resnets.1.conv2.weight",
            "encoder.down_blocks.2.downsamplers.0.conv.weight",
            "encoder.down_blocks.2.resnets.0.conv_shortcut.weight",
            "encoder.mid_block.attentions.0.to_q.weight",
            "encoder.mid_block.attentions.0.to_out.0.bias",
            "encoder.mid_block.attentions.0.group_norm.weight",
            "decoder.up_blocks.0.resnets.2.norm1.weight",
            "decoder.up_blocks.2.upsamplers.0.conv.weight",
            "decoder.conv_norm_out.bias",
            "quant_conv.weight",
            "post_quant_conv.bias",
        ] {
            assert!(vars.contains_key(n), "missing {n}");
        }
        assert!(!vars.contains_key("encoder.down_blocks.3.downsamplers.0.conv.weight"));
        let x = Tensor::zeros([1, 1, 32, 32], (Kind::Float, Device::Cpu));
        assert_eq!(m.vae.encode_latent(&x).size(), vec![1, 4, 4, 4]);
    }

    /// An RGB diffusers-layout file (legacy attention names) loads into the 1-channel model and
    /// gives what the RGB network gives on the gray image replicated to 3 channels.
    #[test]
    fn rgb_diffusers_weights_adapt_to_grayscale() {
        tch::set_num_threads(1);
        tch::manual_seed(1);
        let mut rgb = VaeConfig::tiny();
        rgb.in_channels = 3;
        rgb.out_channels = 3;
        rgb.mid_attention = true;
        let src = VaeModel::new(&rgb, Device::Cpu).unwrap();
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("diffusion_pytorch_model.safetensors");
        let named: Vec<(String, Tensor)> = checkpoint::named_variables(&[("", &src.vs)])
            .into_iter()
            .map(|(n, t)| (n.replace(".to_q.", ".query."), t))
            .collect();
        checkpoint::write_tensors(&path, &named).unwrap();
        let mut gray_cfg = rgb.clone();
        gray_cfg.in_channels = 1;
        gray_cfg.out_channels = 1;
        let gray = VaeModel::load_diffusers(&path, &gray_cfg, Device::Cpu).unwrap();
        let x = Tensor::rand([1, 1, 32, 32], (Kind::Float, Device::Cpu)) * 2.0 - 1.0;
        let z_rgb = src.vae.encode_latent(&x.repeat([1, 3, 1, 1]));
        let z_gray = gray.vae.encode_latent(&x);
        assert!(z_rgb.allclose(&z_gray, 1e-4, 1e-4, false));
        let y_rgb = src
            .vae
            .decode_latent(&z_rgb)
            .mean_dim([1i64].as_slice(), true, Kind::Float);
        let y_gray = gray.vae.decode_latent(&z_gray);
        assert!(y_rgb.allclose(&y_gray, 1e-4, 1e-4, false));
    }
}
