//! Anatomy: structures where the subject says, analytic and parry3d descriptions agreeing,
//! skin helpers, motion of the right parts.

use nalgebra::{Point3, Vector3};
use phantoms::anatomy::StructureKind as K;
use phantoms::{subjects, Material, MotionConfig, Phantom, Side};

fn phantom(name: &str) -> Phantom {
    Phantom::new(&subjects::load(name).unwrap(), MotionConfig::default())
}

#[test]
fn landmarks_are_the_right_tissue() {
    for name in ["s01", "s02", "s08", "s17"] {
        let p = phantom(name);
        let s = p.subject();
        let right = p.anatomy().carotid(Side::Right);
        let t = p.classify(&right.bifurcation, 0.0);
        assert_eq!(
            t.material,
            Material::Blood,
            "{name}: bifurcation in the lumen"
        );
        assert_eq!(t.structure, Some(K::CarotidLumen(Side::Right)));
        // Its depth below the skin is the subject's.
        let d = p.skin_depth_m(&right.bifurcation, 0.0);
        assert!(
            (d - s.carotid.bifurcation_depth_mm * 1e-3).abs() < 1.5e-3,
            "{name}: depth {d}"
        );
        assert!((right.bifurcation.z - s.carotid.bifurcation_height_mm * 1e-3).abs() < 1e-9);
        assert!(right.bifurcation.x < 0.0, "right side is -x");
        // Mirror image on the left.
        let left = p.anatomy().carotid(Side::Left);
        assert!((left.bifurcation.x + right.bifurcation.x).abs() < 1e-9);
        // The jugular vein is lateral to the carotid.
        let mid = right.ijv_centreline.len() / 2;
        let cca_mid = right.cca_centreline[right.cca_centreline.len() / 2];
        assert!(
            right.ijv_centreline[mid].x < cca_mid.x,
            "{name}: IJV lateral"
        );
        assert_eq!(
            p.classify(&right.ijv_centreline[mid], 0.0).material,
            Material::Blood
        );
        // Airway on the midline at mid-thyroid height is air, the lobe centroid is thyroid.
        let prof = p.lobe_profile(Side::Right);
        let c = prof.max_section_centroid();
        assert_eq!(
            p.classify(&c, 0.0).material,
            Material::Thyroid,
            "{name}: lobe centroid"
        );
        let lobe_len = s.thyroid.lobe_length_mm * 1e-3;
        assert!(
            (prof.top_z_m - prof.bottom_z_m - lobe_len).abs() < 0.25 * lobe_len,
            "{name}: lobe length"
        );
        let airway = Point3::new(0.0, c.y - 0.002, c.z);
        let tissue = p.classify(&airway, 0.0);
        assert!(
            matches!(tissue.material, Material::Air | Material::Cartilage),
            "{name}: {tissue:?}"
        );
        // Skin, fat and deep layers in order along the anterior midline.
        let (sp, n) = p.skin_point_and_normal(c.z, 0.0);
        assert_eq!(p.classify(&(sp - n * 0.0005), 0.0).material, Material::Skin);
        let fat_mid = s.neck.skin_thickness_mm * 1e-3 + 0.5 * s.neck.fat_thickness_mm * 1e-3;
        assert_eq!(p.classify(&(sp - n * fat_mid), 0.0).material, Material::Fat);
        assert_eq!(
            p.classify(&(sp + n * 0.002), 0.0).material,
            Material::Air,
            "outside the neck"
        );
    }
}

