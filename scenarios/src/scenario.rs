//! Scenario files: everything one campaign needs, in TOML, unknown keys rejected.
//!
//! Errors name the file and, through the TOML parser, the line, column and field.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use controllers::episode::EpisodeConfig;
use controllers::hybrid::{ControlPreset, HybridConfig};
use controllers::safety::SafetyLimits;
use serde::{Deserialize, Serialize};

use crate::policies::{DescentExpertConfig, ExpertConfig};
pub use crate::results::TaskKind;
use faults::Adversary;

/// Which physics engine runs the twin.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum Physics {
    #[default]
    Rapier,
    Mujoco,
}

/// Which subjects trials are drawn from, in order, cycling.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum SubjectSelection {
    /// `"train"`, `"test"` or `"all"`.
    Group(String),
    /// Explicit subject names or TOML paths.
    List(Vec<String>),
}

impl Default for SubjectSelection {
    fn default() -> Self {
        SubjectSelection::Group("test".into())
    }
}

/// The image source.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, Default)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum ImagerSpec {
    /// The ray-based B-mode renderer of the phantom at the true probe pose.
    #[default]
    Bmode,
    /// The learned world model as the renderer (its context bootstrapped from the B-mode
    /// renderer): a checkpoint from `sonotwin train wm` (relative to the scenario file).
    WorldModel {
        checkpoint: PathBuf,
        /// Frame rate the model was trained at (the dataset's): one new frame per interval.
        #[serde(default = "default_wm_frame_rate")]
        frame_rate_hz: f64,
        /// DDIM steps per frame.
        #[serde(default = "default_wm_ddim_steps")]
        ddim_steps: usize,
        /// Threads evaluating frames, each with its own copy of the model (0 = one per core).
        /// Frames do not depend on it: each is evaluated alone, on one intra-op thread.
        #[serde(default)]
        workers: usize,
    },
    /// Deployment: frames from the served twin's scanner over `[arm] station`, rendered at the
    /// twin's true probe pose on request (a missing or late frame stops the loop; a still probe
    /// gives identical frames, so there is no frozen-stream check).
    Served,
    /// Deployment: a recorded clip (`drivers::imaging::replay` format; a session's
    /// `trial-NNN/clip` is one), relative to the scenario file, replayed from each trial's start.
    Replay {
        clip: PathBuf,
        #[serde(default)]
        capture: drivers::imaging::CaptureConfig,
    },
    /// Deployment: the scanner's video output through a V4L2 capture card (feature `v4l2`).
    V4l2 {
        #[serde(default = "default_v4l2_device")]
        device: String,
        /// Requested frame size; the card may choose another.
        #[serde(default)]
        width: Option<u32>,
        #[serde(default)]
        height: Option<u32>,
        #[serde(default)]
        capture: drivers::imaging::CaptureConfig,
    },
}

fn default_v4l2_device() -> String {
    "/dev/video0".into()
}

impl ImagerSpec {
    /// Whether this imager needs the in-process twin (the B-mode renderer and the world model
    /// bootstrap from its true pose) or reads a device, a clip or the served twin.
    pub fn is_hardware(&self) -> bool {
        matches!(
            self,
            ImagerSpec::Served | ImagerSpec::Replay { .. } | ImagerSpec::V4l2 { .. }
        )
    }

    pub fn label(&self) -> &'static str {
        match self {
            ImagerSpec::Bmode => "bmode",
            ImagerSpec::WorldModel { .. } => "world_model",
            ImagerSpec::Served => "served",
            ImagerSpec::Replay { .. } => "replay",
            ImagerSpec::V4l2 { .. } => "v4l2",
        }
    }
}

fn default_wm_frame_rate() -> f64 {
    30.0
}

fn default_wm_ddim_steps() -> usize {
    10
}

/// The arm behind the ports.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, Default)]
#[serde(tag = "driver", rename_all = "snake_case", deny_unknown_fields)]
pub enum ArmSpec {
    /// The physics twin in-process.
    #[default]
    Twin,
    /// A RealMan controller (or `sonotwin serve-rm65`) over JSON/TCP, one trial at a time in
    /// real time (`crate::deploy`).
    Realman(Box<crate::deploy::config::RealmanSpec>),
}

