//! Between trials on a real arm: from wherever the last trial left the probe to the next
//! trial's start pose, away from the patient and at a safe speed.

use anyhow::{anyhow, bail, Result};
use drivers::realman::{RealmanClient, SharedClient};
use nalgebra::Translation3;
use robot_models::{FrameId, IkOptions};

use super::config::RealmanSpec;
use crate::trial::CampaignContext;

/// Generous: the slowest move at 1 % of the joint speed limits across the whole range.
const MOVE_TIMEOUT_S: f64 = 120.0;

/// Backs the probe off `retract_mm` along its own axis (`movel`, the approach speed): away from
/// the patient, the one move that is safe from wherever a trial or a lost link left it.
pub(super) fn back_off(c: &mut RealmanClient, spec: &RealmanSpec) -> Result<()> {
    if spec.retract_mm <= 0.0 {
        return Ok(());
    }
    let here = c
        .read_arm_state()
        .map_err(|e| anyhow!("reading the arm before moving: {e}"))?;
    let back = here.tcp_pose * Translation3::new(0.0, 0.0, -spec.retract_mm * 1e-3);
    // The loop ends on a stop; the controller takes the move once the arm is at rest.
    let mut tries = 0;
    loop {
        match c.move_linear(&back, spec.approach_speed_percent) {
            Ok(_) => break,
            Err(e) if tries < 30 && e.to_string().contains("braking") => {
                tries += 1;
                std::thread::sleep(std::time::Duration::from_millis(100));
            }
            Err(e) => bail!("backing the probe off by {} mm: {e}", spec.retract_mm),
        }
    }
    c.wait_arrival(MOVE_TIMEOUT_S)
        .map_err(|e| anyhow!("backing the probe off by {} mm: {e}", spec.retract_mm))
}

/// Between trials: back the probe off along its axis, move to the start pose lifted by the same
/// distance at the approach speed, then straight down onto the start pose (which the plan put
/// `[start] lift_mm` off the skin). Joint moves end exactly on the planned joints.
pub(super) fn move_to_start(
    client: &SharedClient,
    ctx: &CampaignContext,
    spec: &RealmanSpec,
    start_q: &[f64; 6],
) -> Result<()> {
    let mut c = client.borrow_mut();
    back_off(&mut c, spec)?;
    let lift = Translation3::new(0.0, 0.0, -spec.retract_mm * 1e-3);
    let start_pose = ctx.model.fk(start_q, FrameId::Probe);
    let above = start_pose * lift;
    let above_q = ctx
        .model
        .ik(&above, FrameId::Probe, start_q, &IkOptions::default())
        .map_err(|e| anyhow!("the pose {} mm above the start: {e}", spec.retract_mm))?
        .q_rad;
    for (what, q) in [
        ("above the start pose", above_q),
        ("onto the start pose", *start_q),
    ] {
        c.move_joints(&q, spec.approach_speed_percent)
            .and_then(|_| c.wait_arrival(MOVE_TIMEOUT_S))
            .map_err(|e| anyhow!("moving {what}: {e}"))?;
    }
    Ok(())
}
