//! The `rapier` physics: stiff servos drive the links kinematically along the servo reference.
//!
//! A position-controlled industrial arm follows its streamed targets through stiff cascaded
//! servos, so the servo model's output is the joint motion; segment poses follow by f64 FK and
//! the F/T wrench is the tool's Newton-Euler load (`tool_wrench_in_sensor`). The tissue model
//! supplies the contact dynamics and rapier, owned by the twin, the collisions
//! (measurements.md: a rigid kinematic probe on a rigid box gives hundreds of newtons).

use std::sync::Arc;

use controllers::Wrench;
use nalgebra::Vector3;
use robot_models::{FrameId, FrameMotion, KinematicModel, RigidInertia, SegmentPoses, DOF};

use crate::engine::PhysicsEngine;
use crate::ft_sensor::tool_wrench_in_sensor;
use crate::physics::{JointCommand, JointState, PhysicsBackend};

pub(crate) struct KinematicBackend {
    model: Arc<KinematicModel>,
    gravity: Vector3<f64>,
    tool: RigidInertia,
    joints: JointState,
    segments: SegmentPoses,
    probe: FrameMotion,
    contact: Wrench,
}

impl KinematicBackend {
    pub fn new(model: Arc<KinematicModel>, gravity_m_s2: [f64; 3], q_rad: &[f64; DOF]) -> Self {
        let segments = model.segment_poses(q_rad);
        let probe =
            model.frame_motion_from_segments(&segments, &[0.0; DOF], &[0.0; DOF], FrameId::Probe);
        Self {
            tool: model.tool_inertia(),
            model,
            gravity: Vector3::from(gravity_m_s2),
            joints: JointState::at_rest(q_rad),
            segments,
            probe,
            contact: Wrench::ZERO,
        }
    }

    fn follow(&mut self, joints: JointState) {
        self.joints = joints;
        self.segments = self.model.segment_poses(&joints.q_rad);
        self.probe = self.model.frame_motion_from_segments(
            &self.segments,
            &joints.qd_rad_s,
            &joints.qdd_rad_s2,
            FrameId::Probe,
        );
    }
}

impl PhysicsBackend for KinematicBackend {
    fn engine(&self) -> PhysicsEngine {
        PhysicsEngine::Rapier
    }

    fn reset(&mut self, q_rad: &[f64; DOF]) {
        self.contact = Wrench::ZERO;
        // At rest: the twist is zero whatever the servo held before.
        self.follow(JointState::at_rest(q_rad));
    }

    fn step(&mut self, command: &JointCommand) {
        self.follow(command.end);
    }

    fn joint_state(&self) -> &JointState {
        &self.joints
    }

    fn segment_poses(&self) -> &SegmentPoses {
        &self.segments
    }

    fn probe_motion(&self) -> &FrameMotion {
        &self.probe
    }

    fn set_contact_wrench(&mut self, wrench_on_probe_base: &Wrench) {
        self.contact = *wrench_on_probe_base;
    }

    fn flange_wrench(&mut self) -> Wrench {
        let sensor = self.model.frame_motion_from_segments(
            &self.segments,
            &self.joints.qd_rad_s,
            &self.joints.qdd_rad_s2,
            FrameId::Sensor,
        );
        tool_wrench_in_sensor(
            &self.tool,
            &sensor,
            &self.gravity,
            &self.contact,
            &self.probe.pose,
        )
    }
}
