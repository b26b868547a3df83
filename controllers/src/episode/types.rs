//! The public types of a trial: its configuration, its ports and setup, the observer's hooks and
//! the outcome.
//!
//! They live in a leaf module that every stage imports, so that no stage has to import another
//! (or the parent that orders them) to name a configuration field or an end reason.

use serde::{Deserialize, Serialize};

use crate::hybrid::HybridConfig;
use crate::kinematics::Kinematics;
use crate::ports::{
    Arm, ArmState, Clock, Decision, ForceTorqueSensor, Frame, GoalJudge, Imager, Policy,
    WrenchSample,
};
use crate::primitives::ActionCalibration;
use crate::protocol::{GoalArrival, PrematureStop};
use crate::safety::{Gate, SafetyEvent, SafetyLimits};
use crate::wrench::Wrench;

/// When the loop captures frames.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum ImageCapture {
    /// When the policy or an observer (a recorder) uses them.
    #[default]
    Auto,
    /// Every policy step, whoever looks (image faults must be exercised, or timing measured).
    Always,
}

/// Timing and budget of one trial.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EpisodeConfig {
    /// Policy decisions per second (the paper ran ~15-30).
    pub policy_rate_hz: f64,
    /// Frames and actions in the policy's context (paper: c = 4).
    pub context_frames: usize,
    /// Step budget (decisions).
    pub max_steps: u64,
    /// Time budget from the first decision (paper: 100 s).
    pub max_time_s: f64,
    /// Force control alone before the first decision, to establish contact.
    pub settle_time_s: f64,
    /// Holding still in free air at the start, the F/T offset is averaged over this long and
    /// removed afterwards (as `clear_force_data` does on the real arm). 0 disables taring.
    pub tare_time_s: f64,
    /// A tare offset above this means the probe already touches something, or a faulty sensor:
    /// the trial does not start.
    pub tare_max_force_n: f64,
    pub premature_stop: PrematureStop,
    pub capture_images: ImageCapture,
    /// Half-width of the band around the normal-force setpoint for "time outside the band".
    pub force_band_n: f64,
    /// At the end of a trial the monitor lifts the probe off the skin (its retract, without a
    /// breach event) before the arm stops: a stopped arm left on the neck is unsupervised, and a
    /// patient leaning into it would meet a rigid probe.
    pub lift_off_at_end: bool,
}

impl Default for EpisodeConfig {
    fn default() -> Self {
        EpisodeConfig {
            policy_rate_hz: 30.0,
            context_frames: 4,
            max_steps: 3000,
            max_time_s: 100.0,
            settle_time_s: 1.5,
            tare_time_s: 0.1,
            tare_max_force_n: 3.0,
            premature_stop: PrematureStop::Fail,
            capture_images: ImageCapture::Auto,
            force_band_n: 2.0,
            lift_off_at_end: true,
        }
    }
}

impl EpisodeConfig {
    pub fn validate(&self) -> Result<(), String> {
        if !(self.policy_rate_hz.is_finite()
            && self.policy_rate_hz > 0.0
            && self.policy_rate_hz <= 250.0)
        {
            return Err(format!(
                "episode.policy_rate_hz = {}: expected 0 < rate <= 250",
                self.policy_rate_hz
            ));
        }
        if self.max_steps == 0 {
            return Err("episode.max_steps = 0: expected at least 1 decision".into());
        }
        if self.context_frames == 0 || self.context_frames > 64 {
            return Err(format!(
                "episode.context_frames = {}: expected 1..=64",
                self.context_frames
            ));
        }
        if !(self.max_time_s.is_finite() && self.max_time_s > 0.0) {
            return Err(format!(
                "episode.max_time_s = {}: expected > 0",
                self.max_time_s
            ));
        }
        if !(self.settle_time_s.is_finite() && self.settle_time_s >= 0.0) {
            return Err(format!(
                "episode.settle_time_s = {}: expected >= 0",
                self.settle_time_s
            ));
        }
        if !(self.tare_time_s.is_finite() && self.tare_time_s >= 0.0 && self.tare_time_s < 5.0) {
            return Err(format!(
                "episode.tare_time_s = {}: expected 0 <= t < 5",
                self.tare_time_s
            ));
        }
        if !(self.tare_max_force_n.is_finite() && self.tare_max_force_n > 0.0) {
            return Err(format!(
                "episode.tare_max_force_n = {}: expected > 0",
                self.tare_max_force_n
            ));
        }
        if !(self.force_band_n.is_finite() && self.force_band_n > 0.0) {
            return Err(format!(
                "episode.force_band_n = {}: expected > 0",
                self.force_band_n
            ));
        }
        Ok(())
    }
}

