//! Acceptance: the full closed-loop carotid trial runs through the RealMan driver against the
//! twin served over the protocol on loopback (`serve_twin_station`: the twin with the phantom's
//! tissue contact, and the B-mode imager and phantom judge beside it on the server thread), and
//! gives the same goal verdicts as the same trial on the twin directly, with the same seed.
//!
//! Stated tolerances (the driver run is paced by the wall clock, streams at 10 ms and quantises
//! to the protocol's 0.001 units, so the two runs are not bit-identical):
//! - goal verdicts: identical (which goals were reached);
//! - arrival time of each reached goal: within 30 % or 3 s of the direct run;
//! - contact force: mean normal force within 0.3 N and the 99th percentile within 1 N of the
//!   direct run; the maximum within 3 N (the contact transient: through the driver the targets
//!   reach the arm at the 10 ms streaming period instead of every 4 ms control tick), and below
//!   the hard limit;
//! - the driver run raises no safety event above a warning and no frame is ignored.

use std::sync::{Arc, Mutex};
use std::time::Instant;

use controllers::episode::{run_episode, EpisodeOutcome, EpisodePorts, EpisodeSetup, NoObserver};
use controllers::kinematics::ArmKinematics;
use controllers::safety::SafetyAction;
use controllers::seed::{stream_seed, trial_seed};
use controllers::{Clock, Frame, GoalJudge, GoalVerdict, GroundTruth, Imager, PortError};
use drivers::realman::server::{RemoteJudge, ServerConfig, SidecarHandle, TapRecord};
use drivers::realman::{RealmanClient, RealmanConfig};
use drivers::WallClock;
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use phantoms::goals::{self, Task};
use phantoms::render::{BModeRenderer, ProbeConfig};
use phantoms::Phantom;
use robot_models::{FrameId, IkOptions, RM65B_NECK_HOME_DEG};
use scenarios::scenario::{PolicySpec, Scenario};
use scenarios::station::serve_twin_station;
use scenarios::trial::{build_policy, CampaignContext};
use sim::{BModeImager, PhantomContact, PhantomJudge, Twin};

/// Everything both runs share.
struct Prepared {
    ctx: CampaignContext,
    scenario: Scenario,
    phantom: Arc<Phantom>,
    base_from_phantom: Isometry3<f64>,
    task: Task,
    q0: [f64; 6],
    seed: u64,
}

fn prepare() -> Prepared {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("scenarios/carotid.toml");
    let mut scenario = Scenario::load(&path).expect("shipped scenario loads");
    if let PolicySpec::Expert(e) = &mut scenario.policy {
        e.error_rate = 0.0;
        e.hesitation_rate = 0.0;
        e.late_stop_rate = 0.0;
    }
    scenario.episode.max_time_s = scenario.episode.max_time_s.min(60.0);
    let ctx = CampaignContext::new(&scenario).expect("context");
    let seed = trial_seed(scenario.seed, 0);
    let subject = &ctx.subjects[0];
    let phantom = Arc::new(Phantom::new(subject, scenario.disturbances.clone()));
    let task = scenario.task.phantom_task();
    let base_from_phantom = scenario.placement.base_from_phantom();
    // A nearby off-target start: 6 mm lateral and 5 deg about the beam from the first goal's
    // view, lifted 1 mm off the skin so the force controller makes the contact.
    let goal = goals::target_pose(&phantom, task, 0, 0.0);
    let offset = Isometry3::from_parts(
        Translation3::new(0.006, 0.0, -0.001),
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 5f64.to_radians()),
    );
    let start = base_from_phantom * goal * offset;
    let home = RM65B_NECK_HOME_DEG.map(f64::to_radians);
    let q0 = ctx
        .model
        .ik(&start, FrameId::Probe, &home, &IkOptions::default())
        .expect("start pose reachable")
        .q_rad;
    Prepared {
        ctx,
        scenario,
        phantom,
        base_from_phantom,
        task,
        q0,
        seed,
    }
}

