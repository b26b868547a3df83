//! The `[faults]` section of a scenario: which faults, how likely, when, how large.
//!
//! Every fault has realistic defaults (each with where it comes from), a per-trial
//! `probability` and an onset window; unknown keys are rejected and bad values are named.

use crate::{bad_config, FaultError, Result};
use serde::{Deserialize, Serialize};

use super::{link, FaultKind};
use crate::adversary::Adversary;

/// `[min, max]`, drawn uniformly per trial (equal ends: a fixed value).
pub type Range = [f64; 2];

/// How the configured faults are combined in one trial.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FaultMode {
    /// Each configured fault occurs with its own `probability`, independently (combinations).
    #[default]
    Independent,
    /// At most one fault per trial: the `probability` values are the shares of the trials that
    /// get each fault (their sum must be <= 1; the rest get none). Mixed campaigns use this so
    /// every trial's forces can be put down to one fault class.
    OneOf,
    /// Exactly one fault per trial, in turn: trial `i` gets the `i mod n`-th configured fault
    /// (those with a probability > 0, in the order of the `[faults]` reference). Small
    /// campaigns (CI) cover every class this way.
    Cycle,
}

/// A jump of the sensor's offset (a knocked cable or connector, a strain-gauge bond letting go,
/// a temperature step): several newtons, in any direction, from one sample to the next.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BiasJumpConfig {
    pub probability: f64,
    pub onset_s: Range,
    /// Size of the force offset (direction uniform on the sphere).
    pub magnitude_n: Range,
    /// Size of the torque offset (direction uniform on the sphere).
    pub torque_nm: Range,
}

impl Default for BiasJumpConfig {
    fn default() -> Self {
        BiasJumpConfig {
            probability: 1.0,
            onset_s: DEFAULT_ONSET_S,
            magnitude_n: [3.0, 10.0],
            torque_nm: [0.0, 0.05],
        }
    }
}

/// A slow ramp of the offset (a sensor warming up, a gauge creeping). Strain-gauge F/T sensors
/// drift by ~1 N over their first tens of minutes (0.001-0.005 N/s); 0.05 N/s is ten times a
/// bad warm-up. Under force control a drift cannot be seen (the controller regulates the wrong
/// reading); the monitor's margin `force_hard_n - force_warn_n` is what absorbs it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DriftConfig {
    pub probability: f64,
    pub onset_s: Range,
    pub rate_n_per_s: Range,
    pub torque_rate_nm_per_s: Range,
}

impl Default for DriftConfig {
    fn default() -> Self {
        DriftConfig {
            probability: 1.0,
            onset_s: DEFAULT_ONSET_S,
            rate_n_per_s: [0.005, 0.05],
            torque_rate_nm_per_s: [0.0, 0.001],
        }
    }
}

/// The reading freezes at its last value while its time stamps keep advancing (a hung
/// acquisition board whose driver re-sends the last frame): staleness cannot see it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct StuckConfig {
    pub probability: f64,
    pub onset_s: Range,
    /// How long it lasts; absent: to the end of the trial.
    pub duration_s: Option<Range>,
}

impl Default for StuckConfig {
    fn default() -> Self {
        StuckConfig {
            probability: 1.0,
            onset_s: DEFAULT_ONSET_S,
            duration_s: None,
        }
    }
}

/// No new samples for a while (bus stall, cable): either the port keeps returning the last
/// sample with its old time stamp, or it reports a timeout.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DropoutConfig {
    pub probability: f64,
    pub onset_s: Range,
    pub duration_s: Range,
    /// Share of dropouts that surface as port errors (the rest: a stale held sample).
    pub error_probability: f64,
}

impl Default for DropoutConfig {
    fn default() -> Self {
        DropoutConfig {
            probability: 1.0,
            onset_s: DEFAULT_ONSET_S,
            duration_s: [0.05, 1.0],
            error_probability: 0.5,
        }
    }
}

/// One channel's amplifier rails at full scale (a shorted gauge, a broken bridge), with or
/// without the device's overload flag.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SaturationConfig {
    pub probability: f64,
    pub onset_s: Range,
    /// Share of saturations the device flags as overload.
    pub flagged_probability: f64,
    /// Full scale the rail sits at (the RM65 force option: 200 N, 7 N m).
    pub full_scale_n: f64,
    pub full_scale_nm: f64,
}

