//! The controllers' ports over a shared twin: what the closed loop sees instead of hardware.
//!
//! Each port is a cheap handle on the same [`Twin`] (single-threaded, like the loop). They offer
//! exactly what the hardware offers: the arm reports encoder angles, their rates and the TCP pose
//! the controller computes from them; the F/T port returns the sensor's held sample; the clock's
//! wait advances physics (on hardware it sleeps). Ground truth stays on the twin.

use std::cell::RefCell;
use std::rc::Rc;

use controllers::{
    Arm, ArmState, Clock, ForceTorqueSensor, PortError, StopKind, WrenchSample, JOINTS,
};
use robot_models::FrameId;

use crate::error::SimError;
use crate::twin::Twin;

/// The twin shared by its ports (and by whoever inspects ground truth).
pub type SharedTwin = Rc<RefCell<Twin>>;

pub fn share(twin: Twin) -> SharedTwin {
    Rc::new(RefCell::new(twin))
}

fn to_port_error(port: &'static str, e: SimError) -> PortError {
    match e {
        SimError::OutOfLimits { .. }
        | SimError::NonFinite { .. }
        | SimError::StillStopping { .. } => PortError::Rejected {
            port,
            detail: e.to_string(),
        },
        other => PortError::Other {
            port,
            detail: other.to_string(),
        },
    }
}

/// [`Arm`] over the twin.
#[derive(Clone)]
pub struct SimArm {
    twin: SharedTwin,
}

impl SimArm {
    pub fn new(twin: SharedTwin) -> Self {
        Self { twin }
    }
}

impl Arm for SimArm {
    fn read_state(&mut self) -> Result<ArmState, PortError> {
        let t = self.twin.borrow();
        let q = t.joint_positions();
        Ok(ArmState {
            time_s: t.time_s(),
            joint_positions_rad: q,
            joint_velocities_rad_s: t.joint_velocities(),
            // The controller's own FK with the configured tool (the same model here).
            tcp_pose: t.model().fk(&q, FrameId::Probe),
        })
    }

    fn stream_joint_target(&mut self, target_rad: &[f64; JOINTS]) -> Result<(), PortError> {
        self.twin
            .borrow_mut()
            .stream_joint_target(target_rad)
            .map(|_| ())
            .map_err(|e| to_port_error("arm", e))
    }

    fn stop(&mut self, kind: StopKind) -> Result<(), PortError> {
        self.twin.borrow_mut().stop(kind);
        Ok(())
    }

    fn resume(&mut self) -> Result<(), PortError> {
        self.twin
            .borrow_mut()
            .resume()
            .map_err(|e| to_port_error("arm", e))
    }
}

/// [`ForceTorqueSensor`] over the twin.
#[derive(Clone)]
pub struct SimFt {
    twin: SharedTwin,
}

impl SimFt {
    pub fn new(twin: SharedTwin) -> Self {
        Self { twin }
    }
}

impl ForceTorqueSensor for SimFt {
    fn read_wrench(&mut self) -> Result<WrenchSample, PortError> {
        self.twin.borrow().ft_sample().ok_or(PortError::Timeout {
            port: "ft",
            timeout_s: 0.0,
        })
    }
}

/// [`Clock`] over the twin: waiting steps the physics.
#[derive(Clone)]
pub struct SimClock {
    twin: SharedTwin,
}

impl SimClock {
    pub fn new(twin: SharedTwin) -> Self {
        Self { twin }
    }
}

impl Clock for SimClock {
    fn now_s(&self) -> f64 {
        self.twin.borrow().time_s()
    }

    fn wait_until(&mut self, time_s: f64) -> Result<(), PortError> {
        self.twin
            .borrow_mut()
            .step_until(time_s)
            .map(|_| ())
            .map_err(|e| to_port_error("clock", e))
    }
}

/// The three ports on one twin.
pub fn ports(twin: &SharedTwin) -> (SimArm, SimFt, SimClock) {
    (
        SimArm::new(twin.clone()),
        SimFt::new(twin.clone()),
        SimClock::new(twin.clone()),
    )
}