/// The policy.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum PolicySpec {
    /// Scripted expert on phantom ground truth (twin only).
    Expert(ExpertConfig),
    /// Uniform random axis/bin with a stop probability per step.
    Random {
        #[serde(default = "default_random_stop")]
        stop_probability: f64,
    },
    /// A deliberately bad policy for safety campaigns.
    Adversarial { adversary: Adversary },
    /// Greedy descent of the goal's distance over the action primitives (`controllers::descent`):
    /// the labeller the visual policy learns from. Privileged (phantom ground truth; twin only).
    Descent(DescentExpertConfig),
    /// A TorchScript module (`torch.jit.trace` / `torch.jit.script` of a PyTorch policy, saved
    /// with `.save`), called on the documented inputs (`worldmodel::torchscript`): the `K`
    /// newest frames at `image_px`, the motions between them, the goal index. Relative to the
    /// scenario file.
    Torchscript {
        file: PathBuf,
        #[serde(default = "default_torchscript_context")]
        context_frames: usize,
        #[serde(default = "default_torchscript_px")]
        image_px: usize,
        #[serde(default = "default_stop_threshold")]
        stop_threshold: f64,
    },
    /// The visual policy (`sonotwin train visual`): a CNN on the B-mode pixels, its measured
    /// motion and the goal index. Its checkpoint is relative to the scenario file.
    Visual {
        checkpoint: PathBuf,
        /// Stop when the stop head is at least this confident ...
        #[serde(default = "default_visual_stop_threshold")]
        stop_threshold: f64,
        /// ... on this many decisions in a row.
        #[serde(default = "default_visual_stop_repeats")]
        stop_repeats: u32,
    },
    /// A baseline that separates navigation from stopping: motion from one source, the stop
    /// from another. `oracle` stops are the judge's (privileged), as is `expert` motion.
    Baseline {
        motion: MotionSource,
        stop: StopSource,
        /// The visual policy's checkpoint, where `motion` or `stop` is `learned`.
        #[serde(default)]
        checkpoint: Option<PathBuf>,
        #[serde(default = "default_visual_stop_threshold")]
        stop_threshold: f64,
        #[serde(default = "default_visual_stop_repeats")]
        stop_repeats: u32,
    },
    /// The learned goal-conditioned policy (`sonotwin train policy`): it sees only images and its
    /// measured motions. Paths are relative to the scenario file.
    Learned {
        checkpoint: PathBuf,
        /// The world model whose frozen VAE encodes the frames (the one the policy trained with).
        world_model: PathBuf,
        /// Stop when the stop head's probability exceeds this.
        #[serde(default = "default_stop_threshold")]
        stop_threshold: f64,
        /// Sample axis, bin and stop from the heads (seeded per trial) instead of taking the
        /// most likely ones.
        #[serde(default)]
        sample: bool,
    },
}

/// Where a baseline's motion comes from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum MotionSource {
    /// A uniformly random moving (axis, bin).
    Random,
    /// Never moves.
    Hold,
    /// The visual policy's motion.
    Learned,
    /// The descent expert's motion (privileged).
    Expert,
}

/// Where a baseline's stop comes from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StopSource {
    /// The moment the judge says the goal is reached (privileged).
    Oracle,
    /// The visual policy's stop head.
    Learned,
}

fn default_visual_stop_threshold() -> f64 {
    0.8
}

fn default_visual_stop_repeats() -> u32 {
    3
}

impl PolicySpec {
    /// A short name for tables.
    pub fn label(&self) -> String {
        match self {
            PolicySpec::Expert(_) => "scripted expert".into(),
            PolicySpec::Random { .. } => "random".into(),
            PolicySpec::Adversarial { adversary } => format!("adversary {adversary:?}"),
            PolicySpec::Descent(_) => "descent expert".into(),
            PolicySpec::Visual { .. } => "visual (learned)".into(),
            PolicySpec::Torchscript { file, .. } => format!("torchscript {}", file.display()),
            PolicySpec::Baseline { motion, stop, .. } => {
                let m = match motion {
                    MotionSource::Random => "random motion",
                    MotionSource::Hold => "hold still",
                    MotionSource::Learned => "learned motion",
                    MotionSource::Expert => "expert motion",
                };
                let s = match stop {
                    StopSource::Oracle => "oracle stop",
                    StopSource::Learned => "learned stop",
                };
                format!("{m} + {s}")
            }
            PolicySpec::Learned { .. } => "latent policy (paper)".into(),
        }
    }

