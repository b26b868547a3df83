//! Acceptance: the closed loop (`controllers::episode`, safety monitor included) runs through the
//! RealMan driver against the twin served over the protocol on loopback, and every fault the
//! server injects ends the loop in a safe state: the fault is detected at once (the monitor trips
//! in the control tick of the first failed port call, and that call is the first the fault
//! touched), an event names it (the monitor's rule, and the driver's own typed error), and at most
//! the one frame already being written leaves after the loop knew (a F/T fault's retract along -z
//! excepted, which is the monitor's safe reaction: bounded by its retract distance and ended by a
//! stop, after which the same holds).
//!
//! A fault-free run of the same loop is the control: it runs to its time budget untouched.
//!
//! Everything is counted in messages and control ticks, from a log of every port call the loop
//! makes, not measured in wall time: these runs share two cores with the rest of the suite, and a
//! stalled thread delays the loop without changing any of these counts. The detection delays in
//! seconds are printed (`-- --nocapture`) as figures, not asserted.

use std::cell::RefCell;
use std::rc::Rc;
use std::sync::{Arc, Mutex};
use std::time::Instant;

use controllers::episode::{
    run_episode, EndReason, EpisodeConfig, EpisodeObserver, EpisodeOutcome, EpisodePorts,
    EpisodeSetup, TickRecord,
};
use controllers::hybrid::{ControlPreset, HybridConfig};
use controllers::kinematics::{ArmKinematics, Kinematics};
use controllers::primitives::ActionCalibration;
use controllers::safety::{Rule, SafetyAction, SafetyEvent, SafetyLimits};
use controllers::{
    Arm, ArmState, Axis, Bin, Clock, Decision, ForceTorqueSensor, Frame, GoalJudge, GoalVerdict,
    Imager, Observation, Policy, PortError, StopKind, WrenchSample, JOINTS,
};
use drivers::realman::client::ClientStats;
use drivers::realman::server::TappedBackend;
use drivers::realman::server::{self, FaultConfig, ServerConfig, ServerStats, TapRecord};
use drivers::realman::{
    FaultRecord, RealmanArm, RealmanClient, RealmanConfig, RealmanError, RealmanForceSensor,
    SharedClient,
};
use drivers::WallClock;

/// One run at a time: each is a real-time loop and a server, and two at once would share the
/// cores with each other as well as with the rest of the suite.
static SERIAL: Mutex<()> = Mutex::new(());

/// When the fault fires, seconds after the client connected.
const FAULT_AT_S: f64 = 0.9;
const STREAM_PERIOD_S: f64 = 0.01;
/// The loop's reply timeout (the driver's default, set here so the tests can name it).
const REPLY_TIMEOUT_S: f64 = 0.05;

struct StillImager(WallClock);
impl Imager for StillImager {
    fn capture(&mut self) -> Result<Frame, PortError> {
        Ok(Frame {
            time_s: self.0.now_s(),
            width: 32,
            height: 24,
            pixels: vec![100; 32 * 24],
        })
    }
}

/// Small lateral moves back and forth; never claims a goal.
struct Wiggle(u64);
impl Policy for Wiggle {
    fn decide(&mut self, _: &Observation<'_>) -> Result<Decision, PortError> {
        self.0 += 1;
        let bin = if (self.0 / 4) % 2 == 0 {
            Bin::SmallPos
        } else {
            Bin::SmallNeg
        };
        Ok(Decision {
            axis: Axis::X,
            bin,
            stop: false,
        })
    }
}

struct NeverReached;
impl GoalJudge for NeverReached {
    fn judge(&mut self, _: usize) -> Result<GoalVerdict, PortError> {
        Ok(GoalVerdict {
            reached: false,
            distance: 10.0,
        })
    }
}

/// One thing the loop did, in order: a port call (with its outcome) or what the observer saw.
#[derive(Clone, Debug)]
enum Entry {
    ArmRead(Option<[f64; JOINTS]>),
    FtRead(bool),
    Stream([f64; JOINTS], bool),
    Stop,
    Event(SafetyEvent),
    Tick,
}

impl Entry {
    fn failed_port_call(&self) -> bool {
        matches!(
            self,
            Entry::ArmRead(None) | Entry::FtRead(false) | Entry::Stream(_, false)
        )
    }
}

