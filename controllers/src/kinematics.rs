//! What the controllers need from a kinematic model, as a trait so the loop does not care which
//! model (or which tool) it drives. `robot_models::KinematicModel` implements it.

use nalgebra::{Isometry3, Matrix6, Vector3};

use crate::ports::JOINTS;

/// Kinematics of the arm with its tool (F/T sensor + probe) as seen by the controllers.
pub trait Kinematics: Send + Sync {
    /// Probe TCP pose in `base`.
    fn probe_pose(&self, q_rad: &[f64; JOINTS]) -> Isometry3<f64>;
    /// F/T sensor measuring frame in `base`.
    fn sensor_pose(&self, q_rad: &[f64; JOINTS]) -> Isometry3<f64>;
    /// Joint positions that put the probe TCP at `target`, starting from and staying close to
    /// `seed_rad`. The error says why not (unreachable, limits) with the residual.
    fn solve_probe_ik(
        &self,
        target: &Isometry3<f64>,
        seed_rad: &[f64; JOINTS],
    ) -> Result<[f64; JOINTS], String>;
    /// Where a solve toward `target` from `seed_rad` ends when it cannot reach it: joint
    /// positions within the limits that come as close as the seed's branch allows (a joint
    /// resting on its limit, a singularity). The safety monitor's retract falls back on this
    /// when the straight path off the skin is out of reach, so that it can still back away
    /// instead of freezing in contact. `None` when nothing useful is known; the default reaches
    /// only what [`Self::solve_probe_ik`] reaches.
    fn nearest_probe_ik(
        &self,
        target: &Isometry3<f64>,
        seed_rad: &[f64; JOINTS],
    ) -> Option<[f64; JOINTS]> {
        self.solve_probe_ik(target, seed_rad).ok()
    }
    /// Geometric Jacobian of the probe TCP in `base`: rows 0-2 linear velocity (m/s per rad/s),
    /// rows 3-5 angular velocity, column k joint k. The safety monitor's joint-space retreat and
    /// the hybrid controller's manipulability guard use it. The default differentiates
    /// [`Self::probe_pose`] numerically (central differences), which is exact enough for both;
    /// models with an analytic Jacobian override it.
    fn probe_jacobian(&self, q_rad: &[f64; JOINTS]) -> Matrix6<f64> {
        numerical_jacobian(|q| self.probe_pose(q), q_rad)
    }
    /// `(lower, upper)` per joint, radians.
    fn joint_limits_rad(&self) -> [(f64, f64); JOINTS];
    fn max_joint_speed_rad_s(&self) -> [f64; JOINTS];
    /// Joint acceleration limits (rad/s^2); infinite where the model has none, as the ideal
    /// test models do.
    fn max_joint_accel_rad_s2(&self) -> [f64; JOINTS] {
        [f64::INFINITY; JOINTS]
    }
    /// The tool below the sensor's measuring frame, for gravity compensation.
    fn tool(&self) -> ToolParameters;
}

/// Central-difference Jacobian of a pose map (linear rows in the pose's base, angular rows as
/// rotation vectors in the same base).
pub fn numerical_jacobian(
    pose: impl Fn(&[f64; JOINTS]) -> Isometry3<f64>,
    q_rad: &[f64; JOINTS],
) -> Matrix6<f64> {
    const H: f64 = 1e-6;
    let mut jac = Matrix6::zeros();
    for k in 0..JOINTS {
        let mut plus = *q_rad;
        let mut minus = *q_rad;
        plus[k] += H;
        minus[k] -= H;
        let a = pose(&plus);
        let b = pose(&minus);
        let v = (a.translation.vector - b.translation.vector) / (2.0 * H);
        let w = (a.rotation * b.rotation.inverse()).scaled_axis() / (2.0 * H);
        jac.fixed_view_mut::<3, 1>(0, k).copy_from(&v);
        jac.fixed_view_mut::<3, 1>(3, k).copy_from(&w);
    }
    jac
}

/// Lever that turns the Jacobian's angular rows into metres: a probe rotation of 1 rad moves the
/// ends of its 38 mm face and the skin under it by about this much, so a unit of rotation costs
/// what 0.1 m of translation costs.
pub const DEXTERITY_LEVER_M: f64 = 0.1;