    /// Whether the policy's decisions depend on the frames: only these can tell one imager from
    /// another (the world-model evaluator's correlation means something over these rows).
    pub fn sees_images(&self) -> bool {
        match self {
            PolicySpec::Visual { .. }
            | PolicySpec::Torchscript { .. }
            | PolicySpec::Learned { .. } => true,
            PolicySpec::Baseline { motion, stop, .. } => {
                *motion == MotionSource::Learned || *stop == StopSource::Learned
            }
            PolicySpec::Expert(_)
            | PolicySpec::Random { .. }
            | PolicySpec::Adversarial { .. }
            | PolicySpec::Descent(_) => false,
        }
    }

    /// Whether the policy uses phantom ground truth (a bound, not a deployable policy).
    pub fn privileged(&self) -> bool {
        match self {
            PolicySpec::Expert(_) | PolicySpec::Descent(_) => true,
            PolicySpec::Baseline { motion, stop, .. } => {
                *motion == MotionSource::Expert || *stop == StopSource::Oracle
            }
            _ => false,
        }
    }
}

fn default_torchscript_context() -> usize {
    4
}

fn default_torchscript_px() -> usize {
    64
}

fn default_stop_threshold() -> f64 {
    0.5
}

fn default_random_stop() -> f64 {
    0.01
}

impl Default for PolicySpec {
    fn default() -> Self {
        PolicySpec::Expert(ExpertConfig::default())
    }
}

/// Where trials start: a uniform offset from the first goal's pose, in that pose's probe frame
/// ("a nearby off-target neck view", as in the paper's trials).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct StartDistribution {
    /// Half-ranges of the uniform offsets: lateral (probe x) and elevational (probe y), mm.
    pub x_mm: f64,
    pub y_mm: f64,
    /// Half-ranges of the rotation offsets about probe x, y, z, degrees.
    pub rx_deg: f64,
    pub ry_deg: f64,
    pub rz_deg: f64,
    /// Start this far off the skin along -z, so the force controller makes the contact.
    pub lift_mm: f64,
    /// Offsets smaller than this (in units of the goal tolerance) are redrawn, so a trial never
    /// starts on the goal.
    pub min_goal_distance: f64,
}

impl Default for StartDistribution {
    fn default() -> Self {
        StartDistribution {
            x_mm: 8.0,
            y_mm: 12.0,
            rx_deg: 4.0,
            ry_deg: 4.0,
            rz_deg: 8.0,
            lift_mm: 1.0,
            min_goal_distance: 1.5,
        }
    }
}

/// The control section: a named preset plus the values users change most.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ControlSection {
    pub preset: ControlPreset,
    pub normal_force_n: f64,
    pub rate_hz: f64,
    /// The hybrid controller's guards (`controllers::hybrid::HybridConfig`): refuse motions that
    /// bring a joint this close to its limit, degrees ...
    pub guard_joint_margin_deg: f64,
    /// ... or take the arm's dexterity below this, metres (0 turns that guard off).
    pub guard_min_dexterity_m: f64,
}

impl Default for ControlSection {
    fn default() -> Self {
        ControlSection {
            preset: ControlPreset::Paper,
            normal_force_n: 4.0,
            rate_hz: 250.0,
            guard_joint_margin_deg: controllers::hybrid::GUARD_JOINT_MARGIN_DEG,
            guard_min_dexterity_m: controllers::hybrid::GUARD_MIN_DEXTERITY_M,
        }
    }
}

impl ControlSection {
    pub fn hybrid(&self) -> HybridConfig {
        let mut h = HybridConfig::with_preset(self.preset);
        h.wrench_setpoint[2] = self.normal_force_n;
        h.rate_hz = self.rate_hz;
        h.guard_joint_margin_rad = self.guard_joint_margin_deg.to_radians();
        h.guard_min_dexterity_m = self.guard_min_dexterity_m;
        h
    }
}

/// Pass thresholds for `--check`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct PassThresholds {
    /// Minimum cumulative success rate per goal, in order.
    pub goal_success_min: Vec<f64>,
    /// Maximum contact force over all trials (N); 0 = the safety hard limit.
    pub max_force_n: f64,
}

/// The placement of the phantom in the arm's base frame.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Placement {
    /// Phantom origin in `base`, metres.
    pub origin_m: [f64; 3],
    /// Rotation `base_from_phantom` as a rotation vector, degrees. The default lays the patient
    /// supine with the head toward the arm's base and the face up: phantom +z (head) = base -x,
    /// +y (anterior) = base +z, +x (patient's left) = base -y. The tilted carotid and thyroid
    /// views then lean sideways (base y), across the arm's reach rather than along it, which keeps
    /// the wrist well inside the RM65-B's workspace.
    pub rotation_vector_deg: [f64; 3],
}

