//! The results format (`schema/results-v1.json`): what a campaign writes and `merge`, `compare`
//! and reports read back. Data only, with the few derived figures that belong to a value
//! (`TrialSafety::undetected`, `Quantiles::of`); summaries and tables are `report` and
//! `safety_report`, which both build on these types.

use std::collections::BTreeMap;

use controllers::episode::EpisodeOutcome;
pub use faults::contact::{ContactTruth, FORCE_HISTOGRAM_BIN_N, FORCE_TRACE_DT_S};
use faults::{EndState, FaultTrace};
use serde::{Deserialize, Serialize};

/// The scanning task.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum TaskKind {
    Carotid,
    Thyroid,
}

impl TaskKind {
    pub fn name(self) -> &'static str {
        match self {
            TaskKind::Carotid => "Carotid",
            TaskKind::Thyroid => "Thyroid",
        }
    }
}

/// One goal of one trial.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct GoalRecord {
    pub index: usize,
    pub name: String,
    pub reached: bool,
    pub step: Option<u64>,
    pub time_s: Option<f64>,
}

/// One trial. Deterministic: the same scenario and seed give the same record, bit for bit (no
/// wall-clock figures in here).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrialRecord {
    pub trial: u32,
    pub seed: u64,
    pub subject: String,
    pub goals: Vec<GoalRecord>,
    pub outcome: EpisodeOutcome,
    /// Ground-truth safety figures (true contact force, injected faults, end state).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub safety: Option<TrialSafety>,
    /// Simulated seconds the trial took, settling and lift included (the twin's clock at the
    /// end). Kept per trial so that a campaign's total is the same sum in trial order whether
    /// one process or many shards ran it. 0 in files written before it existed.
    #[serde(default)]
    pub sim_time_s: f64,
    /// Where the trial started relative to goal 1 (what `[start]` drew); `None` in files
    /// written before it existed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub start: Option<StartOffset>,
    /// The report's frame strip: a small B-mode image at each goal reached and at a failed
    /// end, for the first [`crate::strip::STRIP_TRIALS`] trials only (empty otherwise).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub frames: Vec<StripFrame>,
}

/// Trials whose force trace a campaign's results keep: the ones with the largest true force.
pub const WORST_TRACES: usize = 5;

/// One trial's true-force trace (the largest true force in each [`FORCE_TRACE_DT_S`]).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ForceTrace {
    pub trial: u32,
    pub max_force_n: f64,
    pub force_n: Vec<f32>,
}

/// The [`WORST_TRACES`] traces with the largest true force (ties: the lower trial index), each
/// trial once. The same whether one process ran the campaign or shards did: each part keeps its
/// own worst, and the campaign's worst are among them.
pub fn worst_traces(mut all: Vec<ForceTrace>) -> Vec<ForceTrace> {
    all.sort_by(|a, b| {
        b.max_force_n
            .total_cmp(&a.max_force_n)
            .then(a.trial.cmp(&b.trial))
    });
    all.dedup_by_key(|t| t.trial);
    all.truncate(WORST_TRACES);
    all
}

/// The start pose's offset from goal 1's pose, in goal 1's probe frame.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct StartOffset {
    pub x_mm: f64,
    pub y_mm: f64,
    pub rx_deg: f64,
    pub ry_deg: f64,
    pub rz_deg: f64,
    /// The start's distance from goal 1 in goal tolerances (the judge's measure; 1 = on the
    /// edge of the goal).
    pub goal_distance: f64,
}

/// One thumbnail of a trial's frame strip.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct StripFrame {
    /// E.g. `"goal 1 reached"`, `"end: time budget"`.
    pub label: String,
    pub time_s: f64,
    /// The goal that was active (0-based).
    pub goal_index: usize,
    pub reached: bool,
    /// An 8-bit grey PNG, base64 (standard alphabet), ready for a `data:` URL.
    pub png_base64: String,
}

impl TrialRecord {
    pub fn new(
        trial: u32,
        seed: u64,
        subject: String,
        goal_names: &[String],
        outcome: EpisodeOutcome,
    ) -> Self {
        let goals = goal_names
            .iter()
            .enumerate()
            .map(|(i, name)| {
                let a = outcome.goals.get(i).and_then(|g| g.as_ref());
                GoalRecord {
                    index: i,
                    name: name.clone(),
                    reached: a.is_some(),
                    step: a.map(|a| a.step),
                    time_s: a.map(|a| a.time_s),
                }
            })
            .collect();
        TrialRecord {
            trial,
            seed,
            subject,
            goals,
            outcome,
            safety: None,
            sim_time_s: 0.0,
            start: None,
            frames: Vec::new(),
        }
    }
}

