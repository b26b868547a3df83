//! Behaviour-cloning labels from Python: the loop's own labelling of a recorded motion (the
//! scenario's action calibration), so a policy trained in PyTorch learns the actions the
//! loop will execute.

use std::path::{Path, PathBuf};

use controllers::primitives::ActionCalibration;
use controllers::{Decision, RelativeMotion};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use scenarios::scenario::Scenario;

use crate::action::index_of;
use crate::convert::pose_of;

/// The scenario's action calibration, or an error naming the file.
fn calibration(scenario: &Path) -> PyResult<ActionCalibration> {
    Scenario::load(scenario)
        .and_then(|s| s.load_calibration())
        .map_err(|e| PyValueError::new_err(format!("{e:#}")))
}

/// For poses `[x, y, z, qx, qy, qz, qw]` of consecutive frames (any one frame of reference):
/// the measured motion from each to the next in the probe frame (`x, y, z` m, `rx, ry, rz` rad:
/// the policy's motion input) and its action index (dominant axis and bin under `scenario`'s
/// calibration; never stop). `len(poses) - 1` of each.
#[pyfunction]
pub fn label_motions(
    scenario: PathBuf,
    poses: Vec<[f64; 7]>,
) -> PyResult<(Vec<usize>, Vec<[f64; 6]>)> {
    let calibration = calibration(&scenario)?;
    let poses: Vec<_> = poses.into_iter().map(pose_of).collect();
    let motions: Vec<RelativeMotion> = poses
        .windows(2)
        .map(|w| RelativeMotion::between(&w[0], &w[1]))
        .collect();
    let actions = motions
        .iter()
        .map(|m| {
            let (axis, bin) = calibration.label(m);
            index_of(&Decision {
                axis,
                bin,
                stop: false,
            })
        })
        .collect();
    Ok((actions, motions.iter().map(|m| m.0).collect()))
}
