//! The `mujoco` physics: the arm as a MuJoCo 3.17 multibody following the servo reference.
//!
//! The MJCF comes from [`crate::mjcf::generate`] (the same `robot_models` model as the
//! kinematics). One step, from the state at `t`:
//!
//! 1. `mj_step1` (positions and velocities at `t`: kinematics, mass matrix, bias forces);
//! 2. the servos: the position actuator aims at the reference position at `t`, the velocity
//!    actuator at the reference velocity over the step (`implicitfast` treats the damping
//!    implicitly, i.e. at the end of the step), and `qfrc_applied` carries the feed-forward
//!    (`M qdd_ref + c + g` by default) and the integral of the position error; the reference
//!    rates are differences of the reference positions, so that MuJoCo's integrator, tracking
//!    perfectly, lands on them exactly. The tissue wrench (computed by the twin at this same
//!    state) goes to the tool body through `xfrc_applied`, moved to the body's centre of mass;
//! 3. `mj_step2` (actuation, accelerations, integration to `t + dt`);
//! 4. `mj_kinematics` at `t + dt`, so the poses the twin reads are the new state's.
//!
//! The F/T wrench is MuJoCo's force and torque sensor at the `sensor` site, evaluated at the
//! new state with the new contact and the acceleration the step actually applied (MuJoCo's own
//! `qacc` is the explicit one, which `implicitfast` does not integrate): `mj_comPos`,
//! `mj_comVel`, `mj_rnePostConstraint` (the interaction force between the tool and the
//! flange-side body), then `mj_sensorAcc`.
//!
//! MuJoCo prints warnings to a log file by default: its messages are routed to `tracing`.

use std::sync::{Arc, Once};

use controllers::Wrench;
use mujoco_rs::prelude::{set_log_handler, MjData, MjLogMessage, MjModel, MjtLogLevel, MjtObjBase};
use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion, Vector3};
use robot_models::{FrameId, FrameMotion, KinematicModel, SegmentPoses, DOF};

use crate::config::TwinConfig;
use crate::engine::PhysicsEngine;
use crate::error::SimError;
use crate::mjcf::{
    self, Feedforward, JointGains, MjcfWorld, FT_FORCE_SENSOR, FT_TORQUE_SENSOR, TOOL_BODY,
};
use crate::physics::{JointCommand, JointState, PhysicsBackend};

static LOG_HOOK: Once = Once::new();

const SENSORS_OFF: i32 = mujoco_rs::mujoco_c::mjtDisableBit::mjDSBL_SENSOR as i32;

fn forward_log(message: &MjLogMessage) {
    let subject = message.subject();
    let body = message.body().unwrap_or("");
    match message.level() {
        MjtLogLevel::mjLOG_ERROR => tracing::error!(target: "mujoco", "{subject} {body}"),
        MjtLogLevel::mjLOG_WARNING => tracing::warn!(target: "mujoco", "{subject} {body}"),
        MjtLogLevel::mjLOG_INFO => tracing::info!(target: "mujoco", "{subject} {body}"),
        MjtLogLevel::mjLOG_DEBUG => tracing::debug!(target: "mujoco", "{subject} {body}"),
    }
}

/// Indices into the MuJoCo model, checked once at construction.
struct Layout {
    segment_bodies: [usize; DOF],
    tool_body: usize,
    force_adr: usize,
    torque_adr: usize,
}

pub(crate) struct MujocoBackend {
    data: MjData<Box<MjModel>>,
    model: Arc<KinematicModel>,
    layout: Layout,
    gains: [JointGains; DOF],
    feedforward: Feedforward,
    integral_limit_nm: f64,
    step_s: f64,
    /// Integral of the position error per joint, rad s.
    integral: [f64; DOF],
    /// The reference position one step before the current one.
    previous_reference: [f64; DOF],
    joints: JointState,
    segments: SegmentPoses,
    probe: FrameMotion,
    contact: Wrench,
    scratch: [f64; DOF],
    /// MuJoCo's count of bad positions, velocities and accelerations at the last check.
    bad_state_count: i64,
    faults: u64,
}

