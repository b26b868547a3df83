//! LPIPS (Zhang et al. 2018, "The Unreasonable Effectiveness of Deep Features as a Perceptual
//! Metric"), AlexNet variant with learned linear layers: the third frame-quality metric of the
//! paper's world-model evaluation (section IV-B).
//!
//! The network is not trained here; its weights come from a file the user supplies, in the
//! layout of the `lpips` Python package's `LPIPS(net="alex")` module, so its `state_dict` saves
//! straight into a file this loads:
//!
//! ```python
//! import lpips, safetensors.torch
//! safetensors.torch.save_file(lpips.LPIPS(net="alex").state_dict(), "lpips_alex.safetensors")
//! ```
//!
//! Names and shapes (checked on load, the wrong ones listed):
//! `net.slice1.0` conv 3->64 11x11 stride 4 pad 2, `net.slice2.3` 64->192 5x5 pad 2,
//! `net.slice3.6` 192->384 3x3, `net.slice4.8` 384->256 3x3, `net.slice5.10` 256->256 3x3 (each
//! `.weight` and `.bias`); `lin0..lin4.model.1.weight` [1, C, 1, 1]; optionally
//! `scaling_layer.shift` / `.scale` [1, 3, 1, 1] (the package's constants when absent).
//!
//! Grayscale frames in [0, 1] are mapped to [-1, 1] and repeated over the three input channels.
//! The distance is the sum over the five ReLU taps of the spatial mean of the linear layer applied
//! to the squared difference of channel-normalised features: 0 for identical frames, larger for
//! more different ones.

use std::path::{Path, PathBuf};

use tch::nn::{self, Module, VarStore};
use tch::{Device, Kind, Tensor};

use crate::checkpoint::{copy_into, read_tensors, CheckpointError};
use crate::metrics::to_unit;

/// (channels in, channels out, kernel, stride, padding, layer index in torchvision's AlexNet).
const CONVS: [(i64, i64, i64, i64, i64, usize); 5] = [
    (3, 64, 11, 4, 2, 0),
    (64, 192, 5, 1, 2, 3),
    (192, 384, 3, 1, 1, 6),
    (384, 256, 3, 1, 1, 8),
    (256, 256, 3, 1, 1, 10),
];
/// The `lpips` package's input normalisation (ImageNet statistics in [-1, 1] units).
const SHIFT: [f32; 3] = [-0.030, -0.088, -0.188];
const SCALE: [f32; 3] = [0.458, 0.448, 0.450];

#[derive(Debug, thiserror::Error)]
pub enum LpipsError {
    #[error("LPIPS weights {path}: {source}")]
    Weights {
        path: PathBuf,
        #[source]
        source: CheckpointError,
    },
    #[error("LPIPS input: {0}")]
    Input(String),
    #[error("torch: {0}")]
    Torch(#[from] tch::TchError),
}

/// The LPIPS network with its weights loaded.
pub struct Lpips {
    /// Holds the variables the layers use.
    vs: VarStore,
    convs: Vec<nn::Conv2D>,
    lins: Vec<nn::Conv2D>,
    shift: Tensor,
    scale: Tensor,
    device: Device,
}

impl std::fmt::Debug for Lpips {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Lpips")
            .field("device", &self.device)
            .finish()
    }
}

impl Lpips {
    /// The network with freshly initialised weights (tests; [`Self::save`] writes them).
    pub fn untrained(device: Device) -> Lpips {
        let vs = VarStore::new(device);
        let root = vs.root();
        let convs = CONVS
            .iter()
            .enumerate()
            .map(|(i, &(cin, cout, k, stride, padding, idx))| {
                nn::conv2d(
                    &root / "net" / format!("slice{}", i + 1) / idx.to_string(),
                    cin,
                    cout,
                    k,
                    nn::ConvConfig {
                        stride,
                        padding,
                        ..Default::default()
                    },
                )
            })
            .collect();
        let lins = CONVS
            .iter()
            .enumerate()
            .map(|(i, &(_, cout, ..))| {
                nn::conv2d(
                    &root / format!("lin{i}") / "model" / "1",
                    cout,
                    1,
                    1,
                    nn::ConvConfig {
                        bias: false,
                        ..Default::default()
                    },
                )
            })
            .collect();
        let sl = &root / "scaling_layer";
        let shift = sl.var_copy("shift", &Tensor::from_slice(&SHIFT).view([1, 3, 1, 1]));
        let scale = sl.var_copy("scale", &Tensor::from_slice(&SCALE).view([1, 3, 1, 1]));
        let mut vs = vs;
        vs.freeze();
        Lpips {
            vs,
            convs,
            lins,
            shift,
            scale,
            device,
        }
    }

