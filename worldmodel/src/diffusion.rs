//! Gaussian diffusion over latents (paper eq. 1 and 3): linear betas, q_sample, the epsilon-MSE
//! loss, and respaced DDPM / DDIM samplers.
//!
//! Respacing uses "trailing" timesteps (`t_i = T - 1 - i*T/k`, so one step starts at t = 999),
//! as in Lin et al. 2024 "Common Diffusion Noise Schedules and Sample Steps are Flawed": with the
//! leading spacing of guided-diffusion a 1-step sampler would start from almost clean t = 0.
//! Sampling noise comes from a ChaCha8 stream seeded by the caller and is drawn on the CPU, so
//! the same seed gives the same draws on every device and thread count.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};
use tch::{Device, Kind, Tensor};

use crate::config::DiffusionConfig;

/// Which reverse process, and with how many network evaluations.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "lowercase")]
pub enum Sampler {
    /// Ancestral DDPM on a respaced chain (posterior variance of the respaced betas).
    Ddpm { steps: usize },
    /// DDIM; eta = 0 is deterministic given the initial noise, eta = 1 matches DDPM.
    Ddim { steps: usize, eta: f64 },
}

impl Sampler {
    pub fn steps(&self) -> usize {
        match *self {
            Sampler::Ddpm { steps } | Sampler::Ddim { steps, .. } => steps,
        }
    }
}

impl Default for Sampler {
    fn default() -> Self {
        Sampler::Ddim {
            steps: 10,
            eta: 0.0,
        }
    }
}

/// Standard normal noise of `shape` from `rng`, as f32 on `device`.
pub fn gaussian(rng: &mut ChaCha8Rng, shape: &[i64], device: Device) -> Tensor {
    let n: i64 = shape.iter().product();
    let v: Vec<f32> = (0..n).map(|_| StandardNormal.sample(rng)).collect();
    Tensor::from_slice(&v).view(shape).to_device(device)
}

#[derive(Debug, Clone)]
pub struct Diffusion {
    pub config: DiffusionConfig,
    betas: Vec<f64>,
    alphas_cumprod: Vec<f64>,
}

impl Diffusion {
    pub fn new(config: &DiffusionConfig) -> Self {
        let n = config.train_steps;
        let betas: Vec<f64> = (0..n)
            .map(|i| {
                config.beta_start
                    + (config.beta_end - config.beta_start) * i as f64 / (n.max(2) - 1) as f64
            })
            .collect();
        let mut acc = 1.0;
        let alphas_cumprod = betas
            .iter()
            .map(|b| {
                acc *= 1.0 - b;
                acc
            })
            .collect();
        Self {
            config: config.clone(),
            betas,
            alphas_cumprod,
        }
    }

    pub fn train_steps(&self) -> usize {
        self.betas.len()
    }

    pub fn alpha_bar(&self, t: usize) -> f64 {
        self.alphas_cumprod[t]
    }

    pub fn beta(&self, t: usize) -> f64 {
        self.betas[t]
    }

    fn gather(&self, values: impl Fn(f64) -> f64, t: &Tensor) -> Tensor {
        let table: Vec<f32> = self
            .alphas_cumprod
            .iter()
            .map(|&a| values(a) as f32)
            .collect();
        Tensor::from_slice(&table)
            .to_device(t.device())
            .index_select(0, &t.to_kind(Kind::Int64))
    }

    /// x_t = sqrt(abar_t) x0 + sqrt(1 - abar_t) eps (eq. 1); `t` is `[B]` int64.
    pub fn q_sample(&self, x0: &Tensor, t: &Tensor, noise: &Tensor) -> Tensor {
        let shape: Vec<i64> = std::iter::once(-1)
            .chain(std::iter::repeat_n(1, x0.dim() - 1))
            .collect();
        let a = self.gather(|a| a.sqrt(), t).view(shape.as_slice());
        let s = self.gather(|a| (1.0 - a).sqrt(), t).view(shape.as_slice());
        x0 * a + noise * s
    }

    /// Epsilon-prediction MSE (eq. 3): `model(x_t, t)` predicts the noise. `t` and `noise` are
    /// given so the caller controls the randomness.
    pub fn training_loss(
        &self,
        model: impl Fn(&Tensor, &Tensor) -> Tensor,
        x0: &Tensor,
        t: &Tensor,
        noise: &Tensor,
    ) -> Tensor {
        let x_t = self.q_sample(x0, t, noise);
        let eps = model(&x_t, t);
        (eps - noise).square().mean(Kind::Float)
    }

