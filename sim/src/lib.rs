//! sim: the physics twin of the RM65-B with its F/T sensor and probe.
//!
//! - [`Twin`]: the arm's joint servo model, tissue contact through a [`ContactModel`] (e.g.
//!   [`CompliantBox`]), the [`FtSensorModel`], and a rapier3d collision world of the URDF's
//!   collision shapes ([`Obstacle`]s, [`Collision`]s), on a fixed step (1 kHz default), headless
//!   and deterministic, over one of two physics backends ([`PhysicsEngine`], chosen by
//!   [`TwinConfig::physics`]): `rapier` (servo-driven kinematic links, f64 kinematics from
//!   `robot_models`) or `mujoco` (a MuJoCo 3.17 multibody from the MJCF that [`mjcf`]
//!   generates from the same model, tracking the same servo reference).
//! - [`SimArm`], [`SimFt`], [`SimClock`]: the controllers' ports over a [`SharedTwin`].
//!
//! Why kinematic links and a tissue model instead of a rapier multibody pressing a rigid box:
//! the arm is position-controlled through stiff servos, and a rigid probe on a rigid box gives
//! forces of hundreds of newtons; the tissue's compliance is what sets the contact force, and
//! the servo model is cheap (measurements.md). rapier does what it is best at: collisions.
//!
//! Holds the twin behind the ports; it imports `robot_models`, `phantoms` and `controllers` (whose
//! ports it implements) and never `drivers`, `worldmodel`, `faults` or the campaign engine.

mod backend;
mod collision_world;
mod compliant_box;
mod config;
mod contact;
mod convert;
mod engine;
mod error;
mod ft_sensor;
mod imager;
mod judge;
mod kinematic_backend;
pub mod mjcf;
mod mujoco_backend;
mod phantom_contact;
mod physics;
mod ports;
pub mod scripted;
mod servo;
mod twin;

pub use backend::build_backend;
pub use collision_world::{Collision, Obstacle, ObstacleKind, RapierPipeline};
pub use compliant_box::{CompliantBox, CompliantBoxConfig};
pub use config::{CollisionConfig, LimitPolicy, StreamConfig, TwinConfig};
pub use contact::{ContactModel, ContactOutput, NoContact};
pub use engine::PhysicsEngine;
pub use error::SimError;
pub use ft_sensor::{tool_wrench_in_sensor, FtConfig, FtSensorModel};
pub use imager::BModeImager;
pub use judge::PhantomJudge;
pub use mjcf::{Feedforward, MujocoConfig};
pub use phantom_contact::PhantomContact;
pub use physics::{JointCommand, JointState, PhysicsBackend};
pub use ports::{ports, share, SharedTwin, SimArm, SimClock, SimFt};
pub use servo::ServoConfig;
pub use twin::{StepProfile, StreamOutcome, Twin, TwinStats};