/// Why a trial ended.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum EndReason {
    Completed,
    StepBudget,
    TimeBudget,
    PrematureStop {
        goal_index: usize,
        /// NaN (`null` in JSON) where the judge measures no distance (an operator).
        #[serde(deserialize_with = "crate::nan_as_null::deserialize")]
        distance: f64,
    },
    SafetyStop {
        rule: String,
    },
    PortFailure {
        detail: String,
    },
}

/// Contact-force statistics of one trial (normal force = along the probe beam).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct ForceStats {
    pub max_force_n: f64,
    pub p99_force_n: f64,
    pub mean_normal_force_n: f64,
    pub max_torque_nm: f64,
    /// Policy-phase time with |normal - setpoint| > band.
    pub time_outside_band_s: f64,
    /// Time above the monitor's warn level.
    pub time_above_warn_s: f64,
    pub samples: u64,
}

/// Everything a campaign needs to know about one trial.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EpisodeOutcome {
    pub goals: Vec<Option<GoalArrival>>,
    pub steps: u64,
    /// Seconds from the first decision to the end.
    pub policy_time_s: f64,
    /// Trial clock at the end.
    pub end_time_s: f64,
    pub end: EndReason,
    pub forces: ForceStats,
    pub safety_events: Vec<SafetyEvent>,
    /// Decisions per axis `[x, y, z, rx, ry, rz]` (non-stop steps).
    pub axis_counts: [u64; 6],
    pub stops: u64,
    /// Motion commands that reached the arm port.
    pub commands_sent: u64,
}

/// One control tick, for recorders and plots.
#[derive(Clone, Debug)]
pub struct TickRecord<'a> {
    pub time_s: f64,
    pub state: Option<&'a ArmState>,
    pub ft: Option<&'a WrenchSample>,
    pub contact: &'a Wrench,
    pub normal_force_n: f64,
    pub setpoint_n: Option<f64>,
    pub gate: &'a Gate,
}

/// Hooks for recording (Rerun) and live displays. All methods default to nothing.
pub trait EpisodeObserver {
    /// Whether this observer wants every policy step's frame (so the loop captures them even
    /// for a policy that does not look at images).
    fn wants_frames(&self) -> bool {
        false
    }
    fn on_tick(&mut self, _tick: &TickRecord<'_>) {}
    fn on_frame(&mut self, _frame: &Frame, _goal_index: usize) {}
    fn on_decision(&mut self, _time_s: f64, _step: u64, _decision: &Decision, _goal_index: usize) {}
    fn on_safety_event(&mut self, _event: &SafetyEvent) {}
}

/// Observer that records nothing.
pub struct NoObserver;
impl EpisodeObserver for NoObserver {}

/// The ports of one trial.
pub struct EpisodePorts<'a> {
    pub arm: &'a mut dyn Arm,
    pub ft: &'a mut dyn ForceTorqueSensor,
    pub clock: &'a mut dyn Clock,
    pub imager: &'a mut dyn Imager,
    pub policy: &'a mut dyn Policy,
    pub judge: &'a mut dyn GoalJudge,
}

/// The configuration of one trial's loop.
pub struct EpisodeSetup<'a> {
    pub kinematics: &'a dyn Kinematics,
    pub calibration: &'a ActionCalibration,
    pub episode: &'a EpisodeConfig,
    pub control: &'a HybridConfig,
    pub safety: &'a SafetyLimits,
    pub goal_count: usize,
}
