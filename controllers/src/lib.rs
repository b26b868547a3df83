//! The closed loop of Sonotwin, written against ports only.
//!
//! Nothing in this crate knows whether it runs against the physics twin or the real RM65-B: the
//! twin (`sim`), the hardware drivers (`drivers`) and the learned models (`worldmodel`) implement
//! the traits in [`ports`], and the application wires them together.
//!
//! It imports `robot_models` (kinematics) and never a simulator, a driver, a world model, a
//! phantom, the fault injection or the campaign engine.

pub mod descent;
pub mod episode;
pub mod ft;
pub mod hybrid;
pub mod kinematics;
pub mod nan_as_null;
pub mod ports;
pub mod primitives;
pub mod protocol;
pub mod safety;
pub mod seed;
#[cfg(test)]
pub(crate) mod testing;
pub mod wrench;

pub use ports::*;
pub use primitives::{Axis, Bin, RelativeMotion};
pub use wrench::Wrench;
