use std::path::Path;

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use super::*;

const PX: usize = 8;

/// A synthetic trajectory: the probe slides 1 mm per frame along phantom x, turning 0.01 rad
/// per frame about its own z.
fn synthetic(id: &str, group: Group, split: Split, n: usize, wrench: bool) -> Trajectory {
    let frames = (0..n * PX * PX).map(|i| (i * 7 % 251) as u8).collect();
    let times_s = (0..n).map(|i| 0.25 + i as f64 * 0.1).collect();
    let poses = (0..n)
        .map(|i| {
            Isometry3::from_parts(
                Translation3::new(0.001 * i as f64, 0.02, -0.01),
                UnitQuaternion::from_scaled_axis(Vector3::new(0.0, 0.0, 0.01 * i as f64)),
            )
        })
        .collect();
    let goal_arrivals = if group.is_directed() {
        vec![
            GoalArrival {
                goal: 0,
                frame: n / 3,
            },
            GoalArrival {
                goal: 1,
                frame: 2 * n / 3,
            },
        ]
    } else {
        Vec::new()
    };
    Trajectory {
        meta: TrajectoryMeta {
            id: id.into(),
            subject: "s01".into(),
            split,
            group,
            task: Some("carotid".into()),
            frame_rate_hz: 10.0,
            image_px: PX,
            frame_count: n,
            seed: 42,
            source: "unit test".into(),
            goal_names: vec!["a".into(), "b".into()],
            goal_arrivals,
        },
        frames,
        times_s,
        poses,
        wrenches: wrench.then(|| {
            (0..n)
                .map(|i| [0.1, -0.2, 4.0 + i as f64, 0.0, 0.01, -0.02])
                .collect()
        }),
        labels: None,
    }
}

fn write_dataset(root: &Path, ts: &[Trajectory]) {
    for t in ts {
        write_trajectory(root, t).unwrap();
    }
    let m = DatasetManifest::new(PX, 10.0, ts.iter().map(|t| t.meta.id.clone()).collect());
    write_manifest(root, &m).unwrap();
}

fn sample_dataset(root: &Path) -> Vec<Trajectory> {
    let mut big_seed = synthetic("random_000", Group::Random, Split::Train, 20, false);
    big_seed.meta.seed = u64::MAX - 5;
    let ts = vec![
        synthetic("carotid_000", Group::Carotid, Split::Train, 30, true),
        big_seed,
        synthetic("thyroid_000", Group::Thyroid, Split::Test, 25, true),
    ];
    write_dataset(root, &ts);
    ts
}

fn err_text(root: &Path) -> String {
    Dataset::load(root).unwrap_err().to_string()
}

fn edit(path: &Path, from: &str, to: &str) {
    let text = std::fs::read_to_string(path).unwrap();
    assert!(text.contains(from), "{from:?} not in {}", path.display());
    std::fs::write(path, text.replacen(from, to, 1)).unwrap();
}

#[test]
fn round_trip_is_exact() {
    let dir = tempfile::tempdir().unwrap();
    let ts = sample_dataset(dir.path());
    let d = Dataset::load(dir.path()).unwrap();
    assert_eq!(d.trajectories, ts);
    assert_eq!(d.split(Split::Train).count(), 2);
    assert_eq!(d.indices(Some(Split::Test), &[Group::Thyroid]), vec![2]);
    // Writing what was read gives the same bytes.
    let again = tempfile::tempdir().unwrap();
    write_dataset(again.path(), &d.trajectories);
    for f in [FRAMES_FILE, POSES_FILE, META_FILE] {
        let a = std::fs::read(dir.path().join("carotid_000").join(f)).unwrap();
        let b = std::fs::read(again.path().join("carotid_000").join(f)).unwrap();
        assert_eq!(a, b, "{f}");
    }
}

#[test]
fn relative_motion_matches_a_hand_computed_case() {
    let mut t = synthetic("x", Group::Random, Split::Train, 2, false);
    // Probe i at (1, 0, 0) turned 90 deg about z; probe j at (1, 1, 0), additionally tilted 0.1
    // rad about its own x. In i's frame, +y of the phantom is +x of the probe, so j is 1 m along
    // probe x; the rotation from i to j is 0.1 rad about x.
    let rz = UnitQuaternion::from_scaled_axis(Vector3::z() * std::f64::consts::FRAC_PI_2);
    t.poses[0] = Isometry3::from_parts(Translation3::new(1.0, 0.0, 0.0), rz);
    t.poses[1] = Isometry3::from_parts(
        Translation3::new(1.0, 1.0, 0.0),
        rz * UnitQuaternion::from_scaled_axis(Vector3::x() * 0.1),
    );
    let a = t.relative_motion(0, 1);
    let expect = [1.0, 0.0, 0.0, 0.1, 0.0, 0.0];
    for d in 0..6 {
        assert!((a[d] - expect[d]).abs() < 1e-12, "{a:?}");
    }
    let back = t.relative_motion(1, 0);
    // Back: j sees i 1 m behind it along its own x (the tilt about x leaves x alone).
    assert!(
        (back[3] + 0.1).abs() < 1e-12 && (back[0] + 1.0).abs() < 1e-12,
        "{back:?}"
    );
}