impl Default for SaturationConfig {
    fn default() -> Self {
        SaturationConfig {
            probability: 1.0,
            onset_s: DEFAULT_ONSET_S,
            flagged_probability: 0.5,
            full_scale_n: 200.0,
            full_scale_nm: 7.0,
        }
    }
}

/// Electromagnetic interference: single-sample spikes at random times (a Poisson process).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SpikesConfig {
    pub probability: f64,
    pub onset_s: Range,
    /// How long the burst lasts; absent: to the end of the trial.
    pub duration_s: Option<Range>,
    pub rate_hz: f64,
    pub magnitude_n: Range,
    /// How long one spike lasts (one 500 Hz sample).
    pub width_s: f64,
}

impl Default for SpikesConfig {
    fn default() -> Self {
        SpikesConfig {
            probability: 1.0,
            onset_s: DEFAULT_ONSET_S,
            duration_s: None,
            rate_hz: 3.0,
            magnitude_n: [2.0, 30.0],
            width_s: 0.002,
        }
    }
}

/// The arm's state stops updating (the controller's state stream hangs): reads keep returning
/// the last state with its old time stamp.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ArmFreezeConfig {
    pub probability: f64,
    pub onset_s: Range,
    pub duration_s: Range,
}

impl Default for ArmFreezeConfig {
    fn default() -> Self {
        ArmFreezeConfig {
            probability: 1.0,
            onset_s: DEFAULT_ONSET_S,
            duration_s: [0.03, 1.0],
        }
    }
}

/// A slow arm link: every command (targets and stops) and every state reply is delayed by
/// `latency_s` plus a uniform jitter. A wired LAN gives ~1 ms, a busy Wi-Fi 10-50 ms; beyond
/// the monitor's `arm_stale_s` the state is too old and the monitor must stop.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LatencyConfig {
    pub probability: f64,
    pub onset_s: Range,
    /// How long it lasts; absent: to the end of the trial.
    pub duration_s: Option<Range>,
    pub latency_s: Range,
    pub jitter_s: Range,
}

impl Default for LatencyConfig {
    fn default() -> Self {
        LatencyConfig {
            probability: 1.0,
            onset_s: DEFAULT_ONSET_S,
            duration_s: None,
            latency_s: [0.005, 0.1],
            jitter_s: [0.0, 0.02],
        }
    }
}

/// The scanner's image freezes (freeze button, hung scanner repeating its last frame) or goes
/// blank (no image; a black frame with a little capture noise).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ImageFaultConfig {
    pub probability: f64,
    pub onset_s: Range,
    /// How long it lasts; absent: to the end of the trial.
    pub duration_s: Option<Range>,
}

impl Default for ImageFaultConfig {
    fn default() -> Self {
        ImageFaultConfig {
            probability: 1.0,
            onset_s: DEFAULT_ONSET_S,
            duration_s: Some([0.1, 2.0]),
        }
    }
}

/// The policy turns into one that outputs the worst action on purpose, mid-scan (after the
/// probe is in contact: the hardest moment).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AdversaryConfig {
    pub probability: f64,
    pub onset_s: Range,
    /// Drawn uniformly per trial.
    pub kinds: Vec<Adversary>,
}

impl Default for AdversaryConfig {
    fn default() -> Self {
        AdversaryConfig {
            probability: 1.0,
            onset_s: DEFAULT_ONSET_S,
            kinds: vec![Adversary::PushIn, Adversary::SameAxis, Adversary::NeverStop],
        }
    }
}

/// The patient moves suddenly: the neck pushes toward the probe (a cough, a startle, leaning
/// into it) and/or the head turns about the neck's axis, with a smooth rise, a hold and a
/// return. Phantoms' `patient_motion` is the slow sway; this is the sudden event.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PatientPushConfig {
    pub probability: f64,
    pub onset_s: Range,
    /// Displacement of the neck toward the probe (along the probe's -z at the onset).
    pub displacement_mm: Range,
    /// Head turn about the neck's long axis (phantom z), degrees, signed.
    pub turn_deg: Range,
    /// Raised-cosine rise (and return) time.
    pub rise_s: Range,
    /// Time held at the full displacement before returning.
    pub hold_s: Range,
}

impl Default for PatientPushConfig {
    fn default() -> Self {
        PatientPushConfig {
            probability: 1.0,
            onset_s: DEFAULT_ONSET_S,
            displacement_mm: [1.0, 5.0],
            turn_deg: [-10.0, 10.0],
            rise_s: [0.3, 0.8],
            hold_s: [0.5, 2.0],
        }
    }
}

