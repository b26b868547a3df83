//! One trajectory: the world (subject, phantom, start pose, twin), the recording policy and
//! observer, the closed loop under hybrid force control, and the result as a
//! `worldmodel::data::Trajectory`.

use anyhow::{anyhow, bail, Result};
use controllers::episode::{run_episode, EndReason, EpisodePorts};
use controllers::seed::stream_seed;
use controllers::{GoalJudge, Policy};
use phantoms::render::ProbeConfig;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use sim::BModeImager;
use worldmodel::data::{FrameLabel, GoalArrival, Group, Split, Trajectory, TrajectoryMeta};

use super::recorder::FrameRecorder;
use super::steer::{directed_expert, sweep_expert, ArrivalEvent, SteeringPolicy, SweepConfig};
use super::{GenerateConfig, TrajectoryPlan};
use crate::policies::ScriptedExpert;
use crate::scenario::Scenario;
use crate::trial::{build_world, CampaignContext, TrialWorld};

/// What the loop did, besides the data.
#[derive(Clone, Debug, PartialEq)]
pub struct RunSummary {
    pub end: EndReason,
    pub waypoints: u32,
}

/// A policy that drives a recording and reports what it saw.
pub trait RecordingPolicy: Policy {
    /// Goals reached, in time order.
    fn arrivals(&self) -> &[ArrivalEvent];
    /// Random-sweep waypoints used.
    fn waypoints(&self) -> u32 {
        0
    }
    /// The expert's answer at each decision (trial time, label), for data whose labels are not
    /// the executed motion (DAgger); `None`: labels follow from the poses.
    fn answers(&self) -> Option<&[(f64, FrameLabel)]> {
        None
    }
}

impl RecordingPolicy for SteeringPolicy {
    fn arrivals(&self) -> &[ArrivalEvent] {
        SteeringPolicy::arrivals(self)
    }

    fn waypoints(&self) -> u32 {
        SteeringPolicy::waypoints(self)
    }
}

/// How a trajectory is recorded.
pub struct RecordSpec<'a> {
    pub id: &'a str,
    pub group: Group,
    pub split: Split,
    pub frame_rate_hz: f64,
    pub image_px: usize,
    /// Free text for `meta.toml`'s `source`.
    pub source: String,
}

/// Runs `plan` and returns its trajectory.
pub fn run_trajectory(
    ctx: &CampaignContext,
    scenario: &Scenario,
    cfg: &GenerateConfig,
    plan: &TrajectoryPlan,
) -> Result<(Trajectory, RunSummary)> {
    let world = build_world(ctx, scenario, plan.world_index, cfg.seed)?;
    let seed = world.seed;
    let judge = ctx.judge(&world);
    let mut rng = ChaCha8Rng::seed_from_u64(stream_seed(seed, "operator"));
    let mut policy = match plan.group {
        Group::Carotid | Group::Thyroid => SteeringPolicy::directed(
            ScriptedExpert::new(
                directed_expert(&mut rng),
                ctx.calibration.clone(),
                stream_seed(seed, "policy"),
            ),
            judge,
            world.task,
        ),
        Group::Random => SteeringPolicy::sweep(
            ScriptedExpert::new(
                sweep_expert(&mut rng),
                ctx.calibration.clone(),
                stream_seed(seed, "policy"),
            ),
            world.twin.clone(),
            world.phantom.clone(),
            world.base_from_phantom,
            SweepConfig::default(),
            stream_seed(seed, "waypoints"),
        ),
    };
    let spec = RecordSpec {
        id: &plan.id,
        group: plan.group,
        split: plan.split,
        frame_rate_hz: cfg.frame_rate_hz,
        image_px: cfg.image_px,
        source: format!(
            "sonotwin dataset generate: twin (rapier), hybrid force control, {} (seed {}, trajectory {})",
            if plan.group.is_directed() {
                "scripted expert walking the goals"
            } else {
                "random-waypoint sweep"
            },
            cfg.seed,
            plan.world_index
        ),
    };
    record(ctx, scenario, &world, &spec, &mut policy)
}

