//! The ports of one deployment trial besides the arm: images on hardware (the served twin's
//! scanner, a replayed clip, a capture card), the judge, the recorder as the loop's observer,
//! and the policy with the operator's Ctrl-C in it.

use std::cell::RefCell;
use std::path::Path;
use std::rc::Rc;

use anyhow::{anyhow, bail, Result};
use controllers::episode::{EpisodeObserver, TickRecord};
use controllers::safety::SafetyEvent;
use controllers::seed::stream_seed;
use controllers::{Decision, Frame, Imager};
use drivers::station::{ServedImager, ServedJudge, StationClient, StationClientConfig};
use drivers::WallClock;

use super::config::{JudgeSpec, RealmanSpec};
use super::judges::{SessionJudge, SharedConsole, Verdicts};
use super::session::{LastFrame, TrialRecorder};
use crate::scenario::{ImagerSpec, Scenario};
use crate::trial::{build_policy, CampaignContext};

/// The station of the served twin, where the scenario reads frames or verdicts from it.
fn station(spec: &RealmanSpec) -> Result<StationClient> {
    let addr = spec
        .station
        .as_deref()
        .ok_or_else(|| anyhow!("[arm] station: the served imager and judge need the served twin's station address (serve-rm65 prints it)"))?;
    StationClient::connect(addr, StationClientConfig::default())
        .map_err(|e| anyhow!("[arm] station = \"{addr}\": {e}"))
}

/// The imager of a trial on hardware.
fn hardware_imager(
    scenario: &Scenario,
    served: Option<ServedImager<WallClock>>,
    clock: WallClock,
) -> Result<Box<dyn Imager>> {
    Ok(match &scenario.imager {
        ImagerSpec::Served => Box::new(
            served.ok_or_else(|| anyhow!("[imager] kind = \"served\": no station connection"))?,
        ),
        ImagerSpec::Replay { clip, capture } => {
            let dir = scenario.base_dir.join(clip);
            Box::new(
                drivers::imaging::replay_imager(&dir, clock, capture.clone())
                    .map_err(|e| anyhow!("[imager] clip = {}: {e}", dir.display()))?,
            )
        }
        ImagerSpec::V4l2 {
            device,
            width,
            height,
            capture,
        } => v4l2_imager(device, *width, *height, capture, clock)?,
        other => bail!(
            "[imager] kind = \"{}\" needs the in-process twin; on a real arm use served, replay or v4l2",
            other.label()
        ),
    })
}

#[cfg(feature = "v4l2")]
fn v4l2_imager(
    device: &str,
    width: Option<u32>,
    height: Option<u32>,
    capture: &drivers::imaging::CaptureConfig,
    clock: WallClock,
) -> Result<Box<dyn Imager>> {
    let config = drivers::imaging::v4l2::V4l2Config {
        device: device.to_string(),
        size: width.zip(height),
        ..Default::default()
    };
    let source = drivers::imaging::v4l2::V4l2Source::open(config, clock)
        .map_err(|e| anyhow!("[imager] device = \"{device}\": {e}"))?;
    Ok(Box::new(
        drivers::imaging::FramePipeline::new(source, clock, capture.clone())
            .map_err(|e| anyhow!("[imager]: {e}"))?,
    ))
}

#[cfg(not(feature = "v4l2"))]
fn v4l2_imager(
    device: &str,
    _width: Option<u32>,
    _height: Option<u32>,
    _capture: &drivers::imaging::CaptureConfig,
    _clock: WallClock,
) -> Result<Box<dyn Imager>> {
    bail!("[imager] kind = \"v4l2\" (device = \"{device}\"): this build has no V4L2 support; build with `--features v4l2` (needs libv4l-dev)")
}