    /// The respaced timesteps, from noisiest to cleanest (trailing spacing).
    pub fn respaced_timesteps(&self, steps: usize) -> Vec<usize> {
        let n = self.train_steps();
        let k = steps.clamp(1, n);
        let mut ts: Vec<usize> = (0..k)
            .map(|i| {
                let t = n as f64 - 1.0 - (i as f64 * n as f64 / k as f64).round();
                t.max(0.0) as usize
            })
            .collect();
        ts.dedup();
        ts
    }

    /// Runs the reverse process from N(0, I) noise of `shape`. `model(x_t, t)` returns the
    /// predicted noise, `t` being a `[B]` int64 tensor of the original (unrespaced) step.
    pub fn sample(
        &self,
        model: impl Fn(&Tensor, &Tensor) -> Tensor,
        shape: &[i64],
        sampler: Sampler,
        seed: u64,
        device: Device,
    ) -> Tensor {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        self.sample_with(
            model,
            shape,
            sampler,
            &mut |s| gaussian(&mut rng, s, device),
            device,
        )
    }

    /// [`Diffusion::sample`] with one seed per batch element: element `i`'s noise comes from
    /// `seeds[i]` alone, so a sample does not depend on which other requests share its batch
    /// (the world-model imager batches parallel trials and must give each trial the frames it
    /// would get alone).
    pub fn sample_seeded(
        &self,
        model: impl Fn(&Tensor, &Tensor) -> Tensor,
        shape: &[i64],
        sampler: Sampler,
        seeds: &[u64],
        device: Device,
    ) -> Tensor {
        let mut rngs: Vec<ChaCha8Rng> = seeds
            .iter()
            .map(|&s| ChaCha8Rng::seed_from_u64(s))
            .collect();
        let one = [&[1i64][..], &shape[1..]].concat();
        let mut noise = |s: &[i64]| {
            debug_assert_eq!(s[0] as usize, rngs.len());
            let parts: Vec<Tensor> = rngs.iter_mut().map(|r| gaussian(r, &one, device)).collect();
            Tensor::cat(&parts, 0)
        };
        self.sample_with(model, shape, sampler, &mut noise, device)
    }

