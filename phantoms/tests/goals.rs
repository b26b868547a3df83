//! Goal planes: canonical poses reach their goals, poses off them do not, and the distance
//! grows smoothly away from them.

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use phantoms::goals::{self, GoalTolerances, Task};
use phantoms::{subjects, MotionConfig, Phantom, Side};

const TASKS: [Task; 2] = [Task::Carotid, Task::Thyroid];

fn phantom(name: &str) -> Phantom {
    Phantom::new(&subjects::load(name).unwrap(), MotionConfig::default())
}

/// A pose moved in its own probe frame, then put back on the skin along its beam axis.
fn offset(
    p: &Phantom,
    pose: &Isometry3<f64>,
    dx: f64,
    dy: f64,
    rot: Vector3<f64>,
) -> Isometry3<f64> {
    let moved = pose
        * Isometry3::from_parts(
            Translation3::new(dx, dy, 0.0),
            UnitQuaternion::from_scaled_axis(rot),
        );
    let z = moved.rotation * Vector3::z();
    let origin = nalgebra::Point3::from(moved.translation.vector - z * 0.03);
    let (_, skin, _) = p
        .cast_ray_to_skin(&origin, &z, 0.08, 0.0)
        .expect("back on the skin");
    Isometry3::from_parts(Translation3::from(skin.coords), moved.rotation)
}

#[test]
fn canonical_poses_reach_every_goal_of_every_shipped_subject() {
    let tol = GoalTolerances::default();
    for name in subjects::list() {
        let p = phantom(&name);
        for task in TASKS {
            for k in 0..task.goal_count() {
                let pose = goals::target_pose(&p, task, k, 0.0);
                let v = goals::evaluate(&p, task, k, &pose, 0.002, 0.0, &tol);
                assert!(
                    v.reached,
                    "{name} {task:?} goal {k}: distance {:.2} {:?}",
                    v.distance, v.terms
                );
                assert!(
                    v.distance < 0.8,
                    "{name} {task:?} goal {k}: distance {}",
                    v.distance
                );
            }
        }
    }
}

#[test]
fn poses_off_the_goal_are_not_reached() {
    let tol = GoalTolerances::default();
    let p = phantom("s07");
    for task in TASKS {
        for k in 0..task.goal_count() {
            let pose = goals::target_pose(&p, task, k, 0.0);
            let check = |label: &str, off: Isometry3<f64>, ind: f64| {
                let v = goals::evaluate(&p, task, k, &off, ind, 0.0, &tol);
                assert!(
                    !v.reached && v.distance > 1.0,
                    "{task:?} goal {k} {label}: still reached, distance {}",
                    v.distance
                );
            };
            // Slid 8 mm across the image, tilted 25 deg, turned 30 deg in plane.
            check(
                "lateral 8 mm",
                offset(&p, &pose, 0.008, 0.0, Vector3::zeros()),
                0.002,
            );
            check(
                "tilt 25 deg",
                offset(&p, &pose, 0.0, 0.0, Vector3::new(0.44, 0.0, 0.0)),
                0.002,
            );
            check(
                "spin 30 deg",
                offset(&p, &pose, 0.0, 0.0, Vector3::new(0.0, 0.0, 0.52)),
                0.002,
            );
            // Mirrored probe (turned 180 deg about its axis): same plane, wrong display.
            check(
                "mirrored",
                offset(
                    &p,
                    &pose,
                    0.0,
                    0.0,
                    Vector3::new(0.0, 0.0, std::f64::consts::PI),
                ),
                0.002,
            );
            // Lifted off the skin.
            let lifted = pose * Translation3::new(0.0, 0.0, -0.004);
            check("lifted 4 mm", lifted, 0.0);
        }
    }
}

