//! The shipped URDF is plain URDF 1.0 (what urdfdom, Pinocchio and MuJoCo read), and Sonotwin's
//! reader gets back what the twin needs from it: capsules from their cylinder + two spheres, and
//! the joint accelerations from the `sonotwin:limits` extension.

use robot_models::{KinematicModel, ModelError, Shape, RM65B_URDF};

fn err(urdf: &str) -> ModelError {
    KinematicModel::from_urdf_str(urdf).expect_err("broken URDF must not load")
}

fn replace_once(s: &str, from: &str, to: &str) -> String {
    assert!(s.contains(from), "fixture text `{from}` not in URDF");
    s.replacen(from, to, 1)
}

#[test]
fn shipped_file_is_urdf_1_0_with_standard_geometry_and_full_limits() {
    assert!(!RM65B_URDF.contains("version=\"1.2\""));
    assert!(!RM65B_URDF.contains("<capsule"), "URDF 1.0 has no capsule");
    let limits: Vec<_> = RM65B_URDF
        .lines()
        .filter(|l| l.trim_start().starts_with("<limit "))
        .collect();
    assert_eq!(limits.len(), 6);
    for line in limits {
        assert!(
            line.contains(" effort=\"") && line.contains(" velocity=\""),
            "{line}"
        );
        assert!(!line.contains("acceleration"), "{line}");
    }
    assert!(RM65B_URDF.contains("xmlns:sonotwin=\"urn:sonotwin:urdf-extensions:1\""));
}

#[test]
fn capsules_come_back_from_cylinder_and_spheres() {
    let m = KinematicModel::rm65b().unwrap();
    // (link, element, radius, cylindrical length): the twin's collision capsules.
    let expected = [
        ("Link1", "shoulder_joint", 0.045, 0.05),
        ("Link2", "upper_arm", 0.04, 0.256),
        ("Link3", "forearm", 0.035, 0.21),
        ("Link4", "wrist1_joint", 0.033, 0.05),
        ("Link5", "wrist2", 0.032, 0.09),
    ];
    for (link, name, r, len) in expected {
        let l = m.links().iter().find(|l| l.name == link).unwrap();
        for shapes in [&l.collision, &l.visual] {
            let s = shapes
                .iter()
                .find(|s| s.name.as_deref() == Some(name))
                .unwrap_or_else(|| panic!("{link} {name}"));
            assert_eq!(
                s.shape,
                Shape::Capsule {
                    radius_m: r,
                    half_length_m: len / 2.0
                },
                "{link} {name}"
            );
            // The caps are consumed: no sphere is left over.
            assert!(
                shapes
                    .iter()
                    .all(|s| !matches!(s.shape, Shape::Sphere { .. })),
                "{link}"
            );
        }
    }
    let capsules = m
        .links()
        .iter()
        .flat_map(|l| &l.collision)
        .filter(|s| matches!(s.shape, Shape::Capsule { .. }))
        .count();
    assert_eq!(capsules, 5);
}

#[test]
fn acceleration_limits_come_from_the_sonotwin_extension() {
    let m = KinematicModel::rm65b().unwrap();
    for a in m.max_joint_accel_rad_s2() {
        assert_eq!(a, 600f64.to_radians());
    }
    // Without the extension element, there is no acceleration limit left (URDF 1.0 has none).
    let u = RM65B_URDF.replacen(
        "<sonotwin:limits acceleration=\"10.471975511965978\"/>",
        "",
        1,
    );
    let m = KinematicModel::from_urdf_str(&u).unwrap();
    assert_eq!(m.max_joint_accel_rad_s2()[0], f64::INFINITY);
    assert_eq!(m.max_joint_accel_rad_s2()[1], 600f64.to_radians());
}

#[test]
fn extension_outside_its_namespace_is_not_read() {
    // Same local name, no namespace declaration: the prefix does not resolve, so it is not ours.
    let u = replace_once(
        RM65B_URDF,
        "<sonotwin:limits acceleration=\"10.471975511965978\"/>",
        "<limits acceleration=\"1.0\"/>",
    );
    let m = KinematicModel::from_urdf_str(&u).unwrap();
    assert_eq!(m.max_joint_accel_rad_s2()[0], f64::INFINITY);
}