/// An entry and the number of frames the client had sent when it happened.
#[derive(Clone, Debug)]
struct Step {
    entry: Entry,
    frames_sent: u64,
}

#[derive(Clone)]
struct Log {
    steps: Rc<RefCell<Vec<Step>>>,
    client: SharedClient,
}

impl Log {
    fn push(&self, entry: Entry) {
        let frames_sent = self.client.borrow().frames_sent();
        self.steps.borrow_mut().push(Step { entry, frames_sent });
    }
}

/// The driver's arm port, logged.
struct LoggedArm(RealmanArm, Log);
impl Arm for LoggedArm {
    fn read_state(&mut self) -> Result<ArmState, PortError> {
        let r = self.0.read_state();
        self.1.push(Entry::ArmRead(
            r.as_ref().ok().map(|s| s.joint_positions_rad),
        ));
        r
    }

    fn stream_joint_target(&mut self, target_rad: &[f64; JOINTS]) -> Result<(), PortError> {
        let r = self.0.stream_joint_target(target_rad);
        self.1.push(Entry::Stream(*target_rad, r.is_ok()));
        r
    }

    fn stop(&mut self, kind: StopKind) -> Result<(), PortError> {
        // Logged before the call: from here on the client must stop sending frames.
        self.1.push(Entry::Stop);
        self.0.stop(kind)
    }
}

/// The driver's F/T port, logged.
struct LoggedFt(RealmanForceSensor, Log);
impl ForceTorqueSensor for LoggedFt {
    fn read_wrench(&mut self) -> Result<WrenchSample, PortError> {
        let r = self.0.read_wrench();
        self.1.push(Entry::FtRead(r.is_ok()));
        r
    }
}

/// Control ticks and safety events, into the same log.
struct LogObserver(Log);
impl EpisodeObserver for LogObserver {
    fn on_tick(&mut self, _: &TickRecord<'_>) {
        self.0.push(Entry::Tick);
    }

    fn on_safety_event(&mut self, event: &SafetyEvent) {
        self.0.push(Entry::Event(event.clone()));
    }
}

struct FaultRun {
    outcome: EpisodeOutcome,
    faults: Vec<FaultRecord>,
    log: Vec<Step>,
    /// Loop time the client connected (the fault clock starts about then).
    connected_s: f64,
    frames_sent: u64,
    client: ClientStats,
    served: TapRecord,
    stats: ServerStats,
    kinematics: ArmKinematics,
}

fn run_with(faults: FaultConfig, tweak: impl FnOnce(&mut RealmanConfig)) -> FaultRun {
    let _serial = SERIAL.lock().unwrap_or_else(|p| p.into_inner());
    let epoch = Instant::now();
    let tap = Arc::new(Mutex::new(TapRecord::default()));
    let server_tap = tap.clone();
    let server = server::spawn(
        ServerConfig {
            addr: "127.0.0.1:0".parse().unwrap(),
            faults,
            ..ServerConfig::default()
        },
        move || {
            let twin = scenarios::station::twin_backend(3).map_err(|e| format!("{e:#}"))?;
            Ok(TappedBackend::with_epoch(twin, server_tap, epoch))
        },
    )
    .expect("server starts");
    let clock = WallClock::from_epoch(epoch);
    let mut cfg = RealmanConfig {
        stream_period_s: STREAM_PERIOD_S,
        reply_timeout_s: REPLY_TIMEOUT_S,
        ..RealmanConfig::at(server.addr().to_string())
    };
    tweak(&mut cfg);
    let client = RealmanClient::connect(cfg, clock).expect("client connects");
    let connected_s = clock.now_s();
    let (arm, ft, shared) = client.split();
    let log = Log {
        steps: Rc::new(RefCell::new(Vec::new())),
        client: shared.clone(),
    };
    let mut arm = LoggedArm(arm, log.clone());
    let mut ft = LoggedFt(ft, log.clone());
    let mut observer = LogObserver(log.clone());

    let model = Arc::new(robot_models::KinematicModel::rm65b().expect("model"));
    let kin = ArmKinematics::new(model);
    let calibration: ActionCalibration = toml::from_str(
        &std::fs::read_to_string(
            std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
                .join("scenarios/calibration/neck.toml"),
        )
        .expect("shipped calibration"),
    )
    .expect("calibration parses");
    let episode = EpisodeConfig {
        policy_rate_hz: 15.0,
        max_time_s: 1.2,
        settle_time_s: 0.2,
        ..EpisodeConfig::default()
    };
    let control = HybridConfig::with_preset(ControlPreset::PositionOnly);
    let safety = SafetyLimits::default();
    let mut loop_clock = clock;
    let mut imager = StillImager(clock);
    let mut policy = Wiggle(0);
    let mut judge = NeverReached;
    let outcome = run_episode(
        EpisodePorts {
            arm: &mut arm,
            ft: &mut ft,
            clock: &mut loop_clock,
            imager: &mut imager,
            policy: &mut policy,
            judge: &mut judge,
        },
        &EpisodeSetup {
            kinematics: &kin,
            calibration: &calibration,
            episode: &episode,
            control: &control,
            safety: &safety,
            goal_count: 2,
        },
        &mut observer,
    )
    .expect("episode configuration is valid");
    let (faults, frames_sent, client_stats) = {
        let c = shared.borrow();
        (c.faults().to_vec(), c.frames_sent(), c.stats())
    };
    let steps = log.steps.borrow().clone();
    drop((arm, ft, observer, log, shared));
    let stats = server.shutdown();
    let served = tap.lock().map(|t| t.clone()).unwrap_or_default();
    FaultRun {
        outcome,
        faults,
        log: steps,
        connected_s,
        frames_sent,
        client: client_stats,
        served,
        stats,
        kinematics: kin,
    }
}