#[test]
fn action_scales_are_the_rms_of_training_steps() {
    let dir = tempfile::tempdir().unwrap();
    sample_dataset(dir.path());
    let d = Dataset::load(dir.path()).unwrap();
    let s = d.action_scales();
    // Each step: 1 mm along phantom x seen from a probe turned by 0.01 i rad, plus 0.01 rad
    // about z. The translation's length is exactly 1 mm.
    let planar = (s[0] * s[0] + s[1] * s[1]).sqrt();
    assert!((planar - 0.001).abs() < 1e-9, "{s:?}");
    assert!((s[5] - 0.01).abs() < 1e-9, "{s:?}");
    assert_eq!(s[2], MIN_ACTION_SCALE);
    assert_eq!(s[3], MIN_ACTION_SCALE);
    // 30 + 20 frames in train: 48 steps.
    assert_eq!(d.step_motions(Split::Train).len(), 48);
}

#[test]
fn manifest_errors_name_field_and_expectation() {
    let dir = tempfile::tempdir().unwrap();
    sample_dataset(dir.path());
    let m = dir.path().join(MANIFEST_FILE);
    edit(&m, "version = 1", "version = 2");
    let e = err_text(dir.path());
    assert!(
        e.contains("dataset.toml") && e.contains("`version`") && e.contains("reads version 1"),
        "{e}"
    );
    edit(&m, "version = 2", "version = 1\nimage_size = 3");
    let e = err_text(dir.path());
    assert!(
        e.contains("dataset.toml") && e.contains("image_size"),
        "{e}"
    );
    edit(&m, "version = 1\nimage_size = 3", "version = 1");
    edit(&m, "\"random_000\"", "\"missing_000\"");
    let e = err_text(dir.path());
    assert!(
        e.contains("missing_000") && e.contains("not a folder"),
        "{e}"
    );
    edit(&m, "\"missing_000\"", "\"../x\"");
    let e = err_text(dir.path());
    assert!(
        e.contains("trajectories[1]") && e.contains("folder name"),
        "{e}"
    );
    edit(&m, "\"../x\"", "\"random_000\"");
    edit(&m, "image_px = 8", "image_px = 16");
    let e = err_text(dir.path());
    assert!(
        e.contains("meta.toml") && e.contains("`image_px`") && e.contains("expected 16"),
        "{e}"
    );
    edit(&m, "image_px = 16", "image_px = 8");
    Dataset::load(dir.path()).unwrap();
}

#[test]
fn meta_errors_name_field_and_expectation() {
    let dir = tempfile::tempdir().unwrap();
    sample_dataset(dir.path());
    let meta = dir.path().join("carotid_000").join(META_FILE);
    let cases: &[(&str, &str, &[&str])] = &[
        (
            "split = \"train\"",
            "split = \"validation\"",
            &["meta.toml", "validation"],
        ),
        (
            "seed = 42",
            "seed = 42\ncolour = true",
            &["meta.toml", "colour"],
        ),
        (
            "goal = 1\nframe = 20",
            "goal = 1\nframe = 30",
            &["goal_arrivals[1].frame", "below frame_count = 30"],
        ),
        (
            "goal = 1\nframe = 20",
            "goal = 1\nframe = 5",
            &["goal_arrivals[1].frame", "time order"],
        ),
        (
            "goal = 1\nframe = 20",
            "goal = 2\nframe = 20",
            &["goal_arrivals[1].goal", "below 2"],
        ),
        (
            "id = \"carotid_000\"",
            "id = \"carotid_001\"",
            &["`id`", "folder name \"carotid_000\""],
        ),
        (
            "frame_count = 30",
            "frame_count = 29",
            &["frames.npy", "expected [29, 8, 8]"],
        ),
    ];
    for (from, to, want) in cases {
        edit(&meta, from, to);
        let e = err_text(dir.path());
        for w in *want {
            assert!(e.contains(w), "{to:?}: {e:?} lacks {w:?}");
        }
        edit(&meta, to, from);
    }
    Dataset::load(dir.path()).unwrap();
}

