//! Rerun recordings of trials: the whole closed loop of each trial in one place.
//!
//! One [`Recording`] (a Rerun stream to an `.rrd` file, a spawned viewer or a running one) is
//! shared by every trial of a campaign; each trial logs through its own [`TrialRecorder`] under
//! `trials/{index}/`, so trials running in parallel never share state. Nothing here uses the
//! stream's thread-local clock: every row carries its own `sim_time` (trial clock, seconds) and
//! `step` (decisions taken so far) — rayon may run two trials on one thread, and a shared
//! "current time" would mix them up.
//!
//! Layout under `trials/{index}/` (rates are [`RecordRates`]' defaults, trial time):
//! - `info`: scenario, subject, seed and goals (static text).
//! - `world` (the arm's `base` frame, z up): `arm/<link>` the URDF's visual primitives (static)
//!   moved by the link's transform (30 Hz, a row only when the link moved); `probe`, the TCP
//!   (axes, lens footprint) with `probe/image_plane`, a quad in the probe's x-z plane textured
//!   with the current B-mode image (at most `texture_hz`, 1 Hz); `contact`, the contact point and the force the probe
//!   applies to the tissue as an arrow whose tip is the contact point (1 N =
//!   [`FORCE_ARROW_M_PER_N`], 30 Hz, empty without contact); `goal`, the active goal's probe
//!   pose with its image-plane outline (twin, 10 Hz); `phantom` (placed in `base`) with
//!   `phantom/anatomy/...`: the skin (translucent), carotids, jugulars, thyroid lobes and
//!   isthmus, trachea and spine as meshes, moved with the phantom's rigid motion and the larynx
//!   with swallowing (twin).
//! - `image/bmode`: the B-mode frame: the loop's own frames when the policy uses images (every
//!   `image_every`-th), else on the twin frames the recorder renders at `twin_image_hz`.
//! - `force/ft/force_n`, `force/ft/torque_nm`: the raw F/T reading (`sensor` frame);
//!   `force/contact/force_n`: normal force along the beam and |F| of the tare-compensated
//!   contact wrench (125 Hz); `force/contact/setpoint_n` ([`SETPOINT_HZ`], and when it changes).
//! - `goal/index` (1-based active goal) and `goal/distance` (ground truth, 1 = one tolerance;
//!   twin), 10 Hz.
//! - `log/decisions` (every decision: axis, bin, stop; each new goal), `log/safety` (every
//!   safety-monitor event), `log/trial` (how the trial ended): text logs.
//!
//! Cost: on the loop's thread the recorder appends numbers and strings to per-entity buffers;
//! every [`RecordRates::block_s`] of trial time (or [`BLOCK_WALL`] of wall time) each buffer goes
//! out as one chunk (so Rerun's threads wake a few times per second, not once per value);
//! images and the static scene are single rows. Encoding, compression and writing happen on
//! Rerun's threads. On the twin, where the policy ignores images and the loop renders none,
//! the B-mode frames are the recorder's only real work: it renders them small and seldom by
//! default (`twin_image_px`, `twin_image_hz`).
//!
//! Flush policy: each trial's buffers are sent every `block_s` of trial time and every
//! `BLOCK_WALL` of wall time, at the end of the trial and when its recorder is dropped (also
//! while a panic unwinds); Rerun's batcher hands rows to the file writer at least every 200 ms,
//! and the writer appends straight to the file (no user-space buffer). A process killed outright
//! therefore leaves a readable file holding everything up to about a second before the kill;
//! it lacks the footer (an index written on close), which `rerun rrd optimize` adds.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use anyhow::{anyhow, bail, Context, Result};
use controllers::episode::{EpisodeObserver, NoObserver, TickRecord};
use controllers::safety::{SafetyAction, SafetyEvent};
use controllers::{Decision, Frame, GoalJudge, Imager};
use nalgebra::{Isometry3, Point3, UnitQuaternion, Vector3};
use phantoms::anatomy::Group;
use phantoms::goals::{GoalTolerances, Task};
use phantoms::render::ProbeConfig;
use phantoms::{Phantom, Side, StructureKind};
use rerun::log::{PendingRow, TimeColumn};
use rerun::{AsComponents, RecordingStream, TimeCell, TimePoint};
use robot_models::{KinematicModel, LinkId, Shape};
use sim::{BModeImager, PhantomJudge, SharedTwin};

use crate::report::TrialRecord;
use crate::run::run_trial;
use crate::scenario::Scenario;
use crate::trial::{build_world, run_in_world, CampaignContext, TrialRun};

/// Timeline of the trial clock (duration, seconds from the trial start).
pub const SIM_TIME: &str = "sim_time";
/// Timeline of policy decisions taken so far (sequence).
pub const STEP: &str = "step";
/// Buffered series go out at least this often in wall time (a real arm runs at real time; a
/// crash loses at most this much).
pub const BLOCK_WALL: std::time::Duration = std::time::Duration::from_millis(500);
/// Rate of the setpoint series (it is also logged whenever it changes).
pub const SETPOINT_HZ: f64 = 10.0;
/// Length of the contact-force arrow per newton.
pub const FORCE_ARROW_M_PER_N: f64 = 0.008;

/// Where a recording goes. Any combination; at least one.
#[derive(Clone, Debug, Default)]
pub struct RecordTargets {
    /// Save to this `.rrd` file.
    pub file: Option<PathBuf>,
    /// Start a native viewer (`rerun` from PATH, or the one `scripts/install_rerun.sh` installed)
    /// and stream to it.
    pub spawn: bool,
    /// Stream to a running viewer at this gRPC URL (`rerun+http://127.0.0.1:9876/proxy`).
    pub connect: Option<String>,
}

impl RecordTargets {
    pub fn is_empty(&self) -> bool {
        self.file.is_none() && !self.spawn && self.connect.is_none()
    }
}

/// How much is logged. Lower rates make smaller files and cost less; images are always logged at
/// the policy rate divided by `image_every`.
#[derive(Clone, Debug, PartialEq)]
pub struct RecordRates {
    /// Link, probe and anatomy transforms, contact point and force arrow (Hz of trial time).
    pub links_hz: f64,
    /// F/T and force series (Hz of trial time); at or above the control rate every tick.
    pub scalars_hz: f64,
    /// Log every n-th frame the loop captures as the B-mode image (1 = every policy step).
    pub image_every: u32,
    /// On the twin, when the loop captures no frames (a policy that does not look at images):
    /// frames the recorder renders itself, per second of trial time (at policy steps).
    pub twin_image_hz: f64,
    /// Size of those frames, pixels per side (the same aperture and depth as the scenario's
    /// probe, with proportionally fewer scanlines; 256 = the probe's own image, ~5x the cost).
    pub twin_image_px: usize,
    /// Re-texture the image plane at most this often, Hz of trial time (RGB, so a texture costs
    /// three times a frame of its size).
    pub texture_hz: f64,
    /// Longest side of the image-plane texture, pixels (the frame is box-filtered down to it).
    pub texture_px: usize,
    /// Ground truth of the active goal (distance, goal pose), Hz of trial time (at policy
    /// steps; twin only).
    pub truth_hz: f64,
    /// Buffered series go out at least this often (trial time), and at least every
    /// [`BLOCK_WALL`] of wall time: bigger blocks are cheaper and smaller files, smaller ones
    /// keep a live viewer closer to the loop.
    pub block_s: f64,
}

impl Default for RecordRates {
    fn default() -> Self {
        RecordRates {
            links_hz: 30.0,
            scalars_hz: 125.0,
            image_every: 1,
            twin_image_hz: 0.5,
            twin_image_px: 128,
            texture_hz: 1.0,
            texture_px: 64,
            truth_hz: 10.0,
            block_s: 15.0,
        }
    }
}

