//! The shipped arm model in the field's own tools (issue 24): urdfdom's `check_urdf` (ROS's
//! reference parser, what RViz and MoveIt load), Pinocchio and MuJoCo load
//! `robot_models/rm65b/rm65b.urdf` as it is, MuJoCo also compiles the MJCF that `sim::mjcf`
//! generates from it, and their forward kinematics agree with `sonotwin fk` to 1e-9 m.
//!
//! The tools come from `scripts/install_interop.sh`; see `interop_support` for what happens when
//! one is missing (skip locally, fail in CI).

mod interop_support;

use std::process::Command;

use interop_support as sup;
use robot_models::{KinematicModel, RM65B_NECK_HOME_DEG};
use serde_json::Value;

const URDF: &str = "robot_models/rm65b/rm65b.urdf";

/// Joint sets (degrees) spread over the limits: zero, the neck home, and a few far from both.
fn joint_sets() -> Vec<[f64; 6]> {
    vec![
        [0.0; 6],
        RM65B_NECK_HOME_DEG,
        [10.0, 20.0, 30.0, 40.0, 50.0, 60.0],
        [-170.0, 125.0, -130.0, 175.0, -120.0, 350.0],
        [45.0, -60.0, 90.0, -30.0, 100.0, -200.0],
        [-91.3, 33.7, 121.9, -64.2, -17.5, 12.25],
    ]
}

fn stdin_lines() -> String {
    joint_sets()
        .iter()
        .map(|q| {
            q.iter()
                .map(|v| format!("{v:?}"))
                .collect::<Vec<_>>()
                .join(",")
        })
        .map(|l| l + "\n")
        .collect()
}

/// `sonotwin fk --frame FRAME` on every joint set: (position, rotation rows).
fn sonotwin_fk(frame: &str) -> Vec<([f64; 3], [[f64; 3]; 3])> {
    let out = sup::run_ok(
        sup::sonotwin().args(["fk", "--frame", frame]),
        &stdin_lines(),
    );
    String::from_utf8(out.stdout)
        .unwrap()
        .lines()
        .map(|l| pose(&serde_json::from_str(l).unwrap()))
        .collect()
}

fn pose(v: &Value) -> ([f64; 3], [[f64; 3]; 3]) {
    let p = &v["position_m"];
    let r = &v["rotation_matrix"];
    let f = |x: &Value| x.as_f64().unwrap_or_else(|| panic!("not a number: {x}"));
    (
        std::array::from_fn(|i| f(&p[i])),
        std::array::from_fn(|i| std::array::from_fn(|j| f(&r[i][j]))),
    )
}

/// Compares a tool's per-joint-set poses of `frame` with `sonotwin fk`'s; returns the worst
/// position difference (m).
fn compare(tool: &str, fk: &Value, frame: &str, ours: &[([f64; 3], [[f64; 3]; 3])]) -> f64 {
    let theirs = fk.as_array().unwrap();
    assert_eq!(theirs.len(), ours.len(), "{tool}: joint sets");
    let mut worst: f64 = 0.0;
    for (k, (t, (p, r))) in theirs.iter().zip(ours).enumerate() {
        let (tp, tr) = pose(&t[frame]);
        let dp = (0..3).map(|i| (tp[i] - p[i]).abs()).fold(0.0, f64::max);
        let dr = (0..3)
            .flat_map(|i| (0..3).map(move |j| (i, j)))
            .map(|(i, j)| (tr[i][j] - r[i][j]).abs())
            .fold(0.0, f64::max);
        assert!(
            dp <= 1e-9 && dr <= 1e-9,
            "{tool} {frame} at joint set {k} {:?}: position differs by {dp} m, rotation entries \
             by {dr} ({tp:?} vs sonotwin fk {p:?})",
            joint_sets()[k]
        );
        worst = worst.max(dp);
    }
    eprintln!("{tool} {frame}: worst position difference to sonotwin fk {worst:e} m");
    worst
}

fn python_json(python: &std::path::Path, args: &[&str]) -> Value {
    let out = sup::run_ok(
        Command::new(python)
            .arg(sup::repo().join("tests/python/interop_urdf.py"))
            .args(args)
            .current_dir(sup::repo()),
        &stdin_lines(),
    );
    serde_json::from_slice(&out.stdout).expect("the script prints one JSON object")
}

