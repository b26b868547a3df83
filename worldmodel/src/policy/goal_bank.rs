//! The goal bank (paper section II-C): each goal G_k is a set of J latent samples z_k^j of
//! annotated key frames, so a goal is a distribution of valid target appearances rather than one
//! prototype. Key frames are the frames at and around the goal arrivals of the training split
//! (found with the phantom's goal ground truth when the data was generated). The reach thresholds
//! tau_k of stage 2 are calibrated here from held-out examples.

use rand::seq::SliceRandom;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use tch::{Device, Kind, Tensor};

use super::dataset::PolicyTrajectory;
use super::labels::goal_schedule;
use super::PolicyError;

/// K goals x J latent samples, plus the reach threshold tau_k of each goal.
#[derive(Debug)]
pub struct GoalBank {
    samples: Tensor,
    tau: Vec<f64>,
}

/// What the tau_k calibration of one goal saw.
#[derive(Clone, Debug, PartialEq)]
pub struct TauCalibration {
    pub goal: usize,
    pub tau: f64,
    /// Held-out frames at the goal and how many fell below tau.
    pub positives: usize,
    pub true_positive_rate: f64,
    /// Held-out frames approaching the goal (far from its arrival) and how many fell below tau.
    pub negatives: usize,
    pub false_positive_rate: f64,
}

impl Clone for GoalBank {
    fn clone(&self) -> Self {
        GoalBank {
            samples: self.samples.shallow_clone(),
            tau: self.tau.clone(),
        }
    }
}

impl GoalBank {
    /// A bank from `[K, J, C, h, w]` samples and K thresholds.
    pub fn new(samples: Tensor, tau: Vec<f64>) -> Result<Self, PolicyError> {
        let size = samples.size();
        if size.len() != 5 || size[0] == 0 || size[1] == 0 {
            return Err(PolicyError::Data(format!(
                "goal bank samples have shape {size:?}, expected [K >= 1, J >= 1, C, h, w]"
            )));
        }
        if tau.len() != size[0] as usize {
            return Err(PolicyError::Data(format!(
                "goal bank has {} goals but {} thresholds tau_k",
                size[0],
                tau.len()
            )));
        }
        Ok(GoalBank {
            samples: samples.to_kind(Kind::Float),
            tau,
        })
    }

    /// A bank from candidate key-frame latents per goal (`[N_k, C, h, w]` each): J of them drawn
    /// without replacement (cycled when a goal has fewer than J). Thresholds start at +inf until
    /// [`GoalBank::calibrate_tau`] runs.
    pub fn from_latents(per_goal: &[Tensor], j: usize, seed: u64) -> Result<Self, PolicyError> {
        if per_goal.is_empty() || j == 0 {
            return Err(PolicyError::Data(
                "goal bank needs at least one goal and J >= 1".into(),
            ));
        }
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut goals = Vec::with_capacity(per_goal.len());
        for (k, cand) in per_goal.iter().enumerate() {
            let n = cand.size().first().copied().unwrap_or(0) as usize;
            if n == 0 || cand.dim() != 4 {
                return Err(PolicyError::Data(format!(
                    "goal {k}: no key-frame latents (shape {:?}, expected [N >= 1, C, h, w])",
                    cand.size()
                )));
            }
            let mut order: Vec<i64> = (0..n as i64).collect();
            order.shuffle(&mut rng);
            let pick: Vec<i64> = (0..j).map(|i| order[i % n]).collect();
            let idx = Tensor::from_slice(&pick).to_device(cand.device());
            goals.push(cand.index_select(0, &idx).to_device(Device::Cpu));
        }
        let first = goals[0].size();
        if let Some((k, g)) = goals.iter().enumerate().find(|(_, g)| g.size() != first) {
            return Err(PolicyError::Data(format!(
                "goal {k}: latent shape {:?} differs from goal 0's {first:?}",
                g.size()
            )));
        }
        let n = goals.len();
        Self::new(Tensor::stack(&goals, 0), vec![f64::INFINITY; n])
    }

