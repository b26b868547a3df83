//! Small, exact models for unit tests of the controllers (the end-to-end tests use the RM65-B).

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};

use crate::kinematics::{Kinematics, ToolParameters};
use crate::ports::{Arm, ArmState, PortError, StopKind, JOINTS};

/// An ideal Cartesian arm with a spherical wrist: joints are `[x, y, z, rx, ry, rz]` of the TCP
/// (rotation vector), so IK is exact and the tests exercise the controllers' logic alone.
pub struct CartesianKinematics;

impl Kinematics for CartesianKinematics {
    fn probe_pose(&self, q: &[f64; JOINTS]) -> Isometry3<f64> {
        Isometry3::from_parts(
            Translation3::new(q[0], q[1], q[2]),
            UnitQuaternion::from_scaled_axis(Vector3::new(q[3], q[4], q[5])),
        )
    }
    fn sensor_pose(&self, q: &[f64; JOINTS]) -> Isometry3<f64> {
        self.probe_pose(q) * self.tool().sensor_from_probe.inverse()
    }
    fn solve_probe_ik(
        &self,
        t: &Isometry3<f64>,
        _seed: &[f64; JOINTS],
    ) -> Result<[f64; JOINTS], String> {
        let p = t.translation.vector;
        let r = t.rotation.scaled_axis();
        Ok([p.x, p.y, p.z, r.x, r.y, r.z])
    }
    fn joint_limits_rad(&self) -> [(f64, f64); JOINTS] {
        [(-4.0, 4.0); JOINTS]
    }
    fn max_joint_speed_rad_s(&self) -> [f64; JOINTS] {
        [1.0; JOINTS]
    }
    fn tool(&self) -> ToolParameters {
        ToolParameters {
            mass_kg: 0.0,
            com_in_sensor_m: Vector3::zeros(),
            sensor_from_probe: Isometry3::translation(0.0, 0.0, 0.1),
        }
    }
}

/// The Cartesian arm with one joint fenced in: IK toward a point past the fence fails, and the
/// nearest reachable joint set is the exact one with that joint clamped (a wrist on its limit).
pub struct FencedKinematics {
    pub joint: usize,
    pub range: (f64, f64),
}

impl Kinematics for FencedKinematics {
    fn probe_pose(&self, q: &[f64; JOINTS]) -> Isometry3<f64> {
        CartesianKinematics.probe_pose(q)
    }
    fn sensor_pose(&self, q: &[f64; JOINTS]) -> Isometry3<f64> {
        CartesianKinematics.sensor_pose(q)
    }
    fn solve_probe_ik(
        &self,
        t: &Isometry3<f64>,
        seed: &[f64; JOINTS],
    ) -> Result<[f64; JOINTS], String> {
        let q = CartesianKinematics.solve_probe_ik(t, seed)?;
        let v = q[self.joint];
        if v < self.range.0 || v > self.range.1 {
            return Err(format!("joint {} at {v} is past its limit", self.joint));
        }
        Ok(q)
    }
    fn nearest_probe_ik(&self, t: &Isometry3<f64>, seed: &[f64; JOINTS]) -> Option<[f64; JOINTS]> {
        let mut q = CartesianKinematics.solve_probe_ik(t, seed).ok()?;
        // A rotation vector near pi has two spellings: keep the seed's (a real solver starts
        // there and moves continuously).
        if (CartesianKinematics.probe_pose(seed).rotation.inverse() * t.rotation).angle() < 1e-12 {
            q[3..].copy_from_slice(&seed[3..]);
        }
        q[self.joint] = q[self.joint].clamp(self.range.0, self.range.1);
        Some(q)
    }
    fn joint_limits_rad(&self) -> [(f64, f64); JOINTS] {
        let mut l = CartesianKinematics.joint_limits_rad();
        l[self.joint] = self.range;
        l
    }
    fn max_joint_speed_rad_s(&self) -> [f64; JOINTS] {
        CartesianKinematics.max_joint_speed_rad_s()
    }
    fn tool(&self) -> ToolParameters {
        CartesianKinematics.tool()
    }
}

/// The TCP pointing straight down (probe +z = base -z), as over a supine neck.
pub fn down_pose_q(x: f64, y: f64, z: f64) -> [f64; JOINTS] {
    [x, y, z, std::f64::consts::PI, 0.0, 0.0]
}

/// An arm that records what reaches it.
#[derive(Default)]
pub struct RecordingArm {
    pub state: Option<ArmState>,
    pub targets: Vec<[f64; JOINTS]>,
    pub stops: Vec<StopKind>,
}

impl Arm for RecordingArm {
    fn read_state(&mut self) -> Result<ArmState, PortError> {
        self.state.clone().ok_or(PortError::Disconnected {
            port: "arm",
            detail: "no state".into(),
        })
    }
    fn stream_joint_target(&mut self, t: &[f64; JOINTS]) -> Result<(), PortError> {
        self.targets.push(*t);
        Ok(())
    }
    fn stop(&mut self, kind: StopKind) -> Result<(), PortError> {
        self.stops.push(kind);
        Ok(())
    }
}

pub fn state_at(q: [f64; JOINTS], time_s: f64) -> ArmState {
    ArmState {
        time_s,
        joint_positions_rad: q,
        joint_velocities_rad_s: [0.0; JOINTS],
        tcp_pose: CartesianKinematics.probe_pose(&q),
    }
}
