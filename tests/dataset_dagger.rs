//! `sonotwin dataset dagger` end to end: the shipped learned scenario's policy drives on training
//! subjects in turns with the clean expert, every frame carries the expert's answer, the data
//! loads through the validating reader and trains the policy; a learner that stops everywhere
//! never advances a goal it has not reached.

use std::path::{Path, PathBuf};

use controllers::seed::stream_seed;
use controllers::{Axis, Bin, Decision, Observation, Policy, PortError};
use scenarios::dataset::{
    dagger, labelling_expert, record, DaggerConfig, DaggerPolicy, RecordSpec,
};
use scenarios::policies::ScriptedExpert;
use scenarios::scenario::Scenario;
use scenarios::trial::{build_world, CampaignContext};
use worldmodel::data::{Dataset, Group, Split};

fn learned_scenario() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("scenarios/carotid_learned.toml")
}

fn config(out: &Path, share: f64) -> DaggerConfig {
    DaggerConfig {
        scenario: learned_scenario(),
        policy: None,
        out: out.to_path_buf(),
        trajectories: 2,
        seconds: 4.0,
        learner_share: share,
        segment_s: 0.5,
        image_px: 64,
        seed: 3,
        threads: 2,
        progress: false,
        force: false,
    }
}

#[test]
fn dagger_frames_carry_the_experts_answers_and_train_the_policy() {
    tch::set_num_threads(1);
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("dagger");
    let report = dagger(&config(&root, 0.5)).expect("dagger data");
    assert_eq!(report.trajectories, 2);
    assert!(
        report.learner_step_share > 0.1 && report.learner_step_share < 0.9,
        "{report:?}"
    );
    assert!((0.0..=1.0).contains(&report.agreement));
    let d = Dataset::load(&root).expect("loads");
    assert_eq!(d.frame_rate_hz(), 30.0, "recorded at the policy rate");
    for t in &d.trajectories {
        assert_eq!(t.meta.group, Group::Carotid);
        assert_eq!(t.meta.split, Split::Train);
        assert_eq!(
            phantoms::subjects::split(&t.meta.subject).unwrap(),
            phantoms::Split::Train,
            "{}: DAgger data never uses held-out people",
            t.meta.id
        );
        let labels = t
            .labels
            .as_ref()
            .expect("every DAgger trajectory is labelled");
        assert_eq!(labels.len(), t.len());
        assert!(labels.iter().all(|l| l.goal.is_some()), "{}", t.meta.id);
        // The clean expert never moves along z (the force controller's axis).
        assert!(labels
            .iter()
            .all(|l| l.stop || l.bin == 2 || l.axis != Axis::Z.index() as u8));
        // 4 s at 30 Hz from the first decision.
        assert!((118..=122).contains(&t.len()), "{}", t.len());
    }

    // Same seed, same files.
    let again = dir.path().join("again");
    dagger(&config(&again, 0.5)).unwrap();
    for t in &d.trajectories {
        for f in ["frames.npy", "poses.csv", "labels.csv", "meta.toml"] {
            assert_eq!(
                std::fs::read(root.join(&t.meta.id).join(f)).unwrap(),
                std::fs::read(again.join(&t.meta.id).join(f)).unwrap(),
                "{}/{f}",
                t.meta.id
            );
        }
    }

    // Trains: every frame is a window (the labels, not the arrivals, decide what counts).
    let wm = worldmodel::world_model::WorldModel::load(
        &Path::new(env!("CARGO_MANIFEST_DIR")).join("checkpoints/wm_tiny"),
        tch::Device::Cpu,
    )
    .unwrap();
    let pdata = worldmodel::pipeline::policy_data(
        &d,
        &wm,
        Group::Carotid,
        &dir.path().join("cache"),
        &mut |_, _| {},
    )
    .expect("policy data from DAgger trajectories");
    assert_eq!(pdata.train.len(), 2);
    let shipped = worldmodel::policy::PolicyModel::load(
        &Path::new(env!("CARGO_MANIFEST_DIR")).join("checkpoints/policy_carotid"),
        tch::Device::Cpu,
    )
    .unwrap();
    let windows = worldmodel::pipeline::policy_windows(&shipped, &pdata.train).unwrap();
    assert_eq!(windows.len(), d.frame_count());
}