#[test]
fn analytic_and_parry_shapes_agree() {
    let p = phantom("s05");
    let mut seed = 7u64;
    let mut rnd = || {
        seed = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (seed >> 11) as f64 / (1u64 << 53) as f64
    };
    let kinds = [
        K::CarotidLumen(Side::Right),
        K::ThyroidLobe(Side::Right),
        K::TracheaWall,
        K::JugularLumen(Side::Left),
    ];
    let mut checked = 0;
    for _ in 0..4000 {
        let q = Point3::new(-0.05 + 0.1 * rnd(), -0.02 + 0.07 * rnd(), 0.1 * rnd());
        for k in kinds {
            let analytic = p.inside_structure(k, &q, 0.0);
            let parry = p.structure_contains(k, &q, 0.0);
            if analytic != parry {
                // Only within the hull's tessellation error of the surface.
                let d = p.distance_to_structure(k, &q, 0.0).unwrap();
                assert!(
                    d < 4e-4,
                    "{k:?} at {q:?}: analytic {analytic}, parry {parry}, distance {d}"
                );
            } else if analytic {
                checked += 1;
            }
        }
    }
    assert!(checked > 50, "sampled inside points: {checked}");
    // Ray casts agree with the classifier: cast from the skin toward the bifurcation.
    let b = p.anatomy().carotid(Side::Right).bifurcation;
    let (s, n) = p.skin_point_and_normal(b.z, (b.x).atan2(b.y));
    let origin = s + n * 0.01;
    let dir = (b - origin).normalize();
    let t = p
        .cast_ray_to_structure(K::CarotidLumen(Side::Right), &origin, &dir, 0.1, 0.0)
        .unwrap();
    let hit = origin + dir * t;
    assert!((p.inside_structure(K::CarotidLumen(Side::Right), &(hit + dir * 3e-4), 0.0)));
    assert!(!p.inside_structure(K::CarotidLumen(Side::Right), &(hit - dir * 5e-4), 0.0));
    let (ts, ps, ns) = p.cast_ray_to_skin(&origin, &dir, 0.1, 0.0).unwrap();
    assert!(ts > 0.0 && ts < 0.02);
    assert!(
        p.skin_depth_m(&ps, 0.0).abs() < 3e-4,
        "skin hit on the surface"
    );
    assert!(ns.dot(&dir) < 0.0, "outward normal faces the ray");
}

#[test]
fn probe_pose_on_skin_is_a_proper_frame() {
    let p = phantom("s02");
    for (z, a, spin) in [
        (0.03, 0.0, 0.0),
        (0.07, -1.0, -std::f64::consts::FRAC_PI_2),
        (0.05, 0.6, 0.3),
    ] {
        let pose = p.probe_pose_on_skin(z, a, spin, 0.0, 0.0);
        let (s, n) = p.skin_point_and_normal(z, a);
        assert!((Point3::from(pose.translation.vector) - s).norm() < 1e-12);
        let ez = pose.rotation * Vector3::z();
        assert!((ez + n).norm() < 1e-9, "+z is the inward normal");
        let pressed = p.probe_pose_on_skin(z, a, spin, 0.003, 0.0);
        let depth = p.skin_depth_m(&Point3::from(pressed.translation.vector), 0.0);
        assert!((depth - 0.003).abs() < 2e-4, "pressed 3 mm: {depth}");
    }
    // Transverse (spin 0) on the anterior midline: +x toward the patient's left, elevation
    // toward the head.
    let pose = p.probe_pose_on_skin(0.04, 0.0, 0.0, 0.0, 0.0);
    assert!((pose.rotation * Vector3::x()).x > 0.99);
    assert!((pose.rotation * Vector3::y()).z > 0.95);
    // Longitudinal (spin -90 deg): +x toward the feet.
    let pose = p.probe_pose_on_skin(0.04, 0.0, -std::f64::consts::FRAC_PI_2, 0.0, 0.0);
    assert!((pose.rotation * Vector3::x()).z < -0.95);
}