    /// Loads the weights from a safetensors file (see the module docs for the layout).
    pub fn load(path: &Path, device: Device) -> Result<Lpips, LpipsError> {
        let wrap = |source| LpipsError::Weights {
            path: path.to_path_buf(),
            source,
        };
        let model = Lpips::untrained(device);
        let mut tensors = read_tensors(path).map_err(wrap)?;
        for (name, value) in [
            ("scaling_layer.shift", SHIFT),
            ("scaling_layer.scale", SCALE),
        ] {
            if !tensors.iter().any(|(n, _)| n == name) {
                tensors.push((name.into(), Tensor::from_slice(&value).view([1, 3, 1, 1])));
            }
        }
        copy_into(&[("", &model.vs)], tensors, path).map_err(wrap)?;
        Ok(model)
    }

    /// Writes the weights in the layout [`Self::load`] reads.
    pub fn save(&self, path: &Path) -> Result<(), CheckpointError> {
        crate::checkpoint::save_stores(&[("", &self.vs)], path)
    }

    /// Per-pair distances of two batches `[N, 1, H, W]` (or `[N, H, W]`) in [0, 1].
    pub fn distance_batch(&self, a: &Tensor, b: &Tensor) -> Result<Vec<f64>, LpipsError> {
        if a.size() != b.size() {
            return Err(LpipsError::Input(format!(
                "batch shapes differ: {:?} and {:?}",
                a.size(),
                b.size()
            )));
        }
        let prep = |x: &Tensor| -> Result<Tensor, LpipsError> {
            let x = match x.dim() {
                3 => x.unsqueeze(1),
                4 if x.size()[1] == 1 => x.shallow_clone(),
                _ => {
                    return Err(LpipsError::Input(format!(
                        "expected [N, 1, H, W] or [N, H, W] grayscale, got {:?}",
                        x.size()
                    )))
                }
            };
            let x = x.to_kind(Kind::Float).to_device(self.device) * 2.0 - 1.0;
            Ok((x.repeat([1, 3, 1, 1]) - &self.shift) / &self.scale)
        };
        let (mut xa, mut xb) = (prep(a)?, prep(b)?);
        let n = xa.size()[0];
        let total = tch::no_grad(|| {
            let mut total = Tensor::zeros([n], (Kind::Float, self.device));
            for (i, (conv, lin)) in self.convs.iter().zip(&self.lins).enumerate() {
                if i == 1 || i == 2 {
                    // torchvision's AlexNet pools after the first two ReLUs.
                    xa = xa.max_pool2d([3, 3], [2, 2], [0, 0], [1, 1], false);
                    xb = xb.max_pool2d([3, 3], [2, 2], [0, 0], [1, 1], false);
                }
                xa = conv.forward(&xa).relu();
                xb = conv.forward(&xb).relu();
                let d = (normalise(&xa) - normalise(&xb)).square();
                total += lin
                    .forward(&d)
                    .mean_dim([1i64, 2, 3].as_slice(), false, Kind::Float);
            }
            total
        });
        Ok(Vec::<f64>::try_from(
            total.to_kind(Kind::Double).to_device(Device::Cpu),
        )?)
    }

    /// Distance between two `px` x `px` grayscale frames of bytes.
    pub fn distance(&self, a: &[u8], b: &[u8], px: usize) -> Result<f64, LpipsError> {
        if a.len() != px * px || b.len() != px * px {
            return Err(LpipsError::Input(format!(
                "frames of {} and {} bytes for {px}x{px}",
                a.len(),
                b.len()
            )));
        }
        let t = |x: &[u8]| Tensor::from_slice(&to_unit(x)).view([1, 1, px as i64, px as i64]);
        Ok(self.distance_batch(&t(a), &t(b))?[0])
    }
}