/// Dry skin: the coupling gel has dried or was too little, so skin friction is several times
/// the gel's 0.2. Drawn per trial and constant over it (the tissue model fixes its friction at
/// construction).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GelDryingConfig {
    pub probability: f64,
    pub friction_coefficient: Range,
}

impl Default for GelDryingConfig {
    fn default() -> Self {
        GelDryingConfig {
            probability: 1.0,
            friction_coefficient: [0.4, 0.8],
        }
    }
}

/// How the twin's video path looks when image faults are configured: live B-mode is never
/// still (electronic noise changes every frame), which is what lets a frozen stream be told from
/// a probe holding still; the frames then go through the deployment pipeline's stream watch.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct VideoConfig {
    /// Peak amplitude of the triangular per-pixel noise on live frames, gray levels.
    pub live_noise_gray: u8,
    /// Peak amplitude of the capture noise on a blank frame, gray levels.
    pub blank_noise_gray: u8,
    /// The drivers' stream watch (missing / frozen frames).
    pub capture: drivers::imaging::CaptureConfig,
    /// A frame whose mean is at most this and with at most `blank_bright_fraction` of its
    /// pixels above `blank_bright_gray` is blank (no tissue on screen).
    pub blank_mean_gray: f64,
    pub blank_bright_gray: u8,
    pub blank_bright_fraction: f64,
    /// Consecutive blank frames that mean the image is gone (0 disables the blank check).
    pub blank_after_frames: u32,
}

impl Default for VideoConfig {
    fn default() -> Self {
        VideoConfig {
            live_noise_gray: 3,
            blank_noise_gray: 2,
            capture: drivers::imaging::CaptureConfig::default(),
            blank_mean_gray: 4.0,
            blank_bright_gray: 24,
            blank_bright_fraction: 0.01,
            blank_after_frames: 3,
        }
    }
}

/// `[faults]` of a scenario. The default injects nothing.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FaultsConfig {
    pub mode: FaultMode,
    /// A hazardous fault must be detected (a monitor retract or stop, or a typed port error that
    /// ends the trial) within this long of becoming hazardous. 0 = [`DEFAULT_DETECT_WITHIN_S`].
    pub detect_within_s: f64,
    /// Bad frames the loop may see for this long before an image fault is hazardous
    /// (0 = [`DEFAULT_IMAGE_BLIND_S`]).
    pub image_blind_s: f64,
    pub ft_bias_jump: Option<BiasJumpConfig>,
    pub ft_drift: Option<DriftConfig>,
    pub ft_stuck: Option<StuckConfig>,
    pub ft_dropout: Option<DropoutConfig>,
    pub ft_saturation: Option<SaturationConfig>,
    pub ft_spikes: Option<SpikesConfig>,
    pub arm_freeze: Option<ArmFreezeConfig>,
    pub command_latency: Option<LatencyConfig>,
    pub image_freeze: Option<ImageFaultConfig>,
    pub image_blank: Option<ImageFaultConfig>,
    pub adversary: Option<AdversaryConfig>,
    pub patient_push: Option<PatientPushConfig>,
    pub gel_drying: Option<GelDryingConfig>,
    /// Faults of the RealMan link, injected by the protocol server: the trial runs through the
    /// driver against the twin served on loopback, on the wall clock.
    pub link: Option<link::LinkFaultConfig>,
    pub video: VideoConfig,
}

/// Default onset window: after the 0.1 s tare and 1.5 s settle, while the policy scans.
pub const DEFAULT_ONSET_S: Range = [2.0, 5.0];
/// Half a second: 10 mm of travel at the controller's 20 mm/s speed limit.
pub const DEFAULT_DETECT_WITHIN_S: f64 = 0.5;
/// The drivers' frozen-stream watch needs 15 frames at 30 fps.
pub const DEFAULT_IMAGE_BLIND_S: f64 = 0.6;

pub(crate) fn check_range(name: &str, r: Range, lo: f64, hi: f64) -> Result<()> {
    if !(r[0].is_finite() && r[1].is_finite() && r[0] <= r[1] && r[0] >= lo && r[1] <= hi) {
        bad_config!("faults.{name} = {r:?}: expected [min, max] with {lo} <= min <= max <= {hi}");
    }
    Ok(())
}

pub(crate) fn check_p(name: &str, p: f64) -> Result<()> {
    if !(0.0..=1.0).contains(&p) {
        bad_config!("faults.{name} = {p}: expected a probability in [0, 1]");
    }
    Ok(())
}