impl MujocoBackend {
    pub fn new(
        model: Arc<KinematicModel>,
        config: &TwinConfig,
        q_rad: &[f64; DOF],
    ) -> Result<Self, SimError> {
        let mjcf = mjcf::generate(
            &model,
            &config.mujoco,
            MjcfWorld {
                step_s: config.step_s,
                gravity_m_s2: config.gravity_m_s2,
            },
        )?;
        LOG_HOOK.call_once(|| {
            // SAFETY: every use of MuJoCo in this process goes through this constructor, and
            // `Once` holds every other caller until the hook is in place.
            unsafe { set_log_handler(forward_log) };
        });
        let mj = MjModel::from_xml_string(&mjcf.xml).map_err(|e| SimError::Physics {
            engine: PhysicsEngine::Mujoco,
            detail: format!("the generated MJCF does not load: {e}"),
        })?;
        let lacks = |what: String| SimError::Physics {
            engine: PhysicsEngine::Mujoco,
            detail: format!("the generated MJCF lacks {what}"),
        };
        let body = |name: &str| {
            mj.name_to_id(MjtObjBase::mjOBJ_BODY, name)
                .ok_or_else(|| lacks(format!("body `{name}`")))
        };
        let mut segment_bodies = [0; DOF];
        for (k, name) in mjcf.segment_bodies.iter().enumerate() {
            segment_bodies[k] = body(name)?;
        }
        let tool_body = body(TOOL_BODY)?;
        // The generator writes the joints base first, the six position actuators, then the six
        // velocity actuators: check that MuJoCo kept that order.
        for (k, name) in mjcf.joint_names.iter().enumerate() {
            let id = mj
                .name_to_id(MjtObjBase::mjOBJ_JOINT, name)
                .ok_or_else(|| lacks(format!("joint `{name}`")))?;
            let act = mj.name_to_id(MjtObjBase::mjOBJ_ACTUATOR, &format!("{name}_kp"));
            if id != k || act != Some(k) {
                return Err(lacks(format!("joint `{name}` and its servo at index {k}")));
            }
        }
        let ffi = mj.ffi();
        if ffi.nq as usize != DOF || ffi.nv as usize != DOF || ffi.nu as usize != 2 * DOF {
            return Err(lacks(format!(
                "the expected sizes (nq {} nv {} nu {}, expected {DOF}, {DOF}, {})",
                ffi.nq,
                ffi.nv,
                ffi.nu,
                2 * DOF
            )));
        }
        let sensor_adr = |name: &str| -> Result<usize, SimError> {
            let id = mj
                .name_to_id(MjtObjBase::mjOBJ_SENSOR, name)
                .ok_or_else(|| lacks(format!("sensor `{name}`")))?;
            // SAFETY: `id` < nsensor (from mj_name2id), and sensor_adr has nsensor entries.
            Ok(unsafe { *mj.ffi().sensor_adr.add(id) } as usize)
        };
        let layout = Layout {
            segment_bodies,
            tool_body,
            force_adr: sensor_adr(FT_FORCE_SENSOR)?,
            torque_adr: sensor_adr(FT_TORQUE_SENSOR)?,
        };
        let data = MjData::try_new(Box::new(mj)).map_err(|e| SimError::Physics {
            engine: PhysicsEngine::Mujoco,
            detail: format!("mj_makeData: {e}"),
        })?;
        let mut b = Self {
            data,
            layout,
            gains: mjcf.gains,
            feedforward: config.mujoco.feedforward,
            integral_limit_nm: config.mujoco.integral_limit_nm,
            step_s: config.step_s,
            integral: [0.0; DOF],
            previous_reference: *q_rad,
            joints: JointState::at_rest(q_rad),
            segments: model.segment_poses(q_rad),
            probe: model.frame_motion_from_segments(
                &model.segment_poses(q_rad),
                &[0.0; DOF],
                &[0.0; DOF],
                FrameId::Probe,
            ),
            model,
            contact: Wrench::ZERO,
            scratch: [0.0; DOF],
            bad_state_count: 0,
            faults: 0,
        };
        b.reset(q_rad);
        Ok(b)
    }

