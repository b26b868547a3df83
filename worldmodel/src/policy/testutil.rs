//! A toy latent world for the policy tests: a latent is `base + sum_d p_d E_d` for a 6-D probe
//! offset p and fixed orthogonal patterns E_d, a relative motion moves p by `gain * a / s`, and
//! an expert walks p to the goals one dominant axis at a time. Labels are then a function of the
//! latents and the goal, so a working network can learn them.

use controllers::primitives::{ActionCalibration, RelativeMotion};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use tch::{Kind, Tensor};

use super::dataset::PolicyTrajectory;
use super::goal_bank::GoalBank;
use super::train::LatentSimulator;
use super::AXES;

pub fn test_calibration() -> ActionCalibration {
    let scales = [1e-3, 1e-3, 1e-3, 0.01, 0.01, 0.01];
    ActionCalibration {
        scales,
        none_below: [0.2; 6],
        large_from: [0.7; 6],
        small_step: scales.map(|s| 0.45 * s),
        large_step: scales,
    }
}

pub struct ToyWorld {
    /// `[6, 4, h, w]`, each pattern with unit RMS, mutually orthogonal.
    pub basis: Tensor,
    pub base: Tensor,
    pub goals: Vec<[f64; AXES]>,
    pub gain: f64,
    pub cal: ActionCalibration,
}

impl ToyWorld {
    pub fn new(latent_px: i64, seed: u64) -> Self {
        // Tiny tensors: one intra-op thread is faster than two fighting other jobs for 2 cores.
        tch::set_num_threads(1);
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let d = 4 * latent_px * latent_px;
        let raw: Vec<f32> = (0..d * 7).map(|_| rng.gen_range(-1.0f32..1.0)).collect();
        let raw = Tensor::from_slice(&raw).view([d, 7]);
        let (q, _r) = Tensor::linalg_qr(&raw, "reduced");
        let q = q * (d as f64).sqrt();
        let basis = q
            .narrow(1, 0, 6)
            .transpose(0, 1)
            .contiguous()
            .view([6, 4, latent_px, latent_px]);
        let base = q
            .narrow(1, 6, 1)
            .contiguous()
            .view([4, latent_px, latent_px])
            * 0.5;
        ToyWorld {
            basis,
            base,
            goals: vec![[0.0; AXES], [0.5, 0.0, 0.0, 0.0, 0.0, -0.5]],
            gain: 0.25,
            cal: test_calibration(),
        }
    }

    pub fn latent(&self, p: &[f64; AXES]) -> Tensor {
        let w = Tensor::from_slice(&p.map(|v| v as f32)).view([6, 1, 1, 1]);
        &self.base + (&self.basis * w).sum_dim_intlist([0i64].as_slice(), false, Kind::Float)
    }

    /// A goal bank of `j` samples around each goal (offsets up to `spread`).
    pub fn bank(&self, j: usize, seed: u64) -> GoalBank {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut goals = Vec::new();
        for g in &self.goals {
            let samples: Vec<Tensor> = (0..j)
                .map(|_| {
                    let mut p = *g;
                    for v in p.iter_mut() {
                        *v += rng.gen_range(-0.03..0.03);
                    }
                    self.latent(&p)
                })
                .collect();
            goals.push(Tensor::stack(&samples, 0));
        }
        GoalBank::new(Tensor::stack(&goals, 0), vec![0.02; self.goals.len()]).unwrap()
    }

    /// An expert walk from a random start through every goal.
    pub fn walk(&self, rng: &mut ChaCha8Rng) -> PolicyTrajectory {
        let mut p = [0.0; AXES];
        for v in p.iter_mut() {
            *v = rng.gen_range(-1.0..1.0);
        }
        self.walk_from(p)
    }

    /// An expert walk from `p` through every goal.
    pub fn walk_from(&self, mut p: [f64; AXES]) -> PolicyTrajectory {
        let mut latents = vec![self.latent(&p)];
        let mut motions = Vec::new();
        let mut arrivals = Vec::new();
        for (k, g) in self.goals.iter().enumerate() {
            loop {
                let mut best = 0;
                for d in 1..AXES {
                    if (g[d] - p[d]).abs() > (g[best] - p[best]).abs() {
                        best = d;
                    }
                }
                let delta = g[best] - p[best];
                if delta.abs() <= 0.06 {
                    arrivals.push((k, latents.len() - 1));
                    break;
                }
                let u = if delta.abs() > self.gain { 1.0 } else { 0.45 } * delta.signum();
                let mut a = [0.0; AXES];
                a[best] = u * self.cal.scales[best];
                p[best] += self.gain * u;
                motions.push(RelativeMotion(a));
                latents.push(self.latent(&p));
            }
        }
        PolicyTrajectory {
            latents: Tensor::stack(&latents, 0),
            motions,
            goal_arrivals: arrivals,
            goal_offset: 0,
            goal_count: self.goals.len(),
            expert_labels: None,
        }
    }
}

pub fn synthetic_trajectories(world: &ToyWorld, n: usize, seed: u64) -> Vec<PolicyTrajectory> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..n).map(|_| world.walk(&mut rng)).collect()
}

impl LatentSimulator for ToyWorld {
    fn step(&self, context: &Tensor, actions: &[[f64; AXES]], _dt_s: f64) -> Tensor {
        let last = context.select(1, -1);
        let u: Vec<f32> = actions
            .iter()
            .flat_map(|a| (0..AXES).map(move |d| (a[d] / self.cal.scales[d] * self.gain) as f32))
            .collect();
        let b = actions.len() as i64;
        let u = Tensor::from_slice(&u)
            .view([b, 6, 1, 1, 1])
            .to_device(last.device());
        let moved = (self.basis.to_device(last.device()).unsqueeze(0) * u).sum_dim_intlist(
            [1i64].as_slice(),
            false,
            Kind::Float,
        );
        last + moved
    }
}