#[test]
fn height_goals_distinguish_their_planes() {
    let tol = GoalTolerances::default();
    let p = phantom("s03");
    // Carotid: 6 mm above or below the bifurcation is off goal 1.
    let c1 = goals::target_pose(&p, Task::Carotid, 0, 0.0);
    for dy in [-0.006, 0.006] {
        let v = goals::evaluate(
            &p,
            Task::Carotid,
            0,
            &offset(&p, &c1, 0.0, dy, Vector3::zeros()),
            0.002,
            0.0,
            &tol,
        );
        assert!(!v.reached, "carotid 1 at {dy}: {}", v.distance);
        assert!(v.term("height").unwrap().error.abs() > 0.004);
    }
    // Thyroid: the largest-section plane is not "beyond the upper pole", and vice versa; the
    // pole plane sees no thyroid while the section planes do.
    let t2 = goals::target_pose(&p, Task::Thyroid, 1, 0.0);
    let t3 = goals::target_pose(&p, Task::Thyroid, 2, 0.0);
    let v22 = goals::evaluate(&p, Task::Thyroid, 1, &t2, 0.002, 0.0, &tol);
    let v23 = goals::evaluate(&p, Task::Thyroid, 1, &t3, 0.002, 0.0, &tol);
    let v33 = goals::evaluate(&p, Task::Thyroid, 2, &t3, 0.002, 0.0, &tol);
    let v32 = goals::evaluate(&p, Task::Thyroid, 2, &t2, 0.002, 0.0, &tol);
    assert!(v22.reached && !v22.target_in_slab);
    assert!(v33.reached && v33.target_in_slab);
    assert!(!v23.reached && !v32.reached);
    // Going further toward the head than the band is off goal 2 again.
    let far = offset(&p, &t2, 0.0, 0.012, Vector3::zeros());
    assert!(!goals::evaluate(&p, Task::Thyroid, 1, &far, 0.002, 0.0, &tol).reached);
    // Goal 4 is goal 3 turned a quarter turn about the beam.
    let t4 = goals::target_pose(&p, Task::Thyroid, 3, 0.0);
    let rel = t3.inverse() * t4;
    assert!(
        rel.translation.vector.norm() < 5e-3,
        "about the same skin point: {}",
        rel.translation.vector.norm()
    );
    let axis = rel.rotation.scaled_axis();
    assert!(
        (axis.z.abs() - std::f64::consts::FRAC_PI_2).abs() < 0.35,
        "quarter turn about the beam: {axis:?}"
    );
}

#[test]
fn distance_grows_smoothly_away_from_the_goal() {
    let tol = GoalTolerances::default();
    let p = phantom("s10");
    for (task, k) in [
        (Task::Carotid, 0),
        (Task::Carotid, 1),
        (Task::Thyroid, 0),
        (Task::Thyroid, 3),
    ] {
        let pose = goals::target_pose(&p, task, k, 0.0);
        let mut prev = goals::evaluate(&p, task, k, &pose, 0.002, 0.0, &tol).distance;
        for i in 1..=12 {
            let d = goals::evaluate(
                &p,
                task,
                k,
                &offset(&p, &pose, 0.001 * i as f64, 0.0, Vector3::zeros()),
                0.002,
                0.0,
                &tol,
            )
            .distance;
            assert!(
                d >= prev - 0.05,
                "{task:?} {k}: not increasing at {i} mm: {prev} -> {d}"
            );
            assert!(
                d - prev < 0.8,
                "{task:?} {k}: jump at {i} mm: {prev} -> {d}"
            );
            prev = d;
        }
        assert!(prev > 1.5);
    }
}

#[test]
fn goals_follow_the_moving_anatomy() {
    let s = subjects::load("s05").unwrap();
    let mut cfg = MotionConfig::default();
    cfg.swallowing.enabled = true;
    cfg.breathing.enabled = true;
    let p = Phantom::new(&s, cfg.clone());
    let tol = GoalTolerances::default();
    let t = cfg.swallowing.first_at_s + 0.45 * cfg.swallowing.duration_s;
    let still = goals::target_pose(&p, Task::Thyroid, 2, 0.0);
    let during = goals::target_pose(&p, Task::Thyroid, 2, t);
    assert!(
        (during.translation.vector - still.translation.vector).z > 0.008,
        "target rises with the larynx"
    );
    assert!(goals::evaluate(&p, Task::Thyroid, 2, &during, 0.002, t, &tol).reached);
    assert!(
        !goals::evaluate(&p, Task::Thyroid, 2, &still, 0.002, t, &tol).reached,
        "the old plane is off"
    );
}

