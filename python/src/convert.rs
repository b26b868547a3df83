//! Rust values as Python objects: JSON values (records, results, safety events) as dicts and
//! lists, and a decision point as the raw dict the Python package turns into a Gymnasium
//! observation and info.

use nalgebra::Isometry3;
use pyo3::prelude::*;
use pyo3::types::{PyBytes, PyDict};

use crate::episode::TrialInfo;
use crate::feed::Point;

/// `value` as the object `json.load` gives for the file `sonotwin run --out` writes of it
/// (through the same text, so an `f32` reads back as its shortest decimal, as from the file).
pub fn to_py<'py, T: serde::Serialize>(py: Python<'py>, value: &T) -> PyResult<Bound<'py, PyAny>> {
    let text = serde_json::to_string(value)
        .map_err(|e| pyo3::exceptions::PyRuntimeError::new_err(e.to_string()))?;
    py.import("json")?.call_method1("loads", (text,))
}

/// `[x, y, z, qi, qj, qk, qw]` (m; unit quaternion, scalar last), exactly the pose's numbers.
pub fn pose_list(pose: &Isometry3<f64>) -> [f64; 7] {
    let t = pose.translation.vector;
    let q = pose.rotation.quaternion().coords;
    [t.x, t.y, t.z, q.x, q.y, q.z, q.w]
}

/// The pose of a [`pose_list`].
pub fn pose_of(v: [f64; 7]) -> Isometry3<f64> {
    let q = nalgebra::Quaternion::new(v[6], v[3], v[4], v[5]);
    Isometry3::from_parts(
        nalgebra::Translation3::new(v[0], v[1], v[2]),
        nalgebra::UnitQuaternion::new_unchecked(q),
    )
}

/// The raw decision point: `image` (bytes, row-major `height` x `width`; empty where no frame
/// was captured), `motion`, `force_n`, `goal`, `goal_count`, and the info fields.
pub fn point_dict<'py>(
    py: Python<'py>,
    point: &Point,
    trial: &TrialInfo,
) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    match &point.frame {
        Some(f) => {
            d.set_item("image", PyBytes::new(py, &f.pixels))?;
            d.set_item("height", f.height)?;
            d.set_item("width", f.width)?;
        }
        None => {
            d.set_item("image", PyBytes::new(py, &[]))?;
            d.set_item("height", 0)?;
            d.set_item("width", 0)?;
        }
    }
    d.set_item("motion", point.motion.to_vec())?;
    d.set_item("force_n", point.normal_force_n)?;
    d.set_item("goal", point.goal_index)?;
    d.set_item("goal_count", point.goal_count)?;
    d.set_item("time_s", point.time_s)?;
    d.set_item("step", point.step)?;
    d.set_item("trial", trial.index)?;
    d.set_item("campaign_seed", trial.campaign_seed)?;
    d.set_item("trial_seed", trial.trial_seed)?;
    d.set_item("policy_seed", trial.policy_seed)?;
    d.set_item("subject", &trial.subject)?;
    if let Some(t) = &point.truth {
        d.set_item("goal_distance", t.goal_distance)?;
        d.set_item("goal_reached", t.goal_reached)?;
        d.set_item("true_tcp_pose", pose_list(&t.true_tcp_pose).to_vec())?;
        d.set_item("goal_tcp_pose", pose_list(&t.goal_tcp_pose).to_vec())?;
    }
    d.set_item("safety_events", to_py(py, &point.safety_events)?)?;
    Ok(d)
}