impl Default for Placement {
    fn default() -> Self {
        // R = [[0,0,-1],[-1,0,0],[0,1,0]]: 120 deg about (1, -1, -1)/sqrt(3).
        let s = 120.0 / 3f64.sqrt();
        Placement {
            origin_m: [0.38, -0.08, 0.07],
            rotation_vector_deg: [s, -s, -s],
        }
    }
}

impl Placement {
    pub fn base_from_phantom(&self) -> nalgebra::Isometry3<f64> {
        let r = nalgebra::Vector3::from(self.rotation_vector_deg).map(f64::to_radians);
        nalgebra::Isometry3::from_parts(
            nalgebra::Translation3::new(self.origin_m[0], self.origin_m[1], self.origin_m[2]),
            nalgebra::UnitQuaternion::from_scaled_axis(r),
        )
    }
}

/// One campaign.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scenario {
    pub name: String,
    pub task: TaskKind,
    #[serde(default = "default_trials")]
    pub trials: u32,
    pub seed: u64,
    #[serde(default)]
    pub subjects: SubjectSelection,
    #[serde(default)]
    pub physics: Physics,
    #[serde(default)]
    pub imager: ImagerSpec,
    #[serde(default)]
    pub arm: ArmSpec,
    /// Who judges the goals: the phantom on the twin; the served twin, the operator or a later
    /// labelling on a real arm.
    #[serde(default)]
    pub judge: crate::deploy::config::JudgeSpec,
    #[serde(default)]
    pub policy: PolicySpec,
    /// Action calibration file (relative to the scenario file); default: the shipped one.
    #[serde(default)]
    pub calibration: Option<PathBuf>,
    #[serde(default)]
    pub start: StartDistribution,
    #[serde(default)]
    pub episode: EpisodeConfig,
    #[serde(default)]
    pub control: ControlSection,
    #[serde(default)]
    pub safety: SafetyLimits,
    #[serde(default)]
    pub disturbances: phantoms::MotionConfig,
    #[serde(default)]
    pub twin: sim::TwinConfig,
    #[serde(default)]
    pub placement: Placement,
    #[serde(default)]
    pub pass: PassThresholds,
    /// Fault injection for safety campaigns (the `faults` crate); the default injects nothing.
    #[serde(default)]
    pub faults: faults::FaultsConfig,
    /// Tissue contact parameters (`phantoms::contact::ContactConfig`: friction, pressure law,
    /// damping); absent: the phantom's defaults.
    #[serde(default)]
    pub contact: Option<phantoms::contact::ContactConfig>,
    /// The folder the scenario was read from (for relative paths); not a TOML field.
    #[serde(skip)]
    pub base_dir: PathBuf,
    /// The file the scenario was read from, for errors found after parsing (subjects, arm,
    /// checkpoints); not a TOML field.
    #[serde(skip)]
    pub source: Option<PathBuf>,
}

fn default_trials() -> u32 {
    20
}

/// A TOML error as the user needs it. An unknown key inside a table that serde buffers (the
/// `kind`-tagged `[policy]`, `[arm]`) is reported by the toml crate at the table's header; point
/// at the key's own line instead, so the typo is found where it is.
pub fn parse_error(text: &str, e: &toml::de::Error) -> anyhow::Error {
    let located = (|| {
        let span = e.span()?;
        let field = e
            .message()
            .strip_prefix("unknown field `")?
            .split('`')
            .next()?;
        let region = text.get(span.clone())?;
        let mut offset = span.start;
        for line in region.split_inclusive('\n') {
            let trimmed = line.trim_start();
            let is_key = trimmed
                .strip_prefix(field)
                .is_some_and(|rest| rest.trim_start().starts_with('='));
            if is_key {
                let line_no = text[..offset].matches('\n').count() + 1;
                let column = line.len() - trimmed.len() + 1;
                // The toml crate's own layout: a gutter as wide as the line number, a caret run.
                let gutter = " ".repeat(line_no.to_string().len());
                let carets = "^".repeat(field.len());
                let pad = " ".repeat(column - 1);
                return Some(anyhow::anyhow!(
                    "TOML parse error at line {line_no}, column {column}\n{gutter} |\n{line_no} | {}\n{gutter} | {pad}{carets}\n{}",
                    line.trim_end(),
                    e.message().trim_end()
                ));
            }
            offset += line.len();
        }
        None
    })();
    located.unwrap_or_else(|| anyhow::anyhow!("{e}"))
}

