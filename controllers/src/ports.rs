//! The ports: the only things the closed loop may touch.
//!
//! Modelled on ros2_control's hardware interface and Drake's hardware station: every port is
//! something a real RM65-B, its F/T sensor, a scanner's video output or a wall clock can provide,
//! and nothing more. The twin implements them by stepping physics; the drivers implement them over
//! TCP. Each sample carries the time it was *measured* (seconds from the start of the trial), so
//! staleness is visible to the safety monitor.

use nalgebra::Isometry3;
use thiserror::Error;

use crate::primitives::{Axis, Bin, RelativeMotion};
use crate::wrench::Wrench;

/// Number of joints of the RM65-B.
pub const JOINTS: usize = 6;

/// What went wrong talking to a port. Hardware and twin report the same kinds so that the loop
/// and the safety monitor react identically.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum PortError {
    #[error("{port}: no answer within {timeout_s:.3} s")]
    Timeout { port: &'static str, timeout_s: f64 },
    #[error("{port}: link lost: {detail}")]
    Disconnected { port: &'static str, detail: String },
    #[error("{port}: command rejected: {detail}")]
    Rejected { port: &'static str, detail: String },
    #[error("{port}: device fault: {detail}")]
    Fault { port: &'static str, detail: String },
    #[error("{port}: {detail}")]
    Other { port: &'static str, detail: String },
}

/// Measured state of the arm.
#[derive(Clone, Debug, PartialEq)]
pub struct ArmState {
    /// When the state was measured, seconds since trial start.
    pub time_s: f64,
    pub joint_positions_rad: [f64; JOINTS],
    pub joint_velocities_rad_s: [f64; JOINTS],
    /// Probe TCP in the `base` frame, as the arm's controller reports it for the mounted tool.
    pub tcp_pose: Isometry3<f64>,
}

/// How to stop.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum StopKind {
    /// Controlled deceleration on the path (`set_arm_slow_stop`).
    Slow,
    /// Immediate stop (`set_arm_stop`).
    Emergency,
}

/// A position-controlled arm that accepts streamed joint targets (RealMan's `movej_canfd`).
pub trait Arm {
    /// Latest measured state.
    fn read_state(&mut self) -> Result<ArmState, PortError>;
    /// Sends one pass-through joint position target (radians). Does not block for motion.
    fn stream_joint_target(&mut self, target_rad: &[f64; JOINTS]) -> Result<(), PortError>;
    /// Stops motion; after this, streamed targets are ignored until the next trial.
    fn stop(&mut self, kind: StopKind) -> Result<(), PortError>;
    /// Makes a stopped arm take targets again, once it has come to rest: a controller accepts
    /// new motion commands after a stop (its planned moves between deployment trials). Refused
    /// while the arm is still braking. Arms that never latch a stop need not override it.
    fn resume(&mut self) -> Result<(), PortError> {
        Ok(())
    }
}

/// One stamped F/T reading.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct WrenchSample {
    /// When the sample was measured, seconds since trial start.
    pub time_s: f64,
    /// Wrench that the tool exerts on the flange side, in the `sensor` frame, bias-compensated by
    /// whatever the device does itself (nothing in the twin unless configured).
    pub wrench: Wrench,
    /// The device's own overload / saturation flag.
    pub overloaded: bool,
}

/// A six-axis force/torque sensor between flange and tool.
pub trait ForceTorqueSensor {
    fn read_wrench(&mut self) -> Result<WrenchSample, PortError>;
}

/// Time as the loop sees it. In the twin, waiting steps the physics; on hardware it sleeps.
pub trait Clock {
    /// Seconds since the start of the trial.
    fn now_s(&self) -> f64;
    /// Returns once `now_s() >= time_s` (immediately if already past).
    fn wait_until(&mut self, time_s: f64) -> Result<(), PortError>;
}

/// An 8-bit grayscale B-mode frame. Columns run along probe +x, rows along +z (depth).
#[derive(Clone, Debug, PartialEq)]
pub struct Frame {
    /// Capture time, seconds since trial start.
    pub time_s: f64,
    pub width: usize,
    pub height: usize,
    /// Row-major, `width * height` bytes.
    pub pixels: Vec<u8>,
}

impl Frame {
    pub fn pixel(&self, col: usize, row: usize) -> u8 {
        self.pixels[row * self.width + col]
    }
}

/// A source of ultrasound frames (B-mode renderer, world model, video capture, replay).
pub trait Imager {
    /// The newest frame. Implementations report a frozen or missing stream as an error.
    fn capture(&mut self) -> Result<Frame, PortError>;
}

/// Ground truth that only the twin can give: never seen by a real policy.
#[derive(Clone, Debug, PartialEq)]
pub struct GroundTruth {
    /// Distance to the active goal plane (dimensionless, 1.0 = one tolerance).
    pub goal_distance: f64,
    pub goal_reached: bool,
    /// True probe pose in the `base` frame.
    pub true_tcp_pose: Isometry3<f64>,
    /// A probe pose in the `base` frame that satisfies the active goal (what a sonographer would
    /// hold there); scripted experts steer toward it.
    pub goal_tcp_pose: Isometry3<f64>,
}

/// What a policy sees at one step.
#[derive(Clone, Debug)]
pub struct Observation<'a> {
    pub time_s: f64,
    /// Recent frames, oldest first, newest last.
    pub images: &'a [Frame],
    /// Relative probe motions between consecutive recent frames (probe frame), oldest first.
    pub actions: &'a [RelativeMotion],
    /// Index of the active goal in the task's ordered sequence.
    pub goal_index: usize,
    pub goal_count: usize,
    /// Only in the twin, only for policies that ask for it (scripted experts).
    pub privileged: Option<GroundTruth>,
}

/// A policy's output: one axis, one of five bins, and whether the active goal is reached.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Decision {
    pub axis: Axis,
    pub bin: Bin,
    pub stop: bool,
}

/// Goal-conditioned probe guidance.
pub trait Policy {
    /// Called once at the start of each trial.
    fn reset(&mut self) {}
    fn decide(&mut self, obs: &Observation<'_>) -> Result<Decision, PortError>;
    /// Whether this policy wants the privileged ground-truth channel (twin only).
    fn wants_ground_truth(&self) -> bool {
        false
    }
    /// Whether this policy looks at the images. A scripted expert on ground truth does not, and
    /// rendering frames nobody reads is most of a campaign's time (see `ImageCapture`).
    fn wants_images(&self) -> bool {
        true
    }
}

/// The verdict on one goal plane at one moment.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GoalVerdict {
    pub reached: bool,
    /// Dimensionless distance; <= 1 means within tolerance.
    pub distance: f64,
}

/// Who judges whether the active goal is reached when the policy says stop: phantom ground truth in
/// the twin; on hardware an operator or an offline annotation (or acceptance of the policy's word).
pub trait GoalJudge {
    fn judge(&mut self, goal_index: usize) -> Result<GoalVerdict, PortError>;
    /// The privileged channel for goal `goal_index`, where the judge can see the truth (the twin).
    fn ground_truth(&mut self, _goal_index: usize) -> Option<GroundTruth> {
        None
    }
}