#[test]
fn pose_and_frame_errors_name_line_and_expectation() {
    let dir = tempfile::tempdir().unwrap();
    let ts = sample_dataset(dir.path());
    let csv = dir.path().join("carotid_000").join(POSES_FILE);
    let original = std::fs::read_to_string(&csv).unwrap();
    let lines: Vec<&str> = original.lines().collect();

    let with = |k: usize, new: &str| {
        let mut l: Vec<String> = lines.iter().map(|s| s.to_string()).collect();
        l[k] = new.to_string();
        std::fs::write(&csv, l.join("\n") + "\n").unwrap();
        err_text(dir.path())
    };
    // Header with a wrong name.
    let e = with(0, &lines[0].replace("qw", "w"));
    assert!(
        e.contains("poses.csv") && e.contains("line 1") && e.contains("t_s,x_m"),
        "{e}"
    );
    // Time going backwards at the 4th data row (line 5).
    let mut cells: Vec<String> = lines[4].split(',').map(String::from).collect();
    cells[0] = "0.0".into();
    let e = with(4, &cells.join(","));
    assert!(
        e.contains("line 5") && e.contains("strictly increasing"),
        "{e}"
    );
    // A quaternion that is not unit.
    let mut cells: Vec<String> = lines[3].split(',').map(String::from).collect();
    cells[7] = "2.0".into();
    let e = with(3, &cells.join(","));
    assert!(e.contains("line 4") && e.contains("unit quaternion"), "{e}");
    // Too few values and a non-number.
    let e = with(2, "0.35,1,2");
    assert!(e.contains("line 3") && e.contains("expected 14"), "{e}");
    let mut cells: Vec<String> = lines[2].split(',').map(String::from).collect();
    cells[2] = "abc".into();
    let e = with(2, &cells.join(","));
    assert!(
        e.contains("line 3") && e.contains("`y_m`") && e.contains("expected a number"),
        "{e}"
    );
    // One row fewer than frames.
    std::fs::write(&csv, lines[..lines.len() - 1].join("\n") + "\n").unwrap();
    let e = err_text(dir.path());
    assert!(
        e.contains("poses.csv") && e.contains("29 pose rows") && e.contains("frame_count = 30"),
        "{e}"
    );
    std::fs::write(&csv, &original).unwrap();

    // A frames file with the wrong shape (one frame short, meta unchanged).
    let frames = dir.path().join("carotid_000").join(FRAMES_FILE);
    npy::write_u8(&frames, [29, PX, PX], &ts[0].frames[..29 * PX * PX]).unwrap();
    let e = err_text(dir.path());
    assert!(
        e.contains("frames.npy") && e.contains("[29, 8, 8]") && e.contains("expected [30, 8, 8]"),
        "{e}"
    );
    std::fs::write(&frames, b"not numpy").unwrap();
    let e = err_text(dir.path());
    assert!(e.contains("frames.npy") && e.contains("magic"), "{e}");
}

#[test]
fn writer_refuses_invalid_trajectories() {
    let dir = tempfile::tempdir().unwrap();
    let mut t = synthetic("bad", Group::Carotid, Split::Train, 10, false);
    t.times_s[5] = t.times_s[4];
    let e = write_trajectory(dir.path(), &t).unwrap_err().to_string();
    assert!(e.contains("strictly increasing"), "{e}");
    let mut t = synthetic("bad", Group::Carotid, Split::Train, 10, false);
    t.frames.pop();
    let e = write_trajectory(dir.path(), &t).unwrap_err().to_string();
    assert!(e.contains("frames.npy") && e.contains("10 x 8 x 8"), "{e}");
    assert!(!dir.path().join("bad").exists());
}

#[test]
fn goal_schedule_follows_the_arrivals() {
    let t = synthetic("x", Group::Carotid, Split::Train, 30, false);
    // Arrivals: goal 0 at frame 10, goal 1 at frame 20.
    assert_eq!(t.active_goal(0), Some(0));
    assert_eq!(t.active_goal(10), Some(0));
    assert_eq!(t.active_goal(11), Some(1));
    assert_eq!(t.active_goal(20), Some(1));
    assert_eq!(t.active_goal(21), None);
    assert!(t.is_arrival(10) && t.is_arrival(20) && !t.is_arrival(11));
    assert_eq!(t.frame_at_time(0.25 + 1.04), 10);
    assert_eq!(t.frame_at_time(100.0), 29);
}

