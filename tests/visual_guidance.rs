//! Learned guidance end to end on the twin (issue 15): the descent labeller on the real phantom,
//! the visual data recorded in the closed loop (deterministic), a tiny visual policy trained on
//! it running a campaign trial, the baselines, and the shipped checkpoints loading and running.

use std::path::{Path, PathBuf};

use controllers::descent::{self, DescentConfig};
use controllers::episode::NoObserver;
use controllers::{Axis, Bin, GoalJudge};
use scenarios::dataset::{collect_visual, VisualCollectConfig};
use scenarios::policies::{descent_distance, DescentExpert, DescentExpertConfig};
use scenarios::run::run_trial;
use scenarios::scenario::{MotionSource, PolicySpec, Scenario, StopSource};
use scenarios::trial::{build_world, CampaignContext};
use worldmodel::visual::{train, TrainConfig, VisualConfig, VisualDataset, VisualModel};

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn scenario(name: &str) -> Scenario {
    Scenario::load(&root().join("scenarios").join(name)).expect("scenario")
}

#[test]
fn the_labeller_descends_on_the_real_phantom() {
    // From the scenario's starts and from states along the way: wherever some candidate
    // reduces the goal distance, the label does, and it never proposes z.
    let s = scenario("carotid_descent.toml");
    let ctx = CampaignContext::new(&s).expect("context");
    let cfg = DescentConfig::default();
    let mut checked = 0;
    for i in 0..6 {
        let world = build_world(&ctx, &s, i, s.seed).expect("world");
        let mut judge = ctx.judge(&world);
        for goal in 0..2 {
            let (pose, ind, t) = judge.probe_in_phantom();
            let instant = judge.goal_instant(goal, t).expect("goal");
            let scores = descent::score(&pose, &ctx.calibration, |p| {
                descent_distance(&instant.terms(judge.phantom(), p, ind, judge.tolerances()))
            });
            let reached = judge.judge(goal).expect("judge").reached;
            let a = descent::answer(&scores, reached, &cfg);
            assert_ne!(a.decision.axis, Axis::Z);
            if scores.best_gain() > 0.0 && !a.decision.stop {
                assert!(a.gain > 0.0, "trial {i} goal {goal}: {a:?}");
                assert_ne!(a.decision.bin, Bin::None);
                checked += 1;
            }
        }
    }
    assert!(checked >= 10, "{checked} states checked");
}

#[test]
fn the_descent_expert_reaches_every_carotid_goal() {
    let s = scenario("carotid_descent.toml");
    let ctx = CampaignContext::new(&s).expect("context");
    for i in 0..3 {
        let r = run_trial(&ctx, &s, i, s.seed, &mut NoObserver).expect("trial");
        assert!(
            r.record.goals.iter().all(|g| g.reached),
            "trial {i}: {:?}",
            r.record.outcome.end
        );
        assert!(r.record.outcome.forces.max_force_n < s.safety.force_hard_n);
    }
}

fn collect(dir: &Path, tag: &str, seed: u64, learner: Option<PathBuf>) -> VisualDataset {
    let out = dir.join(tag);
    collect_visual(&VisualCollectConfig {
        scenario: root().join("scenarios/carotid_descent.toml"),
        out: out.clone(),
        trajectories: 2,
        seconds: 4.0,
        subjects: "generated:7000000:2".into(),
        learner,
        threads: 2,
        progress: false,
        seed,
        ..VisualCollectConfig::default()
    })
    .expect("collect");
    VisualDataset::load(&out).expect("dataset loads")
}

#[test]
fn visual_data_trains_a_policy_that_runs_in_the_loop() {
    let dir = tempfile::tempdir().unwrap();
    let a = collect(dir.path(), "a", 5, None);
    let b = collect(dir.path(), "b", 5, None);
    // Deterministic: the same seed gives the same rows.
    assert_eq!(a.len(), b.len());
    assert!(a.len() >= 60, "{} rows from 2 x 4 s at 10 Hz", a.len());
    for (x, y) in a
        .trajectories
        .iter()
        .flatten()
        .zip(b.trajectories.iter().flatten())
    {
        assert_eq!(x.pixels, y.pixels);
        assert_eq!((x.axis, x.bin, x.stop), (y.axis, y.bin, y.stop));
    }
    // Labels move on x/y/rotations only; every row has its frame at 64 px.
    for s in a.trajectories.iter().flatten() {
        assert_ne!(s.axis, 2);
        assert_eq!(s.pixels.len(), 64 * 64);
    }

    let s = scenario("carotid_descent.toml");
    let ctx = CampaignContext::new(&s).expect("context");
    let mut model = VisualModel::new(
        VisualConfig {
            net: worldmodel::visual::net::VisualNetConfig::tiny(),
            ..VisualConfig::default()
        },
        "carotid",
        2,
        ctx.calibration.clone(),
        tch::Device::Cpu,
    )
    .unwrap();
    let report = train(
        &mut model,
        &[&a],
        &TrainConfig {
            epochs: 1,
            ..TrainConfig::default()
        },
        &mut |_| {},
    )
    .expect("train");
    assert!(report.steps > 0);
    let ckpt = dir.path().join("visual_tiny");
    model.save(&ckpt).unwrap();

    // The checkpoint drives a campaign trial, twice to the same record.
    let mut v = s.clone();
    v.policy = PolicySpec::Visual {
        checkpoint: ckpt.clone(),
        stop_threshold: 0.8,
        stop_repeats: 3,
    };
    v.episode.max_time_s = 3.0;
    let ctx = CampaignContext::new(&v).expect("context");
    let r1 = run_trial(&ctx, &v, 0, v.seed, &mut NoObserver).expect("trial");
    let r2 = run_trial(&ctx, &v, 0, v.seed, &mut NoObserver).expect("trial");
    assert_eq!(r1.record, r2.record);
    assert!(r1.record.outcome.steps > 10);

    // DAgger: the learner drives half the segments; the labeller still labels every row.
    let d = collect(dir.path(), "dagger", 6, Some(ckpt));
    assert!(d.len() >= 60);
}