    fn sample_with(
        &self,
        model: impl Fn(&Tensor, &Tensor) -> Tensor,
        shape: &[i64],
        sampler: Sampler,
        noise: &mut dyn FnMut(&[i64]) -> Tensor,
        device: Device,
    ) -> Tensor {
        let mut x = noise(shape);
        let ts = self.respaced_timesteps(sampler.steps());
        let b = shape[0];
        for (i, &t) in ts.iter().enumerate() {
            let ab_t = self.alpha_bar(t);
            let ab_prev = ts.get(i + 1).map_or(1.0, |&tp| self.alpha_bar(tp));
            let tt = Tensor::full([b], t as i64, (Kind::Int64, device));
            let eps = tch::no_grad(|| model(&x, &tt));
            let x0 = (&x - &eps * (1.0 - ab_t).sqrt()) / ab_t.sqrt();
            let last = i + 1 == ts.len();
            x = match sampler {
                Sampler::Ddim { eta, .. } => {
                    let sigma = eta
                        * ((1.0 - ab_prev) / (1.0 - ab_t)).sqrt()
                        * (1.0 - ab_t / ab_prev).max(0.0).sqrt();
                    let dir = (1.0 - ab_prev - sigma * sigma).max(0.0).sqrt();
                    let mean = &x0 * ab_prev.sqrt() + &eps * dir;
                    if sigma > 0.0 && !last {
                        mean + noise(shape) * sigma
                    } else {
                        mean
                    }
                }
                Sampler::Ddpm { .. } => {
                    // Respaced chain: beta_i = 1 - abar_t / abar_prev.
                    let beta = 1.0 - ab_t / ab_prev;
                    let c0 = beta * ab_prev.sqrt() / (1.0 - ab_t);
                    let ct = (1.0 - ab_prev) * (1.0 - beta).sqrt() / (1.0 - ab_t);
                    let mean = &x0 * c0 + &x * ct;
                    let var = beta * (1.0 - ab_prev) / (1.0 - ab_t);
                    if var > 0.0 && !last {
                        mean + noise(shape) * var.sqrt()
                    } else {
                        mean
                    }
                }
            };
        }
        x
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn d() -> Diffusion {
        Diffusion::new(&DiffusionConfig::default())
    }

    #[test]
    fn linear_schedule_end_points() {
        let d = d();
        assert_eq!(d.train_steps(), 1000);
        assert!((d.beta(0) - 1e-4).abs() < 1e-15 && (d.beta(999) - 0.02).abs() < 1e-15);
        // abar_T of this schedule is about 4e-5 (DDPM paper).
        assert!(d.alpha_bar(999) < 1e-4 && d.alpha_bar(999) > 1e-5);
    }

    #[test]
    fn respacing_is_trailing() {
        let d = d();
        assert_eq!(d.respaced_timesteps(1), vec![999]);
        assert_eq!(d.respaced_timesteps(5), vec![999, 799, 599, 399, 199]);
        assert_eq!(d.respaced_timesteps(1000).len(), 1000);
        assert_eq!(*d.respaced_timesteps(50).last().unwrap(), 19);
    }

    #[test]
    fn q_sample_matches_formula() {
        let d = d();
        let x0 = Tensor::ones([2, 1, 2, 2], (Kind::Float, Device::Cpu));
        let n = Tensor::ones([2, 1, 2, 2], (Kind::Float, Device::Cpu)) * 2.0;
        let t = Tensor::from_slice(&[0i64, 999]);
        let x = d.q_sample(&x0, &t, &n);
        for (i, tt) in [0usize, 999].iter().enumerate() {
            let a = d.alpha_bar(*tt);
            let want = a.sqrt() + 2.0 * (1.0 - a).sqrt();
            let got = x.get(i as i64).mean(Kind::Float).double_value(&[]);
            assert!((got - want).abs() < 1e-5);
        }
    }

    /// With a perfect noise predictor for a known clean sample, every sampler recovers it; DDIM
    /// is deterministic for a seed and DDPM differs from DDIM only through the added noise.
    #[test]
    fn samplers_recover_the_clean_sample_with_an_oracle() {
        let d = d();
        let x0 = Tensor::from_slice(&[0.5f32, -1.0, 2.0, 0.0]).view([1, 1, 2, 2]);
        let oracle = |x: &Tensor, t: &Tensor| {
            let a = d.alpha_bar(t.int64_value(&[0]) as usize);
            (x - &x0 * a.sqrt()) / (1.0 - a).sqrt()
        };
        for s in [
            Sampler::Ddim { steps: 1, eta: 0.0 },
            Sampler::Ddim {
                steps: 10,
                eta: 1.0,
            },
            Sampler::Ddpm { steps: 25 },
        ] {
            let y = d.sample(oracle, &[1, 1, 2, 2], s, 7, Device::Cpu);
            assert!(y.allclose(&x0, 1e-3, 1e-3, false), "{s:?}: {y}");
        }
        let a = d.sample(
            |x, _| x * 0.1,
            &[2, 4, 8, 8],
            Sampler::Ddim { steps: 5, eta: 0.5 },
            3,
            Device::Cpu,
        );
        let b = d.sample(
            |x, _| x * 0.1,
            &[2, 4, 8, 8],
            Sampler::Ddim { steps: 5, eta: 0.5 },
            3,
            Device::Cpu,
        );
        let c = d.sample(
            |x, _| x * 0.1,
            &[2, 4, 8, 8],
            Sampler::Ddim { steps: 5, eta: 0.5 },
            4,
            Device::Cpu,
        );
        assert!(a.equal(&b), "same seed, same result bit for bit");
        assert!(!a.equal(&c), "another seed differs");
    }

    #[test]
    fn ddpm_and_ddim_eta_one_share_the_mean() {
        // With a model that predicts zero noise and no stochastic step (1 step), both give
        // x0 = x_T / sqrt(abar_T) scaled to t = -1: identical.
        let d = d();
        let z = |x: &Tensor, _: &Tensor| x.zeros_like();
        let a = d.sample(z, &[1, 4, 2, 2], Sampler::Ddpm { steps: 1 }, 9, Device::Cpu);
        let b = d.sample(
            z,
            &[1, 4, 2, 2],
            Sampler::Ddim { steps: 1, eta: 1.0 },
            9,
            Device::Cpu,
        );
        assert!(a.allclose(&b, 1e-5, 1e-5, false));
    }
}
