//! The learned policy in the closed loop: a [`Policy`] that sees only images and motions (never
//! the twin's ground truth). It encodes each new frame once with a frozen encoder (the VAE, or
//! anything that maps a frame to a latent), keeps the last c latents and the previous relative
//! actions, and runs the network's first horizon step under the active goal.

use std::collections::VecDeque;

use controllers::ports::{Decision, Observation, Policy, PortError};
use controllers::primitives::{Axis, Bin, RelativeMotion};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use tch::{Device, Kind, Tensor};

use super::checkpoint::PolicyModel;
use super::{PolicyError, AXES, BINS};

/// Maps one 8-bit frame (row-major `width * height`) to its latent `[C, h, w]` (already times the
/// VAE scale factor), resizing as the encoder needs.
pub trait LatentEncoder {
    fn encode(&self, pixels: &[u8], width: usize, height: usize) -> Result<Tensor, PolicyError>;
}

impl<F> LatentEncoder for F
where
    F: Fn(&[u8], usize, usize) -> Tensor,
{
    fn encode(&self, pixels: &[u8], width: usize, height: usize) -> Result<Tensor, PolicyError> {
        Ok(self(pixels, width, height))
    }
}

/// Where the previous relative actions come from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ActionSource {
    /// The loop's measured motions between consecutive frames (`Observation::actions`), like
    /// the recorded poses the policy was trained on.
    Observed,
    /// The policy's own commanded motions (the calibration's inverse map of its decisions).
    Commanded,
}

#[derive(Clone, Debug)]
pub struct LearnedPolicyOptions {
    /// Bank index of the task's goal 0 (banks may hold several tasks).
    pub goal_offset: usize,
    /// Stop when sigmoid(stop logit) exceeds this.
    pub stop_threshold: f64,
    /// `None`: greedy decisions; `Some(seed)`: sample axis, bin and stop.
    pub sample_seed: Option<u64>,
    pub action_source: ActionSource,
}

impl Default for LearnedPolicyOptions {
    fn default() -> Self {
        LearnedPolicyOptions {
            goal_offset: 0,
            stop_threshold: 0.5,
            sample_seed: None,
            action_source: ActionSource::Observed,
        }
    }
}

pub struct LearnedPolicy {
    model: PolicyModel,
    goal_features: Option<Tensor>,
    encoder: Box<dyn LatentEncoder>,
    options: LearnedPolicyOptions,
    latents: VecDeque<Tensor>,
    last_frame_time_s: Option<f64>,
    own_actions: VecDeque<[f64; AXES]>,
    goal: usize,
    rng: ChaCha8Rng,
}

fn port_err(detail: impl ToString) -> PortError {
    PortError::Other {
        port: "policy",
        detail: detail.to_string(),
    }
}

impl LearnedPolicy {
    pub fn new(
        model: PolicyModel,
        encoder: Box<dyn LatentEncoder>,
        options: LearnedPolicyOptions,
    ) -> Self {
        let goal_features = tch::no_grad(|| model.net.goal_features(&model.bank));
        let rng = ChaCha8Rng::seed_from_u64(options.sample_seed.unwrap_or(0));
        LearnedPolicy {
            model,
            goal_features,
            encoder,
            options,
            latents: VecDeque::new(),
            last_frame_time_s: None,
            own_actions: VecDeque::new(),
            goal: 0,
            rng,
        }
    }

    pub fn model(&self) -> &PolicyModel {
        &self.model
    }

    /// The active goal (task-local) as the policy tracks it.
    pub fn goal(&self) -> usize {
        self.goal
    }

    fn context(&self) -> Result<Tensor, PortError> {
        let c = self.model.config.net.context_frames;
        let oldest = self
            .latents
            .front()
            .ok_or_else(|| port_err("no frame encoded yet"))?;
        let mut frames: Vec<Tensor> = Vec::with_capacity(c);
        for _ in self.latents.len()..c {
            frames.push(oldest.shallow_clone());
        }
        frames.extend(self.latents.iter().map(|t| t.shallow_clone()));
        let device = self.model.device();
        Ok(Tensor::stack(&frames, 0).unsqueeze(0).to_device(device))
    }

