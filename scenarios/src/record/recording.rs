//! The campaign-wide stream, and recording one trial of a campaign.

use std::sync::Arc;

use anyhow::{anyhow, bail, Context, Result};
use controllers::episode::NoObserver;
use phantoms::render::ProbeConfig;
use rerun::RecordingStream;

use super::blueprint::send_layout;
use super::config::{
    rerun_executable, trial_root, Camera, CampaignLayout, RecordRates, RecordTargets, RERUN_VERSION,
};
use super::rows::{log_row, timepoint};
use super::trial::{TrialInfo, TrialRecorder, TwinTruth};
use crate::report::TrialRecord;
use crate::run::run_trial;
use crate::scenario::Scenario;
use crate::trial::{build_world, run_in_world, CampaignContext, TrialRun};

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
        TrialRecorder::new(&self.stream, &self.rates, info, None)
    }

    /// A recorder for one twin trial, also showing the phantom, the contact and the ground truth.
    pub fn twin_trial(&self, info: &TrialInfo<'_>, truth: TwinTruth) -> TrialRecorder {
        TrialRecorder::new(&self.stream, &self.rates, info, Some(truth))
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
    let info = TrialInfo::of(&world, scenario, ctx, &probe);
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
