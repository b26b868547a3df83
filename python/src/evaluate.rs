//! `sonotwin._native.evaluate`: a scenario's campaign with a Python policy in the loop, giving
//! the same results `sonotwin run` writes. The Python side passes a driver with `reset(info)`
//! (once per trial, with its seeds) and `decide(raw) -> action` (see `convert::point_dict`).

use std::path::PathBuf;
use std::sync::{Arc, Mutex};

use controllers::{Decision, Observation, Policy, PortError};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::PyDict;
use scenarios::campaign::{run_campaign_with_policy, CampaignOptions, OutsidePolicy};
use scenarios::trial::TrialWorld;

use crate::action::decision_of;
use crate::convert::{point_dict, to_py};
use crate::env::load_scenario;
use crate::episode::TrialInfo;
use crate::feed::{Feed, FeedObserver, Point, SharedFeed};

/// The first Python error of a campaign: it ends the trial it happened in, no trial starts
/// after it, and `evaluate` raises it.
type ErrorSlot = Arc<Mutex<Option<PyErr>>>;

fn keep(slot: &ErrorSlot, e: PyErr) -> PortError {
    let detail = e.to_string();
    if let Ok(mut s) = slot.lock() {
        s.get_or_insert(e);
    }
    PortError::Other {
        port: "policy",
        detail: format!("the Python policy raised {detail}"),
    }
}

/// The loop's policy port, calling the Python driver at every decision.
struct CallbackPolicy {
    driver: Py<PyAny>,
    trial: TrialInfo,
    feed: SharedFeed,
    wants_images: bool,
    errors: ErrorSlot,
    steps: u64,
}

impl Policy for CallbackPolicy {
    fn decide(&mut self, obs: &Observation<'_>) -> Result<Decision, PortError> {
        let point = Point::new(self.steps, obs, &self.feed);
        self.steps += 1;
        let action = Python::attach(|py| -> PyResult<i64> {
            let raw = point_dict(py, &point, &self.trial)?;
            let a = self
                .driver
                .call_method1(py, "decide", (raw,))?
                .extract(py)?;
            // Ctrl-C reaches Python code only through this (the loop runs in Rust).
            py.check_signals()?;
            Ok(a)
        })
        .map_err(|e| keep(&self.errors, e))?;
        decision_of(action).map_err(|msg| keep(&self.errors, PyValueError::new_err(msg)))
    }
    fn wants_ground_truth(&self) -> bool {
        true
    }
    fn wants_images(&self) -> bool {
        self.wants_images
    }
}

/// Runs `scenario`'s campaign with `driver` as the policy: `(results, tables)`, the results as
/// the dict `sonotwin run --out` writes, the tables as it prints them.
#[pyfunction]
#[pyo3(signature = (scenario, driver, trials=None, seed=None, subjects=None, wants_images=true))]
pub fn evaluate(
    py: Python<'_>,
    scenario: PathBuf,
    driver: Py<PyAny>,
    trials: Option<u32>,
    seed: Option<u64>,
    subjects: Option<Vec<String>>,
    wants_images: bool,
) -> PyResult<(Py<PyAny>, String)> {
    let scenario = load_scenario(&scenario, subjects)?;
    let opts = CampaignOptions {
        trials: trials.unwrap_or(scenario.trials),
        seed: seed.unwrap_or(scenario.seed),
        progress: false,
        // One policy object across trials: they run one after another, on this thread.
        threads: 1,
        shard: None,
    };
    let errors = ErrorSlot::default();
    let make_policy = |world: &TrialWorld, policy_seed: u64| -> anyhow::Result<OutsidePolicy> {
        if errors.lock().map(|e| e.is_some()).unwrap_or(true) {
            anyhow::bail!("stopped: the Python policy raised in an earlier trial");
        }
        let trial = TrialInfo {
            index: world.index,
            campaign_seed: opts.seed,
            trial_seed: world.seed,
            policy_seed,
            subject: world.subject.clone(),
        };
        Python::attach(|py| -> PyResult<()> {
            let info = PyDict::new(py);
            info.set_item("trial", trial.index)?;
            info.set_item("campaign_seed", trial.campaign_seed)?;
            info.set_item("trial_seed", trial.trial_seed)?;
            info.set_item("policy_seed", trial.policy_seed)?;
            info.set_item("subject", &trial.subject)?;
            driver.call_method1(py, "reset", (info,))?;
            Ok(())
        })
        .map_err(|e| anyhow::anyhow!(keep(&errors, e)))?;
        let feed = SharedFeed::new(Feed::default().into());
        let policy = CallbackPolicy {
            driver: Python::attach(|py| driver.clone_ref(py)),
            trial,
            feed: feed.clone(),
            wants_images,
            errors: errors.clone(),
            steps: 0,
        };
        Ok((Box::new(policy), Box::new(FeedObserver(feed))))
    };
    let results = py.detach(|| run_campaign_with_policy(&scenario, &opts, &make_policy));
    if let Some(e) = errors.lock().ok().and_then(|mut e| e.take()) {
        return Err(e);
    }
    let results = results.map_err(|e| PyValueError::new_err(format!("{e:#}")))?;
    let mut tables = format!(
        "{}\n{}",
        scenarios::report::success_table(&results),
        scenarios::report::safety_table(&results)
    );
    if let Some(report) = &results.safety_report {
        tables.push('\n');
        tables.push_str(&scenarios::safety_report::table(report));
    }
    Ok((to_py(py, &results)?.unbind(), tables))
}