/// Unit length along channels (the package's `normalize_tensor`, eps 1e-10).
fn normalise(x: &Tensor) -> Tensor {
    let norm = x
        .square()
        .sum_dim_intlist([1i64].as_slice(), true, Kind::Float)
        .sqrt();
    x / (norm + 1e-10)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame(px: usize, seed: u32) -> Vec<u8> {
        (0..px * px)
            .map(|i| {
                let (x, y) = ((i % px) as f32, (i / px) as f32);
                let v = 128.0
                    + 60.0 * ((x * 0.3 + seed as f32).sin() * (y * 0.2).cos())
                    + 20.0 * ((x * y * 0.01 + seed as f32 * 1.7).sin());
                v.clamp(0.0, 255.0) as u8
            })
            .collect()
    }

    fn noisy(f: &[u8], amp: f32, seed: u64) -> Vec<u8> {
        let mut s = seed;
        f.iter()
            .map(|&v| {
                s = controllers::seed::finalise64(s.wrapping_add(controllers::seed::GOLDEN));
                let u = (s >> 40) as f32 / (1u64 << 24) as f32 - 0.5;
                (v as f32 + amp * u).clamp(0.0, 255.0) as u8
            })
            .collect()
    }

    fn positive_lins(m: &Lpips) {
        // LPIPS's linear layers are non-negative (the package clamps them): random ones are not.
        tch::no_grad(|| {
            for lin in &m.lins {
                let mut w = lin.ws.shallow_clone();
                let a = w.abs();
                w.copy_(&a);
            }
        });
    }

    #[test]
    fn identical_frames_are_zero_apart_and_distance_grows_with_noise() {
        tch::set_num_threads(1);
        tch::manual_seed(3);
        let m = Lpips::untrained(Device::Cpu);
        positive_lins(&m);
        let px = 64;
        let a = frame(px, 1);
        assert!(m.distance(&a, &a, px).unwrap().abs() < 1e-9);
        let d_small = m.distance(&a, &noisy(&a, 20.0, 5), px).unwrap();
        let d_large = m.distance(&a, &noisy(&a, 120.0, 5), px).unwrap();
        let d_other = m.distance(&a, &frame(px, 9), px).unwrap();
        assert!(d_small > 0.0, "{d_small}");
        assert!(d_large > d_small, "{d_large} <= {d_small}");
        assert!(d_other > d_small, "{d_other} <= {d_small}");
        let b = noisy(&a, 60.0, 8);
        let (ab, ba) = (
            m.distance(&a, &b, px).unwrap(),
            m.distance(&b, &a, px).unwrap(),
        );
        assert!((ab - ba).abs() < 1e-6 * ab.max(1e-9), "{ab} vs {ba}");
    }

    #[test]
    fn weights_round_trip_through_a_file_and_bad_files_are_named() {
        tch::set_num_threads(1);
        tch::manual_seed(4);
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("lpips_alex.safetensors");
        let m = Lpips::untrained(Device::Cpu);
        positive_lins(&m);
        m.save(&path).unwrap();
        let back = Lpips::load(&path, Device::Cpu).unwrap();
        let (a, b) = (frame(64, 2), frame(64, 3));
        let (d0, d1) = (
            m.distance(&a, &b, 64).unwrap(),
            back.distance(&a, &b, 64).unwrap(),
        );
        assert_eq!(d0, d1);

        // A file without the scaling buffers (made by hand) loads with the package's constants.
        let mut tensors = read_tensors(&path).unwrap();
        tensors.retain(|(n, _)| !n.starts_with("scaling_layer"));
        let bare = dir.path().join("bare.safetensors");
        crate::checkpoint::write_tensors(&bare, &tensors).unwrap();
        let d2 = Lpips::load(&bare, Device::Cpu)
            .unwrap()
            .distance(&a, &b, 64)
            .unwrap();
        assert!((d2 - d0).abs() < 1e-9);

        // A wrong shape and a missing layer are both named.
        let mut bad = read_tensors(&path).unwrap();
        bad.retain(|(n, _)| n != "lin4.model.1.weight");
        for (n, t) in bad.iter_mut() {
            if n == "net.slice2.3.weight" {
                *t = Tensor::zeros([192, 64, 3, 3], (Kind::Float, Device::Cpu));
            }
        }
        let badp = dir.path().join("bad.safetensors");
        crate::checkpoint::write_tensors(&badp, &bad).unwrap();
        let msg = Lpips::load(&badp, Device::Cpu).unwrap_err().to_string();
        assert!(msg.contains("bad.safetensors"), "{msg}");
        assert!(msg.contains("lin4.model.1.weight"), "{msg}");
        assert!(msg.contains("net.slice2.3.weight"), "{msg}");
        assert!(Lpips::load(&dir.path().join("none.safetensors"), Device::Cpu).is_err());
    }

    #[test]
    fn wrong_inputs_are_errors() {
        tch::set_num_threads(1);
        let m = Lpips::untrained(Device::Cpu);
        assert!(m.distance(&[0u8; 10], &[0u8; 16], 4).is_err());
        let a = Tensor::zeros([2, 3, 32, 32], (Kind::Float, Device::Cpu));
        assert!(m.distance_batch(&a, &a).is_err());
        let b = Tensor::zeros([2, 1, 32, 32], (Kind::Float, Device::Cpu));
        let c = Tensor::zeros([1, 1, 32, 32], (Kind::Float, Device::Cpu));
        assert!(m.distance_batch(&b, &c).is_err());
    }
}