impl RecordRates {
    pub fn validate(&self) -> Result<()> {
        let rate = |v: f64| v.is_finite() && v > 0.0 && v <= 10_000.0;
        if !rate(self.links_hz) {
            bail!(
                "record links_hz = {}: expected 0 < rate <= 10000",
                self.links_hz
            );
        }
        if !rate(self.scalars_hz) {
            bail!(
                "record scalars_hz = {}: expected 0 < rate <= 10000",
                self.scalars_hz
            );
        }
        if !rate(self.truth_hz) {
            bail!(
                "record truth_hz = {}: expected 0 < rate <= 10000",
                self.truth_hz
            );
        }
        if !rate(self.twin_image_hz) {
            bail!(
                "record twin_image_hz = {}: expected 0 < rate <= 10000",
                self.twin_image_hz
            );
        }
        if !(16..=2048).contains(&self.twin_image_px) {
            bail!(
                "record twin_image_px = {}: expected 16..=2048",
                self.twin_image_px
            );
        }
        if !rate(self.texture_hz) {
            bail!(
                "record texture_hz = {}: expected 0 < rate <= 10000",
                self.texture_hz
            );
        }
        if self.image_every == 0 {
            bail!("record image_every: expected at least 1");
        }
        if !(8..=2048).contains(&self.texture_px) {
            bail!("record texture_px = {}: expected 8..=2048", self.texture_px);
        }
        if !(self.block_s.is_finite() && self.block_s > 0.0 && self.block_s <= 60.0) {
            bail!("record block_s = {}: expected 0 < s <= 60", self.block_s);
        }
        Ok(())
    }
}

/// What the viewer's layout needs to know up front.
#[derive(Clone, Debug)]
pub struct CampaignLayout {
    /// Shown as the recording's name.
    pub name: String,
    /// Trial indices that will be recorded (one tab each).
    pub trials: Vec<u32>,
    /// Where the close-up view's camera starts (`base` frame); `None`: [`Camera::at_goal`] for
    /// the last goal of the first trial that starts.
    pub camera: Option<Camera>,
}

/// A 3D view's eye, `base` frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Camera {
    pub position: Point3<f64>,
    pub look_target: Point3<f64>,
}

impl Camera {
    /// Looking at goal `goal_index`'s image plane face-on from the elevation side and a little
    /// outside the skin (the default close-up: where a completed trial ends, for the last goal).
    pub fn at_goal(
        phantom: &Phantom,
        task: Task,
        goal_index: usize,
        base_from_phantom: &Isometry3<f64>,
    ) -> Camera {
        let goal = base_from_phantom * phantoms::goals::target_pose(phantom, task, goal_index, 0.0);
        Camera {
            look_target: goal * Point3::new(0.0, 0.0, 0.02),
            position: goal * Point3::new(0.0, -0.13, -0.05),
        }
    }
}

/// A Rerun stream shared by the trials of a campaign (cheap to clone, `Send + Sync`).
#[derive(Clone)]
pub struct Recording {
    stream: RecordingStream,
    rates: RecordRates,
    /// The layout, until it is sent: with no camera given, the first trial supplies one from
    /// its own phantom (building one just for the camera would cost a trial's set-up).
    pending_layout: Arc<std::sync::Mutex<Option<CampaignLayout>>>,
}

impl std::fmt::Debug for Recording {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Recording")
            .field("rates", &self.rates)
            .finish_non_exhaustive()
    }
}

/// The `rerun` CLI/viewer to spawn: `$SONOTWIN_RERUN`, else the cached install of
/// `scripts/install_rerun.sh` when present, else `rerun` from PATH.
pub fn rerun_executable() -> Option<PathBuf> {
    if let Some(p) = std::env::var_os("SONOTWIN_RERUN") {
        return Some(PathBuf::from(p));
    }
    let home = std::env::var_os("HOME")?;
    let cached = Path::new(&home)
        .join(".cache/sonotwin")
        .join(format!("rerun-sdk-{}", RERUN_VERSION))
        .join("bin/rerun");
    cached.is_file().then_some(cached)
}

/// The Rerun version this build logs with (the viewer must match it).
pub const RERUN_VERSION: &str = "0.36.3";

impl Recording {
    /// Opens the stream and sends the viewer layout (one tab per trial).
    pub fn open(
        targets: &RecordTargets,
        layout: &CampaignLayout,
        rates: RecordRates,
    ) -> Result<Recording> {
        rates.validate()?;
        if targets.is_empty() {
            bail!("recording: no target (expected --record FILE, --spawn or --connect)");
        }
        let stream = rerun::RecordingStreamBuilder::new("sonotwin")
            .recording_name(layout.name.clone())
            .buffered()
            .context("starting the Rerun recording stream")?;
        let mut sinks: Vec<Box<dyn rerun::sink::LogSink>> = Vec::new();
        if let Some(path) = &targets.file {
            if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
                if !dir.is_dir() {
                    bail!(
                        "--record {}: folder {} does not exist",
                        path.display(),
                        dir.display()
                    );
                }
            }
            let sink = rerun::sink::FileSink::new(path)
                .map_err(|e| anyhow!("--record {}: {e}", path.display()))?;
            sinks.push(Box::new(sink));
        }
        if targets.spawn {
            // The viewer's gRPC server binds every interface unless told otherwise.
            let mut opts = rerun::SpawnOptions {
                extra_args: vec!["--bind".into(), "127.0.0.1".into()],
                ..Default::default()
            };
            if let Some(exe) = rerun_executable() {
                opts.executable_path = Some(exe.to_string_lossy().into_owned());
            }
            let spawned = rerun::spawn(&opts).map_err(|e| {
                anyhow!("--spawn: could not start the Rerun viewer ({e}); install it with scripts/install_rerun.sh or put `rerun` {RERUN_VERSION} on PATH")
            })?;
            let url = format!("rerun+http://127.0.0.1:{}/proxy", spawned.port);
            sinks.push(Box::new(grpc_sink(&url)?));
        }
        if let Some(url) = &targets.connect {
            sinks.push(Box::new(grpc_sink(url)?));
        }
        stream.set_sinks(sinks);
        let rec = Recording {
            stream,
            rates,
            pending_layout: Arc::new(std::sync::Mutex::new(Some(layout.clone()))),
        };
        if layout.camera.is_some() {
            rec.send_pending_layout(None)?;
        }
        Ok(rec)
    }

    /// A stream of an already configured [`RecordingStream`] (tests: a memory sink).
    pub fn from_stream(stream: RecordingStream, rates: RecordRates) -> Result<Recording> {
        rates.validate()?;
        Ok(Recording {
            stream,
            rates,
            pending_layout: Arc::new(std::sync::Mutex::new(None)),
        })
    }

    /// Sends the layout if it has not been sent, with `camera` unless the layout names one.
    pub fn send_pending_layout(&self, camera: Option<Camera>) -> Result<()> {
        let layout = match self.pending_layout.lock() {
            Ok(mut p) => p.take(),
            Err(poisoned) => poisoned.into_inner().take(),
        };
        let Some(mut layout) = layout else {
            return Ok(());
        };
        if layout.camera.is_none() {
            layout.camera = camera;
        }
        send_layout(&self.stream, &layout).context("sending the viewer layout")
    }

    pub fn stream(&self) -> &RecordingStream {
        &self.stream
    }

    pub fn rates(&self) -> &RecordRates {
        &self.rates
    }

    /// A recorder for one trial, seeing the loop's records only (what a real-arm run has).
    pub fn trial(&self, info: &TrialInfo<'_>) -> TrialRecorder {
        TrialRecorder::new(self, info, None)
    }

    /// A recorder for one twin trial, also showing the phantom, the contact and the ground truth.
    pub fn twin_trial(&self, info: &TrialInfo<'_>, truth: TwinTruth) -> TrialRecorder {
        TrialRecorder::new(self, info, Some(truth))
    }

    /// Logs how trial `index` ended, at its final trial time.
    pub fn log_outcome(&self, record: &TrialRecord, end_time_s: f64) {
        let root = trial_root(record.trial);
        let o = &record.outcome;
        let goals: Vec<String> = record
            .goals
            .iter()
            .map(|g| match (g.step, g.time_s) {
                (Some(s), Some(t)) => format!("{} reached at step {s} ({t:.1} s)", g.name),
                _ => format!("{} not reached", g.name),
            })
            .collect();
        let text = format!(
            "trial {} ended: {:?} after {} steps, {:.1} s; {}; max force {:.2} N, {} safety events",
            record.trial,
            o.end,
            o.steps,
            o.end_time_s,
            goals.join(", "),
            o.forces.max_force_n,
            o.safety_events.len()
        );
        let level = match o.end {
            controllers::episode::EndReason::Completed => rerun::TextLogLevel::INFO,
            _ => rerun::TextLogLevel::WARN,
        };
        let tp = timepoint(end_time_s, o.steps);
        log_row(
            &self.stream,
            &format!("{root}/log/trial"),
            tp,
            &rerun::TextLog::new(text).with_level(level),
        );
    }

    /// Hands everything logged so far to the sinks and waits (end of a campaign).
    pub fn flush(&self) -> Result<()> {
        self.send_pending_layout(None)?;
        self.stream
            .flush_blocking()
            .map_err(|e| anyhow!("flushing the recording: {e}"))
    }
}

