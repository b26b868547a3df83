//! `sonotwin._native.Env`: the twin as a stepped environment. Trial `i` of campaign seed `s`
//! here is trial `i` of `sonotwin run --seed s` on the same scenario, decision for decision.

use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

use controllers::episode::EndReason;
use pyo3::exceptions::{PyRuntimeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::PyDict;
use scenarios::scenario::{Scenario, SubjectSelection};
use scenarios::trial::CampaignContext;

use crate::action::decision_of;
use crate::convert::{point_dict, to_py};
use crate::episode::{Episode, Event, Finished, TrialInfo};
use crate::feed::Point;

/// Reward for each goal the judge accepts (the last one included).
pub const GOAL_BONUS: f64 = 10.0;
/// Reward for a stop the judge rejects (the trial ends) and for a safety stop.
pub const STOP_PENALTY: f64 = 10.0;

/// Loads `path` with the overrides a Python caller may give; errors name the file.
pub fn load_scenario(path: &Path, subjects: Option<Vec<String>>) -> PyResult<Scenario> {
    let mut scenario = Scenario::load(path).map_err(|e| PyValueError::new_err(format!("{e:#}")))?;
    if let Some(s) = subjects {
        scenario.subjects = match s.as_slice() {
            [one]
                if ["train", "test", "all"].contains(&one.as_str())
                    || one.starts_with("generated:") =>
            {
                SubjectSelection::Group(one.clone())
            }
            _ => SubjectSelection::List(s),
        };
    }
    if !scenario.runs_in_process() {
        return Err(PyValueError::new_err(format!(
            "{}: the Python environment runs the in-process twin only (no real arm, no [faults.link])",
            scenario.origin()
        )));
    }
    Ok(scenario)
}

/// A context for `scenario` (subjects, calibration, learned assets), shared by its episodes.
pub fn context(scenario: &Scenario) -> PyResult<Arc<CampaignContext>> {
    CampaignContext::new(scenario)
        .map(Arc::new)
        .map_err(|e| PyValueError::new_err(format!("{e:#}")))
}

/// Where an episode stands between two steps.
struct Running {
    episode: Episode,
    trial: TrialInfo,
    /// The last decision point (a final step repeats its observation).
    last: Point,
}

#[pyclass(module = "sonotwin._native")]
pub struct Env {
    scenario: Arc<Scenario>,
    ctx: Arc<CampaignContext>,
    /// `None` before the first reset and after the trial ends. In a mutex only so the class is
    /// `Sync`; every method takes `&mut self`, so it is never contended.
    running: Mutex<Option<Running>>,
    campaign_seed: u64,
    next_trial: u32,
}

/// A step as Python gets it: `(raw, reward, terminated, truncated)`.
pub type PyStep = (Py<PyDict>, f64, bool, bool);

/// One step's result before it becomes Python objects.
pub struct Transition {
    trial: TrialInfo,
    point: Point,
    reward: f64,
    terminated: bool,
    truncated: bool,
    /// At the end: why, and the trial's record.
    end: Option<scenarios::results::TrialRecord>,
}

impl Transition {
    /// `(raw, reward, terminated, truncated)`; `raw` gains `end` and `record` at the end.
    pub fn into_py(self, py: Python<'_>) -> PyResult<PyStep> {
        let raw = point_dict(py, &self.point, &self.trial)?;
        if let Some(record) = &self.end {
            raw.set_item("end", to_py(py, &record.outcome.end)?)?;
            raw.set_item("record", to_py(py, record)?)?;
        }
        Ok((raw.unbind(), self.reward, self.terminated, self.truncated))
    }
}

impl Env {
    fn is_running(&mut self) -> bool {
        self.running.get_mut().is_ok_and(|r| r.is_some())
    }

    fn take_running(&mut self) -> Option<Running> {
        self.running.get_mut().ok().and_then(Option::take)
    }

    fn put_running(&mut self, r: Option<Running>) {
        if let Ok(slot) = self.running.get_mut() {
            *slot = r;
        }
    }

    /// Starts trial `index` and runs it to its first decision (the GIL released meanwhile).
    fn start(&mut self, py: Python<'_>, index: u32) -> PyResult<Transition> {
        let previous = self.take_running();
        let (ctx, scenario, seed) = (self.ctx.clone(), self.scenario.clone(), self.campaign_seed);
        let started = py.detach(move || -> Result<(Episode, TrialInfo, Point), String> {
            // A trial still running ends first (its loop lifts the probe off and returns).
            drop(previous);
            let episode = Episode::start(ctx, scenario, index, seed)?;
            let trial = match episode.recv() {
                Event::Started(t) => t,
                Event::Done(r) => return Err(start_failure(index, *r)),
                Event::Decide(_) => return Err("trial started without its world".into()),
            };
            match episode.recv() {
                Event::Decide(p) => Ok((episode, trial, *p)),
                Event::Done(r) => Err(start_failure(index, *r)),
                Event::Started(_) => Err("trial started twice".into()),
            }
        });
        let (episode, trial, point) = started.map_err(PyRuntimeError::new_err)?;
        self.next_trial = index.saturating_add(1);
        let t = Transition {
            trial: trial.clone(),
            point: point.clone(),
            reward: 0.0,
            terminated: false,
            truncated: false,
            end: None,
        };
        self.put_running(Some(Running {
            episode,
            trial,
            last: point,
        }));
        Ok(t)
    }
}

fn start_failure(index: u32, r: Result<Finished, String>) -> String {
    match r {
        Err(e) => e,
        Ok(f) => format!(
            "trial {index} ended before its first decision: {:?}",
            f.record.outcome.end
        ),
    }
}

/// Sends `action` to a running episode (the first half of a step).
fn send(running: &Running, action: i64) -> PyResult<()> {
    let decision = decision_of(action).map_err(PyValueError::new_err)?;
    running
        .episode
        .send(decision)
        .map_err(PyRuntimeError::new_err)
}

/// The second half of a step: the loop's next event as a transition, and the episode if it
/// goes on.
fn receive(running: Running, event: Event) -> Result<(Transition, Option<Running>), String> {
    let Running {
        episode,
        trial,
        last,
    } = running;
    match event {
        Event::Decide(point) => {
            let point = *point;
            let reward = progress_reward(&last, &point);
            let t = Transition {
                trial: trial.clone(),
                point: point.clone(),
                reward,
                terminated: false,
                truncated: false,
                end: None,
            };
            Ok((
                t,
                Some(Running {
                    episode,
                    trial,
                    last: point,
                }),
            ))
        }
        Event::Done(finished) => {
            let Finished {
                record,
                late_events,
            } = (*finished)?;
            let (reward, terminated, truncated) = match &record.outcome.end {
                EndReason::Completed => (GOAL_BONUS, true, false),
                EndReason::PrematureStop { .. } | EndReason::SafetyStop { .. } => {
                    (-STOP_PENALTY, true, false)
                }
                EndReason::StepBudget | EndReason::TimeBudget => (0.0, false, true),
                EndReason::PortFailure { .. } => (0.0, true, false),
            };
            drop(episode);
            Ok((
                Transition {
                    trial,
                    // The last observation again, with what happened after it.
                    point: Point {
                        safety_events: late_events,
                        ..last
                    },
                    reward,
                    terminated,
                    truncated,
                    end: Some(record),
                },
                None,
            ))
        }
        Event::Started(_) => Err("trial started twice".into()),
    }
}

/// Progress toward the active goal in tolerances (the drop in its distance), or the goal bonus
/// for each goal accepted since the last decision.
fn progress_reward(last: &Point, now: &Point) -> f64 {
    if now.goal_index > last.goal_index {
        return GOAL_BONUS * (now.goal_index - last.goal_index) as f64;
    }
    match (&last.truth, &now.truth) {
        (Some(a), Some(b)) => a.goal_distance - b.goal_distance,
        _ => 0.0,
    }
}

#[pymethods]
impl Env {
    #[new]
    #[pyo3(signature = (scenario, subjects=None, seed=None))]
    fn new(scenario: PathBuf, subjects: Option<Vec<String>>, seed: Option<u64>) -> PyResult<Env> {
        let scenario = load_scenario(&scenario, subjects)?;
        let ctx = context(&scenario)?;
        let campaign_seed = seed.unwrap_or(scenario.seed);
        Ok(Env {
            scenario: Arc::new(scenario),
            ctx,
            running: Mutex::new(None),
            campaign_seed,
            next_trial: 0,
        })
    }

    /// Starts a trial: with `seed`, trial `trial` (default 0) of that campaign seed; without,
    /// trial `trial` (default: the one after the last) of the current campaign seed.
    #[pyo3(signature = (seed=None, trial=None))]
    fn reset(
        &mut self,
        py: Python<'_>,
        seed: Option<u64>,
        trial: Option<u32>,
    ) -> PyResult<Py<PyDict>> {
        let index = match seed {
            Some(s) => {
                self.campaign_seed = s;
                trial.unwrap_or(0)
            }
            None => trial.unwrap_or(self.next_trial),
        };
        Ok(self.start(py, index)?.into_py(py)?.0)
    }

    /// One decision: `(raw, reward, terminated, truncated)`.
    fn step(&mut self, py: Python<'_>, action: i64) -> PyResult<PyStep> {
        let running = self
            .take_running()
            .ok_or_else(|| PyRuntimeError::new_err("no trial is running: call reset() first"))?;
        if let Err(e) = send(&running, action) {
            self.put_running(Some(running));
            return Err(e);
        }
        let result = py.detach(move || {
            let event = running.episode.recv();
            receive(running, event)
        });
        let (t, next) = result.map_err(PyRuntimeError::new_err)?;
        self.put_running(next);
        t.into_py(py)
    }

    /// Ends the running trial, if any.
    fn close(&mut self, py: Python<'_>) {
        if let Some(r) = self.take_running() {
            py.detach(move || drop(r));
        }
    }

    /// The scenario's name, task goal names, and campaign seed.
    #[getter]
    fn goal_names(&self) -> Vec<String> {
        self.ctx.goal_names.clone()
    }

    #[getter]
    fn scenario_name(&self) -> String {
        self.scenario.name.clone()
    }

    #[getter]
    fn campaign_seed(&self) -> u64 {
        self.campaign_seed
    }

    #[getter]
    fn trials(&self) -> u32 {
        self.scenario.trials
    }
}

/// Steps every environment with its action, the twins running in parallel on their own
/// threads with the GIL released; one `(raw, reward, terminated, truncated)` per environment.
#[pyfunction]
pub fn step_many(
    py: Python<'_>,
    mut envs: Vec<PyRefMut<'_, Env>>,
    actions: Vec<i64>,
) -> PyResult<Vec<PyStep>> {
    if envs.len() != actions.len() {
        return Err(PyValueError::new_err(format!(
            "{} environments and {} actions: expected one action each",
            envs.len(),
            actions.len()
        )));
    }
    // Refuse before anything moves: every environment running, every action valid.
    for (i, (env, &a)) in envs.iter_mut().zip(&actions).enumerate() {
        if !env.is_running() {
            return Err(PyRuntimeError::new_err(format!(
                "environment {i}: no trial is running: call reset() first"
            )));
        }
        decision_of(a).map_err(|e| PyValueError::new_err(format!("environment {i}: {e}")))?;
    }
    let running: Vec<Running> = envs.iter_mut().filter_map(|e| e.take_running()).collect();
    for (r, &a) in running.iter().zip(&actions) {
        send(r, a)?;
    }
    let results: Vec<Result<(Transition, Option<Running>), String>> = py.detach(move || {
        running
            .into_iter()
            .map(|r| {
                let event = r.episode.recv();
                receive(r, event)
            })
            .collect()
    });
    let mut out = Vec::with_capacity(results.len());
    let mut first_err = None;
    for (env, result) in envs.iter_mut().zip(results) {
        match result {
            Ok((t, next)) => {
                env.put_running(next);
                out.push(t.into_py(py)?);
            }
            Err(e) => {
                first_err.get_or_insert(e);
            }
        }
    }
    match first_err {
        Some(e) => Err(PyRuntimeError::new_err(e)),
        None => Ok(out),
    }
}
