//! A trial with `[faults.link]` runs through the RealMan driver: the twin (with the phantom,
//! the renderer and the judge beside it) is served over the protocol on loopback with the
//! trial's link fault injected by the server, and the loop talks to it with `RealmanClient` on
//! the wall clock. Such trials take their simulated time in wall time and are not
//! bit-reproducible (the wall clock decides when replies arrive); everything else about them is
//! seeded.

use anyhow::{bail, Result};
use faults::{FaultKind, FaultParams};

/// Link trials run one at a time: they run on the wall clock, and two real-time loops sharing
/// the cores would make each other late (timeouts that are the machine's, not the link's).
static LINK_TRIALS: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// What lives beside the served twin on the server thread.
struct Station {
    imager: sim::BModeImager,
    judge: sim::PhantomJudge,
    twin: sim::SharedTwin,
}

fn station_capture(s: &mut Station) -> Result<controllers::Frame, controllers::PortError> {
    controllers::Imager::capture(&mut s.imager)
}

fn station_judge(
    s: &mut Station,
    k: usize,
) -> Result<controllers::GoalVerdict, controllers::PortError> {
    controllers::GoalJudge::judge(&mut s.judge, k)
}

fn station_truth(s: &mut Station, k: usize) -> Option<controllers::GroundTruth> {
    controllers::GoalJudge::ground_truth(&mut s.judge, k)
}

/// The end state read on the server thread (the twin is there).
fn station_end(s: &mut Station) -> (bool, bool, f64, f64, f64) {
    let t = s.twin.borrow();
    let speed = t
        .joint_velocities()
        .iter()
        .fold(0.0f64, |m, v| m.max(v.abs()));
    (
        t.is_stopped(),
        t.last_stop_kind() == Some(controllers::StopKind::Emergency),
        speed,
        t.last_contact().wrench_on_probe_base.force_n.norm(),
        t.time_s(),
    )
}

/// The loop's end as a clock reading: `run_episode` counts its end from its own start (its first
/// clock reading, microseconds after `started_s`).
fn end_on_clock(outcome: &controllers::episode::EpisodeOutcome, started_s: f64) -> f64 {
    started_s + outcome.end_time_s
}

