//! Which engine moves the arm: the name a configuration and an error carry, and nothing else, so
//! that configuration and errors need not know the backends.

use serde::{Deserialize, Serialize};

/// Which engine moves the arm (`physics = "rapier" | "mujoco"` in TOML).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum PhysicsEngine {
    /// Servo-driven kinematic links, tissue-model dynamics, rapier collisions.
    #[default]
    Rapier,
    /// A MuJoCo 3.17 multibody tracking the servo reference.
    Mujoco,
}

impl PhysicsEngine {
    pub fn name(self) -> &'static str {
        match self {
            PhysicsEngine::Rapier => "rapier",
            PhysicsEngine::Mujoco => "mujoco",
        }
    }
}

impl std::fmt::Display for PhysicsEngine {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}