/// Runs trial `index` of a campaign on the twin with a [`TrialRecorder`] attached, then logs its
/// outcome. Results are identical to an unrecorded run (the recorder only reads).
pub fn record_trial(
    rec: &Recording,
    ctx: &CampaignContext,
    scenario: &Scenario,
    index: u32,
    campaign_seed: u64,
) -> Result<TrialRun> {
    if scenario.faults.link.is_some() {
        // Link faults run the trial through the driver and the protocol server, where no
        // observer is attached: only the outcome is recorded.
        let run = run_trial(ctx, scenario, index, campaign_seed, &mut NoObserver)?;
        rec.send_pending_layout(None)?;
        rec.log_outcome(&run.record, run.record.outcome.end_time_s);
        return Ok(run);
    }
    let world = build_world(ctx, scenario, index, campaign_seed)?;
    let last_goal = world.task.goal_count().saturating_sub(1);
    rec.send_pending_layout(Some(Camera::at_goal(
        &world.phantom,
        world.task,
        last_goal,
        &world.base_from_phantom,
    )))?;
    let probe = ProbeConfig::default();
    let info = TrialInfo {
        index,
        seed: world.seed,
        subject: &world.subject,
        scenario: &scenario.name,
        goal_names: &ctx.goal_names,
        model: ctx.model.clone(),
        probe: &probe,
    };
    let truth = TwinTruth {
        twin: world.twin.clone(),
        phantom: world.phantom.clone(),
        base_from_phantom: world.base_from_phantom,
        task: world.task,
        tolerances: ctx.tolerances.clone(),
    };
    let mut recorder = rec.twin_trial(&info, truth);
    let run = run_in_world(ctx, scenario, &world, &mut recorder);
    recorder.finish();
    if let Ok(r) = &run {
        rec.log_outcome(&r.record, r.record.outcome.end_time_s);
    }
    run
}

fn grpc_sink(url: &str) -> Result<rerun::sink::GrpcSink> {
    let uri: rerun::external::re_uri::RedapUri = url
        .parse()
        .map_err(|e| anyhow!("--connect {url:?}: {e} (expected rerun+http://HOST:PORT/proxy)"))?;
    let rerun::external::re_uri::RedapUri::Proxy(proxy) = uri else {
        bail!("--connect {url:?}: not a proxy URL (expected rerun+http://HOST:PORT/proxy)");
    };
    Ok(rerun::sink::GrpcSink::new(proxy))
}

/// One tab per trial. Left: a close-up of the probe on the neck (anatomy, image plane, contact,
/// goal) over the whole arm and the B-mode image; right: forces, goal distance and the logs.
/// Panels start collapsed and the time cursor follows the newest data (the end of a file).
fn layout_blueprint(
    trials: &[u32],
) -> (rerun::blueprint::Blueprint, Vec<(u32, rerun::EntityPath)>) {
    use rerun::blueprint::components::{PanelState, PlayState};
    use rerun::blueprint::{
        Blueprint, BlueprintPanel, ContainerLike, Horizontal, SelectionPanel, Spatial2DView,
        Spatial3DView, Tabs, TextLogView, TimePanel, TimeSeriesView, Vertical,
    };
    let mut closeups = Vec::new();
    let tabs: Vec<ContainerLike> = trials
        .iter()
        .map(|&i| {
            let root = trial_root(i);
            let closeup = Spatial3DView::new(format!("trial {i}: probe on the neck"))
                .with_origin(format!("{root}/world"))
                .with_contents([
                    format!("{root}/world/phantom/**"),
                    format!("{root}/world/probe/**"),
                    format!("{root}/world/contact/**"),
                    format!("{root}/world/goal/**"),
                ]);
            let closeup: ContainerLike = closeup.into();
            if let ContainerLike::View(v) = &closeup {
                closeups.push((i, v.blueprint_path()));
            }
            let arm =
                Spatial3DView::new(format!("trial {i}: arm")).with_origin(format!("{root}/world"));
            let left = Vertical::new([
                closeup,
                Horizontal::new([
                    arm.into(),
                    Spatial2DView::new("B-mode")
                        .with_origin(format!("{root}/image"))
                        .into(),
                ])
                .into(),
            ])
            .with_row_shares([3.0, 2.0]);
            let right = Vertical::new([
                TimeSeriesView::new("contact force (N)")
                    .with_origin(format!("{root}/force/contact"))
                    .into(),
                TimeSeriesView::new("F/T sensor")
                    .with_origin(format!("{root}/force/ft"))
                    .into(),
                TimeSeriesView::new("goal distance (ground truth)")
                    .with_origin(format!("{root}/goal"))
                    .into(),
                TextLogView::new("decisions and safety")
                    .with_origin(format!("{root}/log"))
                    .into(),
            ])
            .with_row_shares([2.0, 2.0, 1.5, 2.5]);
            Horizontal::new([left.into(), right.into()])
                .with_column_shares([3.0, 2.0])
                .with_name(format!("trial {i}"))
                .into()
        })
        .collect();
    let blueprint = Blueprint::new(Tabs::new(tabs))
        .with_auto_views(false)
        .with_blueprint_panel(BlueprintPanel::from_state(PanelState::Collapsed))
        .with_selection_panel(SelectionPanel::from_state(PanelState::Collapsed))
        .with_time_panel(
            TimePanel::new()
                .with_state(PanelState::Collapsed)
                .with_timeline(SIM_TIME)
                .with_play_state(PlayState::Following),
        );
    (blueprint, closeups)
}

/// Sends the layout with view properties the Rust blueprint API does not set (the close-up's
/// eye): the blueprint is captured in memory, the properties are added to the same blueprint
/// store, and the whole is sent before the activation command.
fn send_layout(stream: &RecordingStream, layout: &CampaignLayout) -> Result<()> {
    use rerun::external::re_log_types::LogMsg;
    use rerun::external::re_sdk_types::blueprint::archetypes::EyeControls3D;
    let (blueprint, closeups) = layout_blueprint(&layout.trials);
    let (capture, storage) = rerun::RecordingStreamBuilder::new("sonotwin")
        .send_properties(false)
        .memory()?;
    blueprint.send(
        &capture,
        rerun::blueprint::BlueprintActivation {
            make_active: true,
            make_default: true,
        },
    )?;
    capture.flush_blocking()?;
    let mut cmd = None;
    let mut msgs = Vec::new();
    for m in storage.take() {
        match m {
            LogMsg::BlueprintActivationCommand(c) => cmd = Some(c),
            other => msgs.push(other),
        }
    }
    let cmd = cmd.ok_or_else(|| anyhow!("the blueprint API produced no activation command"))?;
    msgs.retain(|m| m.store_id() == &cmd.blueprint_id);
    if let Some(camera) = &layout.camera {
        let (extra, extra_storage) =
            rerun::RecordingStreamBuilder::from_store_id(&cmd.blueprint_id)
                .send_properties(false)
                .memory()?;
        extra.set_time_sequence("blueprint", 0);
        let f = |p: &Point3<f64>| [p.x as f32, p.y as f32, p.z as f32];
        for (_, view) in &closeups {
            extra.log(
                format!("{view}/EyeControls3D"),
                &EyeControls3D::new()
                    .with_position(f(&camera.position))
                    .with_look_target(f(&camera.look_target))
                    .with_eye_up([0.0f32, 0.0, 1.0]),
            )?;
        }
        extra.flush_blocking()?;
        msgs.extend(extra_storage.take().into_iter().filter(|m| {
            m.store_id() == &cmd.blueprint_id && !matches!(m, LogMsg::SetStoreInfo(_))
        }));
    }
    stream.send_blueprint(msgs, cmd);
    Ok(())
}

/// Entity path of trial `index`.
pub fn trial_root(index: u32) -> String {
    format!("trials/{index}")
}

