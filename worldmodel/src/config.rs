//! Model configurations (serde TOML): the VAE, the CDiT, the diffusion schedule and the world
//! model that ties them together. Checkpoints store these next to their weights so a file says
//! which network it holds.

use serde::{Deserialize, Serialize};

/// AutoencoderKL-style VAE, laid out as diffusers' `AutoencoderKL` (`DownEncoderBlock2D` /
/// `UpDecoderBlock2D` blocks) so its parameter names match diffusers safetensors files.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VaeConfig {
    /// Image channels seen by the encoder (1 for B-mode; 3 for unadapted SD weights).
    pub in_channels: i64,
    /// Image channels produced by the decoder.
    pub out_channels: i64,
    pub latent_channels: i64,
    /// Width of each resolution level; `len - 1` down-samplings (4 levels = 8x).
    pub block_out_channels: Vec<i64>,
    pub layers_per_block: i64,
    pub norm_num_groups: i64,
    /// Self-attention in the mid blocks (SD has it; the tiny CPU VAE leaves it out).
    pub mid_attention: bool,
    /// Latents are `mean * scaling_factor` so they have roughly unit variance for the diffusion.
    pub scaling_factor: f64,
}

impl VaeConfig {
    /// The CPU-sized VAE for 64 px images (8x8x4 latents); 16 channels at full resolution keep
    /// training and decoding cheap on 2 cores.
    pub fn tiny() -> Self {
        Self {
            in_channels: 1,
            out_channels: 1,
            latent_channels: 4,
            block_out_channels: vec![16, 32, 64, 64],
            layers_per_block: 1,
            norm_num_groups: 8,
            mid_attention: false,
            scaling_factor: 1.0,
        }
    }

    /// Stable Diffusion's VAE (`sd-vae-ft-mse` / SD 1.x `vae/config.json`), single channel: load
    /// the RGB weights with [`crate::vae::VaeModel::load_diffusers`], which adapts the first and
    /// last convolutions.
    pub fn stable_diffusion() -> Self {
        Self {
            in_channels: 1,
            out_channels: 1,
            latent_channels: 4,
            block_out_channels: vec![128, 256, 512, 512],
            layers_per_block: 2,
            norm_num_groups: 32,
            mid_attention: true,
            scaling_factor: 0.18215,
        }
    }

    /// Spatial down-sampling factor of the encoder.
    pub fn downsample_factor(&self) -> i64 {
        1 << (self.block_out_channels.len().saturating_sub(1))
    }

    /// Checks the sizes are usable (non-empty levels, group norm divisibility).
    pub fn validate(&self) -> Result<(), String> {
        if self.block_out_channels.is_empty() {
            return Err("vae.block_out_channels must not be empty".into());
        }
        if self.in_channels < 1 || self.out_channels < 1 || self.latent_channels < 1 {
            return Err("vae channel counts must be >= 1".into());
        }
        if self.layers_per_block < 1 {
            return Err("vae.layers_per_block must be >= 1".into());
        }
        for &c in &self.block_out_channels {
            if self.norm_num_groups < 1 || c % self.norm_num_groups != 0 {
                return Err(format!(
                    "vae.block_out_channels entry {c} is not divisible by norm_num_groups {}",
                    self.norm_num_groups
                ));
            }
        }
        if !(self.scaling_factor.is_finite() && self.scaling_factor > 0.0) {
            return Err(format!(
                "vae.scaling_factor must be finite and > 0, got {}",
                self.scaling_factor
            ));
        }
        Ok(())
    }
}

/// Conditional Diffusion Transformer (NWM's CDiT) sizes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CditConfig {
    pub latent_channels: i64,
    /// Side of the (square) latent in latent pixels: image_px / 8.
    pub latent_px: i64,
    pub patch_size: i64,
    pub hidden: i64,
    pub depth: usize,
    pub heads: i64,
    pub mlp_ratio: f64,
    /// Context frames c (the paper uses 4).
    pub context_frames: i64,
    /// L in the action embedding: frequencies pi / 2^l for l = 0..L-1.
    pub action_frequencies: i64,
    /// Width of the sinusoidal embedding fed to the diffusion-step and time-offset MLPs.
    pub frequency_embedding: i64,
    /// The time offset is embedded as `dt_s / dt_unit_s` (so 0.01 s steps look like DiT's
    /// integer diffusion steps to the sinusoidal embedding).
    pub dt_unit_s: f64,
}

