//! One trajectory: the world (subject, phantom, start pose, twin), the recording policy and
//! observer, the closed loop under hybrid force control, and the result as a
//! `worldmodel::data::Trajectory`.

use anyhow::{anyhow, bail, Result};
use controllers::episode::{run_episode, EndReason, EpisodePorts, EpisodeSetup};
use controllers::kinematics::ArmKinematics;
use controllers::seed::stream_seed;
use controllers::GoalJudge;
use phantoms::render::ProbeConfig;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use sim::{BModeImager, PhantomJudge};
use worldmodel::data::{GoalArrival, Group, Trajectory, TrajectoryMeta};

use super::recorder::FrameRecorder;
use super::steer::{directed_expert, sweep_expert, SteeringPolicy, SweepConfig};
use super::{GenerateConfig, TrajectoryPlan};
use crate::policies::ScriptedExpert;
use crate::scenario::Scenario;
use crate::trial::{build_world, CampaignContext};

/// What the loop did, besides the data.
#[derive(Clone, Debug, PartialEq)]
pub struct RunSummary {
    pub end: EndReason,
    pub waypoints: u32,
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
        cfg.frame_rate_hz,
        cfg.image_px,
    );
    let judge = || {
        PhantomJudge::new(
            shared.clone(),
            world.phantom.clone(),
            world.task,
            ctx.tolerances.clone(),
            world.base_from_phantom,
        )
    };
    let mut loop_judge = judge();
    let mut rng = ChaCha8Rng::seed_from_u64(stream_seed(seed, "operator"));
    let mut policy = match plan.group {
        Group::Carotid | Group::Thyroid => SteeringPolicy::directed(
            ScriptedExpert::new(
                directed_expert(&mut rng),
                ctx.calibration.clone(),
                stream_seed(seed, "policy"),
            ),
            judge(),
            world.task,
        ),
        Group::Random => SteeringPolicy::sweep(
            ScriptedExpert::new(
                sweep_expert(&mut rng),
                ctx.calibration.clone(),
                stream_seed(seed, "policy"),
            ),
            shared.clone(),
            world.phantom.clone(),
            world.base_from_phantom,
            SweepConfig::default(),
            stream_seed(seed, "waypoints"),
        ),
    };
    let kin = ArmKinematics::new(ctx.model.clone());
    let control = scenario.control.hybrid();
    let setup = EpisodeSetup {
        kinematics: &kin,
        calibration: &ctx.calibration,
        episode: &scenario.episode,
        control: &control,
        safety: &scenario.safety,
        goal_count: world.task.goal_count(),
    };
    let ports = EpisodePorts {
        arm: &mut arm,
        ft: &mut ft,
        clock: &mut clock,
        imager: &mut loop_imager,
        policy: &mut policy,
        judge: &mut loop_judge as &mut dyn GoalJudge,
    };
    let outcome =
        run_episode(ports, &setup, &mut recorder).map_err(|e| anyhow!("{}: {e}", plan.id))?;
    if let Some(e) = recorder.error.take() {
        bail!("{}: recording failed: {e}", plan.id);
    }
    let n = recorder.times_s.len();
    if n < 2 {
        bail!(
            "{}: the loop ended after {n} frames ({:?})",
            plan.id,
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
        if rel > times_s[n - 1] + 0.5 / cfg.frame_rate_hz {
            continue;
        }
        let i = times_s.partition_point(|t| *t < rel).min(n - 1);
        // The nearest frame, kept in time order.
        let frame = if i > 0 && (rel - times_s[i - 1]) < (times_s[i] - rel) {
            i - 1
        } else {
            i
        }
        .max(last);
        last = frame;
        goal_arrivals.push(GoalArrival {
            goal: a.goal,
            frame,
        });
    }
    let directed = plan.group.is_directed();
    let meta = TrajectoryMeta {
        id: plan.id.clone(),
        subject: world.subject.clone(),
        split: plan.split,
        group: plan.group,
        task: Some(world.task.name().to_string()),
        frame_rate_hz: cfg.frame_rate_hz,
        image_px: cfg.image_px,
        frame_count: n,
        seed,
        source: format!(
            "sonotwin dataset generate: twin (rapier), hybrid force control, {} (seed {}, trajectory {})",
            if directed {
                "scripted expert walking the goals"
            } else {
                "random-waypoint sweep"
            },
            cfg.seed,
            plan.world_index
        ),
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
    };
    Ok((
        trajectory,
        RunSummary {
            end: outcome.end,
            waypoints: policy.waypoints(),
        },
    ))
}