fn timepoint(time_s: f64, step: u64) -> TimePoint {
    TimePoint::default()
        .with_index(SIM_TIME, TimeCell::from_duration_nanos(nanos(time_s)))
        .with_index(STEP, TimeCell::from_sequence(step as i64))
}

fn nanos(time_s: f64) -> i64 {
    (time_s * 1e9).round() as i64
}

fn log_row<AS: ?Sized + AsComponents>(
    stream: &RecordingStream,
    path: &str,
    tp: TimePoint,
    what: &AS,
) {
    let row = PendingRow::from_iter(tp, what.as_serialized_batches());
    stream.record_row(path.into(), row, false);
}

fn log_static<AS: ?Sized + AsComponents>(stream: &RecordingStream, path: &str, what: &AS) {
    if let Err(e) = stream.log_static(path, what) {
        warn_once(&format!("recording {path}: {e}"));
    }
}

fn warn_once(message: &str) {
    static WARNED: std::sync::Once = std::sync::Once::new();
    WARNED.call_once(|| tracing::warn!("{message} (further recording errors are not reported)"));
}

/// What a trial's recorder is told about the trial.
pub struct TrialInfo<'a> {
    pub index: u32,
    pub seed: u64,
    pub subject: &'a str,
    pub scenario: &'a str,
    pub goal_names: &'a [String],
    pub model: Arc<KinematicModel>,
    pub probe: &'a ProbeConfig,
}

/// Ground truth only the twin has: the twin itself, the phantom and the goal judge.
pub struct TwinTruth {
    pub twin: SharedTwin,
    pub phantom: Arc<Phantom>,
    pub base_from_phantom: Isometry3<f64>,
    pub task: Task,
    pub tolerances: GoalTolerances,
}

/// One link drawn in the scene.
struct LinkEntity {
    path: String,
    id: LinkId,
}

/// Time columns of a buffered block.
#[derive(Default)]
struct Times {
    time_s: Vec<f64>,
    step: Vec<i64>,
}

impl Times {
    fn push(&mut self, time_s: f64, step: u64) {
        self.time_s.push(time_s);
        self.step.push(step as i64);
    }
    fn len(&self) -> usize {
        self.time_s.len()
    }
    fn columns(&self) -> [TimeColumn; 2] {
        [
            TimeColumn::new_duration_secs(SIM_TIME, self.time_s.iter().copied()),
            TimeColumn::new_sequence(STEP, self.step.iter().copied()),
        ]
    }
    fn clear(&mut self) {
        self.time_s.clear();
        self.step.clear();
    }
}

/// Whether a sample is due at `t` on a `rate_hz` schedule, advancing `next` if so: samples land
/// on the schedule's grid (no drift from ticks that miss it slightly), and a schedule that falls
/// behind (a gap in the calls) restarts rather than bursting.
fn due(next: &mut f64, t: f64, rate_hz: f64) -> bool {
    if t + 1e-9 < *next {
        return false;
    }
    let period = 1.0 / rate_hz;
    *next = if next.is_finite() {
        (*next + period).max(t - period)
    } else {
        t + period
    };
    true
}

/// Sends one block of rows of `path` as a chunk.
fn send_block<I>(
    stream: &RecordingStream,
    path: &str,
    times: &Times,
    columns: rerun::SerializationResult<I>,
) where
    I: Iterator<Item = rerun::SerializedComponentColumn>,
{
    match columns {
        Ok(cols) => {
            if let Err(e) = stream.send_columns(path, times.columns(), cols) {
                warn_once(&format!("recording {path}: {e}"));
            }
        }
        Err(e) => warn_once(&format!("recording {path}: {e}")),
    }
}

/// A buffered series of scalars (`width` values per row: a multi-line plot).
struct ScalarSeries {
    path: String,
    width: usize,
    times: Times,
    values: Vec<f64>,
}

impl ScalarSeries {
    fn new(path: String, width: usize) -> Self {
        ScalarSeries {
            path,
            width,
            times: Times::default(),
            values: Vec::new(),
        }
    }
    fn push(&mut self, time_s: f64, step: u64, values: &[f64]) {
        debug_assert_eq!(values.len(), self.width);
        self.times.push(time_s, step);
        self.values.extend_from_slice(values);
    }
    fn send(&mut self, stream: &RecordingStream) {
        let n = self.times.len();
        if n == 0 {
            return;
        }
        let cols = rerun::Scalars::new(self.values.iter().copied())
            .columns(std::iter::repeat_n(self.width, n));
        send_block(stream, &self.path, &self.times, cols);
        self.times.clear();
        self.values.clear();
    }
}

/// A buffered series of transforms (translation, optionally rotation). A pose equal to the
/// last one logged (in f32) adds no row: a transform holds until the next one.
struct PoseSeries {
    path: String,
    times: Times,
    translations: Vec<[f32; 3]>,
    rotations: Option<Vec<rerun::Quaternion>>,
    last: Option<([f32; 3], [f32; 4])>,
}

impl PoseSeries {
    fn new(path: String, rotations: bool) -> Self {
        PoseSeries {
            path,
            times: Times::default(),
            translations: Vec::new(),
            rotations: rotations.then(Vec::new),
            last: None,
        }
    }
    fn push(&mut self, time_s: f64, step: u64, pose: &Isometry3<f64>) {
        let (tr, q) = (translation(pose), quaternion(&pose.rotation));
        if self.last == Some((tr, q.xyzw())) {
            return;
        }
        self.last = Some((tr, q.xyzw()));
        self.times.push(time_s, step);
        self.translations.push(tr);
        if let Some(r) = &mut self.rotations {
            r.push(q);
        }
    }
    fn send(&mut self, stream: &RecordingStream) {
        if self.times.len() == 0 {
            return;
        }
        let mut t = rerun::Transform3D::update_fields()
            .with_many_translation(self.translations.iter().copied());
        if let Some(r) = &self.rotations {
            t = t.with_many_quaternion(r.iter().copied());
        }
        send_block(stream, &self.path, &self.times, t.columns_of_unit_batches());
        self.times.clear();
        self.translations.clear();
        if let Some(r) = &mut self.rotations {
            r.clear();
        }
    }
}

/// A buffered text log.
struct TextSeries {
    path: String,
    times: Times,
    texts: Vec<String>,
    levels: Vec<&'static str>,
}

impl TextSeries {
    fn new(path: String) -> Self {
        TextSeries {
            path,
            times: Times::default(),
            texts: Vec::new(),
            levels: Vec::new(),
        }
    }
    fn push(&mut self, time_s: f64, step: u64, text: String, level: &'static str) {
        self.times.push(time_s, step);
        self.texts.push(text);
        self.levels.push(level);
    }
    fn send(&mut self, stream: &RecordingStream) {
        if self.times.len() == 0 {
            return;
        }
        let log = rerun::TextLog::update_fields()
            .with_many_text(self.texts.drain(..))
            .with_many_level(self.levels.drain(..));
        send_block(
            stream,
            &self.path,
            &self.times,
            log.columns_of_unit_batches(),
        );
        self.times.clear();
    }
}

/// The contact point and force arrow: one or no instance per row (none after lift-off).
struct ContactSeries {
    path: String,
    times: Times,
    lengths: Vec<usize>,
    points: Vec<[f32; 3]>,
    origins: Vec<[f32; 3]>,
    vectors: Vec<[f32; 3]>,
}

impl ContactSeries {
    fn push(&mut self, time_s: f64, step: u64, contact: Option<([f32; 3], [f32; 3], [f32; 3])>) {
        self.times.push(time_s, step);
        match contact {
            Some((p, o, v)) => {
                self.lengths.push(1);
                self.points.push(p);
                self.origins.push(o);
                self.vectors.push(v);
            }
            None => self.lengths.push(0),
        }
    }
    fn send(&mut self, stream: &RecordingStream) {
        if self.times.len() == 0 {
            return;
        }
        // Point and arrow on one entity: one chunk.
        let lengths = self.lengths.clone();
        let points = rerun::Points3D::update_fields()
            .with_positions(self.points.drain(..))
            .columns(lengths.clone());
        let arrows = rerun::Arrows3D::update_fields()
            .with_origins(self.origins.drain(..))
            .with_vectors(self.vectors.drain(..))
            .columns(lengths);
        send_block(
            stream,
            &self.path,
            &self.times,
            points.and_then(|p| arrows.map(|a| p.chain(a))),
        );
        self.times.clear();
        self.lengths.clear();
    }
}