    /// Reads poses at the current MuJoCo state (after `mj_kinematics`) and the twist and
    /// acceleration of the probe from MuJoCo's joint rates (`qdd` over the last step).
    fn read_state(&mut self, qdd_rad_s2: [f64; DOF]) {
        let d = &self.data;
        let (qpos, qvel) = (d.qpos(), d.qvel());
        self.joints = JointState {
            q_rad: std::array::from_fn(|k| qpos[k]),
            qd_rad_s: std::array::from_fn(|k| qvel[k]),
            qdd_rad_s2,
        };
        let (xpos, xquat) = (d.xpos(), d.xquat());
        self.segments[0] = Isometry3::identity();
        for (k, &b) in self.layout.segment_bodies.iter().enumerate() {
            let p = xpos[b];
            let q = xquat[b];
            self.segments[k + 1] = Isometry3::from_parts(
                Translation3::new(p[0], p[1], p[2]),
                UnitQuaternion::new_unchecked(Quaternion::new(q[0], q[1], q[2], q[3])),
            );
        }
        // The twist and acceleration recursion over MuJoCo's own segment frames.
        self.probe = self.model.frame_motion_from_segments(
            &self.segments,
            &self.joints.qd_rad_s,
            &self.joints.qdd_rad_s2,
            FrameId::Probe,
        );
    }

    /// Puts the held contact wrench on the tool body (about its centre of mass, world axes).
    fn apply_contact(&mut self) {
        let com = {
            let c = self.data.xipos()[self.layout.tool_body];
            Vector3::new(c[0], c[1], c[2])
        };
        let tcp = self.probe.pose.translation.vector;
        let f = self.contact.force_n;
        let t = self.contact.torque_nm + (tcp - com).cross(&f);
        self.data.xfrc_applied_mut()[self.layout.tool_body] = [f.x, f.y, f.z, t.x, t.y, t.z];
    }

    /// The F/T wrench from MuJoCo's sensors: they report the force and torque that the tool's
    /// parent exerts on it, in the site frame; the device reports the tool's on the flange.
    fn read_sensor(&self) -> Wrench {
        let s = self.data.sensordata();
        let (f, t) = (self.layout.force_adr, self.layout.torque_adr);
        Wrench::new(
            -Vector3::new(s[f], s[f + 1], s[f + 2]),
            -Vector3::new(s[t], s[t + 1], s[t + 2]),
        )
    }

    /// Bad qpos / qvel / qacc warnings MuJoCo has counted (it resets the state on each).
    fn bad_state_count(&self) -> i64 {
        use mujoco_rs::mujoco_c::mjtWarning as W;
        let w = &self.data.ffi().warning;
        [W::mjWARN_BADQPOS, W::mjWARN_BADQVEL, W::mjWARN_BADQACC]
            .iter()
            .map(|k| i64::from(w[*k as usize].number))
            .sum()
    }

    fn feedforward(&mut self, qdd_ref: &[f64; DOF]) -> [f64; DOF] {
        let bias: [f64; DOF] = {
            let b = self.data.qfrc_bias();
            std::array::from_fn(|k| b[k])
        };
        match self.feedforward {
            Feedforward::None => [0.0; DOF],
            Feedforward::InverseDynamics => {
                // SAFETY: M was factored in mj_step1 for this state; both vectors have nv entries.
                unsafe {
                    mujoco_rs::mujoco_c::mj_mulM(
                        self.data.model().ffi(),
                        self.data.ffi(),
                        self.scratch.as_mut_ptr(),
                        qdd_ref.as_ptr(),
                    );
                }
                std::array::from_fn(|k| self.scratch[k] + bias[k])
            }
        }
    }
}

impl PhysicsBackend for MujocoBackend {
    fn engine(&self) -> PhysicsEngine {
        PhysicsEngine::Mujoco
    }