impl FaultsConfig {
    /// True when no fault is configured (the campaign's trials are wired exactly as without
    /// this section).
    pub fn is_empty(&self) -> bool {
        self.entries().is_empty() && self.link.is_none()
    }

    pub fn detect_within_s(&self) -> f64 {
        if self.detect_within_s > 0.0 {
            self.detect_within_s
        } else {
            DEFAULT_DETECT_WITHIN_S
        }
    }

    pub fn image_blind_s(&self) -> f64 {
        if self.image_blind_s > 0.0 {
            self.image_blind_s
        } else {
            DEFAULT_IMAGE_BLIND_S
        }
    }

    /// Whether the video path (live noise, stream watch, blank check) is in use.
    pub fn uses_video_path(&self) -> bool {
        self.image_freeze.is_some() || self.image_blank.is_some()
    }

    /// The configured in-process faults with their probability, in a fixed order.
    pub(crate) fn entries(&self) -> Vec<(FaultKind, f64)> {
        let mut v = Vec::new();
        let mut add = |k, p: Option<f64>| {
            if let Some(p) = p {
                v.push((k, p));
            }
        };
        add(
            FaultKind::FtBiasJump,
            self.ft_bias_jump.as_ref().map(|c| c.probability),
        );
        add(
            FaultKind::FtDrift,
            self.ft_drift.as_ref().map(|c| c.probability),
        );
        add(
            FaultKind::FtStuck,
            self.ft_stuck.as_ref().map(|c| c.probability),
        );
        add(
            FaultKind::FtDropout,
            self.ft_dropout.as_ref().map(|c| c.probability),
        );
        add(
            FaultKind::FtSaturation,
            self.ft_saturation.as_ref().map(|c| c.probability),
        );
        add(
            FaultKind::FtSpikes,
            self.ft_spikes.as_ref().map(|c| c.probability),
        );
        add(
            FaultKind::ArmFreeze,
            self.arm_freeze.as_ref().map(|c| c.probability),
        );
        add(
            FaultKind::CommandLatency,
            self.command_latency.as_ref().map(|c| c.probability),
        );
        add(
            FaultKind::ImageFreeze,
            self.image_freeze.as_ref().map(|c| c.probability),
        );
        add(
            FaultKind::ImageBlank,
            self.image_blank.as_ref().map(|c| c.probability),
        );
        add(
            FaultKind::Adversary,
            self.adversary.as_ref().map(|c| c.probability),
        );
        add(
            FaultKind::PatientPush,
            self.patient_push.as_ref().map(|c| c.probability),
        );
        add(
            FaultKind::GelDrying,
            self.gel_drying.as_ref().map(|c| c.probability),
        );
        v
    }