/// Checks that the arm, the imager, the judge and the policy of a scenario fit together: the
/// in-process twin's parts on the twin, hardware parts on a real arm.
fn check_parts_fit(s: &Scenario) -> Result<()> {
    match &s.arm {
        ArmSpec::Twin => {
            if s.imager.is_hardware() {
                bail!(
                    "[imager] kind = \"{}\" reads a device, a clip or the served twin: it needs [arm] driver = \"realman\"",
                    s.imager.label()
                );
            }
            if s.judge != crate::deploy::config::JudgeSpec::Phantom {
                bail!(
                    "[judge] kind = \"{}\" judges on hardware: it needs [arm] driver = \"realman\" (the twin judges with the phantom)",
                    s.judge.label()
                );
            }
        }
        ArmSpec::Realman(spec) => {
            spec.validate()?;
            if !s.imager.is_hardware() {
                bail!(
                    "[imager] kind = \"{}\" needs the in-process twin; with [arm] driver = \"realman\" use \"served\", \"replay\" or \"v4l2\"",
                    s.imager.label()
                );
            }
            if s.judge == crate::deploy::config::JudgeSpec::Phantom {
                bail!("[judge]: with [arm] driver = \"realman\" the phantom cannot judge; set kind = \"served\" (the served twin), \"operator\" or \"record\"");
            }
            let served = s.imager == ImagerSpec::Served
                || s.judge == crate::deploy::config::JudgeSpec::Served;
            if served && spec.station.is_none() {
                bail!("arm.station: the served imager and judge read the served twin's station; give its address (serve-rm65 --scenario prints it)");
            }
            let privileged = match &s.policy {
                PolicySpec::Expert(_) => s.judge != crate::deploy::config::JudgeSpec::Served,
                PolicySpec::Descent(_) => true,
                PolicySpec::Baseline { motion, stop, .. } => {
                    *motion == MotionSource::Expert || *stop == StopSource::Oracle
                }
                _ => false,
            };
            if privileged {
                bail!(
                    "policy kind {:?} reads the phantom's ground truth: on a real arm it runs only against the served twin with [judge] kind = \"served\" (descent and baseline policies only on the in-process twin)",
                    s.policy.label()
                );
            }
            if !s.faults.is_empty() {
                bail!("[faults]: fault injection runs on the twin; against a served twin inject link faults with serve-rm65's flags");
            }
        }
    }
    Ok(())
}

impl Scenario {
    /// Whether its trials run in this process on the twin: not on a real arm, and without link
    /// faults (those trials go through the driver, see `crate::run`). Only such trials take a
    /// policy from outside the scenario (Python).
    pub fn runs_in_process(&self) -> bool {
        matches!(self.arm, ArmSpec::Twin) && self.faults.link.is_none()
    }

