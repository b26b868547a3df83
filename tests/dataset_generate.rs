//! `sonotwin dataset generate` end to end on the twin: a tiny dataset is generated, read back
//! through `worldmodel::data`'s validating loader, and checked against what the format promises
//! (groups, splits by person, shapes, relative motions matching the poses, determinism).

use std::path::Path;

use nalgebra::{Matrix3, Rotation3, Vector3};
use scenarios::dataset::{generate, GenerateConfig, SubjectChoice};
use worldmodel::data::{Dataset, Group, Split};

fn tiny(out: &Path, seed: u64) -> GenerateConfig {
    GenerateConfig {
        out: out.to_path_buf(),
        trajectories_per_group: 1,
        seconds: 3.0,
        frame_rate_hz: 10.0,
        image_px: 32,
        seed,
        subjects: SubjectChoice::All,
        threads: 2,
        progress: false,
        force: false,
    }
}

fn files(root: &Path) -> Vec<(String, Vec<u8>)> {
    let mut out = Vec::new();
    let mut stack = vec![root.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else {
                let rel = p.strip_prefix(root).unwrap().to_string_lossy().to_string();
                out.push((rel, std::fs::read(&p).unwrap()));
            }
        }
    }
    out.sort();
    out
}

#[test]
fn generated_dataset_loads_and_matches_its_poses() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("ds");
    let report = generate(&tiny(&root, 11)).unwrap();
    assert_eq!(report.trajectories, 3);

    let d = Dataset::load(&root).unwrap();
    assert_eq!(d.image_px(), 32);
    let groups: Vec<Group> = d.trajectories.iter().map(|t| t.meta.group).collect();
    assert_eq!(groups, vec![Group::Carotid, Group::Thyroid, Group::Random]);
    // One per group: the thyroid scan is the held-out one (see the split rule).
    let splits: Vec<Split> = d.trajectories.iter().map(|t| t.meta.split).collect();
    assert_eq!(splits, vec![Split::Train, Split::Test, Split::Train]);
    for t in &d.trajectories {
        let person = phantoms::subjects::split(&t.meta.subject).unwrap();
        let expect = match t.meta.split {
            Split::Train => phantoms::Split::Train,
            Split::Test => phantoms::Split::Test,
        };
        assert_eq!(person, expect, "{} on {}", t.meta.id, t.meta.subject);

        // 3 s at 10 Hz from the first decision: 31 frames, 0.1 s apart, 32 x 32 each.
        assert!(
            (30..=32).contains(&t.len()),
            "{}: {} frames",
            t.meta.id,
            t.len()
        );
        assert_eq!(t.frames.len(), t.len() * 32 * 32);
        for w in t.times_s.windows(2) {
            assert!((w[1] - w[0] - 0.1).abs() < 1e-6, "{:?}", w);
        }
        assert_eq!(t.wrenches.as_ref().map(Vec::len), Some(t.len()));
        // In contact under force control: the normal force (-fz) near the 4 N setpoint.
        let fz: f64 = t
            .wrenches
            .as_ref()
            .unwrap()
            .iter()
            .map(|w| -w[2])
            .sum::<f64>()
            / t.len() as f64;
        assert!(
            (fz - 4.0).abs() < 1.0,
            "{}: mean normal force {fz}",
            t.meta.id
        );
        // Frames are images, not blanks.
        let mean = t.frames.iter().map(|v| f64::from(*v)).sum::<f64>() / t.frames.len() as f64;
        assert!(
            mean > 5.0 && mean < 250.0,
            "{}: mean pixel {mean}",
            t.meta.id
        );

        // Relative motions between consecutive frames are the poses' differences, in the probe
        // frame at the earlier one: recomputed here from rotation matrices.
        let mut path_m = 0.0;
        for i in 0..t.len() - 1 {
            let (pi, pj) = (&t.poses[i], &t.poses[i + 1]);
            let ri: Matrix3<f64> = *pi.rotation.to_rotation_matrix().matrix();
            let rj: Matrix3<f64> = *pj.rotation.to_rotation_matrix().matrix();
            let dp = pj.translation.vector - pi.translation.vector;
            let local = ri.transpose() * dp;
            let rel = Rotation3::from_matrix_unchecked(ri.transpose() * rj).scaled_axis();
            let a = t.relative_motion(i, i + 1);
            let got_t = Vector3::new(a[0], a[1], a[2]);
            let got_r = Vector3::new(a[3], a[4], a[5]);
            assert!((got_t - local).norm() < 1e-9, "{} step {i}", t.meta.id);
            assert!((got_r - rel).norm() < 1e-9, "{} step {i}", t.meta.id);
            path_m += dp.norm();
        }
        // The probe moves (the steering policy never parks it for the whole trajectory).
        assert!(path_m > 1e-3, "{}: path {path_m} m", t.meta.id);
    }
    // Directed scans name their goals; sweeps have none.
    assert_eq!(d.trajectories[0].meta.goal_names.len(), 2);
    assert_eq!(d.trajectories[1].meta.goal_names.len(), 4);
    assert!(d.trajectories[2].meta.goal_arrivals.is_empty());
    assert!(d.action_scales().iter().all(|s| *s > 0.0));

    // The same seed gives the same files, byte for byte; another seed does not.
    let again = dir.path().join("again");
    generate(&GenerateConfig {
        threads: 1,
        ..tiny(&again, 11)
    })
    .unwrap();
    assert_eq!(files(&root), files(&again));
    let other = dir.path().join("other");
    generate(&tiny(&other, 12)).unwrap();
    let a = files(&root);
    let b = files(&other);
    let frames = |v: &[(String, Vec<u8>)]| {
        v.iter()
            .find(|(n, _)| n.ends_with("carotid_000/frames.npy"))
            .unwrap()
            .1
            .clone()
    };
    assert_ne!(frames(&a), frames(&b));

    // An existing dataset is not overwritten without --force, and is replaced with it.
    let e = generate(&tiny(&root, 11)).unwrap_err().to_string();
    assert!(e.contains("--force"), "{e}");
    generate(&GenerateConfig {
        force: true,
        ..tiny(&root, 11)
    })
    .unwrap();
    assert_eq!(files(&root), files(&again));
}

#[test]
fn bad_sizes_are_refused_with_the_flag_named() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = GenerateConfig {
        image_px: 48,
        ..tiny(&dir.path().join("x"), 1)
    };
    let e = generate(&cfg).unwrap_err().to_string();
    assert!(e.contains("--image-px 48"), "{e}");
    let cfg = GenerateConfig {
        seconds: 0.0,
        ..tiny(&dir.path().join("x"), 1)
    };
    assert!(generate(&cfg)
        .unwrap_err()
        .to_string()
        .contains("--seconds"));
}