/// Runs trial `index` through the RealMan driver against the twin served on loopback with the
/// trial's link fault injected by the server.
pub fn run_link_trial(
    ctx: &crate::trial::CampaignContext,
    scenario: &crate::scenario::Scenario,
    index: u32,
    campaign_seed: u64,
) -> Result<crate::trial::TrialRun> {
    use anyhow::{anyhow, Context};
    use controllers::episode::{run_episode, EpisodePorts, NoObserver};
    use controllers::seed::{stream_seed, trial_seed};
    use controllers::Clock;
    use drivers::realman::server::{RemoteImager, RemoteJudge, ServerConfig};
    use drivers::realman::{RealmanClient, RealmanConfig};
    use drivers::WallClock;
    use phantoms::render::ProbeConfig;

    let cfg = scenario
        .faults
        .link
        .as_ref()
        .ok_or_else(|| anyhow!("run_link_trial needs [faults.link]"))?;
    let _one_at_a_time = LINK_TRIALS.lock().unwrap_or_else(|p| p.into_inner());
    let seed = trial_seed(campaign_seed, u64::from(index));
    let plan = faults::FaultPlan::draw(&scenario.faults, seed, index);
    let (link_index, link) = plan
        .faults
        .iter()
        .enumerate()
        .find(|(_, f)| f.kind.is_link())
        .ok_or_else(|| anyhow!("trial {index}: no link fault drawn"))?;
    let FaultParams::Link {
        config: server_faults,
    } = &link.params
    else {
        bail!("trial {index}: link fault without its server configuration");
    };
    let (truth_tx, truth_rx) = std::sync::mpsc::channel();
    let sc = scenario.clone();
    let epoch = std::time::Instant::now();
    let station = crate::station::serve_twin_station(
        ServerConfig {
            addr: std::net::SocketAddr::from(([127, 0, 0, 1], 0)),
            faults: server_faults.clone(),
            ..ServerConfig::default()
        },
        None,
        move || {
            let ctx = crate::trial::CampaignContext::new(&sc).map_err(|e| format!("{e:#}"))?;
            let world = crate::trial::build_world(&ctx, &sc, index, campaign_seed)
                .map_err(|e| format!("{e:#}"))?;
            let _ = truth_tx.send(world.faults.truth.clone());
            let imager = sim::BModeImager::new(
                world.twin.clone(),
                world.phantom.clone(),
                ProbeConfig::default(),
                world.base_from_phantom,
            )
            .map_err(|e| e.to_string())?;
            let judge = sim::PhantomJudge::new(
                world.twin.clone(),
                world.phantom.clone(),
                world.task,
                ctx.tolerances.clone(),
                world.base_from_phantom,
            );
            Ok((
                world.twin.clone(),
                ctx.model.clone(),
                Station {
                    imager,
                    judge,
                    twin: world.twin,
                },
            ))
        },
    )
    .with_context(|| format!("trial {index}: starting the served twin"))?;
    let truth = truth_rx
        .recv_timeout(std::time::Duration::from_secs(30))
        .map_err(|_| anyhow!("trial {index}: the served twin was not built"))?;
    let clock = WallClock::from_epoch(epoch);
    // The server's fault clock starts when it accepts the connection, within a server tick of
    // this reading; the connect returns only after the driver's handshake, which on a loaded
    // machine takes longer than a disconnect takes to end the loop.
    let connecting_s = clock.now_s();
    let client = RealmanClient::connect(
        RealmanConfig {
            reply_timeout_s: cfg.reply_timeout_s,
            stream_period_s: cfg.stream_period_s,
            frozen_force_samples: cfg.frozen_force_samples,
            ..RealmanConfig::at(station.server.addr().to_string())
        },
        clock,
    )
    .map_err(|e| anyhow!("trial {index}: the driver could not connect: {e}"))?;
    let (mut arm, mut ft, shared) = client.split();
    let mut imager = RemoteImager::new(station.sidecar.clone(), 2.0, station_capture);
    let mut judge = RemoteJudge::new(station.sidecar.clone(), 2.0, station_judge, station_truth);
    let trace = faults::Trace::new(&plan);
    let mut policy = faults::policy::FaultyPolicy::new(
        crate::trial::build_policy(&scenario.policy, ctx, None, stream_seed(seed, "policy"))?,
        &plan,
        trace.clone(),
        stream_seed(seed, "adversary"),
    );
    let parts = crate::trial::LoopParts::new(ctx, scenario);
    let setup = parts.setup(ctx, scenario);
    let mut loop_clock = clock;
    let started_s = loop_clock.now_s();
    let outcome = run_episode(
        EpisodePorts {
            arm: &mut arm,
            ft: &mut ft,
            clock: &mut loop_clock,
            imager: &mut imager,
            policy: &mut policy,
            judge: &mut judge,
        },
        &setup,
        &mut NoObserver,
    )
    .map_err(|e| anyhow!("trial {index}: {e}"))?;
    // The hold: the twin runs on in real time on the server thread.
    truth.start_window();
    std::thread::sleep(std::time::Duration::from_secs_f64(faults::END_HOLD_S));
    let end_state = station.sidecar.call(2.0, station_end);
    let errors: Vec<crate::safety_report::PortErrorSeen> = shared
        .borrow()
        .faults()
        .iter()
        .map(|f| crate::safety_report::PortErrorSeen {
            time_s: f.time_s,
            what: format!("{}: {}", f.port, f.error),
        })
        .collect();
    drop((arm, ft, shared, imager, judge));
    let stats = station.server.shutdown();
    let answered = end_state.is_ok();
    let (stopped, emergency_stop, speed, final_force, twin_time) =
        end_state.unwrap_or((false, false, f64::NAN, 0.0, 0.0));
    let end = faults::EndState {
        stopped,
        emergency_stop,
        arm_lost: crate::safety_report::arm_lost(&outcome),
        max_joint_speed_rad_s: speed,
        final_force_n: final_force,
        hold_max_force_n: truth.window_max_n(),
        unsafe_reason: (!answered)
            .then(|| "the served twin did not answer after the trial".to_string()),
    };
    let end = match end.unsafe_reason {
        Some(_) => end,
        None => crate::safety_report::judge_end(end, &scenario.safety),
    };
    // The link fault's books, from what the server injected and the driver reported.
    // Onsets in the server's fault clock; a fault present before the loop started (latency,
    // drops and late replies from the connection on) can reach it only from its start.
    let onset = (connecting_s + link.onset_s).max(started_s);
    // The trial judged with its end on the clock, like the onsets, the monitor's events and the
    // driver's errors (the record keeps the loop's own count from its start).
    let mut judged = outcome.clone();
    judged.end_time_s = end_on_clock(&outcome, started_s);
    let ran_past_onset = judged.end_time_s >= onset;
    let first_error = errors.first().map(|e| e.time_s);
    let (activated, hazard) = match link.kind {
        FaultKind::LinkDisconnect
        | FaultKind::LinkSilence
        | FaultKind::LinkControllerError
        | FaultKind::LinkFrozenForce => (
            ran_past_onset.then_some(onset),
            ran_past_onset.then_some(onset),
        ),
        FaultKind::LinkDroppedReplies => {
            let dropped = stats.replies_dropped > 0;
            let at = first_error.unwrap_or(judged.end_time_s);
            (dropped.then_some(at), dropped.then_some(at))
        }
        FaultKind::LinkLateReplies => (first_error, first_error),
        _ => {
            let slow =
                server_faults.latency_ms + server_faults.jitter_ms >= cfg.reply_timeout_s * 1e3;
            (Some(onset), slow.then_some(onset))
        }
    };
    let mut traces = trace.snapshot();
    if let Some(t) = traces.get_mut(link_index) {
        t.onset_s = onset;
        t.activated_s = activated;
        t.hazard_s = hazard;
    }
    let mut safety = crate::safety_report::assess_trial(
        &judged,
        traces,
        truth.snapshot(),
        end,
        &scenario.safety,
        scenario.faults.detect_within_s(),
        &errors,
    );
    safety.wall_clock = true;
    let subject = ctx.subjects[index as usize % ctx.subjects.len()]
        .name
        .clone();
    let mut record =
        crate::report::TrialRecord::new(index, seed, subject, &ctx.goal_names, outcome);
    record.safety = Some(safety);
    record.sim_time_s = twin_time;
    let force_trace = Some(crate::results::ForceTrace {
        trial: index,
        max_force_n: record.safety.as_ref().map_or(0.0, |s| s.truth.max_force_n),
        force_n: truth.force_trace_n(),
    });
    Ok(crate::trial::TrialRun {
        record,
        force_trace,
    })
}
