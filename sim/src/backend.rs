//! Building the backend a configuration names (the one place that knows every engine).

use std::sync::Arc;

use robot_models::{KinematicModel, DOF};

use crate::config::TwinConfig;
use crate::engine::PhysicsEngine;
use crate::error::SimError;
use crate::kinematic_backend::KinematicBackend;
use crate::mujoco_backend::MujocoBackend;
use crate::physics::PhysicsBackend;

/// The backend `config.physics` names, at rest at `q_rad` (what [`crate::Twin::new`] runs on;
/// wrap it and hand it to [`crate::Twin::with_physics`] to intercept an engine).
pub fn build_backend(
    model: Arc<KinematicModel>,
    config: &TwinConfig,
    q_rad: &[f64; DOF],
) -> Result<Box<dyn PhysicsBackend>, SimError> {
    config.validate()?;
    Ok(match config.physics {
        PhysicsEngine::Rapier => Box::new(KinematicBackend::new(model, config.gravity_m_s2, q_rad)),
        PhysicsEngine::Mujoco => Box::new(MujocoBackend::new(model, config, q_rad)?),
    })
}
