//! The scripted expert as a Python policy: the same Rust policy, seeded per trial, fed from a
//! Gymnasium info dict (it reads the twin's ground truth). `evaluate` with it must give the
//! records `sonotwin run` gives with `[policy] kind = "expert"`, which is what makes the
//! Python path checkable against the Rust one.

use std::path::PathBuf;
use std::sync::Mutex;

use controllers::primitives::ActionCalibration;
use controllers::{GroundTruth, Observation, Policy};
use pyo3::exceptions::{PyRuntimeError, PyValueError};
use pyo3::prelude::*;
use scenarios::policies::{ExpertConfig, ScriptedExpert as RustExpert};
use scenarios::scenario::{PolicySpec, Scenario};

use crate::action::index_of;
use crate::convert::pose_of;

#[pyclass(module = "sonotwin._native", name = "ScriptedExpert")]
pub struct Expert {
    config: ExpertConfig,
    calibration: ActionCalibration,
    policy: Mutex<RustExpert>,
}

#[pymethods]
impl Expert {
    /// The expert of `scenario`'s `[policy]` where it is the expert, else the default expert,
    /// with the scenario's action calibration.
    #[new]
    fn new(scenario: PathBuf) -> PyResult<Expert> {
        let scenario =
            Scenario::load(&scenario).map_err(|e| PyValueError::new_err(format!("{e:#}")))?;
        let config = match &scenario.policy {
            PolicySpec::Expert(c) => c.clone(),
            _ => ExpertConfig::default(),
        };
        let calibration = scenario
            .load_calibration()
            .map_err(|e| PyValueError::new_err(format!("{e:#}")))?;
        let policy = RustExpert::new(config.clone(), calibration.clone(), 0);
        Ok(Expert {
            config,
            calibration,
            policy: Mutex::new(policy),
        })
    }

    /// Starts a trial with the policy seed the trial gives (`info["policy_seed"]`).
    fn reset(&mut self, seed: u64) {
        let fresh = RustExpert::new(self.config.clone(), self.calibration.clone(), seed);
        if let Ok(p) = self.policy.get_mut() {
            *p = fresh;
        }
    }

    /// The action for the ground truth of one decision.
    #[pyo3(signature = (goal_index, goal_count, goal_distance, goal_reached, true_tcp_pose, goal_tcp_pose))]
    fn decide(
        &mut self,
        goal_index: usize,
        goal_count: usize,
        goal_distance: f64,
        goal_reached: bool,
        true_tcp_pose: [f64; 7],
        goal_tcp_pose: [f64; 7],
    ) -> PyResult<usize> {
        let obs = Observation {
            time_s: 0.0,
            images: &[],
            actions: &[],
            goal_index,
            goal_count,
            privileged: Some(GroundTruth {
                goal_distance,
                goal_reached,
                true_tcp_pose: pose_of(true_tcp_pose),
                goal_tcp_pose: pose_of(goal_tcp_pose),
            }),
        };
        let policy = self
            .policy
            .get_mut()
            .map_err(|_| PyRuntimeError::new_err("the expert panicked earlier"))?;
        let d = policy
            .decide(&obs)
            .map_err(|e| PyRuntimeError::new_err(e.to_string()))?;
        Ok(index_of(&d))
    }
}