#[test]
fn baselines_run_and_hold_still_never_reaches_a_goal() {
    let mut s = scenario("carotid_descent.toml");
    s.episode.max_time_s = 5.0;
    for motion in [MotionSource::Hold, MotionSource::Random] {
        s.policy = PolicySpec::Baseline {
            motion,
            stop: StopSource::Oracle,
            checkpoint: None,
            stop_threshold: 0.8,
            stop_repeats: 3,
        };
        s.validate().unwrap();
        assert!(s.policy.privileged());
        let ctx = CampaignContext::new(&s).expect("context");
        let r = run_trial(&ctx, &s, 0, s.seed, &mut NoObserver).expect("trial");
        if motion == MotionSource::Hold {
            // Starts are drawn at least 1.5 tolerances from goal 1.
            assert!(!r.record.goals[0].reached);
            assert_eq!(
                r.record.outcome.axis_counts.iter().sum::<u64>(),
                r.record.outcome.steps
            );
        }
    }
    // A learned baseline without a checkpoint is refused with the field named.
    s.policy = PolicySpec::Baseline {
        motion: MotionSource::Learned,
        stop: StopSource::Oracle,
        checkpoint: None,
        stop_threshold: 0.8,
        stop_repeats: 3,
    };
    let e = s.validate().unwrap_err().to_string();
    assert!(e.contains("policy.checkpoint"), "{e}");
}

#[test]
fn descent_needs_the_in_process_twin() {
    let s = scenario("carotid_descent.toml");
    let ctx = CampaignContext::new(&s).expect("context");
    let e = scenarios::trial::build_policy(&s.policy, &ctx, None, 1)
        .err()
        .expect("refused")
        .to_string();
    assert!(e.contains("ground truth"), "{e}");
    // With the world it builds.
    let world = build_world(&ctx, &s, 0, s.seed).unwrap();
    let _ = DescentExpert::new(
        DescentExpertConfig::default(),
        ctx.calibration.clone(),
        ctx.judge(&world),
        0,
    );
}

#[test]
fn the_shipped_visual_checkpoints_load_and_run() {
    for name in ["carotid_visual.toml", "thyroid_visual.toml"] {
        let mut s = scenario(name);
        s.episode.max_time_s = 4.0;
        let ctx = CampaignContext::new(&s).expect("the shipped checkpoint loads");
        let r = run_trial(&ctx, &s, 0, s.seed, &mut NoObserver).expect("trial");
        assert!(
            r.record.outcome.steps >= 30,
            "{name}: {:?}",
            r.record.outcome.end
        );
        // It sees images: the loop captured a frame at every decision and the policy moved.
        assert!(r.record.outcome.axis_counts.iter().sum::<u64>() > 0);
        assert_eq!(r.record.outcome.axis_counts[2], 0, "{name}: never z");
    }
}

#[test]
fn a_visual_checkpoint_for_another_task_or_calibration_is_refused() {
    let mut s = scenario("thyroid_visual.toml");
    if let PolicySpec::Visual { checkpoint, .. } = &mut s.policy {
        *checkpoint = root().join("checkpoints/visual_carotid");
    }
    // The whole chain: the scenario file, then the checkpoint's task against the scenario's.
    let e = format!("{:#}", CampaignContext::new(&s).err().expect("refused"));
    assert!(e.contains("carotid") && e.contains("thyroid"), "{e}");
    assert!(e.starts_with("in scenario file"), "{e}");
    // The paper's 30 Hz calibration with a checkpoint labelled on the visible primitives.
    let mut s = scenario("carotid_visual.toml");
    s.calibration = None;
    let ctx = CampaignContext::new(&s).expect("context");
    let e = scenarios::trial::build_policy(&s.policy, &ctx, None, 1)
        .err()
        .expect("refused")
        .to_string();
    assert!(e.contains("calibration"), "{e}");
}
