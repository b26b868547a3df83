//! Six-axis wrench type shared by the F/T port, the tissue contact model and the controllers.

use nalgebra::{Isometry3, Vector3, Vector6};
use serde::{Deserialize, Serialize};

/// A force and a torque, both expressed in one frame that the holder documents
/// (the F/T port always reports in the `sensor` frame, see `ForceTorqueSensor`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Wrench {
    pub force_n: Vector3<f64>,
    pub torque_nm: Vector3<f64>,
}

impl Wrench {
    pub const ZERO: Wrench = Wrench {
        force_n: Vector3::new(0.0, 0.0, 0.0),
        torque_nm: Vector3::new(0.0, 0.0, 0.0),
    };

    pub fn new(force_n: Vector3<f64>, torque_nm: Vector3<f64>) -> Self {
        Self { force_n, torque_nm }
    }

    /// `[fx, fy, fz, tx, ty, tz]`, as files and JSON store it.
    pub fn to_array(&self) -> [f64; 6] {
        [
            self.force_n.x,
            self.force_n.y,
            self.force_n.z,
            self.torque_nm.x,
            self.torque_nm.y,
            self.torque_nm.z,
        ]
    }

    /// `[fx, fy, fz, tx, ty, tz]`.
    pub fn to_vector6(&self) -> Vector6<f64> {
        Vector6::from(self.to_array())
    }

    pub fn from_vector6(v: &Vector6<f64>) -> Self {
        Self {
            force_n: Vector3::new(v[0], v[1], v[2]),
            torque_nm: Vector3::new(v[3], v[4], v[5]),
        }
    }

    /// Re-expresses a wrench given in frame `b` (acting at b's origin) in frame `a`, where
    /// `a_from_b` maps b coordinates to a coordinates. The torque picks up the lever arm of the
    /// translation, so the wrench stays physically the same action.
    pub fn transformed(&self, a_from_b: &Isometry3<f64>) -> Wrench {
        let f = a_from_b.rotation * self.force_n;
        let t = a_from_b.rotation * self.torque_nm + a_from_b.translation.vector.cross(&f);
        Wrench {
            force_n: f,
            torque_nm: t,
        }
    }
}

impl std::ops::Add for Wrench {
    type Output = Wrench;
    fn add(self, o: Wrench) -> Wrench {
        Wrench {
            force_n: self.force_n + o.force_n,
            torque_nm: self.torque_nm + o.torque_nm,
        }
    }
}

impl std::ops::Sub for Wrench {
    type Output = Wrench;
    fn sub(self, o: Wrench) -> Wrench {
        Wrench {
            force_n: self.force_n - o.force_n,
            torque_nm: self.torque_nm - o.torque_nm,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion};

    #[test]
    fn transform_keeps_lever_arm() {
        // A pure force along x applied at a point 1 m up z produces a torque about y.
        let w = Wrench::new(Vector3::new(1.0, 0.0, 0.0), Vector3::zeros());
        let a_from_b =
            Isometry3::from_parts(Translation3::new(0.0, 0.0, 1.0), UnitQuaternion::identity());
        let wa = w.transformed(&a_from_b);
        assert!((wa.torque_nm - Vector3::new(0.0, 1.0, 0.0)).norm() < 1e-12);
    }
}