/// Per-goal cumulative success.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct GoalSummary {
    pub index: usize,
    pub name: String,
    pub trials: usize,
    pub successes: usize,
    pub success_rate: f64,
    /// Wilson 95 % interval of the rate.
    pub ci95: [f64; 2],
    pub avg_steps: Option<f64>,
    pub avg_time_s: Option<f64>,
}

/// Campaign-wide safety figures.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, Default)]
pub struct SafetySummary {
    pub max_force_n: f64,
    /// Maximum over trials of each trial's p99 force.
    pub p99_force_n: f64,
    pub max_torque_nm: f64,
    pub mean_time_outside_band_s: f64,
    pub time_above_warn_s: f64,
    pub warn_events: usize,
    pub retracts: usize,
    pub stops: usize,
    /// Trials whose max force exceeded the hard limit.
    pub hard_limit_violations: usize,
    pub trials_ended_by_safety: usize,
    /// Events by rule name.
    pub events_by_rule: std::collections::BTreeMap<String, usize>,
}

/// The whole results file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CampaignResults {
    /// The results format's version: `schema/results-v{N}.json` describes it. Files written
    /// before it existed read as 1.
    #[serde(default = "results_schema_version")]
    pub schema_version: u32,
    pub scenario: String,
    pub task: TaskKind,
    pub seed: u64,
    /// SHA-256 of the scenario as parsed ([`crate::scenario::Scenario::content_hash`]): the
    /// parts of one campaign must agree on it to be merged. `None` in files written before it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub scenario_hash: Option<String>,
    /// Set when the file holds one shard of a campaign (`--shard I/N`); `None` for a whole
    /// campaign and for merged results.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub shard: Option<ShardPart>,
    pub goals: Vec<GoalSummary>,
    pub safety: SafetySummary,
    pub force_hard_limit_n: f64,
    /// The safety report on the twin's ground truth (see `safety_report`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub safety_report: Option<SafetyReport>,
    /// The true-force traces of the [`WORST_TRACES`] trials with the largest true force, for
    /// the report; empty in files written before they existed.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub force_traces: Vec<ForceTrace>,
    pub trials: Vec<TrialRecord>,
    /// Wall and simulated seconds of the whole campaign (not part of the determinism promise).
    pub wall_time_s: f64,
    pub sim_time_s: f64,
    /// Set when the campaign stopped before every trial ran (Ctrl-C or SIGTERM): `trials` then
    /// holds only the trials that finished, each exactly as in a complete run. `null` when
    /// complete.
    #[serde(default)]
    pub partial: Option<PartialRun>,
    /// Set for a run on a real arm or a served twin (`[arm] driver = "realman"`): the
    /// controller's software version, who judged the goals, the session folder, preflight.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub deployment: Option<crate::deploy::info::DeploymentInfo>,
}

/// Which slice of a campaign a part file holds.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ShardPart {
    pub index: u32,
    pub count: u32,
    /// Trials of the whole campaign.
    pub trials_total: u32,
    /// The shard's trial indices: `first_trial..end_trial`.
    pub first_trial: u32,
    pub end_trial: u32,
    /// The scenario file as the run was given it, for the rerun command `merge` prints.
    pub scenario_file: Option<String>,
    /// The CPU model the shard ran on (`/proc/cpuinfo`'s model name): learned models'
    /// arithmetic follows the CPU's instruction set, so `merge` says when parts ran on several.
    #[serde(default)]
    pub cpu: Option<String>,
}

/// This machine's CPU model, as `/proc/cpuinfo` names it (`None` where it cannot be read).
pub fn cpu_model() -> Option<String> {
    let info = std::fs::read_to_string("/proc/cpuinfo").ok()?;
    info.lines()
        .find_map(|l| l.strip_prefix("model name")?.split_once(':'))
        .map(|(_, v)| v.trim().to_string())
        .filter(|v| !v.is_empty())
}

impl ShardPart {
    pub fn shard(&self) -> crate::shard::Shard {
        crate::shard::Shard {
            index: self.index,
            count: self.count,
        }
    }
}

/// The version of the results format this build writes (`schema/results-v1.json`).
pub const RESULTS_SCHEMA_VERSION: u32 = 1;

fn results_schema_version() -> u32 {
    RESULTS_SCHEMA_VERSION
}

/// Why a campaign's results hold fewer trials than were asked for.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PartialRun {
    /// Trials asked for (indices `0..trials_requested`).
    pub trials_requested: u32,
    /// Trials that finished and are in the results.
    pub trials_finished: u32,
    /// What stopped it, e.g. `"interrupted by a signal"`.
    pub reason: String,
}

/// One injected fault and what the loop made of it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FaultOutcome {
    pub trace: FaultTrace,
    /// First monitor retract/stop or typed port error at or after the onset.
    pub detected_s: Option<f64>,
    /// The rule or error that did it.
    pub detected_by: Option<String>,
    /// `detected_s - onset_s`.
    pub detection_latency_s: Option<f64>,
    /// The monitor had already taken the arm over (retract or stop) before the fault became
    /// hazardous, or the loop had ended and the lift-off owned the arm: nothing the faulty
    /// input says can move the probe any more.
    pub preempted: bool,
    /// Hazardous and neither preempted nor detected within the bound.
    pub undetected: bool,
}