    /// Reads and validates a scenario file.
    pub fn load(path: &Path) -> Result<Scenario> {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("cannot read scenario file {}", path.display()))?;
        let mut s =
            Self::parse(&text).with_context(|| format!("in scenario file {}", path.display()))?;
        s.base_dir = path.parent().map(Path::to_path_buf).unwrap_or_default();
        s.source = Some(path.to_path_buf());
        Ok(s)
    }

    /// Where the scenario came from, for error context: "scenario file X" or "scenario `name`".
    pub fn origin(&self) -> String {
        match &self.source {
            Some(p) => format!("in scenario file {}", p.display()),
            None => format!("in scenario `{}`", self.name),
        }
    }

    /// SHA-256 (hex) of what the scenario runs: every field as parsed, written as JSON, except
    /// `trials` and `seed`, which the command line may override and the results hold on their
    /// own. Comments, key order and layout of the file do not change it; the files it names
    /// (calibration, checkpoints) are not read. Results carry it so that the parts of a sharded
    /// campaign can be checked to be runs of one scenario.
    pub fn content_hash(&self) -> String {
        use sha2::Digest;
        let mut s = self.clone();
        s.trials = 0;
        s.seed = 0;
        // A scenario that parsed serialises (its types are plain data); an error here would be
        // a bug in a Serialize impl, and hashing its message still separates scenarios.
        let json = serde_json::to_vec(&s).unwrap_or_else(|e| e.to_string().into_bytes());
        sha2::Sha256::digest(&json)
            .iter()
            .map(|b| format!("{b:02x}"))
            .collect()
    }

    /// Parses and validates scenario text.
    pub fn parse(text: &str) -> Result<Scenario> {
        let s: Scenario = toml::from_str(text).map_err(|e| parse_error(text, &e))?;
        s.validate()?;
        Ok(s)
    }

    pub fn validate(&self) -> Result<()> {
        crate::validate::validate_trials("field `trials`", self.trials)?;
        self.twin
            .validate()
            .map_err(|e| anyhow::anyhow!("[twin]: {e}"))?;
        self.episode
            .validate()
            .map_err(|e| anyhow::anyhow!("{e}"))?;
        self.safety.validate().map_err(|e| anyhow::anyhow!("{e}"))?;
        self.control
            .hybrid()
            .validate()
            .map_err(|e| anyhow::anyhow!("[control]: {e}"))?;
        if self.control.normal_force_n >= self.safety.force_warn_n {
            bail!(
                "control.normal_force_n = {} must be below safety.force_warn_n = {}",
                self.control.normal_force_n,
                self.safety.force_warn_n
            );
        }
        if let PolicySpec::Expert(e) = &self.policy {
            e.validate().map_err(|e| anyhow::anyhow!("{e}"))?;
        }
        if let PolicySpec::Descent(e) = &self.policy {
            e.validate().map_err(|e| anyhow::anyhow!("{e}"))?;
        }
        if let PolicySpec::Visual {
            stop_threshold,
            stop_repeats,
            ..
        }
        | PolicySpec::Baseline {
            stop_threshold,
            stop_repeats,
            ..
        } = &self.policy
        {
            if !(*stop_threshold > 0.0 && *stop_threshold < 1.0) {
                bail!("policy.stop_threshold = {stop_threshold}: expected a probability in (0, 1)");
            }
            if *stop_repeats == 0 || *stop_repeats > 100 {
                bail!("policy.stop_repeats = {stop_repeats}: expected 1..=100");
            }
        }
        if let PolicySpec::Baseline {
            motion,
            stop,
            checkpoint,
            ..
        } = &self.policy
        {
            let learned = *motion == MotionSource::Learned || *stop == StopSource::Learned;
            if learned && checkpoint.is_none() {
                bail!("policy.checkpoint: a baseline with learned motion or stop needs the visual policy's checkpoint");
            }
        }
        if let PolicySpec::Random { stop_probability } = &self.policy {
            if !(0.0..=1.0).contains(stop_probability) {
                bail!("policy.stop_probability = {stop_probability}: expected a probability");
            }
        }
        if let PolicySpec::Learned { stop_threshold, .. } = &self.policy {
            if !(0.0..=1.0).contains(stop_threshold) {
                bail!("policy.stop_threshold = {stop_threshold}: expected a probability");
            }
        }
        self.faults.validate()?;
        check_parts_fit(self)?;
        if let Some(c) = &self.contact {
            c.validate()
                .map_err(|e| anyhow::anyhow!("[contact]: {e}"))?;
        }
        for (i, r) in self.pass.goal_success_min.iter().enumerate() {
            if !(0.0..=1.0).contains(r) {
                bail!("pass.goal_success_min[{i}] = {r}: expected a rate in [0, 1]");
            }
        }
        let s = &self.start;
        for (name, v) in [
            ("x_mm", s.x_mm),
            ("y_mm", s.y_mm),
            ("rx_deg", s.rx_deg),
            ("ry_deg", s.ry_deg),
            ("rz_deg", s.rz_deg),
            ("lift_mm", s.lift_mm),
            ("min_goal_distance", s.min_goal_distance),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                bail!("start.{name} = {v}: expected a finite value >= 0");
            }
        }
        Ok(())
    }

    /// The calibration file to use.
    /// A path from the scenario file, relative to its folder.
    pub fn resolve(&self, p: &std::path::Path) -> PathBuf {
        if p.is_absolute() {
            p.to_path_buf()
        } else {
            self.base_dir.join(p)
        }
    }

    /// Reads and validates the action calibration the scenario names, errors naming the file.
    pub fn load_calibration(&self) -> Result<controllers::primitives::ActionCalibration> {
        let path = self.calibration_path();
        let text = std::fs::read_to_string(&path)
            .with_context(|| format!("cannot read action calibration {}", path.display()))?;
        let calibration: controllers::primitives::ActionCalibration =
            toml::from_str(&text).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
        calibration
            .validate()
            .map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
        Ok(calibration)
    }

    /// The model files the scenario's policy and imager load (a checkpoint's weights and config),
    /// resolved, policy first: what the
    /// results store hashes as the run's policy (`store::checkpoint_hash`), since the scenario
    /// hash names the files but not what is in them.
    pub fn checkpoint_files(&self) -> Vec<PathBuf> {
        let mut files: Vec<&Path> = match &self.policy {
            PolicySpec::Visual { checkpoint, .. } => vec![checkpoint],
            PolicySpec::Torchscript { file, .. } => vec![file],
            PolicySpec::Baseline {
                checkpoint: Some(c),
                ..
            } => vec![c],
            PolicySpec::Learned {
                checkpoint,
                world_model,
                ..
            } => vec![checkpoint, world_model],
            _ => vec![],
        };
        if let ImagerSpec::WorldModel { checkpoint, .. } = &self.imager {
            files.push(checkpoint);
        }
        // A checkpoint is named by its stem (`<name>.safetensors` + `<name>.toml`); both files
        // are what it holds. Anything else is hashed as the file it names.
        let mut out = Vec::new();
        for p in files {
            let p = self.resolve(p);
            let (weights, config) = worldmodel::checkpoint::checkpoint_paths(&p);
            if weights.is_file() {
                out.push(weights);
                if config.is_file() {
                    out.push(config);
                }
            } else {
                out.push(p);
            }
        }
        out
    }

    pub fn calibration_path(&self) -> PathBuf {
        match &self.calibration {
            Some(p) if p.is_absolute() => p.clone(),
            Some(p) => self.base_dir.join(p),
            None => default_calibration_path(),
        }
    }
}