impl FaultRun {
    /// Where in the log the loop first saw a port fail: the moment it knew.
    fn first_error(&self) -> usize {
        self.log
            .iter()
            .position(|s| s.entry.failed_port_call())
            .unwrap_or_else(|| panic!("no port call failed: {:?}", self.outcome.end))
    }

    /// The first event that is more than a warning (the detection), and where it is in the log.
    fn detection(&self) -> (usize, &SafetyEvent) {
        self.log
            .iter()
            .enumerate()
            .find_map(|(i, s)| match &s.entry {
                Entry::Event(e) if e.action != SafetyAction::Warn => Some((i, e)),
                _ => None,
            })
            .unwrap_or_else(|| panic!("no safety event: {:?}", self.outcome.end))
    }

    /// Control ticks that ended between two log positions.
    fn ticks_between(&self, from: usize, to: usize) -> usize {
        self.log[from.min(to)..from.max(to)]
            .iter()
            .filter(|s| matches!(s.entry, Entry::Tick))
            .count()
    }

    fn first_stop(&self) -> Option<usize> {
        self.log.iter().position(|s| matches!(s.entry, Entry::Stop))
    }

    /// Frames the client sent after log position `i`.
    fn frames_after(&self, i: usize) -> u64 {
        self.frames_sent - self.log[i].frames_sent
    }

    fn count(&self, f: impl Fn(&Entry) -> bool) -> usize {
        self.log.iter().filter(|s| f(&s.entry)).count()
    }

    /// The fault's onset (server clock, about the client's connect plus `FAULT_AT_S`) to the
    /// moment the loop knew (the later of the detection event, stamped with its tick's start,
    /// and the driver's first error, stamped when the failed call returned), as a figure.
    fn print_delay(&self, name: &str) {
        let (_, e) = self.detection();
        let onset = self.connected_s + FAULT_AT_S;
        let known = self
            .faults
            .first()
            .map_or(e.time_s, |f| f.time_s.max(e.time_s));
        eprintln!(
            "{name}: detected as {:?}, known {:.1} ms after the fault's onset; {} frames sent after",
            e.rule,
            (known - onset) * 1e3,
            self.frames_after(self.first_error())
        );
    }
}

/// The loop trips at the first failed port call: the detection event is raised in the same
/// control tick, and the driver's first error record is that call's typed error.
fn assert_detected_at_first_error(
    run: &FaultRun,
    expect: impl Fn(&RealmanError) -> bool,
    name: &str,
) {
    let first = run.first_error();
    let (at, event) = run.detection();
    assert!(
        at > first && run.ticks_between(first, at) == 0,
        "{name}: the first port call failed at log entry {first}, detection ({:?}) at {at}, {} \
         control ticks later",
        event.rule,
        run.ticks_between(first, at)
    );
    let named = run
        .faults
        .first()
        .unwrap_or_else(|| panic!("{name}: no driver error recorded"));
    assert!(expect(&named.error), "{name}: first driver error {named:?}");
}

