//! Parametric neck phantom for the Sonotwin digital twin: anatomy with subject variation,
//! physiological motion, compliant tissue contact, a ray-based B-mode renderer and the
//! ground truth of the protocol's goal planes.
//!
//! # Phantom frame
//! Fixed to the patient, right-handed, metres and radians in code:
//! - origin on the neck's central axis at the level of the sternal notch;
//! - **+z** toward the head, **+y** anterior, **+x** toward the patient's left
//!   (so the patient's right side is at negative x).
//!
//! Angles around the neck (`angle_rad` in the skin helpers) are measured in the x-y plane from
//! the anterior midline (+y) toward +x: the patient's right side is at negative angles.
//! Subject and motion files for people are in millimetres and degrees, as their field names
//! say; everything inside the code is SI. Probe poses are the probe TCP (face centre) in this
//! frame with the `probe` frame of `conventions.md`: +z into the tissue, +x along the array,
//! +y elevation. The scenario places the phantom in the arm's `base` frame.
//!
//! # Map
//! - [`subject`], [`subjects`]: one person's neck as validated TOML data; 24 shipped subjects
//!   (embedded, split train/test by person) and a seeded generator.
//! - [`anatomy`], [`geometry`], [`skin`]: the anatomy as unions of elliptic capsules under an
//!   analytic skin surface; [`parry_shapes`]: the same as parry3d shapes for general queries.
//! - [`phantom`]: [`Phantom`] = anatomy + [`motion`] (breathing, swallowing, pulsation, sway;
//!   all off by default), point classification, skin helpers, parry3d queries.
//! - [`contact`]: [`contact::TissueContact`], the wrench of the tissue on the probe.
//! - [`render`]: [`render::BModeRenderer`], the B-mode image at a probe pose.
//! - [`goals`]: [`goals::Task`], canonical goal poses and goal verdicts (right side).
//!
//! # Example
//! ```
//! use phantoms::{subjects, MotionConfig, Phantom};
//! use phantoms::goals::{self, GoalTolerances, Task};
//! use phantoms::render::{BModeRenderer, ProbeConfig};
//! use phantoms::contact::TissueContact;
//! use nalgebra::Vector3;
//!
//! let subject = subjects::load("s01").unwrap();
//! let phantom = Phantom::new(&subject, MotionConfig::default());
//! let pose = goals::target_pose(&phantom, Task::Carotid, 0, 0.0);
//! let mut contact = TissueContact::new(&phantom);
//! let pressed = pose * nalgebra::Translation3::new(0.0, 0.0, 0.002);
//! let c = contact.evaluate(&phantom, &pressed, &Vector3::zeros(), &Vector3::zeros(), 0.0);
//! assert!(c.in_contact && c.force_n.norm() > 0.5);
//! let mut renderer = BModeRenderer::new(ProbeConfig::default()).unwrap();
//! let image = renderer.render(&phantom, &pressed, c.indentation_m, 0.0);
//! assert_eq!(image.pixels.len(), 256 * 256);
//! let v = goals::evaluate(&phantom, Task::Carotid, 0, &pressed, c.indentation_m, 0.0, &GoalTolerances::default());
//! assert!(v.reached);
//! ```
//!
//! Holds the patient side only: it imports no other Sonotwin crate (no arm, no controller, no
//! simulator), so the same neck can be checked against any arm.
pub mod anatomy;
pub mod contact;
pub mod error;
pub mod geometry;
pub mod goals;
pub mod material;
pub mod motion;
pub mod parry_shapes;
pub mod phantom;
pub mod render;
pub mod skin;
pub mod subject;
pub mod subjects;

pub use anatomy::{Side, StructureKind};
pub use error::PhantomError;
pub use material::Material;
pub use motion::MotionConfig;
pub use phantom::Phantom;
pub use subject::{Split, Subject};

#[cfg(test)]
mod tests {
    fn send_sync<T: Send + Sync>() {}

    #[test]
    fn shareable_across_threads() {
        send_sync::<crate::Phantom>();
        send_sync::<crate::render::BModeRenderer>();
        send_sync::<crate::contact::TissueContact>();
        send_sync::<crate::Subject>();
    }
}