#[test]
fn the_learner_drives_exactly_as_asked() {
    let dir = tempfile::tempdir().unwrap();
    let none = dagger(&config(&dir.path().join("expert"), 0.0)).unwrap();
    assert_eq!(none.learner_step_share, 0.0);
    let all = dagger(&config(&dir.path().join("learner"), 1.0)).unwrap();
    assert_eq!(all.learner_step_share, 1.0);
    assert!(dagger(&config(&dir.path().join("bad"), 1.5)).is_err());
    let e = dagger(&DaggerConfig {
        scenario: Path::new(env!("CARGO_MANIFEST_DIR")).join("scenarios/carotid.toml"),
        ..config(&dir.path().join("scripted"), 0.5)
    })
    .unwrap_err()
    .to_string();
    assert!(e.contains("learned"), "{e}");
    // A --policy that is not there is named before anything runs.
    let e = dagger(&DaggerConfig {
        policy: Some(dir.path().join("no_such_policy")),
        ..config(&dir.path().join("missing"), 0.5)
    })
    .unwrap_err();
    let e = format!("{e:#}");
    assert!(e.contains("no_such_policy"), "{e}");
    assert!(!dir.path().join("missing").exists(), "nothing written");
}

/// Stops at every step, wherever it is.
struct AlwaysStop;

impl Policy for AlwaysStop {
    fn wants_images(&self) -> bool {
        false
    }

    fn decide(&mut self, _obs: &Observation<'_>) -> Result<Decision, PortError> {
        Ok(Decision {
            axis: Axis::X,
            bin: Bin::None,
            stop: true,
        })
    }
}

#[test]
fn a_learner_stop_away_from_the_goal_is_held_not_counted() {
    let mut s =
        Scenario::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("scenarios/carotid.toml"))
            .unwrap();
    s.subjects = scenarios::scenario::SubjectSelection::Group("train".into());
    s.episode.max_time_s = 3.0;
    // Well away from goal 1: never reached in 3 s of holding.
    s.start.min_goal_distance = 3.0;
    let ctx = CampaignContext::new(&s).unwrap();
    let world = build_world(&ctx, &s, 0, 9).unwrap();
    let judge = ctx.judge(&world);
    let mut policy = DaggerPolicy::new(
        Box::new(AlwaysStop),
        ScriptedExpert::new(labelling_expert(), ctx.calibration.clone(), 1),
        judge,
        world.task.goal_count(),
        1.0,
        15,
        stream_seed(world.seed, "dagger"),
    );
    let spec = RecordSpec {
        id: "dagger_carotid_000",
        group: Group::Carotid,
        split: Split::Train,
        frame_rate_hz: 30.0,
        image_px: 32,
        source: "test".into(),
    };
    let (t, _) = record(&ctx, &s, &world, &spec, &mut policy).unwrap();
    let labels = t.labels.clone().unwrap();
    assert!(
        t.meta.goal_arrivals.is_empty(),
        "{:?}",
        t.meta.goal_arrivals
    );
    assert_eq!(policy.learner_false_stops, policy.steps);
    // The expert, asked at the start pose, moves (it is not at the goal).
    assert!(labels.iter().all(|l| !l.stop && l.goal == Some(0)));
    assert!(labels.iter().any(|l| l.bin != 2));
    // The probe held still: the learner's stops were never executed as motion.
    let first = t.poses[0].translation.vector;
    let last = t.poses[t.len() - 1].translation.vector;
    assert!((first - last).xy().norm() < 1e-3, "{first} -> {last}");
}