    fn reset(&mut self, q_rad: &[f64; DOF]) {
        self.data.reset();
        self.data.qpos_mut().copy_from_slice(q_rad);
        let ctrl = self.data.ctrl_mut();
        ctrl[..DOF].copy_from_slice(q_rad);
        ctrl[DOF..].fill(0.0);
        self.integral = [0.0; DOF];
        self.previous_reference = *q_rad;
        self.contact = Wrench::ZERO;
        self.data.kinematics();
        self.read_state([0.0; DOF]);
        self.bad_state_count = self.bad_state_count();
    }

    fn step(&mut self, command: &JointCommand) {
        // MuJoCo integrates velocity first, then position with the new velocity; the servo
        // model integrates position with the mean velocity of the step. Rates that make
        // MuJoCo's scheme land exactly on the reference positions: the backward difference of
        // the reference (velocity) and its second difference (acceleration).
        let dt = self.step_s;
        let (q0, q1) = (command.start.q_rad, command.end.q_rad);
        let v0: [f64; DOF] = std::array::from_fn(|k| (q0[k] - self.previous_reference[k]) / dt);
        let v1: [f64; DOF] = std::array::from_fn(|k| (q1[k] - q0[k]) / dt);
        let a0: [f64; DOF] = std::array::from_fn(|k| (v1[k] - v0[k]) / dt);
        self.previous_reference = q0;
        let qvel0: [f64; DOF] = std::array::from_fn(|k| self.data.qvel()[k]);
        {
            let ctrl = self.data.ctrl_mut();
            ctrl[..DOF].copy_from_slice(&q0);
            ctrl[DOF..].copy_from_slice(&v1);
        }
        self.data.step1();
        let ff = self.feedforward(&a0);
        let qpos: [f64; DOF] = std::array::from_fn(|k| self.data.qpos()[k]);
        let mut applied = [0.0; DOF];
        for k in 0..DOF {
            let g = &self.gains[k];
            let mut tau_i = 0.0;
            if g.ki > 0.0 {
                self.integral[k] += (command.start.q_rad[k] - qpos[k]) * self.step_s;
                let bound = self.integral_limit_nm / g.ki;
                self.integral[k] = self.integral[k].clamp(-bound, bound);
                tau_i = g.ki * self.integral[k];
            }
            applied[k] = ff[k] + tau_i;
        }
        self.data.qfrc_applied_mut().copy_from_slice(&applied);
        self.apply_contact();
        // The sensors are read at the new state (`flange_wrench`); the step's own pass over
        // them would be wasted work.
        self.data.model_opt_mut().disableflags |= SENSORS_OFF;
        self.data.step2();
        self.data.model_opt_mut().disableflags &= !SENSORS_OFF;
        if self.bad_state_count() != self.bad_state_count {
            // MuJoCo has reset its state to the model's zero pose: put the arm back at rest
            // on the reference, and say so.
            self.faults += 1;
            tracing::error!(
                faults = self.faults,
                "MuJoCo state blew up (NaN or huge values); arm restarted at rest on its reference"
            );
            self.reset(&q1);
            return;
        }
        let qdd: [f64; DOF] = std::array::from_fn(|k| (self.data.qvel()[k] - qvel0[k]) / dt);
        self.data.kinematics();
        self.read_state(qdd);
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

    fn faults(&self) -> u64 {
        self.faults
    }

    fn flange_wrench(&mut self) -> Wrench {
        // Force sensors depend on the motion and the external forces only, not on the
        // actuators: the body accelerations from qdd, then the tool's interaction force.
        self.data.com_pos();
        self.data.com_vel();
        self.apply_contact();
        self.data
            .qacc_mut()
            .copy_from_slice(&self.joints.qdd_rad_s2);
        // mj_sensorAcc skips mj_rnePostConstraint when the step already ran it: call it here.
        self.data.rne_post_constraint();
        self.data.sensor_acc();
        self.read_sensor()
    }
}