/// Everything a trial buffers between sends.
struct Blocks {
    ft_force: ScalarSeries,
    ft_torque: ScalarSeries,
    contact_force: ScalarSeries,
    setpoint: ScalarSeries,
    /// Links (in `TrialRecorder::links` order), then the probe TCP.
    poses: Vec<PoseSeries>,
    anatomy: PoseSeries,
    larynx: PoseSeries,
    contact: ContactSeries,
    goal_index: ScalarSeries,
    goal_distance: ScalarSeries,
    goal_pose: PoseSeries,
    decisions: TextSeries,
    safety: TextSeries,
}

impl Blocks {
    fn new(root: &str, links: &[LinkEntity]) -> Blocks {
        let p = |rel: &str| format!("{root}/{rel}");
        let mut poses: Vec<PoseSeries> = links
            .iter()
            .map(|l| PoseSeries::new(l.path.clone(), true))
            .collect();
        poses.push(PoseSeries::new(p("world/probe"), true));
        Blocks {
            ft_force: ScalarSeries::new(p("force/ft/force_n"), 3),
            ft_torque: ScalarSeries::new(p("force/ft/torque_nm"), 3),
            contact_force: ScalarSeries::new(p("force/contact/force_n"), 2),
            setpoint: ScalarSeries::new(p("force/contact/setpoint_n"), 1),
            poses,
            anatomy: PoseSeries::new(p("world/phantom/anatomy"), true),
            larynx: PoseSeries::new(p("world/phantom/anatomy/larynx"), false),
            contact: ContactSeries {
                path: p("world/contact"),
                times: Times::default(),
                lengths: Vec::new(),
                points: Vec::new(),
                origins: Vec::new(),
                vectors: Vec::new(),
            },
            goal_index: ScalarSeries::new(p("goal/index"), 1),
            goal_distance: ScalarSeries::new(p("goal/distance"), 1),
            goal_pose: PoseSeries::new(p("world/goal"), true),
            decisions: TextSeries::new(p("log/decisions")),
            safety: TextSeries::new(p("log/safety")),
        }
    }

    fn send(&mut self, s: &RecordingStream) {
        self.ft_force.send(s);
        self.ft_torque.send(s);
        self.contact_force.send(s);
        self.setpoint.send(s);
        for p in &mut self.poses {
            p.send(s);
        }
        self.anatomy.send(s);
        self.larynx.send(s);
        self.contact.send(s);
        self.goal_index.send(s);
        self.goal_distance.send(s);
        self.goal_pose.send(s);
        self.decisions.send(s);
        self.safety.send(s);
    }
}

/// The [`EpisodeObserver`] that logs one trial.
///
/// On the loop's thread it only appends numbers and strings to per-entity buffers (and, on the
/// twin, renders a frame at `twin_image_hz`); every `block_s` of trial time the buffers go out
/// as one chunk per entity, so the stream's threads wake a few times per simulated second
/// rather than once per value.
pub struct TrialRecorder {
    stream: RecordingStream,
    rates: RecordRates,
    root: String,
    model: Arc<KinematicModel>,
    links: Vec<LinkEntity>,
    truth: Option<TwinTruth>,
    judge: Option<PhantomJudge>,
    /// Renders frames on the twin when the loop does not (a policy that ignores images).
    imager: Option<BModeImager>,
    /// The loop delivers frames: log those, render none.
    frames_arrive: bool,
    next_image_s: f64,
    goal_names: Vec<String>,
    /// Decisions so far (the `step` timeline).
    step: u64,
    goal_index: Option<usize>,
    next_tick_s: f64,
    next_pose_s: f64,
    frames_seen: u64,
    images_logged: u64,
    block_start_s: f64,
    block_wall: std::time::Instant,
    ticks_seen: u64,
    blocks: Blocks,
    last_lift: Option<[f32; 3]>,
    last_setpoint: Option<f64>,
    next_setpoint_s: f64,
    next_truth_s: f64,
    next_texture_s: f64,
    image_path: String,
    plane_path: String,
}

impl TrialRecorder {
    fn new(rec: &Recording, info: &TrialInfo<'_>, truth: Option<TwinTruth>) -> TrialRecorder {
        let root = trial_root(info.index);
        let model = info.model.clone();
        let links: Vec<LinkEntity> = model
            .links_in_tree_order()
            .iter()
            .filter(|&&id| !model.link(id).visual.is_empty())
            .map(|&id| LinkEntity {
                path: format!("{root}/world/arm/{}", sanitize(&model.link(id).name)),
                id,
            })
            .collect();
        let judge = truth.as_ref().map(|t| {
            PhantomJudge::new(
                t.twin.clone(),
                t.phantom.clone(),
                t.task,
                t.tolerances.clone(),
                t.base_from_phantom,
            )
        });
        let preview = preview_probe(info.probe, rec.rates.twin_image_px);
        let imager = truth.as_ref().and_then(|t| {
            BModeImager::new(
                t.twin.clone(),
                t.phantom.clone(),
                preview.clone(),
                t.base_from_phantom,
            )
            .ok()
        });
        let blocks = Blocks::new(&root, &links);
        let mut r = TrialRecorder {
            stream: rec.stream.clone(),
            rates: rec.rates.clone(),
            image_path: format!("{root}/image/bmode"),
            plane_path: format!("{root}/world/probe/image_plane"),
            root,
            model,
            links,
            truth,
            judge,
            imager,
            frames_arrive: false,
            next_image_s: f64::NEG_INFINITY,
            goal_names: info.goal_names.to_vec(),
            step: 0,
            goal_index: None,
            next_tick_s: f64::NEG_INFINITY,
            next_pose_s: f64::NEG_INFINITY,
            frames_seen: 0,
            images_logged: 0,
            block_start_s: 0.0,
            block_wall: std::time::Instant::now(),
            ticks_seen: 0,
            blocks,
            last_lift: None,
            last_setpoint: None,
            next_setpoint_s: f64::NEG_INFINITY,
            next_truth_s: f64::NEG_INFINITY,
            next_texture_s: f64::NEG_INFINITY,
        };
        r.log_scene(info);
        r
    }

    fn path(&self, rel: &str) -> String {
        format!("{}/{rel}", self.root)
    }

