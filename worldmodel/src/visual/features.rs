//! What the visual policy sees at one decision, built the same way online (the policy in the
//! loop) and offline (a dataset replayed step by step): the current frame at 64 px, its
//! difference to the frame `diff_lag` decisions earlier (a motion cue: what moved in the image),
//! the summed measured probe motion over the last `motion_window` decisions (what the probe did),
//! and the active goal as a one-hot.
//!
//! One [`History`] is the only place these are computed, so the training inputs and the loop's
//! inputs cannot drift apart.

use std::collections::VecDeque;

use controllers::Frame;
use serde::{Deserialize, Serialize};

use crate::imager::resize_frame;

/// Side of the frames the network sees.
pub const IMAGE_PX: usize = 64;
/// Goals a checkpoint can condition on (the thyroid protocol has four).
pub const MAX_GOALS: usize = 4;
/// Image channels: the frame, and its difference to the lagged frame.
pub const IMAGE_CHANNELS: usize = 2;
/// Vector features: the summed motion (6) and the goal one-hot.
pub const VECTOR_DIM: usize = 6 + MAX_GOALS;

/// How far back the cues look.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FeatureConfig {
    /// Decisions between the frame and the one it is differenced with (0.5 s at 10 Hz).
    pub diff_lag: usize,
    /// Decisions of measured motion summed into the motion cue (1 s at 10 Hz).
    pub motion_window: usize,
}

impl Default for FeatureConfig {
    fn default() -> Self {
        FeatureConfig {
            diff_lag: 5,
            motion_window: 10,
        }
    }
}

impl FeatureConfig {
    pub fn validate(&self) -> Result<(), String> {
        if self.diff_lag == 0 || self.diff_lag > 100 {
            return Err(format!(
                "features.diff_lag = {}: expected 1..=100 decisions",
                self.diff_lag
            ));
        }
        if self.motion_window == 0 || self.motion_window > 100 {
            return Err(format!(
                "features.motion_window = {}: expected 1..=100 decisions",
                self.motion_window
            ));
        }
        Ok(())
    }
}

/// Measured motion `[x, y, z (m), rx, ry, rz (rad)]` as network units: 5 mm and 5 deg per unit,
/// so a second of scanning-speed motion is of order one.
pub fn motion_units(m: &[f64; 6]) -> [f32; 6] {
    let mut out = [0f32; 6];
    for (d, v) in m.iter().enumerate() {
        out[d] = if d < 3 {
            (v * 1e3 / 5.0) as f32
        } else {
            (v.to_degrees() / 5.0) as f32
        };
    }
    out
}

/// A frame at the network's size (box-averaged from the renderer's, which it must divide, or
/// nearest-sampled otherwise).
pub fn frame_pixels(frame: &Frame) -> Vec<u8> {
    resize_frame(frame, IMAGE_PX)
}

/// The recent frames and motions of one trial.
#[derive(Clone, Debug)]
pub struct History {
    config: FeatureConfig,
    frames: VecDeque<Vec<u8>>,
    motions: VecDeque<[f32; 6]>,
}

impl History {
    pub fn new(config: FeatureConfig) -> Self {
        History {
            frames: VecDeque::with_capacity(config.diff_lag + 1),
            motions: VecDeque::with_capacity(config.motion_window),
            config,
        }
    }

    pub fn clear(&mut self) {
        self.frames.clear();
        self.motions.clear();
    }

    /// Adds one decision's frame (`IMAGE_PX`^2 bytes) and the measured motion since the last one.
    pub fn push(&mut self, pixels: Vec<u8>, motion: [f32; 6]) {
        if self.frames.len() > self.config.diff_lag {
            self.frames.pop_front();
        }
        self.frames.push_back(pixels);
        if self.motions.len() == self.config.motion_window {
            self.motions.pop_front();
        }
        self.motions.push_back(motion);
    }

    /// Writes the inputs for goal `goal_index`: `image` gets `IMAGE_CHANNELS x IMAGE_PX^2`
    /// values, `vector` gets `VECTOR_DIM`. Before the first push everything is zero.
    pub fn write_input(&self, goal_index: usize, image: &mut [f32], vector: &mut [f32]) {
        let n = IMAGE_PX * IMAGE_PX;
        image[..IMAGE_CHANNELS * n].fill(0.0);
        if let (Some(now), Some(then)) = (self.frames.back(), self.frames.front()) {
            fill_image(now, then, &mut image[..IMAGE_CHANNELS * n]);
        }
        self.write_vector(goal_index, vector);
    }

    /// Writes the vector features alone (datasets rebuild the image from their own rows).
    pub fn write_vector(&self, goal_index: usize, vector: &mut [f32]) {
        vector[..VECTOR_DIM].fill(0.0);
        let mut sum = [0f32; 6];
        for m in &self.motions {
            for d in 0..6 {
                sum[d] += m[d];
            }
        }
        vector[..6].copy_from_slice(&sum);
        vector[6 + goal_index.min(MAX_GOALS - 1)] = 1.0;
    }
}

/// The two image channels from the current and the lagged frame: the frame in [-1, 1] and the
/// difference in [-2, 2].
pub fn fill_image(now: &[u8], then: &[u8], out: &mut [f32]) {
    let n = IMAGE_PX * IMAGE_PX;
    let (frame, diff) = out.split_at_mut(n);
    for i in 0..n {
        let a = f32::from(now[i]) / 127.5 - 1.0;
        let b = f32::from(then[i]) / 127.5 - 1.0;
        frame[i] = a;
        diff[i] = a - b;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn history_differences_the_lagged_frame_and_sums_the_window() {
        let cfg = FeatureConfig {
            diff_lag: 2,
            motion_window: 3,
        };
        let mut h = History::new(cfg);
        let n = IMAGE_PX * IMAGE_PX;
        let mut image = vec![0f32; IMAGE_CHANNELS * n];
        let mut vector = vec![0f32; VECTOR_DIM];
        for k in 0..5u8 {
            h.push(vec![k * 10; n], [1.0, 0.0, 0.0, 0.0, 0.0, f32::from(k)]);
        }
        h.write_input(1, &mut image, &mut vector);
        // Now frame 4 (40), lagged frame 2 (20).
        assert!((image[0] - (40.0 / 127.5 - 1.0)).abs() < 1e-6);
        assert!((image[n] - (20.0 / 127.5)).abs() < 1e-6);
        // Window of 3: motions 2, 3, 4.
        assert_eq!(vector[0], 3.0);
        assert_eq!(vector[5], 9.0);
        assert_eq!(&vector[6..], &[0.0, 1.0, 0.0, 0.0]);
    }

    #[test]
    fn motion_units_are_mm_and_degrees_over_five() {
        let u = motion_units(&[0.005, -0.001, 0.0, 5f64.to_radians(), 0.0, 0.0]);
        assert!((u[0] - 1.0).abs() < 1e-6 && (u[1] + 0.2).abs() < 1e-6);
        assert!((u[3] - 1.0).abs() < 1e-6);
    }
}
