//! The safety monitor: the only way a joint target reaches the arm.
//!
//! [`SafeArm`] owns the `Arm` port for the duration of a trial, so no controller can bypass the
//! checks. Every tick it sees the measured arm state, the F/T sample and the proposed target; it
//! passes the target, trims it (no deeper pressing above the warn force), or takes over with a
//! controlled retract along -z of the probe followed by a stop. Every decision that is not a plain
//! pass leaves a [`SafetyEvent`] naming the rule, the value, the limit and the time.

mod limits;
mod monitor;

pub use limits::SafetyLimits;
pub use monitor::{
    Gate, MonitorMode, Rule, SafeArm, SafetyAction, SafetyEvent, SafetyInputs, SafetyMonitor,
    RETRACT_ACCEL_SHARE, RETRACT_JOINT_SPEED_SHARE, RETRACT_TIME_FACTOR,
};

#[cfg(test)]
mod tests;