    /// Everything that does not change during the trial.
    fn log_scene(&mut self, info: &TrialInfo<'_>) {
        let s = &self.stream;
        let root = &self.root;
        log_static(
            s,
            &format!("{root}/world"),
            &rerun::ViewCoordinates::RIGHT_HAND_Z_UP(),
        );
        log_static(
            s,
            &format!("{root}/info"),
            &rerun::TextDocument::from_markdown(format!(
                "# Trial {}\n\n- scenario: `{}`\n- subject: `{}`\n- trial seed: `{}`\n- goals: {}\n",
                info.index,
                info.scenario,
                info.subject,
                info.seed,
                info.goal_names.join(" -> ")
            )),
        );
        for link in &self.links {
            if let Some(batches) = link_visuals(&self.model.link(link.id).visual) {
                if let Err(e) = s.log_serialized_batches(link.path.as_str(), true, batches) {
                    warn_once(&format!("recording {}: {e}", link.path));
                }
            }
        }
        // The probe TCP and its image plane: a quad in the probe's x-z plane, columns along +x,
        // rows along +z (depth), as conventions.md defines the image.
        let probe = format!("{root}/world/probe");
        log_static(s, &probe, &rerun::TransformAxes3D::new(0.02));
        // The lens footprint (the close-up leaves the probe housing out: it hides the plane).
        if let Some(face) = self.model.probe_face() {
            let (hx, hy) = (face.half_length_x_m as f32, face.half_width_y_m as f32);
            log_static(
                s,
                &format!("{probe}/face"),
                &rerun::LineStrips3D::new([[
                    [-hx, -hy, 0.0],
                    [hx, -hy, 0.0],
                    [hx, hy, 0.0],
                    [-hx, hy, 0.0],
                    [-hx, -hy, 0.0],
                ]])
                .with_colors([rerun::Color::from_rgb(30, 30, 30)])
                .with_radii([0.0008f32]),
            );
        }
        let half = (info.probe.aperture_m() / 2.0) as f32;
        let depth = info.probe.depth_m as f32;
        log_static(
            s,
            &format!("{probe}/image_plane"),
            &rerun::Mesh3D::new([
                [-half, 0.0, 0.0],
                [half, 0.0, 0.0],
                [half, 0.0, depth],
                [-half, 0.0, depth],
            ])
            .with_triangle_indices([[0, 1, 2], [0, 2, 3]])
            .with_vertex_normals([[0.0, -1.0, 0.0]; 4])
            .with_vertex_texcoords([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
            .with_face_rendering(rerun::components::MeshFaceRendering::DoubleSided),
        );
        // Until the first frame: a dark plane.
        log_row(
            s,
            &format!("{probe}/image_plane"),
            timepoint(0.0, 0),
            &rerun::Mesh3D::update_fields().with_albedo_texture(
                rerun::ImageFormat::rgb8([2, 2]),
                rerun::components::ImageBuffer::from(vec![20u8; 12]),
            ),
        );
        let contact: Vec<_> = rerun::Points3D::update_fields()
            .with_colors([rerun::Color::from_rgb(255, 230, 0)])
            .with_radii([0.0035f32])
            .as_serialized_batches()
            .into_iter()
            .chain(
                rerun::Arrows3D::update_fields()
                    .with_colors([rerun::Color::from_rgb(255, 200, 0)])
                    .with_radii([0.0025f32])
                    .as_serialized_batches(),
            )
            .collect();
        let contact_path = format!("{root}/world/contact");
        if let Err(e) = s.log_serialized_batches(contact_path.as_str(), true, contact) {
            warn_once(&format!("recording {contact_path}: {e}"));
        }
        // Series styles.
        let series = |rel: &str, names: &[&str], colors: &[[u8; 3]]| {
            log_static(
                s,
                &format!("{root}/{rel}"),
                &rerun::SeriesLines::new()
                    .with_names(names.iter().map(|n| n.to_string()))
                    .with_colors(
                        colors
                            .iter()
                            .map(|c| rerun::Color::from_rgb(c[0], c[1], c[2])),
                    ),
            );
        };
        let xyz = [[230, 60, 60], [60, 180, 60], [60, 110, 230]];
        series("force/ft/force_n", &["fx (N)", "fy (N)", "fz (N)"], &xyz);
        series(
            "force/ft/torque_nm",
            &["tx (N m)", "ty (N m)", "tz (N m)"],
            &xyz,
        );
        series(
            "force/contact/force_n",
            &["normal (N)", "|F| (N)"],
            &[[240, 140, 20], [150, 150, 150]],
        );
        series(
            "force/contact/setpoint_n",
            &["setpoint (N)"],
            &[[40, 40, 200]],
        );
        series("goal/index", &["active goal"], &[[120, 120, 120]]);
        series(
            "goal/distance",
            &["goal distance (tolerances)"],
            &[[200, 40, 160]],
        );
        if self.truth.is_some() {
            self.log_phantom();
            log_static(
                s,
                &format!("{root}/world/goal"),
                &rerun::TransformAxes3D::new(0.03),
            );
            log_static(
                s,
                &format!("{root}/world/goal/image_plane"),
                &rerun::LineStrips3D::new([[
                    [-half, 0.0, 0.0],
                    [half, 0.0, 0.0],
                    [half, 0.0, depth],
                    [-half, 0.0, depth],
                    [-half, 0.0, 0.0],
                ]])
                .with_colors([rerun::Color::from_rgb(60, 230, 120)])
                .with_radii([0.0006f32]),
            );
        }
    }

    /// The anatomy as meshes at rest; its motion is logged as transforms of `anatomy` (rigid)
    /// and `anatomy/larynx` (swallowing).
    fn log_phantom(&self) {
        let Some(t) = &self.truth else { return };
        let s = &self.stream;
        let phantom_path = self.path("world/phantom");
        log_static(s, &phantom_path, &transform(&t.base_from_phantom));
        let skin = skin_mesh(&t.phantom.anatomy().skin);
        log_static(
            s,
            &format!("{phantom_path}/anatomy/skin"),
            &skin
                .with_albedo_factor(rerun::Rgba32::from_unmultiplied_rgba(235, 190, 160, 40))
                .with_face_rendering(rerun::components::MeshFaceRendering::Front),
        );
        for st in &t.phantom.anatomy().structures {
            let Some((name, color)) = structure_style(st.kind) else {
                continue;
            };
            let group = st.group;
            let mut verts: Vec<[f32; 3]> = Vec::new();
            let mut tris: Vec<[u32; 3]> = Vec::new();
            // Long chains of overlapping pieces (vessels, trachea, spine) are drawn without
            // their rounded caps, which the neighbours hide: a third of the vertices.
            let cap_rings = if st.pieces.len() > CHAIN_PIECES { 0 } else { 2 };
            for piece in &st.pieces {
                capsule_mesh(piece, cap_rings, &mut verts, &mut tris);
            }
            if tris.is_empty() {
                continue;
            }
            let sub = match group {
                Group::Static => "anatomy",
                Group::Laryngeal => "anatomy/larynx",
            };
            log_static(
                s,
                &format!("{phantom_path}/{sub}/{name}"),
                &mesh_of(verts, tris).with_albedo_factor(color),
            );
        }
    }

    /// Links, probe, anatomy motion, contact point and force arrow, at `links_hz`.
    fn record_poses(&mut self, tick: &TickRecord<'_>, state: &controllers::ArmState) {
        let (t, step) = (tick.time_s, self.step);
        let seg = self.model.segment_poses(&state.joint_positions_rad);
        for (k, l) in self.links.iter().enumerate() {
            let pose = seg[self.model.link_segment(l.id)] * self.model.link_offset(l.id);
            self.blocks.poses[k].push(t, step, &pose);
        }
        let probe_k = self.links.len();
        self.blocks.poses[probe_k].push(t, step, &state.tcp_pose);

        // The force the probe applies to the tissue (the opposite of the contact wrench on the
        // probe), in base axes, drawn outside the tissue with its tip on the contact point.
        let force_base = state.tcp_pose.rotation * (-tick.contact.force_n);
        let arrow = force_base * FORCE_ARROW_M_PER_N;
        let tcp = Point3::from(state.tcp_pose.translation.vector);
        let (point, touching) = match &self.truth {
            Some(truth) => {
                let phantom = &truth.phantom;
                self.blocks.anatomy.push(t, step, &phantom.anatomy_pose(t));
                let lift = f32x3(&phantom.group_offset(Group::Laryngeal, t));
                if self.last_lift != Some(lift) {
                    self.last_lift = Some(lift);
                    self.blocks.larynx.push(
                        t,
                        step,
                        &Isometry3::translation(
                            f64::from(lift[0]),
                            f64::from(lift[1]),
                            f64::from(lift[2]),
                        ),
                    );
                }
                let c = *truth.twin.borrow().last_contact();
                (c.contact_point_base.unwrap_or(tcp), c.in_contact)
            }
            None => (tcp, tick.normal_force_n > 0.2),
        };
        self.blocks.contact.push(
            t,
            step,
            touching.then(|| {
                (
                    f32x3(&point.coords),
                    f32x3(&(point.coords - arrow)),
                    f32x3(&arrow),
                )
            }),
        );
    }

    fn goal_name(&self, k: usize) -> String {
        self.goal_names
            .get(k)
            .cloned()
            .unwrap_or_else(|| format!("goal {}", k + 1))
    }

    /// Per policy step: the active goal, its ground truth, and (twin, when the loop renders no
    /// frames) a frame of our own.
    fn policy_step(&mut self, time_s: f64, step: u64, goal_index: usize) {
        if self.goal_index != Some(goal_index) {
            self.goal_index = Some(goal_index);
            let text = format!("goal {}: {}", goal_index + 1, self.goal_name(goal_index));
            self.blocks
                .decisions
                .push(time_s, step, text, rerun::TextLogLevel::INFO);
        }
        let truth_due = due(&mut self.next_truth_s, time_s, self.rates.truth_hz);
        if truth_due {
            self.blocks
                .goal_index
                .push(time_s, step, &[goal_index as f64 + 1.0]);
        }
        if let Some(judge) = self.judge.as_mut().filter(|_| truth_due) {
            if let Some(gt) = judge.ground_truth(goal_index) {
                self.blocks
                    .goal_distance
                    .push(time_s, step, &[gt.goal_distance]);
                self.blocks.goal_pose.push(time_s, step, &gt.goal_tcp_pose);
            }
        }
        if !self.frames_arrive && due(&mut self.next_image_s, time_s, self.rates.twin_image_hz) {
            let frame = self.imager.as_mut().and_then(|im| im.capture().ok());
            if let Some(frame) = frame {
                self.log_frame(&frame);
            }
        }
    }

    /// The B-mode image, and at most at `texture_hz` the image plane's texture (rows: a few
    /// per second, each a frame).
    fn log_frame(&mut self, frame: &Frame) {
        if frame.pixels.len() != frame.width * frame.height {
            return;
        }
        let tp = timepoint(frame.time_s, self.step);
        log_row(
            &self.stream,
            &self.image_path,
            tp.clone(),
            &rerun::Image::from_l8(
                frame.pixels.clone(),
                [frame.width as u32, frame.height as u32],
            ),
        );
        if due(
            &mut self.next_texture_s,
            frame.time_s,
            self.rates.texture_hz,
        ) {
            let (rgb, w, h) = texture_rgb(frame, self.rates.texture_px);
            log_row(
                &self.stream,
                &self.plane_path,
                tp,
                &rerun::Mesh3D::update_fields().with_albedo_texture(
                    rerun::ImageFormat::rgb8([w as u32, h as u32]),
                    rerun::components::ImageBuffer::from(rgb),
                ),
            );
        }
        self.images_logged += 1;
    }

    /// Sends what is buffered (the end of a trial; also on drop).
    pub fn finish(&mut self) {
        self.blocks.send(&self.stream);
    }
}

impl Drop for TrialRecorder {
    fn drop(&mut self) {
        self.blocks.send(&self.stream);
    }
}

impl EpisodeObserver for TrialRecorder {
    fn on_tick(&mut self, tick: &TickRecord<'_>) {
        let t = tick.time_s;
        if due(&mut self.next_tick_s, t, self.rates.scalars_hz) {
            let b = &mut self.blocks;
            if let Some(ft) = tick.ft {
                let (f, m) = (ft.wrench.force_n, ft.wrench.torque_nm);
                b.ft_force.push(t, self.step, &[f.x, f.y, f.z]);
                b.ft_torque.push(t, self.step, &[m.x, m.y, m.z]);
                b.contact_force.push(
                    t,
                    self.step,
                    &[tick.normal_force_n, tick.contact.force_n.norm()],
                );
            }
            if let Some(sp) = tick.setpoint_n {
                // A setpoint rarely changes: a sample when it does and at SETPOINT_HZ.
                let changed = self.last_setpoint != Some(sp);
                if due(&mut self.next_setpoint_s, t, SETPOINT_HZ) || changed {
                    self.last_setpoint = Some(sp);
                    b.setpoint.push(t, self.step, &[sp]);
                }
            }
        }
        if let Some(state) = tick.state {
            if due(&mut self.next_pose_s, t, self.rates.links_hz) {
                self.record_poses(tick, state);
            }
        }
        // Every 4th tick is often enough to look at the wall clock.
        if t - self.block_start_s >= self.rates.block_s
            || (self.ticks_seen % 4 == 0 && self.block_wall.elapsed() >= BLOCK_WALL)
        {
            self.blocks.send(&self.stream);
            self.block_start_s = t;
            self.block_wall = std::time::Instant::now();
        }
        self.ticks_seen += 1;
    }

    fn wants_frames(&self) -> bool {
        // On the twin the recorder renders its own frames at `twin_image_hz` (the loop then
        // renders none for a policy that does not look at images); elsewhere it logs the loop's.
        self.imager.is_none()
    }

    fn on_frame(&mut self, frame: &Frame, _goal_index: usize) {
        self.frames_arrive = true;
        self.frames_seen += 1;
        if (self.frames_seen - 1) % u64::from(self.rates.image_every) == 0 {
            self.log_frame(frame);
        }
    }

    fn on_decision(&mut self, time_s: f64, step: u64, decision: &Decision, goal_index: usize) {
        self.policy_step(time_s, step, goal_index);
        let (text, level) = if decision.stop {
            (
                format!(
                    "step {step}: STOP (goal {} {} reached?)",
                    goal_index + 1,
                    self.goal_name(goal_index)
                ),
                rerun::TextLogLevel::WARN,
            )
        } else {
            (
                format!(
                    "step {step}: {} {} (goal {})",
                    decision.axis.name(),
                    decision.bin.name(),
                    goal_index + 1
                ),
                rerun::TextLogLevel::DEBUG,
            )
        };
        self.blocks.decisions.push(time_s, step, text, level);
        self.step = step + 1;
    }

    fn on_safety_event(&mut self, event: &SafetyEvent) {
        let level = match event.action {
            SafetyAction::Warn => rerun::TextLogLevel::WARN,
            SafetyAction::Retract | SafetyAction::Stop => rerun::TextLogLevel::ERROR,
        };
        self.blocks
            .safety
            .push(event.time_s, self.step, format!("safety: {event}"), level);
    }
}

/// A link's visual primitives as one static row of its own entity (the link frame): every
/// shape an instance with its URDF origin, so a link costs one chunk however many shapes it has.
/// Meshes are not drawn (the shipped model has none).
fn link_visuals(
    visuals: &[robot_models::LinkShape],
) -> Option<Vec<rerun::SerializedComponentBatch>> {
    #[derive(Default)]
    struct Set {
        sizes: Vec<[f32; 3]>,
        lengths: Vec<f32>,
        radii: Vec<f32>,
        centers: Vec<[f32; 3]>,
        rotations: Vec<rerun::Quaternion>,
        colors: Vec<rerun::Color>,
    }
    let (mut boxes, mut cylinders, mut capsules, mut spheres) = (
        Set::default(),
        Set::default(),
        Set::default(),
        Set::default(),
    );
    for v in visuals {
        let color = v
            .rgba
            .map(|c| {
                rerun::Color::from_unmultiplied_rgba(
                    unit_u8(c[0]),
                    unit_u8(c[1]),
                    unit_u8(c[2]),
                    unit_u8(c[3]),
                )
            })
            .unwrap_or(rerun::Color::from_rgb(190, 190, 196));
        let add = |set: &mut Set, origin: &Isometry3<f64>| {
            set.centers.push(translation(origin));
            set.rotations.push(quaternion(&origin.rotation));
            set.colors.push(color);
        };
        match &v.shape {
            Shape::Box { half_extents_m } => {
                boxes.sizes.push(f32x3(half_extents_m));
                add(&mut boxes, &v.origin);
            }
            Shape::Cylinder {
                radius_m,
                half_length_m,
            } => {
                cylinders.lengths.push((2.0 * half_length_m) as f32);
                cylinders.radii.push(*radius_m as f32);
                add(&mut cylinders, &v.origin);
            }
            Shape::Capsule {
                radius_m,
                half_length_m,
            } => {
                // Rerun's capsule starts at its origin; URDF's is centred.
                capsules.lengths.push((2.0 * half_length_m) as f32);
                capsules.radii.push(*radius_m as f32);
                let start = v.origin * Isometry3::translation(0.0, 0.0, -half_length_m);
                add(&mut capsules, &start);
            }
            Shape::Sphere { radius_m } => {
                spheres.sizes.push([*radius_m as f32; 3]);
                add(&mut spheres, &v.origin);
            }
            Shape::Mesh { .. } => {}
        }
    }
    let mut out = Vec::new();
    if !boxes.centers.is_empty() {
        out.extend(
            rerun::Boxes3D::from_half_sizes(boxes.sizes)
                .with_centers(boxes.centers)
                .with_quaternions(boxes.rotations)
                .with_colors(boxes.colors)
                .with_fill_mode(rerun::FillMode::Solid)
                .as_serialized_batches(),
        );
    }
    if !cylinders.centers.is_empty() {
        out.extend(
            rerun::Cylinders3D::from_lengths_and_radii(cylinders.lengths, cylinders.radii)
                .with_centers(cylinders.centers)
                .with_quaternions(cylinders.rotations)
                .with_colors(cylinders.colors)
                .with_fill_mode(rerun::FillMode::Solid)
                .as_serialized_batches(),
        );
    }
    if !capsules.centers.is_empty() {
        out.extend(
            rerun::Capsules3D::from_lengths_and_radii(capsules.lengths, capsules.radii)
                .with_translations(capsules.centers)
                .with_quaternions(capsules.rotations)
                .with_colors(capsules.colors)
                .with_fill_mode(rerun::FillMode::Solid)
                .as_serialized_batches(),
        );
    }
    if !spheres.centers.is_empty() {
        out.extend(
            rerun::Ellipsoids3D::from_half_sizes(spheres.sizes)
                .with_centers(spheres.centers)
                .with_quaternions(spheres.rotations)
                .with_colors(spheres.colors)
                .with_fill_mode(rerun::FillMode::Solid)
                .as_serialized_batches(),
        );
    }
    (!out.is_empty()).then_some(out)
}

/// Name and colour of the structures drawn (the vessels, thyroid and trachea, plus the
/// spine behind them, faintly).
fn structure_style(kind: StructureKind) -> Option<(String, rerun::Rgba32)> {
    let side = |s: Side| match s {
        Side::Left => "left",
        Side::Right => "right",
    };
    let rgba = rerun::Rgba32::from_unmultiplied_rgba;
    Some(match kind {
        StructureKind::CarotidLumen(s) => (format!("carotid_{}", side(s)), rgba(220, 30, 40, 255)),
        StructureKind::JugularLumen(s) => (format!("jugular_{}", side(s)), rgba(40, 70, 220, 255)),
        StructureKind::ThyroidLobe(s) => {
            (format!("thyroid_lobe_{}", side(s)), rgba(200, 120, 60, 255))
        }
        StructureKind::Isthmus => ("thyroid_isthmus".into(), rgba(200, 120, 60, 255)),
        StructureKind::TracheaWall => ("trachea".into(), rgba(230, 230, 205, 110)),
        StructureKind::Vertebra => ("vertebra".into(), rgba(225, 225, 215, 70)),
        _ => return None,
    })
}

/// Structures of more pieces than this are drawn as chains (see [`capsule_mesh`]).
const CHAIN_PIECES: usize = 8;

/// Rings around each cross-section of an elliptic capsule (as `surface_points` orders them:
/// cap, cylinder, cap, then the two poles), stitched into triangles: an exact tessellation,
/// a few dozen vertices per piece, with no hull to compute. With `cap_rings` 0 the caps are
/// cones to the poles (for pieces of a chain, whose neighbours hide them).
fn capsule_mesh(
    piece: &phantoms::geometry::EllipticCapsule,
    cap_rings: usize,
    verts: &mut Vec<[f32; 3]>,
    tris: &mut Vec<[u32; 3]>,
) {
    const RING: usize = 12;
    let rings = 2 * cap_rings + 2;
    let pts = piece.surface_points(RING, cap_rings);
    if pts.len() != rings * RING + 2 {
        return;
    }
    let base = verts.len() as u32;
    verts.extend(pts.iter().map(|p| [p.x as f32, p.y as f32, p.z as f32]));
    let id = |r: usize, k: usize| base + (r * RING + k % RING) as u32;
    let (south, north) = (
        base + (rings * RING) as u32,
        base + (rings * RING + 1) as u32,
    );
    for r in 0..rings - 1 {
        for k in 0..RING {
            tris.push([id(r, k), id(r, k + 1), id(r + 1, k)]);
            tris.push([id(r, k + 1), id(r + 1, k + 1), id(r + 1, k)]);
        }
    }
    for k in 0..RING {
        tris.push([south, id(0, k + 1), id(0, k)]);
        tris.push([north, id(rings - 1, k), id(rings - 1, k + 1)]);
    }
}

/// The skin as a tube (a ring every 8 mm, 48 points around, with the surface's own normals),
/// open at both ends: a twentieth of the contact model's mesh, plenty to see through.
fn skin_mesh(skin: &phantoms::skin::SkinSurface) -> rerun::Mesh3D {
    const AROUND: usize = 48;
    let nz = (((skin.z_max_m - skin.z_min_m) / 0.008).ceil() as usize).max(2);
    let mut verts = Vec::with_capacity(AROUND * (nz + 1));
    let mut normals = Vec::with_capacity(AROUND * (nz + 1));
    for iz in 0..=nz {
        let z = skin.z_min_m + (skin.z_max_m - skin.z_min_m) * iz as f64 / nz as f64;
        for k in 0..AROUND {
            let th = k as f64 / AROUND as f64 * std::f64::consts::TAU;
            let (p, n) = skin.point_and_normal(z, th);
            verts.push([p.x as f32, p.y as f32, p.z as f32]);
            normals.push([n.x as f32, n.y as f32, n.z as f32]);
        }
    }
    let id = |iz: usize, k: usize| (iz * AROUND + k % AROUND) as u32;
    let mut tris = Vec::with_capacity(2 * AROUND * nz);
    for iz in 0..nz {
        for k in 0..AROUND {
            // Counter-clockwise seen from outside.
            tris.push([id(iz, k), id(iz + 1, k), id(iz, k + 1)]);
            tris.push([id(iz, k + 1), id(iz + 1, k), id(iz + 1, k + 1)]);
        }
    }
    rerun::Mesh3D::new(verts)
        .with_triangle_indices(tris)
        .with_vertex_normals(normals)
}

/// The probe the recorder renders its own frames with: `px` x `px` pixels over the same
/// aperture and depth, scanlines scaled with the width.
fn preview_probe(probe: &ProbeConfig, px: usize) -> ProbeConfig {
    let elements = (probe.elements * px / probe.width_px.max(1)).clamp(8, probe.elements);
    ProbeConfig {
        width_px: px,
        height_px: px,
        elements,
        pitch_m: probe.aperture_m() / elements as f64,
        ..probe.clone()
    }
}

/// A mesh with smooth per-vertex normals (area-weighted).
fn mesh_of(verts: Vec<[f32; 3]>, tris: Vec<[u32; 3]>) -> rerun::Mesh3D {
    let mut normals = vec![[0.0f32; 3]; verts.len()];
    for t in &tris {
        let [a, b, c] = t.map(|i| Vector3::from(verts[i as usize]));
        let n = (b - a).cross(&(c - a));
        for &i in t {
            let e = &mut normals[i as usize];
            e[0] += n.x;
            e[1] += n.y;
            e[2] += n.z;
        }
    }
    for n in &mut normals {
        let len = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt();
        if len > 0.0 {
            n.iter_mut().for_each(|c| *c /= len);
        }
    }
    rerun::Mesh3D::new(verts)
        .with_triangle_indices(tris)
        .with_vertex_normals(normals)
}

/// The frame box-filtered to at most `max_px` on its longer side, as RGB (Rerun textures are
/// sRGB only).
fn texture_rgb(frame: &Frame, max_px: usize) -> (Vec<u8>, usize, usize) {
    let f = frame.width.max(frame.height).div_ceil(max_px).max(1);
    let (w, h) = (frame.width / f, frame.height / f);
    let mut out = Vec::with_capacity(w * h * 3);
    let area = (f * f) as u32;
    for r in 0..h {
        for c in 0..w {
            let mut sum = 0u32;
            for dr in 0..f {
                let row = &frame.pixels[(r * f + dr) * frame.width + c * f..][..f];
                sum += row.iter().map(|&p| u32::from(p)).sum::<u32>();
            }
            let v = (sum / area) as u8;
            out.extend([v, v, v]);
        }
    }
    (out, w, h)
}

fn transform(pose: &Isometry3<f64>) -> rerun::Transform3D {
    rerun::Transform3D::from_translation_rotation(translation(pose), quaternion(&pose.rotation))
}

fn translation(pose: &Isometry3<f64>) -> [f32; 3] {
    f32x3(&pose.translation.vector)
}

fn quaternion(q: &UnitQuaternion<f64>) -> rerun::Quaternion {
    let q = q.quaternion();
    rerun::Quaternion::from_xyzw([q.i as f32, q.j as f32, q.k as f32, q.w as f32])
}

fn f32x3(v: &Vector3<f64>) -> [f32; 3] {
    [v.x as f32, v.y as f32, v.z as f32]
}

fn unit_u8(c: f64) -> u8 {
    (c.clamp(0.0, 1.0) * 255.0).round() as u8
}

/// Entity-path-safe name.
fn sanitize(name: &str) -> String {
    name.chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '_' || c == '-' {
                c
            } else {
                '_'
            }
        })
        .collect()
}