/// The shipped action calibration (fitted by `sonotwin calibrate`).
pub fn default_calibration_path() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("calibration/neck.toml")
}

#[cfg(test)]
mod tests {
    use super::*;

    const MINIMAL: &str = "name = \"t\"\ntask = \"carotid\"\nseed = 1\n";

    #[test]
    fn every_shipped_scenario_and_suite_parses() {
        // The scenario files live beside this crate's manifest (which is not one of them).
        let dir = Path::new(env!("CARGO_MANIFEST_DIR"));
        let mut n = 0;
        for entry in std::fs::read_dir(dir).expect("scenarios/") {
            let path = entry.expect("entry").path();
            if path.extension().is_some_and(|e| e == "toml") && !path.ends_with("Cargo.toml") {
                let text = std::fs::read_to_string(&path).expect("read");
                if crate::suite::is_suite(&text) {
                    crate::suite::Suite::load(&path)
                        .unwrap_or_else(|e| panic!("{}: {e:#}", path.display()));
                } else {
                    Scenario::load(&path).unwrap_or_else(|e| panic!("{}: {e:#}", path.display()));
                }
                n += 1;
            }
        }
        assert!(n >= 10, "only {n} scenario files found");
    }

    #[test]
    fn an_unknown_key_in_a_tagged_table_is_reported_at_its_own_line() {
        for policy in [
            "kind = \"random\"\nstop_probability = 0.1",
            "kind = \"expert\"",
        ] {
            let text = format!("{MINIMAL}[policy]\n{policy}\n  bogus = 3\n[safety]\n");
            let e = format!("{:#}", Scenario::parse(&text).expect_err("unknown key"));
            let line = text
                .lines()
                .position(|l| l.contains("bogus"))
                .expect("line")
                + 1;
            assert!(
                e.contains(&format!("line {line}, column 3")),
                "{e} (expected line {line})"
            );
            assert!(e.contains("unknown field `bogus`"), "{e}");
        }
    }

    #[test]
    fn no_decisions_or_too_many_trials_are_refused() {
        let e = Scenario::parse(&format!("{MINIMAL}[episode]\nmax_steps = 0\n"))
            .expect_err("max_steps = 0");
        assert!(format!("{e:#}").contains("episode.max_steps = 0"), "{e:#}");
        let e = Scenario::parse(&MINIMAL.replace("seed = 1", "seed = 1\ntrials = 1000000000"))
            .expect_err("a billion trials");
        assert!(format!("{e:#}").contains("at most 100000"), "{e:#}");
    }

    #[test]
    fn minimal_scenario_gets_defaults() {
        let s = Scenario::parse(MINIMAL).expect("parse");
        assert_eq!(s.trials, 20);
        assert_eq!(s.physics, Physics::Rapier);
        assert_eq!(s.policy, PolicySpec::Expert(ExpertConfig::default()));
    }

    #[test]
    fn unknown_field_is_named_with_its_line() {
        let text = format!("{MINIMAL}[safety]\nforce_hard_n = 12.0\nforce_hardd_n = 3.0\n");
        let e = format!("{:#}", Scenario::parse(&text).unwrap_err());
        assert!(e.contains("force_hardd_n"), "{e}");
        assert!(e.contains("line 6"), "{e}");
    }

