//! Random numbers that do not come from libtorch's generators.
//!
//! libtorch's CPU and CUDA generators are process-global: `tch::manual_seed` seeds them for every
//! thread, and every `randn`, `uniform_` or `dropout` anywhere in the process draws from them. A
//! model initialised or trained "with a seed" through them gets other numbers whenever another
//! thread draws meanwhile (tests running in parallel, a campaign's trials, a server), so its seed
//! does not decide its weights. Here the numbers come from ChaCha8 streams, drawn on the CPU and
//! moved to the model's device (as the diffusion noise is, [`crate::diffusion::gaussian`]): the
//! same seed gives the same weights and dropout masks whatever else the process does, on any
//! device.

use std::sync::Mutex;

use controllers::seed::stream_seed;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use tch::nn::{self, init::NormalOrUniform, Init};
use tch::Tensor;

/// Parameter initialisation from a seed. Each variable draws from its own stream, named by its
/// path in the var store, so its values depend on the seed and its name only (not on the order
/// the variables are made in, nor on the other layers).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct SeededInit {
    seed: u64,
}

impl SeededInit {
    pub fn new(seed: u64) -> Self {
        SeededInit { seed }
    }

    /// `dims` values of `init` for the variable called `name`, as f32 on the CPU.
    pub fn draw(&self, name: &str, dims: &[i64], init: Init) -> Tensor {
        let n: i64 = dims.iter().product();
        let mut rng = ChaCha8Rng::seed_from_u64(stream_seed(self.seed, name));
        let uniform = |rng: &mut ChaCha8Rng, lo: f64, up: f64| -> Vec<f32> {
            (0..n)
                .map(|_| (lo + (up - lo) * rng.gen::<f64>()) as f32)
                .collect()
        };
        let normal = |rng: &mut ChaCha8Rng, mean: f64, std: f64| -> Vec<f32> {
            (0..n)
                .map(|_| (mean + std * rng.sample::<f64, _>(StandardNormal)) as f32)
                .collect()
        };
        let values = match init {
            Init::Const(c) => vec![c as f32; n as usize],
            Init::Uniform { lo, up } => uniform(&mut rng, lo, up),
            Init::Randn { mean, stdev } => normal(&mut rng, mean, stdev),
            Init::Kaiming {
                dist,
                fan,
                non_linearity,
            } => {
                let std = non_linearity.gain() / (fan.for_weight_dims(dims) as f64).sqrt();
                match dist {
                    NormalOrUniform::Uniform => {
                        let bound = 3f64.sqrt() * std;
                        uniform(&mut rng, -bound, bound)
                    }
                    NormalOrUniform::Normal => normal(&mut rng, 0.0, std),
                }
            }
            Init::Orthogonal { gain } => {
                // As libtorch does it, from seeded normal values: Q of the QR decomposition,
                // signs fixed by R's diagonal (a CPU computation, deterministic).
                let rows = dims[0];
                let cols = n / rows.max(1);
                let a = Tensor::from_slice(&normal(&mut rng, 0.0, 1.0)).view([rows, cols]);
                let a = if rows < cols { a.tr() } else { a };
                let (q, r) = Tensor::linalg_qr(&a, "reduced");
                let q = q * r.diag(0).sign();
                let q = if rows < cols { q.tr() } else { q };
                return (q * gain).contiguous().view(dims);
            }
        };
        Tensor::from_slice(&values).view(dims)
    }

    /// A variable `name` under `p` drawn from `init` (trainable, on `p`'s device).
    pub fn var(&self, p: &nn::Path, name: &str, dims: &[i64], init: Init) -> Tensor {
        p.var_copy(name, &self.draw(&p.path(name), dims, init))
    }

    /// [`nn::linear`] with its default initialisation (Kaiming-uniform weights, biases uniform in
    /// ±1/sqrt(in_dim)), drawn here.
    pub fn linear(&self, p: &nn::Path, in_dim: i64, out_dim: i64) -> nn::Linear {
        let bound = 1.0 / (in_dim as f64).sqrt();
        nn::Linear {
            ws: self.var(
                p,
                "weight",
                &[out_dim, in_dim],
                nn::init::DEFAULT_KAIMING_UNIFORM,
            ),
            bs: Some(self.var(
                p,
                "bias",
                &[out_dim],
                Init::Uniform {
                    lo: -bound,
                    up: bound,
                },
            )),
        }
    }

    /// [`nn::conv2d`] with `c`'s initialisation drawn here.
    pub fn conv2d(
        &self,
        p: &nn::Path,
        in_dim: i64,
        out_dim: i64,
        ksize: i64,
        c: nn::ConvConfig,
    ) -> nn::Conv2D {
        let conv = nn::conv2d(
            p,
            in_dim,
            out_dim,
            ksize,
            nn::ConvConfig {
                ws_init: Init::Const(0.0),
                bs_init: Init::Const(0.0),
                ..c
            },
        );
        tch::no_grad(|| {
            let mut ws = conv.ws.shallow_clone();
            ws.copy_(&self.draw(&p.path("weight"), &ws.size(), c.ws_init));
            if let Some(bs) = &conv.bs {
                let mut bs = bs.shallow_clone();
                bs.copy_(&self.draw(&p.path("bias"), &bs.size(), c.bs_init));
            }
        });
        conv
    }
}

/// Dropout whose masks come from a ChaCha8 stream instead of libtorch's generator. One per
/// model, shared by its layers; [`SeededDropout::reseed`] at the start of a training run makes
/// the run's masks a function of its seed.
#[derive(Debug)]
pub struct SeededDropout {
    rng: Mutex<ChaCha8Rng>,
}