    /// A bank of `goal_count` goals from the key frames of training trajectories: for each goal
    /// arrival, the frames within `window_frames` of the arrival frame (inside the segment where
    /// that goal is active or just after it).
    pub fn from_trajectories(
        trajectories: &[PolicyTrajectory],
        goal_count: usize,
        window_frames: usize,
        j: usize,
        seed: u64,
    ) -> Result<Self, PolicyError> {
        let mut per_goal: Vec<Vec<Tensor>> = (0..goal_count).map(|_| Vec::new()).collect();
        for (ti, t) in trajectories.iter().enumerate() {
            let n = t.latents.size()[0] as usize;
            for &(goal, frame) in &t.goal_arrivals {
                let k = t.goal_offset + goal;
                if k >= goal_count {
                    return Err(PolicyError::Data(format!(
                        "trajectory {ti}: goal {goal} + offset {} = bank index {k}, expected < {goal_count}",
                        t.goal_offset
                    )));
                }
                let lo = frame.saturating_sub(window_frames);
                let hi = (frame + window_frames).min(n - 1);
                per_goal[k].push(t.latents.narrow(0, lo as i64, (hi - lo + 1) as i64));
            }
        }
        let mut cands = Vec::with_capacity(goal_count);
        for (k, v) in per_goal.into_iter().enumerate() {
            if v.is_empty() {
                return Err(PolicyError::Data(format!(
                    "goal {k}: no trajectory reaches it, so the bank has no key frames for it"
                )));
            }
            cands.push(Tensor::cat(&v, 0));
        }
        Self::from_latents(&cands, j, seed)
    }

    /// K.
    pub fn goal_count(&self) -> usize {
        self.samples.size()[0] as usize
    }

    /// J.
    pub fn samples_per_goal(&self) -> usize {
        self.samples.size()[1] as usize
    }

    /// `[K, J, C, h, w]`.
    pub fn samples(&self) -> &Tensor {
        &self.samples
    }

    /// tau_k per goal.
    pub fn tau(&self) -> &[f64] {
        &self.tau
    }

    pub fn set_tau(&mut self, tau: Vec<f64>) -> Result<(), PolicyError> {
        if tau.len() != self.goal_count() {
            return Err(PolicyError::Data(format!(
                "{} thresholds for {} goals",
                tau.len(),
                self.goal_count()
            )));
        }
        self.tau = tau;
        Ok(())
    }

    /// The bank on another device.
    pub fn to_device(&self, device: Device) -> GoalBank {
        GoalBank {
            samples: self.samples.to_device(device),
            tau: self.tau.clone(),
        }
    }

    /// d = min_j (1/D) ||S - z_k^j||_2 for latents `[B, C, h, w]` and bank indices `goal [B]`
    /// (int64); D is the number of latent elements. Returns `[B]`.
    pub fn distance(&self, latents: &Tensor, goal: &Tensor) -> Tensor {
        let b = latents.size()[0];
        let d = latents.numel() as f64 / b.max(1) as f64;
        let z = self
            .samples
            .to_device(latents.device())
            .index_select(0, &goal.to_device(latents.device()));
        let diff = latents.unsqueeze(1) - z; // [B, J, C, h, w]
        let norm = diff
            .flatten(2, -1)
            .square()
            .sum_dim_intlist([2i64].as_slice(), false, Kind::Float)
            .sqrt();
        norm.amin([1i64].as_slice(), false) / d
    }

    /// The distance of each of `latents [N, C, h, w]` to goal `k`.
    pub fn distance_to(&self, latents: &Tensor, k: usize) -> Tensor {
        let n = latents.size()[0];
        let goal = Tensor::full([n], k as i64, (Kind::Int64, latents.device()));
        self.distance(latents, &goal)
    }

    /// Calibrates tau_k from held-out trajectories: positives are the frames within
    /// `window_frames` of goal k's arrival, negatives the frames where goal k is active but more
    /// than `far_frames` before its arrival. tau_k is the threshold that best separates them
    /// (maximum of true-positive rate minus false-positive rate, midway between neighbouring
    /// distances); with no negatives it sits 5% above the largest positive distance.
    pub fn calibrate_tau(
        &mut self,
        held_out: &[PolicyTrajectory],
        window_frames: usize,
        far_frames: usize,
    ) -> Result<Vec<TauCalibration>, PolicyError> {
        let k_count = self.goal_count();
        let mut pos: Vec<Vec<f64>> = vec![Vec::new(); k_count];
        let mut neg: Vec<Vec<f64>> = vec![Vec::new(); k_count];
        for t in held_out {
            let n = t.latents.size()[0] as usize;
            let schedule = goal_schedule(&t.goal_arrivals, n);
            for &(goal, frame) in &t.goal_arrivals {
                let k = t.goal_offset + goal;
                if k >= k_count {
                    return Err(PolicyError::Data(format!(
                        "held-out goal index {k} outside the bank's {k_count} goals"
                    )));
                }
                let lo = frame.saturating_sub(window_frames);
                let hi = (frame + window_frames).min(n - 1);
                let d = self.distance_to(&t.latents.narrow(0, lo as i64, (hi - lo + 1) as i64), k);
                pos[k].extend(Vec::<f64>::try_from(d.to_kind(Kind::Double))?);
                let far: Vec<i64> = (0..n)
                    .filter(|&f| schedule[f] == Some(goal) && f + far_frames < frame)
                    .map(|f| f as i64)
                    .collect();
                if !far.is_empty() {
                    let idx = Tensor::from_slice(&far).to_device(t.latents.device());
                    let d = self.distance_to(&t.latents.index_select(0, &idx), k);
                    neg[k].extend(Vec::<f64>::try_from(d.to_kind(Kind::Double))?);
                }
            }
        }
        let mut report = Vec::with_capacity(k_count);
        let mut tau = Vec::with_capacity(k_count);
        for k in 0..k_count {
            if pos[k].is_empty() {
                return Err(PolicyError::Data(format!(
                    "tau calibration: no held-out example of goal {k}"
                )));
            }
            let t = separating_threshold(&pos[k], &neg[k]);
            let tpr = pos[k].iter().filter(|d| **d < t).count() as f64 / pos[k].len() as f64;
            let fpr = if neg[k].is_empty() {
                0.0
            } else {
                neg[k].iter().filter(|d| **d < t).count() as f64 / neg[k].len() as f64
            };
            tau.push(t);
            report.push(TauCalibration {
                goal: k,
                tau: t,
                positives: pos[k].len(),
                true_positive_rate: tpr,
                negatives: neg[k].len(),
                false_positive_rate: fpr,
            });
        }
        self.tau = tau;
        Ok(report)
    }
}