/// Runs the closed loop on `world` with `policy` and records the trajectory of `spec`.
pub fn record<P: RecordingPolicy>(
    ctx: &CampaignContext,
    scenario: &Scenario,
    world: &TrialWorld,
    spec: &RecordSpec<'_>,
    policy: &mut P,
) -> Result<(Trajectory, RunSummary)> {
    let seed = world.seed;
    let shared = &world.twin;
    let (mut arm, mut ft, mut clock) = sim::ports(shared);
    let imager = |probe: ProbeConfig| {
        BModeImager::new(
            shared.clone(),
            world.phantom.clone(),
            probe,
            world.base_from_phantom,
        )
        .map_err(|e| anyhow!("{e}"))
    };
    let mut loop_imager = imager(ProbeConfig::default())?;
    let mut recorder = FrameRecorder::new(
        imager(ProbeConfig::default())?,
        spec.frame_rate_hz,
        spec.image_px,
    );
    let mut loop_judge = ctx.judge(world);
    let parts = crate::trial::LoopParts::new(ctx, scenario);
    let setup = parts.setup(ctx, scenario);
    let ports = EpisodePorts {
        arm: &mut arm,
        ft: &mut ft,
        clock: &mut clock,
        imager: &mut loop_imager,
        policy: &mut *policy,
        judge: &mut loop_judge as &mut dyn GoalJudge,
    };
    let outcome =
        run_episode(ports, &setup, &mut recorder).map_err(|e| anyhow!("{}: {e}", spec.id))?;
    if let Some(e) = recorder.error.take() {
        bail!("{}: recording failed: {e}", spec.id);
    }
    let n = recorder.times_s.len();
    if n < 2 {
        bail!(
            "{}: the loop ended after {n} frames ({:?})",
            spec.id,
            outcome.end
        );
    }
    let t0 = recorder.times_s[0];
    // From the first frame, rounded to the nanosecond (the ticks' float sums leave 1e-16 dust).
    let times_s: Vec<f64> = recorder
        .times_s
        .iter()
        .map(|t| ((t - t0) * 1e9).round() / 1e9)
        .collect();
    let mut goal_arrivals = Vec::new();
    let mut last = 0usize;
    for a in policy.arrivals() {
        let rel = a.time_s - t0;
        if rel > times_s[n - 1] + 0.5 / spec.frame_rate_hz {
            continue;
        }
        // The nearest frame, kept in time order.
        let frame = nearest_frame(&times_s, rel).max(last);
        last = frame;
        goal_arrivals.push(GoalArrival {
            goal: a.goal,
            frame,
        });
    }
    // Each frame takes the answer given at the decision nearest to it (frames and decisions
    // run on the same tick grid at the same rate, so that is the decision of the same tick).
    let labels = match policy.answers() {
        Some([]) => bail!("{}: {n} frames but the policy never decided", spec.id),
        Some(answers) => {
            let decision_times: Vec<f64> = answers.iter().map(|(t, _)| t - t0).collect();
            Some(
                times_s
                    .iter()
                    .map(|&t| answers[nearest_frame(&decision_times, t)].1)
                    .collect::<Vec<FrameLabel>>(),
            )
        }
        None => None,
    };
    let directed = spec.group.is_directed();
    let meta = TrajectoryMeta {
        id: spec.id.to_string(),
        subject: world.subject.clone(),
        split: spec.split,
        group: spec.group,
        task: Some(world.task.name().to_string()),
        frame_rate_hz: spec.frame_rate_hz,
        image_px: spec.image_px,
        frame_count: n,
        seed,
        source: spec.source.clone(),
        goal_names: if directed {
            world
                .task
                .goal_names()
                .iter()
                .map(|s| s.to_string())
                .collect()
        } else {
            Vec::new()
        },
        goal_arrivals: if directed { goal_arrivals } else { Vec::new() },
    };
    let trajectory = Trajectory {
        meta,
        frames: std::mem::take(&mut recorder.frames),
        times_s,
        poses: std::mem::take(&mut recorder.poses),
        wrenches: Some(std::mem::take(&mut recorder.wrenches)),
        labels,
    };
    Ok((
        trajectory,
        RunSummary {
            end: outcome.end,
            waypoints: policy.waypoints(),
        },
    ))
}

/// Index of the time in `times_s` (increasing) nearest to `t`; a tie goes to the later one.
/// (`Trajectory::frame_at_time` breaks ties the other way; arrival frames of the shipped
/// datasets were mapped with this rule, so it stays.)
fn nearest_frame(times_s: &[f64], t: f64) -> usize {
    let n = times_s.len();
    let i = times_s.partition_point(|x| *x < t).min(n - 1);
    if i > 0 && (t - times_s[i - 1]) < (times_s[i] - t) {
        i - 1
    } else {
        i
    }
}
