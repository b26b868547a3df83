//! Twin configuration: every field has a default, unknown keys are rejected (TOML/JSON).

use serde::{Deserialize, Serialize};

use crate::collision_world::RapierPipeline;
use crate::engine::PhysicsEngine;
use crate::error::SimError;
use crate::ft_sensor::FtConfig;
use crate::mjcf::MujocoConfig;
use crate::servo::ServoConfig;

/// What happens to a streamed joint target outside the joint limits.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LimitPolicy {
    /// Refuse the whole frame with an error naming the joint (the controller's behaviour for an
    /// out-of-range pass-through frame; surfaces planning bugs).
    Reject,
    /// Clamp each joint into its limits and go on.
    Clamp,
}

/// How streamed targets are screened before the servos see them (RealMan `movej_canfd` rules).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct StreamConfig {
    pub out_of_limits: LimitPolicy,
    /// A joint ignores a frame that moves its target further than this, rad (vendor: 10 deg).
    pub max_frame_step_rad: f64,
    /// A joint ignores a frame whose implied speed (step / time since the last frame) exceeds
    /// this, rad/s (vendor: 180 deg/s).
    pub max_frame_speed_rad_s: f64,
}

impl Default for StreamConfig {
    fn default() -> Self {
        Self {
            out_of_limits: LimitPolicy::Reject,
            max_frame_step_rad: 10f64.to_radians(),
            max_frame_speed_rad_s: 180f64.to_radians(),
        }
    }
}

/// Rapier collision detection between the arm and obstacles.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CollisionConfig {
    /// Collision updates per simulated second (0 turns rapier off). Servo, contact and F/T run
    /// at the physics rate regardless; collisions of the slow-moving arm links need far less.
    pub rate_hz: f64,
    pub pipeline: RapierPipeline,
}

impl Default for CollisionConfig {
    fn default() -> Self {
        Self {
            rate_hz: 100.0,
            pipeline: RapierPipeline::CollisionOnly,
        }
    }
}

/// Everything the twin needs besides the model, the contact model and the seed.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TwinConfig {
    /// Which engine moves the arm: `"rapier"` (servo-driven kinematic links, the default) or
    /// `"mujoco"` (a MuJoCo multibody tracking the same servo reference).
    pub physics: PhysicsEngine,
    /// Physics step, s (1 kHz default).
    pub step_s: f64,
    /// Gravity in `base`, m/s^2 (a floor-mounted arm: -z).
    pub gravity_m_s2: [f64; 3],
    pub servo: ServoConfig,
    pub ft: FtConfig,
    pub collision: CollisionConfig,
    pub stream: StreamConfig,
    /// The MuJoCo arm's servo tuning (used with `physics = "mujoco"`).
    pub mujoco: MujocoConfig,
}

impl Default for TwinConfig {
    fn default() -> Self {
        Self {
            physics: PhysicsEngine::Rapier,
            step_s: 1e-3,
            gravity_m_s2: [0.0, 0.0, -9.81],
            servo: ServoConfig::default(),
            ft: FtConfig::default(),
            collision: CollisionConfig::default(),
            stream: StreamConfig::default(),
            mujoco: MujocoConfig::default(),
        }
    }
}

impl TwinConfig {
    pub fn validate(&self) -> Result<(), SimError> {
        let bad = |field, value: String, expected| {
            Err(SimError::BadConfig {
                field,
                value,
                expected,
            })
        };
        if !(self.step_s.is_finite() && self.step_s > 0.0 && self.step_s <= 0.01) {
            return bad("step_s", self.step_s.to_string(), "a step in (0, 0.01] s");
        }
        if !self.gravity_m_s2.iter().all(|g| g.is_finite()) {
            return bad(
                "gravity_m_s2",
                format!("{:?}", self.gravity_m_s2),
                "finite numbers",
            );
        }
        if !(self.collision.rate_hz.is_finite() && self.collision.rate_hz >= 0.0) {
            return bad(
                "collision.rate_hz",
                self.collision.rate_hz.to_string(),
                ">= 0 (0 disables)",
            );
        }
        if self.collision.rate_hz * self.step_s > 1.0 + 1e-9 {
            return bad(
                "collision.rate_hz",
                self.collision.rate_hz.to_string(),
                "at most the physics rate 1 / step_s",
            );
        }
        if !(self.stream.max_frame_step_rad > 0.0 && self.stream.max_frame_speed_rad_s > 0.0) {
            return bad(
                "stream.max_frame_step_rad / max_frame_speed_rad_s",
                format!(
                    "{} / {}",
                    self.stream.max_frame_step_rad, self.stream.max_frame_speed_rad_s
                ),
                "positive limits",
            );
        }
        self.servo.validate(self.step_s)?;
        self.ft.validate()?;
        self.mujoco.validate(self.step_s)?;
        Ok(())
    }
}
