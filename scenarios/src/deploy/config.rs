//! What a deployment scenario says about the real arm (`[arm] driver = "realman"`), the images
//! on hardware (`[imager] kind = "served" | "replay" | "v4l2"`) and who judges the goals
//! (`[judge]`). Parsed with the rest of the scenario; checked before anything connects.

use anyhow::{bail, Result};
use serde::{Deserialize, Serialize};

/// The RealMan driver's settings, as a scenario's `[arm]` table gives them. Every field but
/// `addr` has a default; unknown keys are refused.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RealmanSpec {
    /// `host:port` of the controller (the RM65's factory address is 192.168.1.18:8080), or of
    /// `sonotwin serve-rm65`. `sonotwin run --arm-addr` overrides it.
    pub addr: String,
    /// The served twin's side channel (`serve-rm65 --scenario F` prints it): frames for
    /// `[imager] kind = "served"` and verdicts for `[judge] kind = "served"`. A real arm has none.
    #[serde(default)]
    pub station: Option<String>,
    /// Pass-through streaming period (the Gen 2 network port manages 20 ms, Gen 3 down to 2 ms).
    #[serde(default = "default_stream_period_ms")]
    pub stream_period_ms: f64,
    #[serde(default = "default_connect_timeout_s")]
    pub connect_timeout_s: f64,
    /// How long one request may wait for its reply; the safety monitor calls a state older than
    /// 60 ms stale, so a longer bound hides staleness from it.
    #[serde(default = "default_reply_timeout_ms")]
    pub reply_timeout_ms: f64,
    /// Where the wrench comes from. The RM65-B's six-axis sensor sits on the controller's bus
    /// and is read with `get_force_data`; it is the only source the driver reads.
    #[serde(default)]
    pub ft_source: FtSource,
    /// Force data is polled at most this often (the Gen 2 controller wants no faster than 50 ms).
    #[serde(default = "default_force_poll_ms")]
    pub force_poll_ms: f64,
    /// This many bit-identical force readings in a row mean a frozen sensor (0: no check).
    #[serde(default = "default_frozen_force_samples")]
    pub frozen_force_samples: u32,
    /// The tool frame the controller must report: its name, and the probe's pose in the
    /// flange frame (millimetres; roll-pitch-yaw, degrees). Absent: the RM65-B model's probe.
    #[serde(default = "default_tool_name")]
    pub tool_name: String,
    #[serde(default)]
    pub tool_xyz_mm: Option<[f64; 3]>,
    #[serde(default)]
    pub tool_rpy_deg: Option<[f64; 3]>,
    /// The payload the controller must report (kg); absent: the model's probe and mount.
    #[serde(default)]
    pub payload_kg: Option<f64>,
    /// Host-side watchdog: when the loop has set no new target for this long, the driver stops
    /// streaming and commands a stop (the controller would otherwise hold the last target).
    #[serde(default = "default_watchdog_ms")]
    pub watchdog_ms: f64,
    /// Speed of the moves between trials, percent of the joint speed limits.
    #[serde(default = "default_approach_speed_percent")]
    pub approach_speed_percent: u8,
    /// Between trials the probe backs off this far along its axis before the arm moves.
    #[serde(default = "default_retract_mm")]
    pub retract_mm: f64,
    /// Wait for the operator at each trial's start pose, or go on at once (CI).
    #[serde(default)]
    pub between_trials: BetweenTrials,
    /// What happens after a trial that ended on a safety stop (the arm stays stopped meanwhile).
    #[serde(default)]
    pub after_safety_stop: AfterSafetyStop,
    /// What happens when the link to the controller is lost in a trial.
    #[serde(default)]
    pub on_link_loss: OnLinkLoss,
    #[serde(default)]
    pub preflight: PreflightLimits,
}

/// The source of the wrench.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FtSource {
    /// The six-axis sensor through the controller (`get_force_data`).
    #[default]
    Controller,
}

/// Between trials.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum BetweenTrials {
    /// At the start pose, wait for the operator to press Enter.
    #[default]
    Wait,
    /// Go on at once (CI, unattended runs against the twin).
    Continue,
}

/// After a safety stop.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum AfterSafetyStop {
    /// The arm stays stopped until the operator types `resume` (or `abort`).
    #[default]
    Wait,
    /// End the session.
    Abort,
    /// Go on with the next trial (CI against the twin).
    Continue,
}

/// After a lost link.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum OnLinkLoss {
    /// End the session: the trials before it are kept and the results are marked partial.
    #[default]
    Abort,
    /// Connect again, back the probe off along its axis, run preflight again, and go on with the
    /// next trial.
    Reconnect,
}

/// The bounds preflight checks against.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PreflightLimits {
    /// The controller's `Product_version` must start with this (absent: any RM65).
    pub expect_version: Option<String>,
    /// Tool frame position and orientation tolerance against the expected tool.
    pub tool_tolerance_mm: f64,
    pub tool_tolerance_deg: f64,
    pub payload_tolerance_kg: f64,
    /// In free air the sensor's force, less the probe's weight, must be below this (N) ...
    pub tare_max_n: f64,
    /// ... and vary by at most this much (standard deviation of the magnitude, N).
    pub tare_noise_max_n: f64,
    /// Every start and goal pose must be reachable with every joint at least this far from
    /// its limits (degrees).
    pub reach_margin_deg: f64,
    /// How long the link is timed.
    pub timing_s: f64,
    /// Bounds on the request round trip (p99) and on the streaming period (p99), ms.
    pub max_round_trip_p99_ms: f64,
    pub max_stream_period_p99_ms: f64,
}