impl CditConfig {
    fn sized(latent_px: i64, patch_size: i64, hidden: i64, depth: usize, heads: i64) -> Self {
        Self {
            latent_channels: 4,
            latent_px,
            patch_size,
            hidden,
            depth,
            heads,
            mlp_ratio: 4.0,
            context_frames: 4,
            action_frequencies: 6,
            frequency_embedding: 256,
            dt_unit_s: 0.01,
        }
    }

    /// For a 2-core CPU: 64 px images, 8x8 latents, 16 tokens per frame.
    pub fn tiny() -> Self {
        let mut c = Self::sized(8, 2, 128, 4, 4);
        c.frequency_embedding = 64;
        c
    }

    /// NWM CDiT-S (hidden 384, depth 12, 6 heads) on 256 px images (32x32 latents).
    pub fn s() -> Self {
        Self::sized(32, 2, 384, 12, 6)
    }
    /// NWM CDiT-B.
    pub fn b() -> Self {
        Self::sized(32, 2, 768, 12, 12)
    }
    /// NWM CDiT-L.
    pub fn l() -> Self {
        Self::sized(32, 2, 1024, 24, 16)
    }
    /// NWM CDiT-XL.
    pub fn xl() -> Self {
        Self::sized(32, 2, 1152, 28, 16)
    }

    /// A preset by name: tiny, s, b, l, xl.
    pub fn preset(name: &str) -> Option<Self> {
        match name.to_ascii_lowercase().as_str() {
            "tiny" => Some(Self::tiny()),
            "s" => Some(Self::s()),
            "b" => Some(Self::b()),
            "l" => Some(Self::l()),
            "xl" => Some(Self::xl()),
            _ => None,
        }
    }

    /// Tokens per frame.
    pub fn tokens_per_frame(&self) -> i64 {
        let side = self.latent_px / self.patch_size.max(1);
        side * side
    }

    pub fn validate(&self) -> Result<(), String> {
        if self.patch_size < 1 || self.latent_px < 1 || self.latent_px % self.patch_size != 0 {
            return Err(format!(
                "cdit.latent_px {} must be a positive multiple of cdit.patch_size {}",
                self.latent_px, self.patch_size
            ));
        }
        if self.heads < 1 || self.hidden % self.heads != 0 {
            return Err(format!(
                "cdit.hidden {} must be divisible by cdit.heads {}",
                self.hidden, self.heads
            ));
        }
        if self.depth == 0 || self.context_frames < 1 || self.action_frequencies < 1 {
            return Err("cdit.depth, context_frames and action_frequencies must be >= 1".into());
        }
        if self.frequency_embedding < 2 || self.frequency_embedding % 2 != 0 {
            return Err("cdit.frequency_embedding must be even and >= 2".into());
        }
        if !(self.mlp_ratio > 0.0 && self.dt_unit_s > 0.0) {
            return Err("cdit.mlp_ratio and cdit.dt_unit_s must be > 0".into());
        }
        Ok(())
    }
}

/// The forward (noising) process: linear betas over `train_steps`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DiffusionConfig {
    pub train_steps: usize,
    pub beta_start: f64,
    pub beta_end: f64,
}

impl Default for DiffusionConfig {
    fn default() -> Self {
        Self {
            train_steps: 1000,
            beta_start: 1e-4,
            beta_end: 0.02,
        }
    }
}

/// Everything a world-model checkpoint's TOML holds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WorldModelConfig {
    /// Always "world_model" (so a VAE or policy file is not loaded by mistake).
    pub kind: String,
    pub version: u32,
    /// Image side in pixels (square, single channel).
    pub image_px: i64,
    /// Per-dimension action scales: translation (m) x, y, z then rotation vector (rad) x, y, z.
    /// The networks see `a[i] / action_scales[i]` (paper eq. 5).
    pub action_scales: [f64; 6],
    pub vae: VaeConfig,
    pub cdit: CditConfig,
    #[serde(default)]
    pub diffusion: DiffusionConfig,
}