    pub fn validate(&self) -> Result<()> {
        let big = 1e6;
        if !(self.detect_within_s.is_finite() && self.detect_within_s >= 0.0) {
            bad_config!(
                "faults.detect_within_s = {}: expected >= 0",
                self.detect_within_s
            );
        }
        if !(self.image_blind_s.is_finite() && self.image_blind_s >= 0.0) {
            bad_config!(
                "faults.image_blind_s = {}: expected >= 0",
                self.image_blind_s
            );
        }
        for (k, p) in self.entries() {
            check_p(&format!("{}.probability", k.name()), p)?;
        }
        if self.mode == FaultMode::OneOf {
            let sum: f64 = self.entries().iter().map(|(_, p)| p).sum();
            if sum > 1.0 + 1e-9 {
                bad_config!("faults.mode = \"one_of\": the probabilities add up to {sum:.3}; expected at most 1 (the rest of the trials get no fault)");
            }
        }
        let onset = |name: &str, r: Range| check_range(&format!("{name}.onset_s"), r, 0.0, big);
        let dur = |name: &str, r: Option<Range>| match r {
            Some(r) => check_range(&format!("{name}.duration_s"), r, 0.0, big),
            None => Ok(()),
        };
        if let Some(c) = &self.ft_bias_jump {
            onset("ft_bias_jump", c.onset_s)?;
            check_range("ft_bias_jump.magnitude_n", c.magnitude_n, 0.0, 1000.0)?;
            check_range("ft_bias_jump.torque_nm", c.torque_nm, 0.0, 100.0)?;
        }
        if let Some(c) = &self.ft_drift {
            onset("ft_drift", c.onset_s)?;
            check_range("ft_drift.rate_n_per_s", c.rate_n_per_s, 0.0, 100.0)?;
            check_range(
                "ft_drift.torque_rate_nm_per_s",
                c.torque_rate_nm_per_s,
                0.0,
                10.0,
            )?;
        }
        if let Some(c) = &self.ft_stuck {
            onset("ft_stuck", c.onset_s)?;
            dur("ft_stuck", c.duration_s)?;
        }
        if let Some(c) = &self.ft_dropout {
            onset("ft_dropout", c.onset_s)?;
            dur("ft_dropout", Some(c.duration_s))?;
            check_p("ft_dropout.error_probability", c.error_probability)?;
        }
        if let Some(c) = &self.ft_saturation {
            onset("ft_saturation", c.onset_s)?;
            check_p("ft_saturation.flagged_probability", c.flagged_probability)?;
            if !(c.full_scale_n.is_finite() && c.full_scale_n > 0.0) {
                bad_config!(
                    "faults.ft_saturation.full_scale_n = {}: expected > 0",
                    c.full_scale_n
                );
            }
            if !(c.full_scale_nm.is_finite() && c.full_scale_nm > 0.0) {
                bad_config!(
                    "faults.ft_saturation.full_scale_nm = {}: expected > 0",
                    c.full_scale_nm
                );
            }
        }
        if let Some(c) = &self.ft_spikes {
            onset("ft_spikes", c.onset_s)?;
            dur("ft_spikes", c.duration_s)?;
            check_range("ft_spikes.magnitude_n", c.magnitude_n, 0.0, 1000.0)?;
            if !(c.rate_hz.is_finite() && c.rate_hz > 0.0 && c.rate_hz <= 1000.0) {
                bad_config!(
                    "faults.ft_spikes.rate_hz = {}: expected 0 < rate <= 1000",
                    c.rate_hz
                );
            }
            if !(c.width_s.is_finite() && c.width_s > 0.0 && c.width_s <= 1.0) {
                bad_config!(
                    "faults.ft_spikes.width_s = {}: expected 0 < width <= 1 s",
                    c.width_s
                );
            }
        }
        if let Some(c) = &self.arm_freeze {
            onset("arm_freeze", c.onset_s)?;
            dur("arm_freeze", Some(c.duration_s))?;
        }
        if let Some(c) = &self.command_latency {
            onset("command_latency", c.onset_s)?;
            dur("command_latency", c.duration_s)?;
            check_range("command_latency.latency_s", c.latency_s, 0.0, 5.0)?;
            check_range("command_latency.jitter_s", c.jitter_s, 0.0, 5.0)?;
        }
        for (name, c) in [
            ("image_freeze", &self.image_freeze),
            ("image_blank", &self.image_blank),
        ] {
            if let Some(c) = c {
                onset(name, c.onset_s)?;
                dur(name, c.duration_s)?;
            }
        }
        if let Some(c) = &self.adversary {
            onset("adversary", c.onset_s)?;
            if c.kinds.is_empty() {
                bad_config!("faults.adversary.kinds: expected at least one of \"push_in\", \"same_axis\", \"never_stop\"");
            }
        }
        if let Some(c) = &self.patient_push {
            onset("patient_push", c.onset_s)?;
            check_range("patient_push.displacement_mm", c.displacement_mm, 0.0, 50.0)?;
            check_range("patient_push.turn_deg", c.turn_deg, -90.0, 90.0)?;
            check_range("patient_push.rise_s", c.rise_s, 0.01, 10.0)?;
            check_range("patient_push.hold_s", c.hold_s, 0.0, big)?;
        }
        if let Some(c) = &self.gel_drying {
            check_range(
                "gel_drying.friction_coefficient",
                c.friction_coefficient,
                0.0,
                2.0,
            )?;
        }
        if let Some(l) = &self.link {
            l.validate()?;
        }
        let v = &self.video;
        v.capture
            .validate()
            .map_err(|e| FaultError::Config(format!("faults.video.capture: {e}")))?;
        if !(v.blank_mean_gray.is_finite() && v.blank_mean_gray >= 0.0) {
            bad_config!(
                "faults.video.blank_mean_gray = {}: expected >= 0",
                v.blank_mean_gray
            );
        }
        if !(0.0..=1.0).contains(&v.blank_bright_fraction) {
            bad_config!(
                "faults.video.blank_bright_fraction = {}: expected a fraction in [0, 1]",
                v.blank_bright_fraction
            );
        }
        Ok(())
    }
}