/// How far the arm is from losing a direction of probe motion: the smallest singular value of
/// the Jacobian with its angular rows scaled by [`DEXTERITY_LEVER_M`] (metres of TCP motion per
/// radian of joint motion in the worst direction). It falls to zero at the RM65-B's elbow
/// singularity (arm stretched out) and its wrist singularity (joints 4 and 6 aligned), where the
/// control-rate IK stops converging and a straight retract stalls.
pub fn probe_dexterity_m(jacobian: &Matrix6<f64>) -> f64 {
    let mut scaled = *jacobian;
    for r in 3..6 {
        for c in 0..JOINTS {
            scaled[(r, c)] *= DEXTERITY_LEVER_M;
        }
    }
    scaled
        .singular_values()
        .iter()
        .copied()
        .fold(f64::INFINITY, f64::min)
}

/// Mass properties and mounting of everything the F/T sensor carries.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ToolParameters {
    pub mass_kg: f64,
    /// Centre of mass in the `sensor` frame.
    pub com_in_sensor_m: Vector3<f64>,
    /// Probe TCP in the `sensor` frame.
    pub sensor_from_probe: Isometry3<f64>,
}

/// The RM65-B (or any `robot_models` arm) as the controllers see it.
///
/// IK here is the control-rate kind: one damped-least-squares attempt from the seed (the previous
/// target), never a random restart, so consecutive targets stay on one branch; a miss is an error
/// the safety monitor answers, not a jump to another configuration.
pub struct ArmKinematics {
    model: std::sync::Arc<robot_models::KinematicModel>,
    options: robot_models::IkOptions,
}

impl ArmKinematics {
    pub fn new(model: std::sync::Arc<robot_models::KinematicModel>) -> Self {
        let options = robot_models::IkOptions {
            max_attempts: 1,
            max_iterations: 50,
            position_tolerance_m: 1e-8,
            rotation_tolerance_rad: 1e-8,
            ..robot_models::IkOptions::default()
        };
        ArmKinematics { model, options }
    }

    pub fn model(&self) -> &robot_models::KinematicModel {
        &self.model
    }
}

impl Kinematics for ArmKinematics {
    fn probe_pose(&self, q_rad: &[f64; JOINTS]) -> Isometry3<f64> {
        self.model.fk(q_rad, robot_models::FrameId::Probe)
    }

    fn sensor_pose(&self, q_rad: &[f64; JOINTS]) -> Isometry3<f64> {
        self.model.fk(q_rad, robot_models::FrameId::Sensor)
    }

    fn solve_probe_ik(
        &self,
        target: &Isometry3<f64>,
        seed_rad: &[f64; JOINTS],
    ) -> Result<[f64; JOINTS], String> {
        self.model
            .ik(
                target,
                robot_models::FrameId::Probe,
                seed_rad,
                &self.options,
            )
            .map(|s| s.q_rad)
            .map_err(|e| e.to_string())
    }

    fn nearest_probe_ik(
        &self,
        target: &Isometry3<f64>,
        seed_rad: &[f64; JOINTS],
    ) -> Option<[f64; JOINTS]> {
        match self.model.ik(
            target,
            robot_models::FrameId::Probe,
            seed_rad,
            &self.options,
        ) {
            Ok(s) => Some(s.q_rad),
            Err(robot_models::IkError::Unreachable { best_q_rad, .. }) => Some(best_q_rad),
            Err(_) => None,
        }
    }

    fn probe_jacobian(&self, q_rad: &[f64; JOINTS]) -> Matrix6<f64> {
        self.model.jacobian(q_rad, robot_models::FrameId::Probe)
    }

    fn joint_limits_rad(&self) -> [(f64, f64); JOINTS] {
        self.model.joint_position_limits_rad()
    }

    fn max_joint_speed_rad_s(&self) -> [f64; JOINTS] {
        self.model.max_joint_speed_rad_s()
    }

    fn max_joint_accel_rad_s2(&self) -> [f64; JOINTS] {
        self.model.max_joint_accel_rad_s2()
    }

    fn tool(&self) -> ToolParameters {
        ToolParameters {
            mass_kg: self.model.tool_mass_kg(),
            com_in_sensor_m: self.model.tool_com_in_sensor_m(),
            sensor_from_probe: self.model.sensor_from_probe(),
        }
    }
}