    fn prev_actions(&self, obs: &Observation<'_>) -> Tensor {
        let c = self.model.config.net.context_frames;
        let cal = &self.model.calibration;
        let raw: Vec<[f64; AXES]> = match self.options.action_source {
            ActionSource::Observed => obs.actions.iter().map(|m| m.0).collect(),
            ActionSource::Commanded => self.own_actions.iter().copied().collect(),
        };
        let mut flat = vec![0f32; c * AXES];
        let take = raw.len().min(c);
        for (slot, a) in raw[raw.len() - take..].iter().enumerate() {
            let n = cal.normalise(&RelativeMotion(*a));
            let row = c - take + slot;
            for d in 0..AXES {
                flat[row * AXES + d] = n[d] as f32;
            }
        }
        Tensor::from_slice(&flat)
            .view([1, c as i64, AXES as i64])
            .to_device(self.model.device())
    }

    fn pick(&mut self, probs: &[f64]) -> usize {
        match self.options.sample_seed {
            None => {
                let mut best = 0;
                for (i, p) in probs.iter().enumerate() {
                    if *p > probs[best] {
                        best = i;
                    }
                }
                best
            }
            Some(_) => {
                let u: f64 = self.rng.gen::<f64>() * probs.iter().sum::<f64>();
                let mut acc = 0.0;
                for (i, p) in probs.iter().enumerate() {
                    acc += p;
                    if u < acc {
                        return i;
                    }
                }
                probs.len() - 1
            }
        }
    }
}

impl Policy for LearnedPolicy {
    fn reset(&mut self) {
        self.latents.clear();
        self.own_actions.clear();
        self.last_frame_time_s = None;
        self.goal = 0;
        self.rng = ChaCha8Rng::seed_from_u64(self.options.sample_seed.unwrap_or(0));
    }

    fn decide(&mut self, obs: &Observation<'_>) -> Result<Decision, PortError> {
        if obs.images.is_empty() {
            return Err(port_err(
                "the learned policy needs image frames (none observed)",
            ));
        }
        let c = self.model.config.net.context_frames;
        for f in obs.images {
            if self.last_frame_time_s.is_some_and(|t| f.time_s <= t) {
                continue;
            }
            if f.pixels.len() != f.width * f.height {
                return Err(port_err(format!(
                    "frame at {:.3} s has {} bytes for {}x{}",
                    f.time_s,
                    f.pixels.len(),
                    f.width,
                    f.height
                )));
            }
            let z = self
                .encoder
                .encode(&f.pixels, f.width, f.height)
                .map_err(port_err)?;
            let want = [
                self.model.config.net.latent_channels as i64,
                self.model.config.net.latent_px as i64,
                self.model.config.net.latent_px as i64,
            ];
            if z.size() != want {
                return Err(port_err(format!(
                    "encoder returned a latent of shape {:?}, the policy expects {want:?}",
                    z.size()
                )));
            }
            self.latents
                .push_back(z.to_device(Device::Cpu).to_kind(Kind::Float));
            while self.latents.len() > c {
                self.latents.pop_front();
            }
            self.last_frame_time_s = Some(f.time_s);
        }
        if obs.goal_count > 0 {
            self.goal = obs.goal_index;
        }
        let k = self.model.bank.goal_count();
        let bank_goal = (self.options.goal_offset + self.goal).min(k - 1) as i64;
        let latents = self.context()?;
        let prev = self.prev_actions(obs);
        let h = self.model.config.net.horizon as i64;
        let gi = Tensor::full([1, h], bank_goal, (Kind::Int64, self.model.device()));
        let out = tch::no_grad(|| {
            self.model.net.forward_with_goals(
                &latents,
                &prev,
                self.goal_features.as_ref(),
                &gi,
                false,
            )
        });
        let to_vec = |t: Tensor| -> Result<Vec<f64>, PortError> {
            Vec::<f64>::try_from(
                t.to_device(Device::Cpu)
                    .to_kind(Kind::Double)
                    .flatten(0, -1),
            )
            .map_err(port_err)
        };
        let p_axis = to_vec(out.axis_logits.get(0).get(0).softmax(-1, Kind::Float))?;
        let p_bins = to_vec(out.bin_logits.get(0).get(0).softmax(-1, Kind::Float))?;
        let p_stop = to_vec(out.stop_logits.get(0).get(0).sigmoid())?[0];
        let stop = match self.options.sample_seed {
            None => p_stop > self.options.stop_threshold,
            Some(_) => self.rng.gen::<f64>() < p_stop,
        };
        let axis = self.pick(&p_axis);
        let bin = self.pick(&p_bins[axis * BINS..(axis + 1) * BINS]);
        let decision = Decision {
            axis: Axis::ALL[axis],
            bin: if stop { Bin::None } else { Bin::ALL[bin] },
            stop,
        };
        let commanded = if stop {
            [0.0; AXES]
        } else {
            self.model.calibration.motion(decision.axis, decision.bin).0
        };
        self.own_actions.push_back(commanded);
        while self.own_actions.len() > c {
            self.own_actions.pop_front();
        }
        if stop {
            self.goal += 1;
        }
        Ok(decision)
    }