#[test]
fn skin_cross_section_is_smooth_and_not_circular() {
    let p = phantom("s09");
    for z in [0.01, 0.05, 0.09] {
        let mut radii = Vec::new();
        for k in 0..360 {
            let a = (k as f64).to_radians();
            let q = p.skin_point_and_normal(z, a).0;
            radii.push((q.x * q.x + q.y * q.y).sqrt());
        }
        let max = radii.iter().cloned().fold(0.0, f64::max);
        let min = radii.iter().cloned().fold(1.0, f64::min);
        assert!(max / min > 1.05, "non-circular at z={z}: {min}..{max}");
        for k in 0..360 {
            let jump = (radii[k] - radii[(k + 1) % 360]).abs();
            assert!(jump < 1.5e-3, "smooth: jump {jump} at {k} deg");
        }
    }
    // Varies along the neck.
    let r_low = p.skin_point_and_normal(0.0, 1.2).0.coords.xy().norm();
    let r_mid = p.skin_point_and_normal(0.06, 1.2).0.coords.xy().norm();
    assert!(r_low > r_mid + 1e-3);
}

#[test]
fn motion_moves_the_right_parts() {
    let s = subjects::load("s04").unwrap();
    let mut cfg = MotionConfig::default();
    cfg.swallowing.enabled = true;
    let p = Phantom::new(&s, cfg.clone());
    let c = p.lobe_profile(Side::Right).max_section_centroid();
    let during = cfg.swallowing.first_at_s + 0.45 * cfg.swallowing.duration_s;
    assert_eq!(p.classify(&c, 0.0).material, Material::Thyroid);
    let lifted = c + Vector3::new(0.0, 0.0, cfg.swallowing.excursion_mm * 1e-3);
    assert_eq!(
        p.classify(&lifted, during).structure,
        Some(K::ThyroidLobe(Side::Right)),
        "thyroid rises"
    );
    // The carotid does not swallow.
    let b = p.anatomy().carotid(Side::Right).bifurcation;
    assert_eq!(
        p.classify(&b, during).structure,
        Some(K::CarotidLumen(Side::Right))
    );

    let mut cfg = MotionConfig::default();
    cfg.breathing.enabled = true;
    let p = Phantom::new(&s, cfg);
    let shift = p.anatomy_pose(1.0).translation.vector.norm();
    assert!(shift > 1e-3, "breathing moves the neck: {shift}");
    let moved_b = p.moved_point(&b, phantoms::anatomy::Group::Static, 1.0);
    assert_eq!(
        p.classify(&moved_b, 1.0).structure,
        Some(K::CarotidLumen(Side::Right))
    );
}

/// A phantom that shares another's geometry with other motion (`with_motion`, one build per
/// subject in a campaign) answers every query as one built from scratch with that motion.
#[test]
fn with_motion_is_the_phantom_built_with_that_motion() {
    let subject = subjects::load("s05").unwrap();
    let base = Phantom::new(&subject, MotionConfig::default());
    let mut motion = MotionConfig::default();
    motion.breathing.enabled = true;
    motion.swallowing.enabled = true;
    motion.patient_motion.enabled = true;
    motion.patient_motion.seed = 17;
    let shared = base.with_motion(motion.clone());
    let fresh = Phantom::new(&subject, motion);
    let right = fresh.anatomy().carotid(Side::Right).bifurcation;
    let mut moved = 0;
    for k in 0..200 {
        let t = k as f64 * 0.05;
        let p = right + Vector3::new((k % 7) as f64 * 2e-3, (k % 5) as f64 * -2e-3, 0.0);
        let (a, b) = (shared.classify(&p, t), fresh.classify(&p, t));
        assert_eq!((a.label, a.material), (b.label, b.material), "t = {t}");
        assert_eq!(shared.skin_depth_m(&p, t), fresh.skin_depth_m(&p, t));
        assert_eq!(shared.anatomy_pose(t), fresh.anatomy_pose(t));
        moved += usize::from(shared.anatomy_pose(t) != base.anatomy_pose(t));
    }
    // The motion is the new one, not the base phantom's (which holds still).
    assert!(moved > 100, "only {moved} of 200 poses moved");
}