#[test]
fn wm_windows_are_valid_and_reproducible() {
    let dir = tempfile::tempdir().unwrap();
    sample_dataset(dir.path());
    let d = Dataset::load(dir.path()).unwrap();
    let s = WindowSampler::new(&d, Split::Train, &[]).unwrap();
    let spec = WmWindowSpec {
        context_frames: 4,
        min_offset_s: 0.2,
        max_offset_s: 1.5,
    };
    let draw = |seed| {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        (0..200)
            .map(|_| s.sample_wm(&mut rng, &spec).unwrap())
            .collect::<Vec<_>>()
    };
    let a = draw(3);
    assert_eq!(a, draw(3));
    assert_ne!(a, draw(4));
    let mut seen = std::collections::HashSet::new();
    for w in &a {
        let t = &d.trajectories[w.trajectory];
        assert_eq!(t.meta.split, Split::Train);
        assert_eq!(w.context.len(), 4);
        assert!(w.context.windows(2).all(|p| p[1] == p[0] + 1));
        let last = *w.context.last().unwrap();
        assert!(w.target > last && w.target < t.len());
        assert!(w.dt_s >= 0.2 - 1e-9 && w.dt_s <= 1.5 + 1e-9, "{}", w.dt_s);
        assert_eq!(w.action, t.relative_motion(last, w.target));
        seen.insert(w.trajectory);
    }
    assert_eq!(seen.len(), 2, "both training trajectories are drawn");
    // Fixed-horizon windows for evaluation.
    let ev = s.wm_windows_at(4, 1.0, 5);
    assert!(!ev.is_empty());
    assert!(ev.iter().all(|w| (w.dt_s - 1.0).abs() < 1e-9));
    // Offsets longer than every trajectory are an error, not a hang.
    let long = WmWindowSpec {
        min_offset_s: 100.0,
        max_offset_s: 200.0,
        ..spec
    };
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    assert!(s.sample_wm(&mut rng, &long).is_err());
    assert!(WindowSampler::new(&d, Split::Test, &[Group::Random]).is_err());
}

#[test]
fn policy_windows_carry_goals_and_stops() {
    let dir = tempfile::tempdir().unwrap();
    sample_dataset(dir.path());
    let d = Dataset::load(dir.path()).unwrap();
    let s = WindowSampler::new(&d, Split::Train, &[]).unwrap();
    let spec = PolicyWindowSpec {
        context_frames: 4,
        horizon: 3,
    };
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let mut stops = 0;
    for _ in 0..300 {
        let w = s.sample_policy(&mut rng, &spec).unwrap();
        let t = &d.trajectories[w.trajectory];
        assert_eq!(
            t.meta.group,
            Group::Carotid,
            "only directed scans have goals"
        );
        let last = *w.context.last().unwrap();
        assert_eq!(w.prev_actions.len(), 4);
        assert_eq!(w.prev_actions[3], t.relative_motion(last - 1, last));
        assert_eq!(w.actions[0], t.relative_motion(last, last + 1));
        // The carotid trajectory has 30 frames with arrivals at 10 (goal 0) and 20 (goal 1).
        assert!(last + 2 <= 20);
        for h in 0..3 {
            let f = last + h;
            assert_eq!(w.goals[h], usize::from(f > 10));
            assert_eq!(w.stop[h], f == 10 || f == 20);
            stops += usize::from(w.stop[h]);
        }
    }
    assert!(stops > 0);
}

#[test]
fn expert_labels_round_trip_and_must_cover_every_frame() {
    let dir = tempfile::tempdir().unwrap();
    let mut t = synthetic("carotid_000", Group::Carotid, Split::Train, 6, false);
    t.labels = Some(
        (0..6)
            .map(|i| FrameLabel {
                goal: if i < 5 { Some(i / 3) } else { None },
                axis: (i % 6) as u8,
                bin: (i % 5) as u8,
                stop: i == 2,
            })
            .collect(),
    );
    write_dataset(dir.path(), std::slice::from_ref(&t));
    let d = Dataset::load(dir.path()).unwrap();
    assert_eq!(d.trajectories[0].labels, t.labels);
    // One row short: named by file.
    let path = dir.path().join("carotid_000").join(LABELS_FILE);
    let text = std::fs::read_to_string(&path).unwrap();
    let short: String = text.lines().take(6).map(|l| format!("{l}\n")).collect();
    std::fs::write(&path, short).unwrap();
    let e = Dataset::load(dir.path()).unwrap_err().to_string();
    assert!(
        e.contains("labels.csv") && e.contains("5 label rows"),
        "{e}"
    );
    // A goal beyond the trajectory's goal names.
    std::fs::write(&path, text.replace("1,4,4,0", "2,4,4,0")).unwrap();
    let e = Dataset::load(dir.path()).unwrap_err().to_string();
    assert!(e.contains("labels.csv") && e.contains("`goal`"), "{e}");
}
