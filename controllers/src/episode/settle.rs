//! The settle stage: the control tick, run by the hybrid controller alone from the end of the
//! tare until the first decision.
//!
//! The trial starts in free air (the tare needs it), so the probe is not on the skin yet: a
//! policy deciding then would see no image (no coupling) and a force far off its setpoint. So
//! force control alone brings the probe onto the skin at its setpoint for `settle_time_s` first. The same
//! control tick then carries on under the scan, following the policy's motions; the scan hands it
//! each decision through [`ForceControl::follow`] and [`ForceControl::clear_motion`]. During
//! the tare it holds the arm where it started, so the sensor sees free air only.

use crate::hybrid::{ControlError, Guard, HybridConfig, HybridController};
use crate::kinematics::Kinematics;
use crate::ports::{ArmState, JOINTS};
use crate::primitives::RelativeMotion;
use crate::safety::Rule;
use crate::wrench::Wrench;

/// The control tick's state: the hybrid controller and the pose the tare holds.
pub(super) struct ForceControl {
    controller: HybridController,
    hold_q: [f64; JOINTS],
}

/// A guard refusal, as the monitor books it ([`crate::safety::SafeArm::note_refusal`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub(super) struct Refusal {
    pub rule: Rule,
    pub value: f64,
    pub bound: f64,
}

/// What one control tick proposes to the safety monitor.
#[derive(Clone, Debug, PartialEq)]
pub(super) struct ControlTick {
    /// The joint target, or none: the monitor alone decides (it retracts, or holds the stop).
    pub target_q: Option<[f64; JOINTS]>,
    /// A guard of the controller refused a motion on this tick (reported once per entry).
    pub refusal: Option<Refusal>,
    /// The controller failed ([`Rule::ControlFailure`]: no joint solution for its reference).
    pub fault: Option<Rule>,
}

impl ForceControl {
    /// Starts the controller at the trial's first measured state, which the tare holds.
    pub(super) fn new(config: &HybridConfig, first: &ArmState) -> Result<Self, ControlError> {
        Ok(ForceControl {
            controller: HybridController::new(config.clone(), first)?,
            hold_q: first.joint_positions_rad,
        })
    }

    /// The control period, seconds: the loop's tick.
    pub(super) fn period_s(&self) -> f64 {
        self.controller.period_s()
    }

    /// Lowest dexterity the targets reached, for the log at the end.
    pub(super) fn min_dexterity_m(&self) -> f64 {
        self.controller.min_dexterity_m()
    }

    /// Queues a policy motion (probe frame).
    pub(super) fn follow(&mut self, motion: &RelativeMotion) {
        self.controller.command_motion(motion);
    }

    /// Drops the queued motion: the policy stopped, and a stop means "here".
    pub(super) fn clear_motion(&mut self) {
        self.controller.clear_motion();
    }

    /// One control tick. While `taring` the target is the first pose (the controller does not
    /// run: the offset is not known yet, so a force error would be a wrong one). Afterwards the
    /// controller runs on the tared `contact` while the loop `drives` the arm (the monitor is
    /// armed, the trial goes on and the arm state was read), and proposes nothing otherwise.
    pub(super) fn tick(
        &mut self,
        kinematics: &dyn Kinematics,
        taring: bool,
        drives: bool,
        contact: &Wrench,
    ) -> ControlTick {
        let mut tick = ControlTick {
            target_q: None,
            refusal: None,
            fault: None,
        };
        if taring {
            tick.target_q = Some(self.hold_q);
        } else if drives {
            let period_s = self.controller.period_s();
            match self.controller.update(kinematics, contact, period_s) {
                Ok(q) => {
                    tick.refusal = self.controller.take_guard_refusal().map(|r| Refusal {
                        rule: match r.guard {
                            Guard::JointLimit => Rule::NearJointLimit,
                            Guard::Dexterity => Rule::NearSingularity,
                        },
                        value: r.value,
                        bound: r.bound,
                    });
                    tick.target_q = Some(q);
                }
                Err(_) => tick.fault = Some(Rule::ControlFailure),
            }
        }
        tick
    }
}

#[cfg(test)]
mod tests {
    use nalgebra::Vector3;

    use super::*;
    use crate::hybrid::ControlPreset;
    use crate::testing::{down_pose_q, state_at, CartesianKinematics, FencedKinematics};

    fn q0() -> [f64; JOINTS] {
        down_pose_q(0.4, 0.0, 0.15)
    }

    /// `q` puts the probe where `expected` does, to rounding (a rotation of pi has two spellings).
    fn assert_at(q: Option<[f64; JOINTS]>, expected: [f64; JOINTS]) {
        let q = q.expect("a target");
        let (a, b) = (
            CartesianKinematics.probe_pose(&q),
            CartesianKinematics.probe_pose(&expected),
        );
        let moved_m = (a.translation.vector - b.translation.vector).norm();
        let turned_rad = (a.rotation.inverse() * b.rotation).angle();
        assert!(
            moved_m < 1e-12 && turned_rad < 1e-12,
            "{q:?} is not at {expected:?}"
        );
    }