#[test]
fn check_urdf_parses_the_model_and_prints_the_chain() {
    let Some(check_urdf) = sup::check_urdf() else {
        return;
    };
    let out = Command::new(check_urdf)
        .arg(URDF)
        .current_dir(sup::repo())
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout).to_string()
        + String::from_utf8_lossy(&out.stderr).as_ref();
    assert!(out.status.success(), "check_urdf refused {URDF}:\n{text}");
    assert!(text.contains("robot name is: rm65b_ft_probe"), "{text}");
    assert!(text.contains("Successfully Parsed XML"), "{text}");
    assert!(
        text.contains("root Link: base_link has 1 child(ren)"),
        "{text}"
    );
    // The serial chain, one child per link, in order, as check_urdf prints the tree.
    let chain = [
        "Link1",
        "Link2",
        "Link3",
        "Link4",
        "Link5",
        "Link6",
        "flange",
        "ft_sensor_body",
        "sensor",
        "ft_sensor_tool_flange",
        "probe_body",
        "probe",
    ];
    let children: Vec<&str> = text
        .lines()
        .filter_map(|l| l.trim().strip_prefix("child(1):"))
        .map(str::trim)
        .collect();
    assert_eq!(children, chain, "{text}");
    assert!(!text.contains("child(2)"), "a serial chain: {text}");
}

#[test]
fn pinocchio_builds_the_model_and_its_fk_matches_sonotwin_fk() {
    let Some(python) = sup::python(&["pinocchio", "numpy"]) else {
        return;
    };
    let v = python_json(&python, &["pinocchio", URDF]);
    eprintln!("{}", v["tool"]);
    let m = KinematicModel::rm65b().unwrap();
    assert_eq!(v["nq"], 6);
    assert_eq!(v["joints"], serde_json::json!(m.joint_names()));
    let limits = m.joint_position_limits_rad();
    for k in 0..6 {
        assert_eq!(v["lower"][k].as_f64().unwrap(), limits[k].0, "joint {k}");
        assert_eq!(v["upper"][k].as_f64().unwrap(), limits[k].1, "joint {k}");
        assert_eq!(
            v["velocity"][k].as_f64().unwrap(),
            m.max_joint_speed_rad_s()[k]
        );
    }
    // The vendor's torque figures (rm65b.urdf's comment says where they come from).
    assert_eq!(
        v["effort"],
        serde_json::json!([60.0, 60.0, 30.0, 10.0, 10.0, 10.0])
    );
    let urdf_mass: f64 = m.links().iter().map(|l| l.inertia.mass_kg).sum();
    assert!((v["mass_kg"].as_f64().unwrap() - urdf_mass).abs() < 1e-12);
    // 5 capsules as cylinder + 2 spheres, plus the other primitives: every collision element.
    let collision_elements: usize = m
        .links()
        .iter()
        .map(|l| {
            l.collision
                .iter()
                .map(|s| match s.shape {
                    robot_models::Shape::Capsule { .. } => 3,
                    _ => 1,
                })
                .sum::<usize>()
        })
        .sum();
    assert_eq!(v["collision_geometries"], collision_elements);
    for frame in ["flange", "sensor", "probe"] {
        compare("pinocchio", &v["fk"], frame, &sonotwin_fk(frame));
    }
}

#[test]
fn mujoco_compiles_the_urdf_and_agrees_with_sonotwin_fk() {
    let Some(python) = sup::python(&["mujoco", "numpy"]) else {
        return;
    };
    let v = python_json(&python, &["mujoco-urdf", URDF]);
    eprintln!("{} (URDF)", v["tool"]);
    let m = KinematicModel::rm65b().unwrap();
    assert_eq!(v["nq"], 6);
    assert_eq!(v["joints"], serde_json::json!(m.joint_names()));
    let limits = m.joint_position_limits_rad();
    for k in 0..6 {
        assert_eq!(v["range"][k][0].as_f64().unwrap(), limits[k].0);
        assert_eq!(v["range"][k][1].as_f64().unwrap(), limits[k].1);
    }
    compare("mujoco (URDF)", &v["fk"], "flange", &sonotwin_fk("flange"));
}

#[test]
fn mujoco_compiles_the_generated_mjcf_and_agrees_with_sonotwin_fk() {
    let Some(python) = sup::python(&["mujoco", "numpy"]) else {
        return;
    };
    let m = KinematicModel::rm65b().unwrap();
    let config = sim::TwinConfig::default();
    let world = sim::mjcf::MjcfWorld {
        step_s: config.step_s,
        gravity_m_s2: config.gravity_m_s2,
    };
    let mjcf = sim::mjcf::generate(&m, &config.mujoco, world).expect("MJCF from the URDF");
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("rm65b.xml");
    std::fs::write(&path, &mjcf.xml).unwrap();
    let v = python_json(&python, &["mujoco-mjcf", path.to_str().unwrap()]);
    eprintln!("{} (generated MJCF)", v["tool"]);
    assert_eq!(v["nq"], 6);
    assert_eq!(v["joints"], serde_json::json!(m.joint_names()));
    for frame in ["flange", "sensor", "probe"] {
        compare("mujoco (MJCF)", &v["fk"], frame, &sonotwin_fk(frame));
    }
}