impl Default for PreflightLimits {
    fn default() -> Self {
        PreflightLimits {
            expect_version: None,
            tool_tolerance_mm: 1.0,
            tool_tolerance_deg: 1.0,
            payload_tolerance_kg: 0.05,
            tare_max_n: 3.0,
            tare_noise_max_n: 0.5,
            reach_margin_deg: 5.0,
            timing_s: 2.0,
            max_round_trip_p99_ms: 25.0,
            max_stream_period_p99_ms: 25.0,
        }
    }
}

fn default_stream_period_ms() -> f64 {
    10.0
}
fn default_connect_timeout_s() -> f64 {
    5.0
}
fn default_reply_timeout_ms() -> f64 {
    50.0
}
fn default_force_poll_ms() -> f64 {
    20.0
}
fn default_frozen_force_samples() -> u32 {
    50
}
fn default_tool_name() -> String {
    "sonotwin_probe".into()
}
fn default_watchdog_ms() -> f64 {
    100.0
}
fn default_approach_speed_percent() -> u8 {
    10
}
fn default_retract_mm() -> f64 {
    30.0
}

impl RealmanSpec {
    /// Checks every field; errors name it as `arm.FIELD` with what was expected.
    pub fn validate(&self) -> Result<()> {
        if self.addr.trim().is_empty() {
            bail!("arm.addr is empty: expected host:port");
        }
        let in_range = |field: &str, v: f64, lo: f64, hi: f64| -> Result<()> {
            if !(v.is_finite() && (lo..=hi).contains(&v)) {
                bail!("arm.{field} = {v}: expected {lo}..={hi}");
            }
            Ok(())
        };
        in_range("stream_period_ms", self.stream_period_ms, 2.0, 100.0)?;
        in_range("connect_timeout_s", self.connect_timeout_s, 0.1, 60.0)?;
        in_range("reply_timeout_ms", self.reply_timeout_ms, 5.0, 5000.0)?;
        in_range("force_poll_ms", self.force_poll_ms, 0.0, 1000.0)?;
        in_range("retract_mm", self.retract_mm, 0.0, 100.0)?;
        if !(self.watchdog_ms.is_finite() && self.watchdog_ms >= 2.0 * self.stream_period_ms) {
            bail!(
                "arm.watchdog_ms = {}: expected at least two streaming periods ({} ms)",
                self.watchdog_ms,
                2.0 * self.stream_period_ms
            );
        }
        if !(1..=50).contains(&self.approach_speed_percent) {
            bail!(
                "arm.approach_speed_percent = {}: expected 1..=50 (moves between trials run near a person)",
                self.approach_speed_percent
            );
        }
        if let Some(p) = self.payload_kg {
            in_range("payload_kg", p, 0.0, 5.0)?;
        }
        for (field, v) in [
            ("tool_xyz_mm", self.tool_xyz_mm),
            ("tool_rpy_deg", self.tool_rpy_deg),
        ] {
            if let Some(v) = v {
                if v.iter().any(|x| !x.is_finite()) {
                    bail!("arm.{field} = {v:?}: expected finite numbers");
                }
            }
        }
        let p = &self.preflight;
        for (field, v) in [
            ("tool_tolerance_mm", p.tool_tolerance_mm),
            ("tool_tolerance_deg", p.tool_tolerance_deg),
            ("payload_tolerance_kg", p.payload_tolerance_kg),
            ("tare_max_n", p.tare_max_n),
            ("tare_noise_max_n", p.tare_noise_max_n),
            ("max_round_trip_p99_ms", p.max_round_trip_p99_ms),
            ("max_stream_period_p99_ms", p.max_stream_period_p99_ms),
        ] {
            if !(v.is_finite() && v > 0.0) {
                bail!("arm.preflight.{field} = {v}: expected a positive number");
            }
        }
        in_range("preflight.reach_margin_deg", p.reach_margin_deg, 0.0, 90.0)?;
        in_range("preflight.timing_s", p.timing_s, 0.2, 60.0)?;
        Ok(())
    }

    /// The driver's configuration.
    pub fn driver_config(&self) -> drivers::realman::RealmanConfig {
        drivers::realman::RealmanConfig {
            connect_timeout_s: self.connect_timeout_s,
            reply_timeout_s: self.reply_timeout_ms * 1e-3,
            stream_period_s: self.stream_period_ms * 1e-3,
            force_poll_interval_s: self.force_poll_ms * 1e-3,
            frozen_force_samples: self.frozen_force_samples,
            watchdog_s: Some(self.watchdog_ms * 1e-3),
            ..drivers::realman::RealmanConfig::at(self.addr.clone())
        }
    }
}

/// Who judges whether the active goal is reached when the policy stops.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum JudgeSpec {
    /// The phantom's ground truth (the in-process twin).
    #[default]
    Phantom,
    /// The served twin's verdict over `[arm] station` (CI checks the numbers this way).
    Served,
    /// The operator confirms or rejects each stop at the terminal; the frame is saved beside
    /// the session so it can be looked at.
    Operator,
    /// Each stop is accepted and recorded; `sonotwin label SESSION` asks for the verdicts later.
    Record,
}

impl JudgeSpec {
    pub fn label(&self) -> &'static str {
        match self {
            JudgeSpec::Phantom => "phantom",
            JudgeSpec::Served => "served",
            JudgeSpec::Operator => "operator",
            JudgeSpec::Record => "record",
        }
    }
}
