//! Supervised labels (paper section II-C): the dominant axis by normalised magnitude, its bin
//! under the shared action calibration (`scenarios/calibration/neck.toml`, the same artefact the
//! controllers use), the goal scheduled along the demonstration, and stop labels at the
//! goal-arrival offsets: y_stop(t, h) = 1[t + h in {o_1, .., o_K}].

use controllers::primitives::{ActionCalibration, RelativeMotion};

use super::{PolicyError, AXES};

/// The label of one policy step of a demonstration.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct StepLabel {
    /// Dominant axis index (0..6, x y z rx ry rz).
    pub axis: usize,
    /// Bin index (0..5, large- small- none small+ large+) of the dominant axis.
    pub bin: usize,
    /// Whether a goal arrival falls on this step.
    pub stop: bool,
    /// The goal active at this step (index within the trajectory's task, 0-based).
    pub goal: usize,
}

/// (axis, bin) of a motion as indices.
pub fn motion_label(cal: &ActionCalibration, m: &RelativeMotion) -> (usize, usize) {
    let (axis, bin) = cal.label(m);
    (axis.index(), bin.index())
}

/// The motion normalised by the calibration scales (a_d / s_d), as the network sees it.
pub fn normalised(cal: &ActionCalibration, m: &RelativeMotion) -> [f32; AXES] {
    let n = cal.normalise(m);
    let mut out = [0f32; AXES];
    for (o, v) in out.iter_mut().zip(n) {
        *o = v as f32;
    }
    out
}

/// Checks goal arrivals `(goal, frame)`: frames strictly increasing inside `0..n_frames`, goals
/// below `goal_count`. A goal may appear again (a scan that repeats its protocol).
pub fn check_arrivals(
    arrivals: &[(usize, usize)],
    n_frames: usize,
    goal_count: usize,
) -> Result<(), PolicyError> {
    for (i, &(goal, frame)) in arrivals.iter().enumerate() {
        if goal >= goal_count {
            return Err(PolicyError::Data(format!(
                "goal arrival {i} is for goal {goal}: expected < {goal_count} (the task's goals)"
            )));
        }
        if frame >= n_frames {
            return Err(PolicyError::Data(format!(
                "goal {goal} arrives at frame {frame}: expected < {n_frames} frames"
            )));
        }
        if i > 0 && frame <= arrivals[i - 1].1 {
            return Err(PolicyError::Data(format!(
                "goal {goal} arrives at frame {frame}, not after the previous arrival (frame {})",
                arrivals[i - 1].1
            )));
        }
    }
    Ok(())
}

/// The goal active at each frame along a demonstration: the goal of the first arrival at or
/// after the frame (so a goal is active up to and including its arrival frame); `None` after the
/// last arrival (the task is done).
pub fn goal_schedule(arrivals: &[(usize, usize)], n_frames: usize) -> Vec<Option<usize>> {
    let mut out = vec![None; n_frames];
    let mut start = 0;
    for &(goal, frame) in arrivals {
        for slot in out.iter_mut().take((frame + 1).min(n_frames)).skip(start) {
            *slot = Some(goal);
        }
        start = frame + 1;
    }
    out
}

/// The motion from frame `f` to `f + stride`, composing the per-frame motions `motions[i] =
/// a(i -> i+1)`.
pub fn composed_motion(motions: &[RelativeMotion], f: usize, stride: usize) -> RelativeMotion {
    if stride == 1 {
        return motions[f];
    }
    let start = RelativeMotion::ZERO.to_isometry();
    let mut pose = start;
    for m in &motions[f..f + stride] {
        pose = m.apply_to(&pose);
    }
    RelativeMotion::between(&start, &pose)
}

/// Labels of every policy step starting at frame `f` (the step from `f` to `f + stride`), `None`
/// where the step runs past the end or the task is done. A step is a stop when a goal arrival falls
/// in `[f, f + stride)`.
pub fn frame_labels(
    cal: &ActionCalibration,
    motions: &[RelativeMotion],
    arrivals: &[(usize, usize)],
    n_frames: usize,
    stride: usize,
) -> Vec<Option<StepLabel>> {
    let schedule = goal_schedule(arrivals, n_frames);
    (0..n_frames)
        .map(|f| {
            let goal = schedule[f]?;
            let stop = arrivals.iter().any(|&(_, o)| o >= f && o < f + stride);
            let (axis, bin) = if f + stride < n_frames {
                motion_label(cal, &composed_motion(motions, f, stride))
            } else if stop {
                // The last frame of a recording can still be an arrival; its motion is masked.
                (0, 2)
            } else {
                return None;
            };
            Some(StepLabel {
                axis,
                bin,
                stop,
                goal,
            })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::policy::testutil::test_calibration;

    #[test]
    fn schedule_and_stops_follow_arrivals() {
        let arrivals = [(0, 3), (1, 6)];
        let s = goal_schedule(&arrivals, 9);
        assert_eq!(
            s,
            vec![
                Some(0),
                Some(0),
                Some(0),
                Some(0),
                Some(1),
                Some(1),
                Some(1),
                None,
                None
            ]
        );
        let cal = test_calibration();
        let mut motions = vec![RelativeMotion::ZERO; 8];
        motions[1].0[5] = 0.012; // large +rz on step 1
        motions[4].0[0] = -5e-4; // small -x on step 4
        let l = frame_labels(&cal, &motions, &arrivals, 9, 1);
        assert_eq!(l[1].unwrap().axis, 5);
        assert_eq!(l[1].unwrap().bin, 4);
        assert_eq!((l[4].unwrap().axis, l[4].unwrap().bin), (0, 1));
        assert!(l[3].unwrap().stop && l[6].unwrap().stop);
        assert!(!l[2].unwrap().stop && !l[4].unwrap().stop);
        assert_eq!(l[4].unwrap().goal, 1);
        assert!(l[7].is_none());
    }

    #[test]
    fn stride_composes_motions() {
        let cal = test_calibration();
        let motions = vec![RelativeMotion([3e-4, 0.0, 0.0, 0.0, 0.0, 0.0]); 6];
        let m = composed_motion(&motions, 1, 3);
        assert!((m.0[0] - 9e-4).abs() < 1e-12);
        let l = frame_labels(&cal, &motions, &[(0, 5)], 7, 3);
        assert_eq!((l[0].unwrap().axis, l[0].unwrap().bin), (0, 4));
        assert!(l[3].unwrap().stop && !l[2].unwrap().stop);
    }

    #[test]
    fn bad_arrivals_are_named() {
        let e = check_arrivals(&[(0, 5), (1, 3)], 10, 2)
            .unwrap_err()
            .to_string();
        assert!(e.contains("goal 1 arrives at frame 3"), "{e}");
        let e = check_arrivals(&[(2, 5)], 10, 2).unwrap_err().to_string();
        assert!(e.contains("expected < 2"), "{e}");
        assert!(check_arrivals(&[(0, 12)], 10, 2).is_err());
        // A repeated protocol is fine.
        check_arrivals(&[(0, 2), (1, 4), (0, 6), (1, 8)], 10, 2).unwrap();
        assert_eq!(goal_schedule(&[(0, 1), (1, 2), (0, 4)], 5)[3], Some(0));
    }
}
