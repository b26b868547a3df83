//! Greedy descent of a goal distance over the policy's own action primitives: the labeller a
//! learner can follow.
//!
//! Given the distance to the active goal as a function of the probe pose (ground truth in the
//! twin, where this runs), the labeller scores every moving `(axis, bin)` candidate by how much
//! one decision of it would reduce the distance and answers with the best one, under two rules
//! that keep its answers to what an image can show and the goal needs:
//!
//! - **translations before rotations**: a translation is taken whenever one helps; rotations
//!   only when no translation does, and only while the rotational part of the distance is above
//!   `rotation_term_above` (a tilt well inside its 12 deg tolerance is not worth correcting, and
//!   few-degree tilts barely show in a frame);
//! - **z is never proposed**: the normal axis belongs to the force controller.
//!
//! It stops where the goal is reached with the distance well inside (`stop_below`), so a stop is
//! never on the tolerance boundary. Every candidate's score is kept, so soft labels (which other
//! answers are about as good) come with the hard one.
//!
//! Nothing here knows a phantom: the caller passes the distance as a closure.

use nalgebra::Isometry3;
use serde::{Deserialize, Serialize};

use crate::ports::Decision;
use crate::primitives::{ActionCalibration, Axis, Bin};

/// The axes the labeller proposes (z is force-controlled).
pub const MOVING_AXES: [Axis; 5] = [Axis::X, Axis::Y, Axis::Rx, Axis::Ry, Axis::Rz];
/// The bins that move.
pub const MOVING_BINS: [Bin; 4] = [Bin::LargeNeg, Bin::SmallNeg, Bin::SmallPos, Bin::LargePos];

/// How the labeller decides.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DescentConfig {
    /// Stop once the goal is reached and the distance is below this (1.0 = the tolerance).
    pub stop_below: f64,
    /// A candidate must reduce the distance by at least this to count as an improvement.
    pub min_gain: f64,
    /// Rotations are proposed only while the rotational part of the distance is above this.
    pub rotation_term_above: f64,
    /// Translations come first only while the translational part is above this.
    pub translation_term_above: f64,
    /// Among rotations, one about the beam (rz) is taken when its gain is at least this share of
    /// the best rotation's: turning about the beam keeps the face flat on the skin, while
    /// rocking (rx, ry) lifts an edge, changes the approach and swings the wrist. Where both
    /// reduce a term alike (the transverse-to-longitudinal turn), a sonographer turns.
    pub beam_rotation_preference: f64,
}

impl Default for DescentConfig {
    fn default() -> Self {
        DescentConfig {
            stop_below: 0.6,
            min_gain: 0.005,
            rotation_term_above: 0.3,
            translation_term_above: 0.3,
            beam_rotation_preference: 0.5,
        }
    }
}

impl DescentConfig {
    pub fn validate(&self) -> Result<(), String> {
        if !(self.stop_below > 0.0 && self.stop_below <= 1.0) {
            return Err(format!(
                "descent.stop_below = {}: expected 0 < stop_below <= 1 (1 = the goal's tolerance)",
                self.stop_below
            ));
        }
        if !(self.min_gain.is_finite() && self.min_gain >= 0.0) {
            return Err(format!(
                "descent.min_gain = {}: expected a finite value >= 0",
                self.min_gain
            ));
        }
        if !(self.translation_term_above.is_finite() && self.translation_term_above >= 0.0) {
            return Err(format!(
                "descent.translation_term_above = {}: expected a finite value >= 0",
                self.translation_term_above
            ));
        }
        if !(0.0..=1.0).contains(&self.beam_rotation_preference) {
            return Err(format!(
                "descent.beam_rotation_preference = {}: expected a share in [0, 1]",
                self.beam_rotation_preference
            ));
        }
        if !(self.rotation_term_above.is_finite() && self.rotation_term_above >= 0.0) {
            return Err(format!(
                "descent.rotation_term_above = {}: expected a finite value >= 0",
                self.rotation_term_above
            ));
        }
        Ok(())
    }
}

/// The goal's distance at a pose, split so the rotation rule can see its own part.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Distance {
    /// Root-sum-square of every term the labeller descends (1.0 = on the tolerance).
    pub total: f64,
    /// Root-sum-square of the rotational terms alone (tilt, rotation, approach).
    pub rotational: f64,
    /// Root-sum-square of the translational terms alone (lateral, height, out of plane).
    pub translational: f64,
}