/// The verdicts of a trial.
fn verdicts(
    scenario: &Scenario,
    served: Option<ServedJudge>,
    console: &SharedConsole,
) -> Result<Verdicts> {
    Ok(match &scenario.judge {
        JudgeSpec::Served => Verdicts::Served(
            served.ok_or_else(|| anyhow!("[judge] kind = \"served\": no station connection"))?,
        ),
        JudgeSpec::Operator => Verdicts::Operator(console.clone()),
        JudgeSpec::Record => Verdicts::Record,
        JudgeSpec::Phantom => bail!("[judge] kind = \"phantom\" needs the in-process twin; on a real arm use served, operator or record"),
    })
}

/// The recorder as the loop's observer (the judge holds it too, to record stops).
pub(super) struct SharedRecorder(pub(super) Rc<RefCell<TrialRecorder>>);

impl EpisodeObserver for SharedRecorder {
    fn wants_frames(&self) -> bool {
        true
    }
    fn on_tick(&mut self, tick: &TickRecord<'_>) {
        self.0.borrow_mut().on_tick(tick)
    }
    fn on_frame(&mut self, frame: &Frame, goal_index: usize) {
        self.0.borrow_mut().on_frame(frame, goal_index)
    }
    fn on_decision(&mut self, time_s: f64, step: u64, d: &Decision, goal_index: usize) {
        self.0.borrow_mut().on_decision(time_s, step, d, goal_index)
    }
    fn on_safety_event(&mut self, event: &SafetyEvent) {
        self.0.borrow_mut().on_safety_event(event)
    }
}

/// The policy with the operator's Ctrl-C in it: on a real arm an interrupt must end the trial
/// at the next decision (the loop then stops the arm and lifts the probe off), not after it.
pub(super) struct Interruptible(Box<dyn controllers::Policy>);

impl controllers::Policy for Interruptible {
    fn reset(&mut self) {
        self.0.reset()
    }
    fn decide(
        &mut self,
        obs: &controllers::Observation<'_>,
    ) -> Result<Decision, controllers::PortError> {
        if crate::interrupt::requested() {
            return Err(controllers::PortError::Other {
                port: "operator",
                detail: "interrupted (Ctrl-C or SIGTERM)".into(),
            });
        }
        self.0.decide(obs)
    }
    fn wants_ground_truth(&self) -> bool {
        self.0.wants_ground_truth()
    }
    fn wants_images(&self) -> bool {
        self.0.wants_images()
    }
}

/// What one trial's loop needs beside the arm, built afresh per trial: its recorder, its imager
/// (a replayed clip restarts; the station connection is the trial's), its judge and its policy.
pub(super) struct TrialKit {
    pub(super) recorder: Rc<RefCell<TrialRecorder>>,
    pub(super) imager: Box<dyn Imager>,
    pub(super) judge: SessionJudge<WallClock>,
    pub(super) policy: Interruptible,
}

pub(super) fn trial_kit(
    scenario: &Scenario,
    spec: &RealmanSpec,
    ctx: &CampaignContext,
    session: &Path,
    console: &SharedConsole,
    world: &crate::trial::TrialWorld,
    clock: WallClock,
) -> Result<TrialKit> {
    let index = world.index;
    let last_frame: LastFrame = Rc::new(RefCell::new(None));
    let recorder = Rc::new(RefCell::new(TrialRecorder::create(
        session,
        index,
        last_frame.clone(),
        world.base_from_phantom,
    )?));
    // One station connection per trial carries both served ports (it serves one client).
    let uses_station = scenario.imager == ImagerSpec::Served || scenario.judge == JudgeSpec::Served;
    let (served_imager, served_judge) = match uses_station {
        true => {
            let (i, j) = station(spec)?.split(clock);
            (Some(i), Some(j))
        }
        false => (None, None),
    };
    let imager = hardware_imager(scenario, served_imager, clock)?;
    let judge = SessionJudge::new(
        verdicts(scenario, served_judge, console)?,
        recorder.clone(),
        last_frame,
        clock,
        index,
        ctx.goal_names.clone(),
    );
    let policy = Interruptible(build_policy(
        &scenario.policy,
        ctx,
        None,
        stream_seed(world.seed, "policy"),
    )?);
    Ok(TrialKit {
        recorder,
        imager,
        judge,
        policy,
    })
}