impl SeededDropout {
    pub fn new(seed: u64) -> Self {
        SeededDropout {
            rng: Mutex::new(ChaCha8Rng::seed_from_u64(seed)),
        }
    }

    pub fn reseed(&self, seed: u64) {
        *self.rng.lock().unwrap_or_else(|e| e.into_inner()) = ChaCha8Rng::seed_from_u64(seed);
    }

    /// `x` with each element zeroed with probability `p` and the others scaled by 1 / (1 - p)
    /// when `train` (as `Tensor::dropout`), else `x` itself.
    pub fn apply(&self, x: &Tensor, p: f64, train: bool) -> Tensor {
        if !train || p <= 0.0 {
            return x.shallow_clone();
        }
        let keep = 1.0 - p;
        let scale = (1.0 / keep) as f32;
        let mask: Vec<f32> = {
            let mut rng = self.rng.lock().unwrap_or_else(|e| e.into_inner());
            (0..x.numel())
                .map(|_| if rng.gen::<f64>() < keep { scale } else { 0.0 })
                .collect()
        };
        let mask = Tensor::from_slice(&mask)
            .view(x.size().as_slice())
            .to_device(x.device())
            .to_kind(x.kind());
        x * mask
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::{nn::VarStore, Device, Kind};

    /// A thread drawing from libtorch's generator the whole time, reseeding it.
    fn noisy_neighbour(stop: &std::sync::atomic::AtomicBool) {
        let mut i = 0;
        while !stop.load(std::sync::atomic::Ordering::Relaxed) {
            tch::manual_seed(i);
            let _ = Tensor::randn([64, 64], (Kind::Float, Device::Cpu)).dropout(0.5, true);
            i += 1;
        }
    }

    fn build(seed: u64) -> VarStore {
        let vs = VarStore::new(Device::Cpu);
        let init = SeededInit::new(seed);
        let root = vs.root();
        let _ = init.linear(&(&root / "fc"), 16, 8);
        let _ = init.conv2d(&(&root / "conv"), 3, 4, 3, Default::default());
        let _ = init.var(
            &root,
            "emb",
            &[4, 5],
            Init::Randn {
                mean: 0.0,
                stdev: 0.02,
            },
        );
        let _ = init.var(&root, "orth", &[6, 4], Init::Orthogonal { gain: 1.0 });
        vs
    }

    #[test]
    fn the_same_seed_gives_the_same_weights_whatever_else_draws() {
        let stop = std::sync::atomic::AtomicBool::new(false);
        std::thread::scope(|s| {
            s.spawn(|| noisy_neighbour(&stop));
            let a = build(7);
            let b = build(7);
            let c = build(8);
            stop.store(true, std::sync::atomic::Ordering::Relaxed);
            let (a, b, c) = (a.variables(), b.variables(), c.variables());
            assert_eq!(a.len(), 6);
            for (name, t) in &a {
                assert!(t.equal(&b[name]), "{name}");
                assert!(t.requires_grad(), "{name}");
                if name != "conv.bias" {
                    assert!(!t.equal(&c[name]), "{name}: another seed, other values");
                }
            }
        });
    }

    #[test]
    fn draws_have_the_initialisations_moments() {
        let init = SeededInit::new(3);
        let stats = |t: &Tensor| {
            (
                t.mean(Kind::Double).double_value(&[]),
                t.std(true).double_value(&[]),
            )
        };
        // Kaiming uniform (ReLU gain) for fan-in 256: bound sqrt(6 / 256).
        let k = init.draw("k", &[128, 256], nn::init::DEFAULT_KAIMING_UNIFORM);
        let bound = (6.0f64 / 256.0).sqrt();
        assert!(k.abs().max().double_value(&[]) <= bound);
        let (m, s) = stats(&k);
        assert!(
            m.abs() < 0.01 && (s - bound / 3f64.sqrt()).abs() < 0.01 * bound,
            "{m} {s}"
        );
        let (m, s) = stats(&init.draw(
            "n",
            &[200, 200],
            Init::Randn {
                mean: 1.0,
                stdev: 0.5,
            },
        ));
        assert!((m - 1.0).abs() < 0.01 && (s - 0.5).abs() < 0.01, "{m} {s}");
        let q = init.draw("q", &[6, 4], Init::Orthogonal { gain: 1.0 });
        let eye = Tensor::eye(4, (Kind::Float, Device::Cpu));
        assert!(q.tr().matmul(&q).allclose(&eye, 1e-5, 1e-5, false));
        assert!(init
            .draw("c", &[3], Init::Const(2.0))
            .equal(&Tensor::from_slice(&[2.0f32; 3])));
    }

    #[test]
    fn dropout_masks_follow_the_seed_and_keep_the_expectation() {
        let stop = std::sync::atomic::AtomicBool::new(false);
        std::thread::scope(|s| {
            s.spawn(|| noisy_neighbour(&stop));
            let x = Tensor::ones([100, 100], (Kind::Float, Device::Cpu));
            let d = SeededDropout::new(5);
            let a = d.apply(&x, 0.25, true);
            let a2 = d.apply(&x, 0.25, true);
            d.reseed(5);
            let b = d.apply(&x, 0.25, true);
            stop.store(true, std::sync::atomic::Ordering::Relaxed);
            assert!(a.equal(&b));
            assert!(!a.equal(&a2), "the stream moves on");
            let zeros = a.eq(0.0).sum(Kind::Int64).int64_value(&[]);
            assert!((2300..2700).contains(&zeros), "{zeros}");
            assert!((a.mean(Kind::Double).double_value(&[]) - 1.0).abs() < 0.03);
            assert!(d.apply(&x, 0.25, false).equal(&x));
            assert!(d.apply(&x, 0.0, true).equal(&x));
        });
    }
}