    fn control(preset: ControlPreset) -> ForceControl {
        ForceControl::new(&HybridConfig::with_preset(preset), &state_at(q0(), 0.0))
            .expect("a valid controller")
    }

    /// 10 N pressing on the probe (probe frame: the tissue pushes back along -z).
    fn pressed() -> Wrench {
        Wrench::new(Vector3::new(0.0, 0.0, 10.0), Vector3::zeros())
    }

    #[test]
    fn the_tare_holds_the_first_pose_whatever_the_force() {
        let mut c = control(ControlPreset::Paper);
        for drives in [true, false] {
            let t = c.tick(&CartesianKinematics, true, drives, &pressed());
            assert_eq!(t.target_q, Some(q0()));
            assert_eq!((t.refusal, t.fault), (None, None));
        }
        // The controller did not run: its first tick starts from rest.
        let first = c.tick(&CartesianKinematics, false, true, &Wrench::ZERO);
        let fresh =
            control(ControlPreset::Paper).tick(&CartesianKinematics, false, true, &Wrench::ZERO);
        assert_eq!(first, fresh);
    }

    #[test]
    fn after_the_tare_force_control_presses_toward_the_setpoint() {
        let mut c = control(ControlPreset::Paper);
        let mut z_m = q0()[2];
        for _ in 0..50 {
            let t = c.tick(&CartesianKinematics, false, true, &Wrench::ZERO);
            let q = t.target_q.expect("a target");
            // In free air (0 N of 4 N) the probe goes down along its beam, and only there.
            assert!(q[2] < z_m, "{} !< {z_m}", q[2]);
            let mut along_beam = q0();
            along_beam[2] = q[2];
            assert_at(Some(q), along_beam);
            z_m = q[2];
        }
        // Without force control, nothing moves unless a motion is asked for.
        let mut c = control(ControlPreset::PositionOnly);
        let t = c.tick(&CartesianKinematics, false, true, &Wrench::ZERO);
        assert_at(t.target_q, q0());
    }

    #[test]
    fn a_followed_motion_moves_the_target_and_a_cleared_one_does_not() {
        let mut c = control(ControlPreset::PositionOnly);
        c.follow(&RelativeMotion([0.001, 0.0, 0.0, 0.0, 0.0, 0.0]));
        let q = c
            .tick(&CartesianKinematics, false, true, &Wrench::ZERO)
            .target_q;
        let x_m = q.expect("a target")[0];
        assert!(x_m > q0()[0], "{x_m}");
        c.clear_motion();
        // What was already travelled stays; nothing more is added.
        for _ in 0..10 {
            let q = c
                .tick(&CartesianKinematics, false, true, &Wrench::ZERO)
                .target_q;
            assert_eq!(q.expect("a target")[0], x_m);
        }
    }

    #[test]
    fn a_tick_the_loop_does_not_drive_proposes_nothing() {
        let mut c = control(ControlPreset::Paper);
        let t = c.tick(&CartesianKinematics, false, false, &Wrench::ZERO);
        assert_eq!(
            t,
            ControlTick {
                target_q: None,
                refusal: None,
                fault: None
            }
        );
    }

    #[test]
    fn no_joint_solution_is_a_control_failure() {
        // z may not go below where it starts: force control in free air asks for exactly that.
        let fence = FencedKinematics {
            joint: 2,
            range: (q0()[2] - 1e-7, 4.0),
        };
        let mut c = control(ControlPreset::Paper);
        let t = c.tick(&fence, false, true, &Wrench::ZERO);
        assert_eq!(t.target_q, None);
        assert_eq!(t.fault, Some(Rule::ControlFailure));
    }

    #[test]
    fn a_guard_refusal_is_reported_once_as_the_monitors_rule() {
        // x 0.1 rad (m) from its upper limit, inside the 8 deg guard margin: moving on is refused.
        let fence = FencedKinematics {
            joint: 0,
            range: (-4.0, q0()[0] + 0.1),
        };
        let mut c = control(ControlPreset::PositionOnly);
        c.follow(&RelativeMotion([0.001, 0.0, 0.0, 0.0, 0.0, 0.0]));
        let t = c.tick(&fence, false, true, &Wrench::ZERO);
        let r = t.refusal.expect("a refusal");
        assert_eq!(r.rule, Rule::NearJointLimit);
        assert_eq!(r.bound, HybridConfig::default().guard_joint_margin_rad);
        assert!(r.value < 0.1 && r.value > 0.099, "{r:?}");
        // The refused motion is dropped; the arm keeps its place and the event is not repeated.
        assert_at(t.target_q, q0());
        c.follow(&RelativeMotion([0.001, 0.0, 0.0, 0.0, 0.0, 0.0]));
        let t = c.tick(&fence, false, true, &Wrench::ZERO);
        assert_eq!(t.refusal, None);
        assert_at(t.target_q, q0());
    }
}