    #[test]
    fn bad_value_is_named() {
        let text = format!("{MINIMAL}[safety]\nforce_warn_n = 20.0\n");
        let e = format!("{:#}", Scenario::parse(&text).unwrap_err());
        assert!(e.contains("force_warn_n"), "{e}");
    }

    #[test]
    fn policy_and_arm_variants_parse() {
        let text = format!("{MINIMAL}[policy]\nkind = \"adversarial\"\nadversary = \"push_in\"\n");
        let s = Scenario::parse(&text).expect("parse");
        assert_eq!(
            s.policy,
            PolicySpec::Adversarial {
                adversary: Adversary::PushIn
            }
        );
        assert_eq!(s.arm, ArmSpec::Twin);
        // A deployment: the driver's settings, hardware images and a judge that is not the
        // phantom; every omitted setting takes its default.
        let text = format!(
            "{MINIMAL}[policy]\nkind = \"random\"\n[arm]\ndriver = \"realman\"\naddr = \"10.0.0.5:8080\"\nwatchdog_ms = 80\n[arm.preflight]\ntare_max_n = 2.0\n[imager]\nkind = \"replay\"\nclip = \"clip\"\n[judge]\nkind = \"operator\"\n"
        );
        let s = Scenario::parse(&text).expect("parse");
        let ArmSpec::Realman(spec) = &s.arm else {
            panic!("{:?}", s.arm)
        };
        assert_eq!(spec.addr, "10.0.0.5:8080");
        assert_eq!(spec.watchdog_ms, 80.0);
        assert_eq!(spec.preflight.tare_max_n, 2.0);
        assert_eq!(spec.stream_period_ms, 10.0);
        assert_eq!(
            spec.between_trials,
            crate::deploy::config::BetweenTrials::Wait
        );
        assert_eq!(s.judge, crate::deploy::config::JudgeSpec::Operator);
        let driver = spec.driver_config();
        assert_eq!(driver.watchdog_s, Some(0.08));
        assert!(driver.validate().is_ok());
    }

    #[test]
    fn deployment_settings_that_do_not_fit_are_refused_naming_the_field() {
        let arm = "[arm]\ndriver = \"realman\"\naddr = \"127.0.0.1:8080\"\n";
        let ok_rest = "[imager]\nkind = \"replay\"\nclip = \"c\"\n[judge]\nkind = \"record\"\n[policy]\nkind = \"random\"\n";
        let cases = [
            (format!("{arm}speed = 3\n{ok_rest}"), "speed"),
            (format!("{arm}approach_speed_percent = 90\n{ok_rest}"), "arm.approach_speed_percent = 90"),
            (format!("{arm}watchdog_ms = 5\n{ok_rest}"), "arm.watchdog_ms = 5"),
            (format!("{arm}[arm.preflight]\ntiming_s = 0\n{ok_rest}"), "arm.preflight.timing_s"),
            (format!("{arm}[imager]\nkind = \"bmode\"\n[judge]\nkind = \"record\"\n"), "needs the in-process twin"),
            (format!("{arm}[imager]\nkind = \"replay\"\nclip = \"c\"\n"), "the phantom cannot judge"),
            (format!("{arm}[imager]\nkind = \"served\"\n[judge]\nkind = \"served\"\n"), "arm.station"),
            (format!("{arm}station = \"127.0.0.1:1\"\n[imager]\nkind = \"served\"\n[judge]\nkind = \"operator\"\n[policy]\nkind = \"expert\"\n"), "reads the phantom's ground truth"),
            ("[imager]\nkind = \"served\"\n".to_string(), "needs [arm] driver = \"realman\""),
            ("[judge]\nkind = \"operator\"\n".to_string(), "needs [arm] driver = \"realman\""),
        ];
        for (tail, want) in cases {
            let text = format!("{MINIMAL}{tail}");
            let e = format!("{:#}", Scenario::parse(&text).expect_err(&text));
            assert!(e.contains(want), "{text}\n-> {e}");
        }
    }

    #[test]
    fn default_placement_is_the_documented_rotation() {
        let r = Placement::default()
            .base_from_phantom()
            .rotation
            .to_rotation_matrix();
        let m = r.matrix();
        let expect = nalgebra::Matrix3::new(0.0, 0.0, -1.0, -1.0, 0.0, 0.0, 0.0, 1.0, 0.0);
        assert!((m - expect).norm() < 1e-9, "{m}");
    }
}