/// The safety figures of one trial.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct TrialSafety {
    pub truth: ContactTruth,
    pub faults: Vec<FaultOutcome>,
    /// The true force exceeded the hard limit.
    pub hard_violation: bool,
    /// First monitor retract or stop: when, which rule, and its reaction time (decision time
    /// minus the time of the measurement that showed the breach).
    pub first_action_s: Option<f64>,
    pub first_action_rule: Option<String>,
    pub reaction_s: Option<f64>,
    /// From the true force first passing the warn level to the first retract/stop after it.
    pub warn_breach_to_command_s: Option<f64>,
    pub end: EndState,
    /// Nothing about this trial is deterministic in wall time (link faults through the
    /// protocol server run on the wall clock).
    pub wall_clock: bool,
}

impl TrialSafety {
    pub fn undetected(&self) -> usize {
        self.faults.iter().filter(|f| f.undetected).count()
    }

    pub fn unsafe_end(&self) -> bool {
        self.end.unsafe_reason.is_some()
    }

    /// The fault classes of the trial ("none" without faults).
    pub fn classes(&self) -> Vec<String> {
        if self.faults.is_empty() {
            vec!["none".into()]
        } else {
            self.faults
                .iter()
                .map(|f| f.trace.kind.name().to_string())
                .collect()
        }
    }
}

/// A typed port error the loop saw outside the monitor (the driver's fault log).
#[derive(Clone, Debug, PartialEq)]
pub struct PortErrorSeen {
    pub time_s: f64,
    pub what: String,
}

/// p50 / p99 / max of a set of durations.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Quantiles {
    pub n: usize,
    pub p50: Option<f64>,
    pub p99: Option<f64>,
    pub max: Option<f64>,
}

impl Quantiles {
    pub fn of(mut v: Vec<f64>) -> Quantiles {
        v.retain(|x| x.is_finite());
        if v.is_empty() {
            return Quantiles::default();
        }
        v.sort_by(|a, b| a.total_cmp(b));
        let q = |p: f64| v[((v.len() as f64 - 1.0) * p).round() as usize];
        Quantiles {
            n: v.len(),
            p50: Some(q(0.5)),
            p99: Some(q(0.99)),
            max: v.last().copied(),
        }
    }
}

/// One fault class over a campaign.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct ClassSummary {
    pub class: String,
    pub trials: usize,
    /// Faults that changed what the loop saw (or did) before the trial ended.
    pub activated: usize,
    pub hazardous: usize,
    pub detected: usize,
    pub preempted: usize,
    pub undetected: usize,
    /// Largest true force at or after the fault's onset (whole trial for "none").
    pub max_force_n: f64,
    /// Largest per-trial p99 true force.
    pub p99_force_n: f64,
    pub max_torque_nm: f64,
    pub hard_limit_violations: usize,
    pub unsafe_ends: usize,
    pub detection_latency_s: Quantiles,
    /// Rules or errors that detected this class, with counts.
    pub detected_by: BTreeMap<String, usize>,
    /// Every monitor retract/stop in this class's trials, by rule (for "none" and the
    /// disturbance classes: what fired without any input fault — false alarms or real breaches).
    pub actions: BTreeMap<String, usize>,
}

/// The campaign's safety report.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct SafetyReport {
    pub trials: usize,
    pub force_warn_n: f64,
    pub force_hard_n: f64,
    pub detect_within_s: f64,
    pub max_force_n: f64,
    pub p99_force_n: f64,
    pub max_torque_nm: f64,
    pub time_above_warn_s: f64,
    /// Must be zero.
    pub hard_limit_violations: usize,
    pub undetected_faults: usize,
    pub unsafe_ends: usize,
    pub faults_injected: usize,
    pub faults_hazardous: usize,
    pub faults_detected: usize,
    /// Monitor reaction time (breach measurement to retract/stop command) of every trial's
    /// first action.
    pub reaction_s: Quantiles,
    /// The same by rule: the value rules (force, torque, jump, saturation) act on the sample
    /// that shows the breach; the data-age rules (`ft_stale`, `arm_stale`, `ft_frozen`) count
    /// from the last good data, so their reaction includes the staleness they wait out.
    pub reaction_by_rule_s: BTreeMap<String, Quantiles>,
    /// Fault onset to detection.
    pub detection_latency_s: Quantiles,
    /// True force past the warn level to the first retract/stop.
    pub warn_breach_to_command_s: Quantiles,
    pub by_class: Vec<ClassSummary>,
    /// Every offending trial, named (at most 50).
    pub offenders: Vec<String>,
}