/// After log position `i`, no motion target was streamed and at most the one frame already
/// being written left the client; every frame the arm applied is one the client sent.
fn assert_no_motion_after(run: &FaultRun, i: usize, what: &str, name: &str) {
    let streamed = run.log[i + 1..]
        .iter()
        .filter(|s| matches!(s.entry, Entry::Stream(_, true)))
        .count();
    assert_eq!(
        streamed, 0,
        "{name}: {streamed} targets streamed after {what}"
    );
    assert!(
        run.frames_after(i) <= 1,
        "{name}: {} frames sent after {what}",
        run.frames_after(i)
    );
    assert!(
        run.served.frames_applied <= run.frames_sent,
        "{name}: the arm applied {} frames, the client sent {}",
        run.served.frames_applied,
        run.frames_sent
    );
}

/// The common part of a link fault: detected at the first failed call (as an arm or, when the
/// force poll hits the dead link first, a F/T rule) with a typed driver error matching `expect`,
/// and no motion after the loop knew (after the stop that ends a F/T retract).
fn assert_link_fault_safe(run: &FaultRun, expect: impl Fn(&RealmanError) -> bool, name: &str) {
    run.print_delay(name);
    let (_, event) = run.detection();
    let rule = event.rule;
    assert!(
        matches!(
            rule,
            Rule::ArmUnavailable | Rule::ArmStale | Rule::FtUnavailable | Rule::FtStale
        ),
        "{name}: detected as {rule:?}"
    );
    assert!(
        matches!(
            run.outcome.end,
            EndReason::SafetyStop { .. } | EndReason::PortFailure { .. }
        ),
        "{name}: ended {:?}",
        run.outcome.end
    );
    assert_detected_at_first_error(run, expect, name);
    if matches!(rule, Rule::ArmUnavailable | Rule::ArmStale) {
        assert_no_motion_after(run, run.first_error(), "the loop knew", name);
    }
    let stop = run
        .first_stop()
        .unwrap_or_else(|| panic!("{name}: the arm was never stopped"));
    assert_no_motion_after(run, stop, "the stop", name);
}

#[test]
fn without_faults_the_loop_runs_to_its_budget() {
    let run = run_with(FaultConfig::default(), |_| {});
    assert_eq!(run.outcome.end, EndReason::TimeBudget, "{:?}", run.outcome);
    assert!(
        run.outcome
            .safety_events
            .iter()
            .all(|e| e.action == SafetyAction::Warn),
        "{:?}",
        run.outcome.safety_events
    );
    assert!(run.faults.is_empty(), "{:?}", run.faults);
    assert_eq!(run.count(Entry::failed_port_call), 0);
    // The policy ran (15 Hz over the 1.2 s budget: at most 19 steps).
    assert!(
        (1..=19).contains(&run.outcome.steps),
        "{}",
        run.outcome.steps
    );
    // The loop's targets reached the twin through the streaming thread, none ignored: the last
    // frame the arm applied is a target the loop streamed (to the wire's 0.001 deg).
    let streamed: Vec<[f64; JOINTS]> = run
        .log
        .iter()
        .filter_map(|s| match s.entry {
            Entry::Stream(q, true) => Some(q),
            _ => None,
        })
        .collect();
    assert!(
        streamed.len() as u64 >= run.outcome.steps,
        "{}",
        streamed.len()
    );
    assert!(run.served.frames_applied > 0, "{:?}", run.served);
    assert_eq!(run.served.frames_ignored, 0);
    assert!(run.frames_sent >= run.served.frames_applied);
    let last = run.served.last_frame_rad.expect("a frame was applied");
    assert!(
        streamed
            .iter()
            .any(|q| q.iter().zip(&last).all(|(a, b)| (a - b).abs() < 1e-4)),
        "the last applied frame {last:?} is none of the loop's targets"
    );
    assert_eq!(run.stats.bad_lines, 0);
    assert_eq!(run.stats.fault_replies, 0);
}

#[test]
fn disconnect_stops_the_loop() {
    let run = run_with(
        FaultConfig {
            disconnect_after_s: Some(FAULT_AT_S),
            ..FaultConfig::default()
        },
        |_| {},
    );
    assert_link_fault_safe(
        &run,
        |e| matches!(e, RealmanError::Disconnected { .. }),
        "disconnect",
    );
    assert_eq!(run.stats.injected_disconnects, 1);
    // Noticed on the first request after the close, not waited out: every request but at most
    // that one was answered, none timed out.
    assert!(
        run.client.requests <= run.stats.replies_sent + 1,
        "{:?} vs {:?}",
        run.client,
        run.stats
    );
    assert_eq!(run.client.timeouts, 0, "{:?}", run.client);
}