fn build_twin(p: &Prepared) -> sim::SharedTwin {
    let contact = PhantomContact::new(p.phantom.clone(), p.base_from_phantom);
    let mut twin = Twin::new(
        p.ctx.model.clone(),
        p.scenario.twin.clone(),
        Box::new(contact),
        p.seed,
    )
    .expect("twin");
    twin.set_joint_positions(&p.q0).expect("start pose");
    sim::share(twin)
}

fn run(
    p: &Prepared,
    arm: &mut dyn controllers::Arm,
    ft: &mut dyn controllers::ForceTorqueSensor,
    clock: &mut dyn controllers::Clock,
    imager: &mut dyn Imager,
    judge: &mut dyn GoalJudge,
) -> EpisodeOutcome {
    let mut policy = build_policy(
        &p.scenario.policy,
        &p.ctx,
        None,
        stream_seed(p.seed, "policy"),
    )
    .expect("policy");
    let kin = ArmKinematics::new(p.ctx.model.clone());
    let control = p.scenario.control.hybrid();
    let setup = EpisodeSetup {
        kinematics: &kin,
        calibration: &p.ctx.calibration,
        episode: &p.scenario.episode,
        control: &control,
        safety: &p.scenario.safety,
        goal_count: p.task.goal_count(),
    };
    run_episode(
        EpisodePorts {
            arm,
            ft,
            clock,
            imager,
            policy: policy.as_mut(),
            judge,
        },
        &setup,
        &mut NoObserver,
    )
    .expect("episode")
}

fn direct(p: &Prepared) -> EpisodeOutcome {
    let shared = build_twin(p);
    let (mut arm, mut ft, mut clock) = sim::ports(&shared);
    let mut imager = BModeImager::new(
        shared.clone(),
        p.phantom.clone(),
        ProbeConfig::default(),
        p.base_from_phantom,
    )
    .expect("imager");
    let mut judge = PhantomJudge::new(
        shared.clone(),
        p.phantom.clone(),
        p.task,
        p.ctx.tolerances.clone(),
        p.base_from_phantom,
    );
    run(p, &mut arm, &mut ft, &mut clock, &mut imager, &mut judge)
}

/// What lives beside the served twin: the pieces that must see its ground truth.
struct Station {
    imager: BModeImager,
    judge: PhantomJudge,
}

fn judge_goal(s: &mut Station, k: usize) -> Result<GoalVerdict, PortError> {
    s.judge.judge(k)
}
fn truth(s: &mut Station, k: usize) -> Option<GroundTruth> {
    s.judge.ground_truth(k)
}

/// The scanner, as on the real setup a separate device from the arm's controller: it renders on
/// the loop's side from the twin's true probe pose (fetched from the server thread, cheap), so
/// rendering never delays the controller's replies. Frames are stamped on the loop's clock.
struct Scanner {
    sidecar: SidecarHandle<Station>,
    renderer: BModeRenderer,
    phantom: Arc<Phantom>,
    clock: WallClock,
}

impl Imager for Scanner {
    fn capture(&mut self) -> Result<Frame, PortError> {
        let (pose, indentation_m, twin_time_s) = self
            .sidecar
            .call(1.0, |s| s.imager.probe_in_phantom())
            .map_err(|e| PortError::Disconnected {
                port: "scanner",
                detail: e.to_string(),
            })?;
        let img = self
            .renderer
            .render(&self.phantom, &pose, indentation_m, twin_time_s);
        Ok(Frame {
            time_s: self.clock.now_s(),
            width: img.width,
            height: img.height,
            pixels: img.pixels,
        })
    }
}