    fn wants_ground_truth(&self) -> bool {
        false
    }

    fn wants_images(&self) -> bool {
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::policy::config::PolicyConfig;
    use crate::policy::testutil::ToyWorld;
    use controllers::ports::Frame;
    use std::cell::Cell;
    use std::rc::Rc;

    #[test]
    fn decides_on_synthetic_frames_without_ground_truth() {
        let world = ToyWorld::new(8, 51);
        let model = PolicyModel::new(
            PolicyConfig::tiny(),
            world.cal.clone(),
            world.bank(4, 2),
            Device::Cpu,
        )
        .unwrap();
        let calls = Rc::new(Cell::new(0usize));
        let counter = calls.clone();
        // A stand-in encoder: 64x64 frame -> box-averaged 8x8, repeated over 4 channels.
        let encoder = move |px: &[u8], w: usize, h: usize| {
            counter.set(counter.get() + 1);
            let t = Tensor::from_slice(px)
                .to_kind(Kind::Float)
                .view([1, 1, h as i64, w as i64])
                / 127.5
                - 1.0;
            t.adaptive_avg_pool2d([8, 8])
                .view([1, 8, 8])
                .repeat([4, 1, 1])
        };
        let mut policy =
            LearnedPolicy::new(model, Box::new(encoder), LearnedPolicyOptions::default());
        assert!(!policy.wants_ground_truth());
        assert!(policy.wants_images());
        policy.reset();
        let mut frames: Vec<Frame> = Vec::new();
        let mut actions: Vec<RelativeMotion> = Vec::new();
        let mut decisions = Vec::new();
        for step in 0..6 {
            let pixels: Vec<u8> = (0..64 * 64)
                .map(|i| ((i * (step + 3)) % 251) as u8)
                .collect();
            frames.push(Frame {
                time_s: step as f64 / 30.0,
                width: 64,
                height: 64,
                pixels,
            });
            if frames.len() > 4 {
                frames.remove(0);
            }
            if step > 0 {
                actions.push(RelativeMotion([1e-4, 0.0, 0.0, 0.0, 0.0, 0.002]));
                if actions.len() > 4 {
                    actions.remove(0);
                }
            }
            let obs = Observation {
                time_s: step as f64 / 30.0,
                images: &frames,
                actions: &actions,
                goal_index: 0,
                goal_count: 2,
                privileged: None,
            };
            let d = policy.decide(&obs).unwrap();
            assert!(d.stop || d.bin.index() < 5);
            decisions.push(d);
        }
        // Each frame is encoded once, although it stays in the observation for four steps.
        assert_eq!(calls.get(), 6);
        // Greedy decisions are deterministic: the same observation after a reset decides alike.
        let obs = Observation {
            time_s: 10.0,
            images: &frames[..1],
            actions: &[],
            goal_index: 1,
            goal_count: 2,
            privileged: None,
        };
        policy.reset();
        let first = policy.decide(&obs).unwrap();
        policy.reset();
        assert_eq!(policy.decide(&obs).unwrap(), first);
        assert_eq!(calls.get(), 8);
        let empty = Observation {
            time_s: 1.0,
            images: &[],
            actions: &[],
            goal_index: 0,
            goal_count: 2,
            privileged: None,
        };
        assert!(policy.decide(&empty).is_err());
    }
}