impl WorldModelConfig {
    pub const KIND: &'static str = "world_model";
    pub const VERSION: u32 = 1;

    /// Tiny VAE + tiny CDiT for 64 px images.
    pub fn tiny(action_scales: [f64; 6]) -> Self {
        Self {
            kind: Self::KIND.into(),
            version: Self::VERSION,
            image_px: 64,
            action_scales,
            vae: VaeConfig::tiny(),
            cdit: CditConfig::tiny(),
            diffusion: DiffusionConfig::default(),
        }
    }

    pub fn validate(&self) -> Result<(), String> {
        if self.kind != Self::KIND {
            return Err(format!(
                "kind is {:?}, expected {:?}",
                self.kind,
                Self::KIND
            ));
        }
        if self.version != Self::VERSION {
            return Err(format!(
                "version is {}, this build reads version {}",
                self.version,
                Self::VERSION
            ));
        }
        self.vae.validate()?;
        self.cdit.validate()?;
        let f = self.vae.downsample_factor();
        if self.image_px < 1 || self.image_px % f != 0 || self.image_px / f != self.cdit.latent_px {
            return Err(format!(
                "image_px {} / VAE down-sampling {f} must equal cdit.latent_px {}",
                self.image_px, self.cdit.latent_px
            ));
        }
        if self.vae.latent_channels != self.cdit.latent_channels {
            return Err(format!(
                "vae.latent_channels {} != cdit.latent_channels {}",
                self.vae.latent_channels, self.cdit.latent_channels
            ));
        }
        if let Some(i) = self
            .action_scales
            .iter()
            .position(|s| !(s.is_finite() && *s > 0.0))
        {
            return Err(format!(
                "action_scales[{i}] = {} must be finite and > 0",
                self.action_scales[i]
            ));
        }
        let d = &self.diffusion;
        if d.train_steps < 2
            || !(0.0 < d.beta_start && d.beta_start <= d.beta_end && d.beta_end < 1.0)
        {
            return Err(
                "diffusion needs train_steps >= 2 and 0 < beta_start <= beta_end < 1".into(),
            );
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn presets_match_nwm_and_validate() {
        let s = CditConfig::s();
        assert_eq!((s.hidden, s.depth, s.heads), (384, 12, 6));
        let b = CditConfig::b();
        assert_eq!((b.hidden, b.depth, b.heads), (768, 12, 12));
        let l = CditConfig::l();
        assert_eq!((l.hidden, l.depth, l.heads), (1024, 24, 16));
        let xl = CditConfig::xl();
        assert_eq!((xl.hidden, xl.depth, xl.heads), (1152, 28, 16));
        for c in [CditConfig::tiny(), s, b, l, xl] {
            c.validate().unwrap();
            assert_eq!(c.context_frames, 4);
        }
        assert_eq!(VaeConfig::tiny().downsample_factor(), 8);
        WorldModelConfig::tiny([0.01, 0.01, 0.01, 0.1, 0.1, 0.1])
            .validate()
            .unwrap();
    }

    #[test]
    fn toml_round_trip_and_unknown_keys_rejected() {
        let c = WorldModelConfig::tiny([0.01, 0.02, 0.03, 0.1, 0.2, 0.3]);
        let text = toml::to_string(&c).unwrap();
        let back: WorldModelConfig = toml::from_str(&text).unwrap();
        assert_eq!(back, c);
        let bad = text.replace("patch_size", "patch_sz");
        assert!(toml::from_str::<WorldModelConfig>(&bad).is_err());
    }

    #[test]
    fn inconsistent_sizes_are_named() {
        let mut c = WorldModelConfig::tiny([1.0; 6]);
        c.cdit.latent_px = 16;
        let e = c.validate().unwrap_err();
        assert!(e.contains("latent_px"), "{e}");
        let mut c = WorldModelConfig::tiny([1.0; 6]);
        c.action_scales[4] = 0.0;
        assert!(c.validate().unwrap_err().contains("action_scales[4]"));
    }
}