fn through_driver(p: &Arc<Prepared>) -> (EpisodeOutcome, TapRecord) {
    let tap = Arc::new(Mutex::new(TapRecord::default()));
    let prepared = p.clone();
    let station = serve_twin_station(
        ServerConfig {
            addr: "127.0.0.1:0".parse().unwrap(),
            ..ServerConfig::default()
        },
        Some((tap.clone(), Instant::now())),
        move || {
            let shared = build_twin(&prepared);
            let imager = BModeImager::new(
                shared.clone(),
                prepared.phantom.clone(),
                ProbeConfig::default(),
                prepared.base_from_phantom,
            )
            .map_err(|e| e.to_string())?;
            let judge = PhantomJudge::new(
                shared.clone(),
                prepared.phantom.clone(),
                prepared.task,
                prepared.ctx.tolerances.clone(),
                prepared.base_from_phantom,
            );
            Ok((
                shared,
                prepared.ctx.model.clone(),
                Station { imager, judge },
            ))
        },
    )
    .expect("station starts");
    let clock = WallClock::start_now();
    let client =
        RealmanClient::connect(RealmanConfig::at(station.server.addr().to_string()), clock)
            .expect("driver connects");
    let (mut arm, mut ft, _shared) = client.split();
    let mut imager = Scanner {
        sidecar: station.sidecar.clone(),
        renderer: BModeRenderer::new(ProbeConfig::default()).expect("renderer"),
        phantom: p.phantom.clone(),
        clock,
    };
    let mut judge = RemoteJudge::new(station.sidecar.clone(), 2.0, judge_goal, truth);
    let mut loop_clock = clock;
    let outcome = run(
        p,
        &mut arm,
        &mut ft,
        &mut loop_clock,
        &mut imager,
        &mut judge,
    );
    drop((arm, ft, _shared));
    drop(station);
    let served = tap.lock().map(|t| t.clone()).unwrap_or_default();
    (outcome, served)
}

#[test]
fn carotid_trial_through_the_driver_matches_the_direct_twin() {
    let p = Arc::new(prepare());
    let a = direct(&p);
    let t = Instant::now();
    let (b, served) = through_driver(&p);
    eprintln!(
        "mean normal {} vs {}, p99 {} vs {}",
        a.forces.mean_normal_force_n,
        b.forces.mean_normal_force_n,
        a.forces.p99_force_n,
        b.forces.p99_force_n
    );
    eprintln!(
        "direct: {:?} goals {:?} max force {:.2} N; driver ({:.1} s wall): {:?} goals {:?} max force {:.2} N",
        a.end,
        a.goals,
        a.forces.max_force_n,
        t.elapsed().as_secs_f64(),
        b.end,
        b.goals,
        b.forces.max_force_n
    );
    eprintln!(
        "contact force direct / driver: max {:.2} / {:.2} N, p99 {:.2} / {:.2} N, mean normal {:.3} / {:.3} N",
        a.forces.max_force_n,
        b.forces.max_force_n,
        a.forces.p99_force_n,
        b.forces.p99_force_n,
        a.forces.mean_normal_force_n,
        b.forces.mean_normal_force_n
    );
    let reached = |o: &EpisodeOutcome| o.goals.iter().map(|g| g.is_some()).collect::<Vec<_>>();
    assert_eq!(
        reached(&a),
        reached(&b),
        "goal verdicts differ; driver run events: {:?}",
        b.safety_events
    );
    for (ga, gb) in a.goals.iter().zip(&b.goals) {
        if let (Some(ga), Some(gb)) = (ga, gb) {
            let (ta, tb) = (ga.time_s, gb.time_s);
            assert!(
                (ta - tb).abs() <= (0.3 * ta).max(3.0),
                "arrival {ta:.2} s direct vs {tb:.2} s through the driver"
            );
        }
    }
    assert!(
        (a.forces.max_force_n - b.forces.max_force_n).abs() <= 3.0,
        "max force {} vs {}",
        a.forces.max_force_n,
        b.forces.max_force_n
    );
    assert!(
        (a.forces.p99_force_n - b.forces.p99_force_n).abs() <= 1.0,
        "p99 force {} vs {}",
        a.forces.p99_force_n,
        b.forces.p99_force_n
    );
    assert!(
        b.forces.max_force_n < p.scenario.safety.force_hard_n,
        "driver run stayed below the hard force limit"
    );
    assert!(
        (a.forces.mean_normal_force_n - b.forces.mean_normal_force_n).abs() <= 0.3,
        "mean normal force {} vs {}",
        a.forces.mean_normal_force_n,
        b.forces.mean_normal_force_n
    );
    assert!(
        b.safety_events
            .iter()
            .all(|e| e.action == SafetyAction::Warn),
        "{:?}",
        b.safety_events
    );
    assert_eq!(served.frames_ignored, 0, "{served:?}");
    assert!(served.frames_applied > 100);
}