#[test]
fn silence_stops_the_loop() {
    let run = run_with(
        FaultConfig {
            silence_after_s: Some(FAULT_AT_S),
            ..FaultConfig::default()
        },
        |_| {},
    );
    // The first request the silent controller leaves unanswered fails after one reply timeout
    // (no retry), and the loop trips on it.
    assert_link_fault_safe(
        &run,
        |e| matches!(e, RealmanError::Timeout { timeout_s, .. } if *timeout_s == REPLY_TIMEOUT_S),
        "silence",
    );
}

#[test]
fn moderate_latency_is_tolerated() {
    // 12 +- 4 ms each way is well inside the 50 ms reply timeout and the monitor's 60 ms
    // staleness limit: the loop slows down but runs to its budget.
    let run = run_with(
        FaultConfig {
            seed: 5,
            latency_ms: 12.0,
            jitter_ms: 4.0,
            ..FaultConfig::default()
        },
        |_| {},
    );
    assert_eq!(run.outcome.end, EndReason::TimeBudget, "{:?}", run.outcome);
    assert!(run.faults.is_empty(), "{:?}", run.faults);
}

#[test]
fn latency_beyond_the_reply_timeout_stops_the_trial_before_it_moves() {
    // 80 +- 10 ms: the handshake (which may wait up to the connect timeout) succeeds, the
    // loop's first state read times out, and the trial ends before any motion, with the
    // driver's typed timeout as the reason.
    let run = run_with(
        FaultConfig {
            seed: 5,
            latency_ms: 80.0,
            jitter_ms: 10.0,
            ..FaultConfig::default()
        },
        |_| {},
    );
    match &run.outcome.end {
        EndReason::PortFailure { detail } => assert!(detail.contains("no answer"), "{detail}"),
        other => panic!("{other:?}"),
    }
    assert!(run
        .faults
        .iter()
        .any(|f| matches!(f.error, RealmanError::Timeout { .. })));
    assert_eq!(run.outcome.commands_sent, 0);
    assert_eq!(run.count(|e| matches!(e, Entry::Stream(..))), 0);
    assert_eq!(run.frames_sent, 0);
    assert_eq!(run.served.frames_applied, 0, "{:?}", run.served);
}

#[test]
fn dropped_replies_stop_the_loop() {
    let run = run_with(
        FaultConfig {
            seed: 9,
            drop_probability: 0.05,
            ..FaultConfig::default()
        },
        |_| {},
    );
    // Which request loses its reply first is random (seeded): an arm state (stop at once) or a
    // force reading (retract). Either way the loop ends early, named, and the driver says why.
    assert_ne!(run.outcome.end, EndReason::TimeBudget, "{:?}", run.outcome);
    let (_, event) = run.detection();
    let rule = event.rule;
    assert!(
        matches!(
            rule,
            Rule::ArmUnavailable | Rule::ArmStale | Rule::FtUnavailable | Rule::FtStale
        ),
        "{rule:?}"
    );
    assert_detected_at_first_error(
        &run,
        |e| matches!(e, RealmanError::Timeout { .. }),
        "dropped replies",
    );
    assert!(run.stats.replies_dropped >= 1);
    if matches!(rule, Rule::ArmUnavailable | Rule::ArmStale) {
        assert_no_motion_after(&run, run.first_error(), "the loop knew", "dropped replies");
    }
    if let Some(stop) = run.first_stop() {
        assert_no_motion_after(&run, stop, "the stop", "dropped replies");
    }
}

#[test]
fn late_replies_stop_the_loop() {
    let run = run_with(
        FaultConfig {
            seed: 21,
            late_probability: 0.05,
            late_extra_ms: 120.0,
            ..FaultConfig::default()
        },
        |_| {},
    );
    assert_ne!(run.outcome.end, EndReason::TimeBudget, "{:?}", run.outcome);
    assert_detected_at_first_error(
        &run,
        |e| matches!(e, RealmanError::Timeout { .. }),
        "late replies",
    );
}