/// Every candidate's distance after one decision, and the distance now.
#[derive(Clone, Debug, PartialEq)]
pub struct CandidateScores {
    pub now: Distance,
    /// `after[axis][bin]`: the distance after one decision of `(axis, bin)`; `NaN` where the
    /// candidate is not scored (z, the `none` bin).
    pub after: [[f64; 5]; 6],
}

impl CandidateScores {
    /// How much `(axis, bin)` reduces the distance (`NaN` if not scored).
    pub fn gain(&self, axis: Axis, bin: Bin) -> f64 {
        self.now.total - self.after[axis.index()][bin.index()]
    }

    /// The best candidate among `axes` by gain, and its gain.
    fn best_among(&self, axes: &[Axis]) -> Option<(Axis, Bin, f64)> {
        let mut best: Option<(Axis, Bin, f64)> = None;
        for &axis in axes {
            for bin in MOVING_BINS {
                let g = self.gain(axis, bin);
                if g.is_finite() && best.is_none_or(|(_, _, b)| g > b) {
                    best = Some((axis, bin, g));
                }
            }
        }
        best
    }

    /// The best gain any candidate offers.
    pub fn best_gain(&self) -> f64 {
        self.best_among(&MOVING_AXES)
            .map_or(f64::NEG_INFINITY, |(_, _, g)| g)
    }
}

/// Scores every moving candidate from `pose` (the probe pose, any frame the closure agrees
/// with): the distance after applying `calibration.motion(axis, bin)` in the probe frame.
pub fn score(
    pose: &Isometry3<f64>,
    calibration: &ActionCalibration,
    mut distance: impl FnMut(&Isometry3<f64>) -> Distance,
) -> CandidateScores {
    let now = distance(pose);
    let mut after = [[f64::NAN; 5]; 6];
    for axis in MOVING_AXES {
        for bin in MOVING_BINS {
            let moved = calibration.motion(axis, bin).apply_to(pose);
            after[axis.index()][bin.index()] = distance(&moved).total;
        }
    }
    CandidateScores { now, after }
}

/// What the labeller answers.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Answer {
    pub decision: Decision,
    /// The chosen candidate's gain (0 for a hold or a stop).
    pub gain: f64,
}

const TRANSLATIONS: [Axis; 2] = [Axis::X, Axis::Y];
const ROTATIONS: [Axis; 3] = [Axis::Rx, Axis::Ry, Axis::Rz];

/// The labeller's answer for `scores`, with `reached` the goal's full verdict (tolerance and
/// hard conditions) at the present pose.
pub fn answer(scores: &CandidateScores, reached: bool, config: &DescentConfig) -> Answer {
    if reached && scores.now.total < config.stop_below {
        return Answer {
            decision: Decision {
                axis: Axis::X,
                bin: Bin::None,
                stop: true,
            },
            gain: 0.0,
        };
    }
    let pick = |(axis, bin, gain): (Axis, Bin, f64)| Answer {
        decision: Decision {
            axis,
            bin,
            stop: false,
        },
        gain,
    };
    if scores.now.translational > config.translation_term_above {
        if let Some(t) = scores.best_among(&TRANSLATIONS) {
            if t.2 >= config.min_gain {
                return pick(t);
            }
        }
    }
    // Rotations while their own part of the distance matters, or while no stop is possible
    // yet (otherwise a residual only a rotation can remove would hold the probe forever).
    let rotations =
        scores.now.rotational > config.rotation_term_above || scores.now.total >= config.stop_below;
    if rotations {
        if let Some(r) = scores.best_among(&ROTATIONS) {
            if r.2 >= config.min_gain {
                if let Some(z) = scores.best_among(&[Axis::Rz]) {
                    if z.2 >= config.min_gain && z.2 >= config.beam_rotation_preference * r.2 {
                        return pick(z);
                    }
                }
                return pick(r);
            }
        }
    }
    // Nothing helps by enough (a local minimum, or a hard condition the distance does not see):
    // the best allowed candidate if it helps at all, else hold.
    let allowed: &[Axis] = if rotations {
        &MOVING_AXES
    } else {
        &TRANSLATIONS
    };
    match scores.best_among(allowed) {
        Some(b) if b.2 > 0.0 => pick(b),
        _ => Answer {
            decision: Decision {
                axis: Axis::X,
                bin: Bin::None,
                stop: false,
            },
            gain: 0.0,
        },
    }
}

