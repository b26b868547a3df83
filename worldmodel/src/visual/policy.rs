//! [`VisualPolicy`]: the trained visual policy on the `Policy` port. It sees what a real
//! deployment would give it: the newest frame, its measured motion, the active goal's index.
//!
//! Stop rule: the stop head must be confident (`p >= stop_threshold`) on `stop_repeats`
//! decisions in a row. While it is, the motion head decides whether to hold: where its most
//! likely answer is a move (the band around the goal's boundary, where the labeller still
//! descends) the probe keeps descending, so the repeats look at new views deeper inside instead
//! of re-reading one view on the boundary; where it is "none" (the goal's inside, labelled hold)
//! the probe holds still.

use controllers::{Axis, Bin, Decision, Observation, Policy, PortError};
use tch::Tensor;

use super::features::{frame_pixels, motion_units, History, IMAGE_CHANNELS, IMAGE_PX, VECTOR_DIM};
use super::model::VisualModel;
use super::train::best_action;

#[derive(Clone, Debug, PartialEq)]
pub struct VisualPolicyOptions {
    pub stop_threshold: f64,
    pub stop_repeats: u32,
    /// Whether the policy's stop head may stop (off: it only moves, for the baselines that
    /// pair its motion with another stop).
    pub use_stop: bool,
}

impl Default for VisualPolicyOptions {
    fn default() -> Self {
        VisualPolicyOptions {
            stop_threshold: 0.8,
            stop_repeats: 3,
            use_stop: true,
        }
    }
}

/// What the policy concluded at its last decision (for composite baselines).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct VisualDecision {
    pub stop_probability: f64,
    pub wants_stop: bool,
}

pub struct VisualPolicy {
    model: VisualModel,
    options: VisualPolicyOptions,
    history: History,
    decisions: u64,
    confident: u32,
    image: Vec<f32>,
    vector: Vec<f32>,
    last: VisualDecision,
}

/// The measured motion since the previous decision: the newest of the loop's relative motions
/// (none at a trial's first decision).
pub fn step_motion(obs: &Observation<'_>, first: bool) -> [f32; 6] {
    match (first, obs.actions.last()) {
        (false, Some(a)) => motion_units(&a.0),
        _ => [0.0; 6],
    }
}

impl VisualPolicy {
    pub fn new(model: VisualModel, options: VisualPolicyOptions) -> Self {
        let history = History::new(model.config.features.clone());
        VisualPolicy {
            model,
            options,
            history,
            decisions: 0,
            confident: 0,
            image: vec![0.0; IMAGE_CHANNELS * IMAGE_PX * IMAGE_PX],
            vector: vec![0.0; VECTOR_DIM],
            last: VisualDecision::default(),
        }
    }

    pub fn last(&self) -> VisualDecision {
        self.last
    }

    /// The best moving `(axis, bin)`, whether a `none` bin is the most likely answer of all,
    /// and the stop probability.
    fn forward(&mut self, goal: usize) -> Result<(usize, usize, bool, f64), PortError> {
        self.history
            .write_input(goal, &mut self.image, &mut self.vector);
        let device = self.model.device();
        let image = Tensor::from_slice(&self.image)
            .view([1, IMAGE_CHANNELS as i64, IMAGE_PX as i64, IMAGE_PX as i64])
            .to_device(device);
        let vector = Tensor::from_slice(&self.vector)
            .view([1, VECTOR_DIM as i64])
            .to_device(device);
        let (joint, stop) = tch::no_grad(|| {
            let out = self.model.forward(&image, &vector, false);
            (super::net::joint_log_probs(&out), out.stop_logits.sigmoid())
        });
        let err = |e: tch::TchError| PortError::Other {
            port: "policy",
            detail: format!("visual policy: {e}"),
        };
        let joint =
            Vec::<f32>::try_from(joint.to_device(tch::Device::Cpu).flatten(0, -1)).map_err(err)?;
        let p = stop.to_device(tch::Device::Cpu).double_value(&[0]);
        let (a, b) = best_action(&joint);
        let hold_preferred = (0..6)
            .filter(|&axis| axis != 2)
            .map(|axis| joint[axis * 5 + 2])
            .fold(f32::NEG_INFINITY, f32::max)
            > joint[a * 5 + b];
        Ok((a, b, hold_preferred, p))
    }
}

impl Policy for VisualPolicy {
    fn reset(&mut self) {
        self.history.clear();
        self.decisions = 0;
        self.confident = 0;
        self.last = VisualDecision::default();
    }

    fn decide(&mut self, obs: &Observation<'_>) -> Result<Decision, PortError> {
        let frame = obs.images.last().ok_or(PortError::Other {
            port: "policy",
            detail: "the visual policy needs a frame at every decision".into(),
        })?;
        let motion = step_motion(obs, self.decisions == 0);
        self.history.push(frame_pixels(frame), motion);
        self.decisions += 1;
        let (a, b, hold_preferred, p) = self.forward(obs.goal_index)?;
        let confident = p >= self.options.stop_threshold;
        self.confident = if confident { self.confident + 1 } else { 0 };
        let wants_stop = self.confident >= self.options.stop_repeats;
        self.last = VisualDecision {
            stop_probability: p,
            wants_stop,
        };
        if self.options.use_stop && wants_stop {
            self.confident = 0;
            return Ok(Decision {
                axis: Axis::X,
                bin: Bin::None,
                stop: true,
            });
        }
        if self.options.use_stop && confident && hold_preferred {
            return Ok(Decision {
                axis: Axis::X,
                bin: Bin::None,
                stop: false,
            });
        }
        Ok(Decision {
            axis: Axis::ALL[a],
            bin: Bin::ALL[b],
            stop: false,
        })
    }
}