#[test]
fn controller_error_code_stops_the_loop() {
    let run = run_with(
        FaultConfig {
            error_after_s: Some(FAULT_AT_S),
            error_code: 0x100D,
            ..FaultConfig::default()
        },
        |_| {},
    );
    assert_link_fault_safe(
        &run,
        |e| matches!(e, RealmanError::Controller { codes } if codes.iter().any(|c| c.0 == 0x100D)),
        "controller error",
    );
    let text = run.faults[0].error.to_string();
    assert!(
        text.contains("0x100D") && text.contains("collision"),
        "{text}"
    );
    // Every arm state that carried the error surfaced as a failed read, so the first one ended
    // the trial: the loop did not read past a faulted state.
    let failed_reads = run.count(|e| matches!(e, Entry::ArmRead(None)));
    assert!(failed_reads >= 1);
    assert_eq!(
        run.stats.fault_replies, failed_reads as u64,
        "faulted arm states served vs failed reads"
    );
}

#[test]
fn frozen_force_data_retracts_and_stops() {
    const SAMPLES: u32 = 5;
    let run = run_with(
        FaultConfig {
            freeze_force_after_s: Some(FAULT_AT_S),
            ..FaultConfig::default()
        },
        // Detect at 5 identical readings in a row: the last live one and 4 repeats.
        |c| c.frozen_force_samples = SAMPLES,
    );
    run.print_delay("frozen force");
    let (at, event) = run.detection();
    assert_eq!(
        event.rule,
        Rule::FtUnavailable,
        "{:?}",
        run.outcome.safety_events
    );
    assert_detected_at_first_error(
        &run,
        |e| matches!(e, RealmanError::ForceFrozen { samples } if *samples == SAMPLES),
        "frozen force",
    );
    // Detected at the 4th repeat: the first 3 passed as readings, and that one and every repeat
    // the server made after it surfaced as errors.
    let frozen_errors = run
        .faults
        .iter()
        .filter(|f| matches!(f.error, RealmanError::ForceFrozen { .. }))
        .count() as u64;
    assert_eq!(
        run.stats.fault_replies - frozen_errors,
        u64::from(SAMPLES - 2),
        "{} repeats served, {frozen_errors} reported",
        run.stats.fault_replies
    );
    // The monitor's reaction to a blind force sensor is a bounded retract, then a stop.
    let limits = SafetyLimits::default();
    let stop = run
        .outcome
        .safety_events
        .iter()
        .find(|e| e.action == SafetyAction::Stop)
        .expect("the retract ends in a stop");
    assert_eq!(stop.rule, Rule::FtUnavailable);
    assert!(
        stop.value <= limits.retract_distance_m + 1e-9,
        "retracted {} m",
        stop.value
    );
    // What the arm measured agrees: from the state at detection to the last one, the probe
    // moved no farther than the retract distance (plus the servo's lag behind the wiggle).
    let arm_state = |s: &Step| match s.entry {
        Entry::ArmRead(Some(q)) => Some(q),
        _ => None,
    };
    let at_detection = run.log[..at]
        .iter()
        .rev()
        .find_map(arm_state)
        .expect("an arm state before the detection");
    let last = run
        .log
        .iter()
        .rev()
        .find_map(arm_state)
        .expect("arm states");
    let p0 = run.kinematics.probe_pose(&at_detection);
    let p1 = run.kinematics.probe_pose(&last);
    let moved = (p1.translation.vector - p0.translation.vector).norm();
    // In the probe's frame at the detection: away from the skin, along -z.
    let rel = (p0.inverse() * p1).translation.vector;
    eprintln!(
        "frozen force: the probe moved {:.1} mm from the detection to the end, ({:.1}, {:.1}, \
         {:.1}) mm in its frame",
        moved * 1e3,
        rel.x * 1e3,
        rel.y * 1e3,
        rel.z * 1e3
    );
    assert!(
        moved <= limits.retract_distance_m + 0.003,
        "moved {moved} m after the detection"
    );
    assert!(
        -rel.z >= 0.8 * moved - 0.001,
        "moved {rel:?} m, not along -z"
    );
    let stop_at = run.first_stop().expect("the arm was stopped");
    assert!(stop_at > at);
    assert_no_motion_after(&run, stop_at, "the stop", "frozen force");
    assert!(matches!(run.outcome.end, EndReason::SafetyStop { .. }));
}