#[test]
fn bad_extension_acceleration_names_the_joint() {
    for bad in ["-1", "0", "fast", "NaN", "inf"] {
        let u = replace_once(
            RM65B_URDF,
            "<sonotwin:limits acceleration=\"10.471975511965978\"/>",
            &format!("<sonotwin:limits acceleration=\"{bad}\"/>"),
        );
        let e = err(&u);
        assert!(
            matches!(&e, ModelError::BadJointValue { joint, field: "sonotwin:limits acceleration", .. } if joint == "joint1"),
            "{bad}: {e}"
        );
    }
}

#[test]
fn urdf_1_2_acceleration_attribute_is_still_read() {
    let u = RM65B_URDF
        .replacen(
            "<robot name=\"rm65b_ft_probe\"",
            "<robot version=\"1.2\" name=\"rm65b_ft_probe\"",
            1,
        )
        .replacen(
            "<sonotwin:limits acceleration=\"10.471975511965978\"/>",
            "",
            1,
        )
        .replacen(
            "effort=\"60\" velocity=\"3.141592653589793\"/>",
            "effort=\"60\" velocity=\"3.141592653589793\" acceleration=\"2.5\"/>",
            1,
        );
    let m = KinematicModel::from_urdf_str(&u).unwrap();
    assert_eq!(m.max_joint_accel_rad_s2()[0], 2.5);
}

#[test]
fn missing_effort_names_the_joint() {
    let block_start = RM65B_URDF.find("<joint name=\"joint3\"").unwrap();
    let (head, tail) = RM65B_URDF.split_at(block_start);
    let tail = tail.replacen(" effort=\"30\"", "", 1);
    let e = err(&format!("{head}{tail}"));
    assert!(
        matches!(&e, ModelError::BadJointValue { joint, field: "limit effort", .. } if joint == "joint3"),
        "{e}"
    );
    assert!(e.to_string().contains("missing"), "{e}");
}

#[test]
fn a_cap_off_its_cylinder_end_is_refused() {
    // upper_arm: cylinder along Link2's x from 0 to 0.256; move its +z cap.
    let u = replace_once(
        RM65B_URDF,
        "<collision name=\"upper_arm_cap1\">\n      <origin xyz=\"0.256 0 0\"",
        "<collision name=\"upper_arm_cap1\">\n      <origin xyz=\"0.25 0 0\"",
    );
    let e = err(&u);
    assert!(
        matches!(&e, ModelError::BadLink { link, .. } if link == "Link2"),
        "{e}"
    );
    assert!(e.to_string().contains("upper_arm_cap1"), "{e}");
    // A cap of another radius.
    let u = replace_once(
        RM65B_URDF,
        "<collision name=\"forearm_cap0\">\n      <origin xyz=\"0 0 0\" rpy=\"0 0 0\"/>\n      <geometry><sphere radius=\"0.035\"/>",
        "<collision name=\"forearm_cap0\">\n      <origin xyz=\"0 0 0\" rpy=\"0 0 0\"/>\n      <geometry><sphere radius=\"0.036\"/>",
    );
    let e = err(&u);
    assert!(
        matches!(&e, ModelError::BadLink { link, .. } if link == "Link3"),
        "{e}"
    );
}

#[test]
fn spheres_without_the_cap_names_stay_spheres() {
    let u = RM65B_URDF
        .replacen("\"wrist2_cap0\"", "\"wrist2_ball_a\"", 2)
        .replacen("\"wrist2_cap1\"", "\"wrist2_ball_b\"", 2);
    let m = KinematicModel::from_urdf_str(&u).unwrap();
    let l = m.links().iter().find(|l| l.name == "Link5").unwrap();
    let kinds: Vec<_> = l
        .collision
        .iter()
        .map(|s| match s.shape {
            Shape::Cylinder { .. } => "cylinder",
            Shape::Sphere { .. } => "sphere",
            _ => "other",
        })
        .collect();
    assert_eq!(kinds, ["cylinder", "sphere", "sphere"]);
}