#[test]
fn task_names_and_parsing() {
    assert_eq!(Task::Carotid.goal_count(), 2);
    assert_eq!(Task::Thyroid.goal_count(), 4);
    assert_eq!(Task::Thyroid.goal_names()[1], "cranial_until_disappears");
    assert_eq!(Task::parse_goal("thyroid:3").unwrap(), (Task::Thyroid, 2));
    // Goals are numbered 1..=N for people; 0, N + 1 and overflowing numbers say so.
    for bad in ["carotid:3", "carotid:0"] {
        let e = Task::parse_goal(bad).unwrap_err().to_string();
        assert!(e.ends_with("of carotid: expected 1..=2"), "{e}");
    }
    let e = Task::parse_goal("thyroid:99999999999999999999")
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("not a goal number") && e.contains("1..=4"),
        "{e}"
    );
    assert!(Task::parse_goal("liver:1").is_err());
    assert!(Task::parse_goal("carotid").is_err());
    let t: Task = toml::from_str::<toml::Value>("t = \"thyroid\"").unwrap()["t"]
        .clone()
        .try_into()
        .unwrap();
    assert_eq!(t, Task::Thyroid);
    let p = phantom("s01");
    assert!(goals::try_target_pose(&p, Task::Carotid, 2, 0.0).is_err());
    let v = goals::evaluate(
        &p,
        Task::Carotid,
        5,
        &Isometry3::identity(),
        0.0,
        0.0,
        &GoalTolerances::default(),
    );
    assert!(!v.reached && v.distance.is_infinite());
    assert_eq!(Task::SIDE, Side::Right);
}

#[test]
fn thyroid_goal_2_is_judged_on_what_the_beam_images() {
    // The renderer images one elevation plane, so "no thyroid in the image" holds as soon as
    // that plane clears the pole. Judged on the 5 mm slice instead, a plane 1.5 mm above the
    // pole would still "contain" the thyroid although its image shows none.
    let tol = GoalTolerances::default();
    let p = phantom("s03");
    let t2 = goals::target_pose(&p, Task::Thyroid, 1, 0.0);
    let verdict_at = |dy: f64| {
        goals::evaluate(
            &p,
            Task::Thyroid,
            1,
            &offset(&p, &t2, 0.0, dy, Vector3::zeros()),
            0.002,
            0.0,
            &tol,
        )
    };
    // The target plane sits 0.25 mm + half the 5 mm band above the pole.
    let near = verdict_at(-(goals::IMAGED_SLAB_M * 0.5 + tol.beyond_pole_m) + 1.5e-3);
    assert!(
        !near.target_in_slab,
        "1.5 mm above the pole, the imaged plane holds no thyroid"
    );
    let five_mm = p.slab_intersects(
        phantoms::StructureKind::ThyroidLobe(Task::SIDE),
        &offset(
            &p,
            &t2,
            0.0,
            -(goals::IMAGED_SLAB_M * 0.5 + tol.beyond_pole_m) + 1.5e-3,
            Vector3::zeros(),
        ),
        0.0384,
        0.05,
        0.005,
        0.0,
    );
    assert!(five_mm, "the 5 mm slice there still touches the lobe");
    // Below the pole the plane cuts the lobe: not goal 2.
    let below = verdict_at(-0.009);
    assert!(below.target_in_slab && !below.reached);
}

#[test]
fn the_turn_to_a_longitudinal_view_has_a_sign_from_any_pose() {
    let p = phantom("s05");
    let view = goals::ViewGeometry::default();
    for task in [Task::Carotid, Task::Thyroid] {
        let last = task.goal_count() - 1;
        let g = goals::GoalInstant::new(&p, task, last, 0.0, &view).unwrap();
        let target = *g.target_pose();
        assert!(
            g.turn_error(&target).unwrap().abs() < 1e-6,
            "{task:?}: on the goal"
        );
        for deg in [-120.0f64, -90.0, -30.0, 30.0, 90.0, 120.0] {
            let turned = target * UnitQuaternion::from_scaled_axis(Vector3::z() * deg.to_radians());
            let e = g.turn_error(&turned).unwrap();
            assert!(
                (e + deg.to_radians()).abs() < 1e-6,
                "{task:?}: turned {deg} deg, error {} deg",
                e.to_degrees()
            );
        }
        let first = goals::GoalInstant::new(&p, task, 0, 0.0, &view).unwrap();
        assert!(
            first.turn_error(&target).is_none(),
            "transverse goals have none"
        );
    }
}
