//! The physics backend seam: what an engine must do for the twin ([`PhysicsBackend`]). Which
//! engine runs is [`PhysicsEngine`] (`engine.rs`); [`crate::build_backend`] (`backend.rs`) builds
//! the one a configuration names.
//!
//! The twin's joint servo model ([`crate::ServoConfig`]) is the arm controller: it screens the
//! streamed targets, interpolates them and limits speed and acceleration, and yields a joint
//! reference every step ([`JointCommand`]). A backend is the mechanism that follows it:
//!
//! - [`PhysicsEngine::Rapier`]: stiff servos, so the links are driven kinematically along the
//!   reference (f64 FK from `robot_models`), the F/T wrench is the tool's Newton-Euler load, and
//!   rapier does collision detection (the twin's original design, measurements.md).
//! - [`PhysicsEngine::Mujoco`]: the arm as a MuJoCo multibody generated from the same
//!   `robot_models` model ([`crate::mjcf`]), position and velocity actuators plus inverse-dynamics
//!   feed-forward tracking the reference, the tissue wrench applied to the tool body, and the F/T
//!   wrench read from MuJoCo's force and torque sensors.
//!
//! Everything else (stream rules, contact models, the F/T device model, collisions, ports) lives
//! in the twin and does not know which engine runs.

use controllers::Wrench;
use robot_models::{FrameMotion, SegmentPoses, DOF};

use crate::engine::PhysicsEngine;

/// Positions, velocities and accelerations of the six joints.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct JointState {
    pub q_rad: [f64; DOF],
    pub qd_rad_s: [f64; DOF],
    /// Acceleration over the last step (zero after a teleport).
    pub qdd_rad_s2: [f64; DOF],
}

impl JointState {
    pub fn at_rest(q_rad: &[f64; DOF]) -> Self {
        Self {
            q_rad: *q_rad,
            ..Self::default()
        }
    }
}

/// The servo model's reference for one physics step from `t` to `t + dt`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct JointCommand {
    /// Reference position and velocity at `t` (acceleration unused).
    pub start: JointState,
    /// Reference at `t + dt`; its acceleration is the one applied over the step.
    pub end: JointState,
}

/// An engine the twin can run on. Called in this order each step: [`Self::step`], then the
/// readers, then [`Self::set_contact_wrench`] with the tissue's answer to the new pose, then
/// (when the F/T sensor samples) [`Self::flange_wrench`].
pub trait PhysicsBackend {
    fn engine(&self) -> PhysicsEngine;

    /// Puts the arm at rest at `q_rad` (a trial start): state, servo integrators and the applied
    /// contact are cleared.
    fn reset(&mut self, q_rad: &[f64; DOF]);

    /// Advances one step following `command`, with the contact wrench last set acting.
    fn step(&mut self, command: &JointCommand);

    /// The joints as the engine has them now.
    fn joint_state(&self) -> &JointState;

    /// The seven segment frames (base, then each joint's child body) in `base`.
    fn segment_poses(&self) -> &SegmentPoses;

    /// Pose, twist and acceleration of the probe TCP in `base`.
    fn probe_motion(&self) -> &FrameMotion;

    /// The wrench the tissue exerts on the probe, about the TCP origin in `base` axes; it acts
    /// until the next call.
    fn set_contact_wrench(&mut self, wrench_on_probe_base: &Wrench);

    /// The true wrench the tool exerts on the flange side, in the `sensor` frame about its
    /// origin (gravity, inertia and contact; before the F/T device model).
    ///
    /// After [`Self::reset`] it is the static load with the current contact. While stepping,
    /// the rapier backend evaluates it at the current state; MuJoCo's force sensor needs the
    /// accelerations, which exist for the start of a step, so its reading is the one of the step
    /// just taken (contact and pose one step older, 1 ms at the default rate).
    fn flange_wrench(&mut self) -> Wrench;

    /// Times the engine blew up numerically (NaN or huge accelerations) and was restarted at
    /// rest on the servo reference; a trial with any is suspect.
    fn faults(&self) -> u64 {
        0
    }
}