/// Soft labels: a distribution over `(axis, bin)` (row-major 6 x 5) that puts `1 - spread` on
/// the hard answer and shares `spread` among the other moving candidates whose gain is within
/// `tie_margin` of it (answers about as good), or keeps it all on the answer where none is.
/// A stop or hold answer gets its one-hot.
pub fn soft_labels(
    scores: &CandidateScores,
    answer: &Answer,
    spread: f64,
    tie_margin: f64,
) -> [f32; 30] {
    let mut q = [0f32; 30];
    let d = answer.decision;
    let hard = d.axis.index() * 5 + d.bin.index();
    if d.stop || d.bin == Bin::None {
        q[hard] = 1.0;
        return q;
    }
    let mut ties = Vec::new();
    for axis in MOVING_AXES {
        for bin in MOVING_BINS {
            let i = axis.index() * 5 + bin.index();
            let g = scores.gain(axis, bin);
            if i != hard && g.is_finite() && g > 0.0 && g >= answer.gain - tie_margin {
                ties.push(i);
            }
        }
    }
    if ties.is_empty() {
        q[hard] = 1.0;
        return q;
    }
    q[hard] = (1.0 - spread) as f32;
    let share = (spread / ties.len() as f64) as f32;
    for i in ties {
        q[i] = share;
    }
    q
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion, Vector3};

    fn cal() -> ActionCalibration {
        ActionCalibration {
            scales: [1e-3, 1e-3, 1e-3, 0.014, 0.014, 0.014],
            none_below: [0.15; 6],
            large_from: [0.65; 6],
            small_step: [3e-4, 3e-4, 3e-4, 0.0044, 0.0044, 0.0044],
            large_step: [1e-3, 1e-3, 1e-3, 0.014, 0.014, 0.014],
        }
    }

    /// A quadratic bowl: 3 mm lateral and height tolerances, 12 deg on each rotation.
    fn bowl(goal: Isometry3<f64>) -> impl FnMut(&Isometry3<f64>) -> Distance {
        move |p: &Isometry3<f64>| {
            let rel = goal.inverse() * p;
            let t = rel.translation.vector;
            let r = rel.rotation.scaled_axis();
            let tol_r = 12f64.to_radians();
            let rot =
                ((r.x / tol_r).powi(2) + (r.y / tol_r).powi(2) + (r.z / tol_r).powi(2)).sqrt();
            let trans = ((t.x / 3e-3).powi(2) + (t.y / 3e-3).powi(2)).sqrt();
            Distance {
                total: (trans * trans + rot * rot).sqrt(),
                rotational: rot,
                translational: trans,
            }
        }
    }

    fn pose(x: f64, y: f64, rz: f64) -> Isometry3<f64> {
        Isometry3::from_parts(
            Translation3::new(x, y, 0.0),
            UnitQuaternion::from_scaled_axis(Vector3::z() * rz),
        )
    }

    #[test]
    fn every_label_reduces_the_distance_where_any_candidate_does() {
        let c = cal();
        let cfg = DescentConfig::default();
        let goal = Isometry3::identity();
        let mut checked = 0;
        for i in 0..200 {
            let f = i as f64;
            let p = pose(
                0.01 * (f * 0.37).sin(),
                0.012 * (f * 0.71).cos(),
                0.6 * (f * 0.13).sin(),
            );
            let s = score(&p, &c, bowl(goal));
            let a = answer(&s, false, &cfg);
            if s.best_gain() > 0.0 {
                assert!(!a.decision.stop && a.decision.bin != Bin::None, "{i}");
                assert!(a.gain > 0.0, "{i}: the label must reduce the distance");
                checked += 1;
            }
            assert_ne!(a.decision.axis, Axis::Z);
        }
        assert!(checked > 150);
    }

    #[test]
    fn translations_come_first_and_small_rotations_are_left_alone() {
        let c = cal();
        let cfg = DescentConfig::default();
        // 6 mm lateral and 3 deg about z: the translation is taken first.
        let s = score(
            &pose(6e-3, 0.0, 3f64.to_radians()),
            &c,
            bowl(Isometry3::identity()),
        );
        let a = answer(&s, false, &cfg);
        assert_eq!((a.decision.axis, a.decision.bin), (Axis::X, Bin::LargeNeg));
        // Only 2 deg left about z (0.17 of its tolerance): not worth a rotation.
        let s = score(
            &pose(0.0, 0.0, 2f64.to_radians()),
            &c,
            bowl(Isometry3::identity()),
        );
        let a = answer(&s, false, &cfg);
        assert_eq!(a.decision.bin, Bin::None);
        // 30 deg about z: rotate.
        let s = score(
            &pose(0.0, 0.0, 30f64.to_radians()),
            &c,
            bowl(Isometry3::identity()),
        );
        let a = answer(&s, false, &cfg);
        assert_eq!((a.decision.axis, a.decision.bin), (Axis::Rz, Bin::LargeNeg));
    }

    #[test]
    fn turning_about_the_beam_wins_a_tie_with_rocking() {
        let c = cal();
        let cfg = DescentConfig::default();
        // A distance that rx and rz reduce alike (the longitudinal tilt at a transverse pose).
        let tilt = |p: &Isometry3<f64>| {
            let ey = p.rotation * Vector3::y();
            let d = ey.dot(&Vector3::y()).clamp(-1.0, 1.0).asin().abs() / 12f64.to_radians();
            Distance {
                total: d,
                rotational: d,
                translational: 0.0,
            }
        };
        let s = score(&Isometry3::identity(), &c, tilt);
        assert!(s.gain(Axis::Rx, Bin::LargePos) > 0.0 && s.gain(Axis::Rz, Bin::LargePos) > 0.0);
        let a = answer(&s, false, &cfg);
        assert_eq!(a.decision.axis, Axis::Rz);
        let rocking = DescentConfig {
            beam_rotation_preference: 1.01,
            ..cfg
        };
        assert!(rocking.validate().is_err());
    }

    #[test]
    fn near_the_goal_small_steps_win_and_the_stop_is_well_inside() {
        let c = cal();
        let cfg = DescentConfig::default();
        // 2.2 mm off (0.73): a large step lands at 1.2 mm, a small one at 1.9 mm.
        let s = score(&pose(0.0, 2.2e-3, 0.0), &c, bowl(Isometry3::identity()));
        assert!(s.now.total > cfg.stop_below);
        let a = answer(&s, true, &cfg);
        assert_eq!((a.decision.axis, a.decision.bin), (Axis::Y, Bin::LargeNeg));
        let s = score(&pose(0.0, 1.5e-3, 0.0), &c, bowl(Isometry3::identity()));
        let a = answer(&s, true, &cfg);
        assert!(a.decision.stop, "0.5 of the tolerance and reached: stop");
        let a = answer(&s, false, &cfg);
        assert!(
            !a.decision.stop,
            "not reached (a hard condition fails): no stop"
        );
    }

    #[test]
    fn descent_walks_to_the_goal_and_stops() {
        let c = cal();
        let cfg = DescentConfig::default();
        let mut p = pose(8e-3, -11e-3, 0.5);
        for step in 0..400 {
            let s = score(&p, &c, bowl(Isometry3::identity()));
            let a = answer(&s, s.now.total <= 1.0, &cfg);
            if a.decision.stop {
                assert!(s.now.total < cfg.stop_below);
                assert!(step > 10);
                return;
            }
            p = c.motion(a.decision.axis, a.decision.bin).apply_to(&p);
        }
        panic!("no stop in 400 decisions");
    }

    #[test]
    fn soft_labels_share_among_ties_and_sum_to_one() {
        let c = cal();
        let s = score(&pose(5e-3, 5e-3, 0.0), &c, bowl(Isometry3::identity()));
        let a = answer(&s, false, &DescentConfig::default());
        let q = soft_labels(&s, &a, 0.2, 0.05);
        let sum: f32 = q.iter().sum();
        assert!((sum - 1.0).abs() < 1e-5);
        let hard = a.decision.axis.index() * 5 + a.decision.bin.index();
        assert!((q[hard] - 0.8).abs() < 1e-6, "x and y are tied: {q:?}");
        assert!(q.iter().filter(|v| **v > 0.0).count() >= 2);
    }

    #[test]
    fn config_is_validated() {
        let bad = DescentConfig {
            stop_below: 1.5,
            ..DescentConfig::default()
        };
        assert!(bad.validate().unwrap_err().contains("stop_below"));
    }
}