/// The threshold t maximising TPR - FPR of the rule `d < t`.
fn separating_threshold(pos: &[f64], neg: &[f64]) -> f64 {
    let max_pos = pos.iter().cloned().fold(f64::MIN, f64::max);
    if neg.is_empty() {
        return max_pos * 1.05 + 1e-12;
    }
    let mut all: Vec<(f64, bool)> = pos
        .iter()
        .map(|d| (*d, true))
        .chain(neg.iter().map(|d| (*d, false)))
        .collect();
    all.sort_by(|a, b| a.0.total_cmp(&b.0));
    let (np, nn) = (pos.len() as f64, neg.len() as f64);
    let (mut tp, mut fp) = (0.0, 0.0);
    let mut best = (f64::MIN, all[0].0 * 0.5);
    for i in 0..all.len() {
        if all[i].1 {
            tp += 1.0;
        } else {
            fp += 1.0;
        }
        let next = all
            .get(i + 1)
            .map(|x| x.0)
            .unwrap_or(all[i].0 * 1.05 + 1e-12);
        if next == all[i].0 {
            continue;
        }
        let j = tp / np - fp / nn;
        if j > best.0 {
            best = (j, 0.5 * (all[i].0 + next));
        }
    }
    best.1
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::policy::testutil::{synthetic_trajectories, ToyWorld};

    #[test]
    fn distance_is_min_over_samples_over_d() {
        let s = Tensor::zeros([2, 3, 4, 2, 2], (Kind::Float, Device::Cpu));
        let _ = s.get(0).get(1).fill_(1.0);
        let bank = GoalBank::new(s, vec![1.0, 1.0]).unwrap();
        let x = Tensor::ones([1, 4, 2, 2], (Kind::Float, Device::Cpu));
        // Sample 1 of goal 0 equals x; goal 1 is all zeros: ||1||_2 = 4 over D = 16.
        assert_eq!(bank.distance_to(&x, 0).double_value(&[0]), 0.0);
        assert!((bank.distance_to(&x, 1).double_value(&[0]) - 0.25).abs() < 1e-7);
    }

    #[test]
    fn bank_from_trajectories_and_tau_separates() {
        let world = ToyWorld::new(8, 1);
        let train = synthetic_trajectories(&world, 4, 2);
        let held = synthetic_trajectories(&world, 4, 3);
        let mut bank = GoalBank::from_trajectories(&train, 2, 1, 5, 9).unwrap();
        assert_eq!(bank.samples().size(), vec![2, 5, 4, 8, 8]);
        let report = bank.calibrate_tau(&held, 0, 3).unwrap();
        for r in &report {
            assert!(r.tau.is_finite() && r.tau > 0.0, "{r:?}");
            assert!(r.true_positive_rate > r.false_positive_rate, "{r:?}");
        }
        let e = GoalBank::from_trajectories(&train, 3, 1, 5, 9).unwrap_err();
        assert!(e.to_string().contains("goal 2"), "{e}");
    }

    #[test]
    fn threshold_between_classes() {
        let t = separating_threshold(&[0.1, 0.2, 0.15], &[0.5, 0.6, 0.4]);
        assert!(t > 0.2 && t < 0.4, "{t}");
    }
}
