//! robot_models: the RealMan RM65-B with its F/T sensor and ultrasound probe, from URDF to
//! kinematics on nalgebra f64.
//!
//! - [`KinematicModel::rm65b`] loads the shipped URDF (`rm65b/rm65b.urdf`, through urdf-rs);
//!   [`KinematicModel::from_urdf_file`] / [`KinematicModel::from_urdf_str`] load others, with a
//!   [`ModelError`] naming the element for a bad one.
//! - FK for any link ([`KinematicModel::fk`], [`KinematicModel::link_poses`]), the geometric
//!   Jacobian ([`KinematicModel::jacobian`]), frame velocities and accelerations
//!   ([`KinematicModel::frame_motion`]), and IK ([`KinematicModel::ik`]).
//! - The tool stack at the flange: [`KinematicModel::flange_from_sensor`],
//!   [`KinematicModel::sensor_from_probe`] and the carried tool's mass properties
//!   ([`KinematicModel::tool_inertia`]) for F/T gravity compensation.
//!
//! Frames follow `conventions.md`: `base` (z up along joint 1), `flange` (the vendor's end
//! frame), `sensor` (the F/T measuring frame), `probe` (TCP at the probe face centre, +z along the
//! beam, +x along the array). Angles are radians, lengths metres.
//!
//! Holds the arm's model and nothing that moves it: it imports no other Sonotwin crate.

mod error;
mod frames;
mod geometry;
mod ik;
mod kinematics;
mod model;
mod urdf_load;

pub use error::{IkError, ModelError};
pub use frames::{FrameId, LinkId, UnknownFrame};
pub use geometry::{LinkShape, ProbeFace, RigidInertia, Shape};
pub use ik::{IkOptions, IkSolution};
pub use kinematics::{FrameMotion, SegmentPoses};
pub use model::{
    JointLimit, KinematicModel, LinkInfo, DOF, FLANGE_LINK, PROBE_LINK, RM65B_NECK_HOME_DEG,
    RM65B_URDF, SENSOR_LINK,
};
pub use urdf_load::PROBE_FACE_ELEMENT;
