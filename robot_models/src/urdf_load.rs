//! URDF (through urdf-rs) to [`KinematicModel`]: validation of the tree, then flattening of the
//! base-to-probe chain into six movable joints with fixed transforms between them.

use std::collections::HashMap;
use std::path::Path;

use nalgebra::{Isometry3, Matrix3, Translation3, Unit, UnitQuaternion, Vector3};

use crate::error::ModelError;
use crate::frames::LinkId;
use crate::geometry::{LinkShape, ProbeFace, RigidInertia, Shape};
use crate::model::{
    ChainJoint, JointLimit, KinematicModel, LinkInfo, LinkPlacement, DOF, FLANGE_LINK, PROBE_LINK,
    RM65B_URDF, SENSOR_LINK,
};

/// Name of the collision element that defines the probe face footprint.
pub const PROBE_FACE_ELEMENT: &str = "probe_face";

/// XML namespace of Sonotwin's URDF extensions. Other URDF parsers skip elements they do not
/// know, so the file stays plain URDF 1.0 for urdfdom, Pinocchio and MuJoCo.
pub const SONOTWIN_URDF_NS: &str = "urn:sonotwin:urdf-extensions:1";

/// Suffixes of the two spheres that, after a cylinder named `N`, make up a capsule: `N_cap0` at
/// the cylinder's local -z end, `N_cap1` at its +z end (URDF 1.0 has no capsule geometry).
pub const CAPSULE_CAP_SUFFIXES: [&str; 2] = ["_cap0", "_cap1"];

/// What the Sonotwin extensions of a URDF say (see [`SONOTWIN_URDF_NS`]).
#[derive(Debug, Default)]
pub(crate) struct Extensions {
    /// `<sonotwin:limits acceleration="..."/>` inside `<joint name="...">`, rad/s^2.
    joint_acceleration: HashMap<String, f64>,
}

/// Reads the `sonotwin:` elements of a URDF, and checks that every joint `<limit>` has the
/// `effort` and `velocity` that URDF requires (urdfdom refuses a file without them; urdf-rs would
/// say so without naming the joint).
pub(crate) fn read_extensions(urdf: &str) -> Result<Extensions, ModelError> {
    let root: xml::Element = urdf.parse().map_err(|e| ModelError::Parse {
        detail: format!("{e}"),
    })?;
    let mut ext = Extensions::default();
    for joint in root.get_children("joint", None) {
        let name = joint.get_attribute("name", None).unwrap_or_default();
        for limit in joint.get_children("limit", None) {
            for (attr, field, expected) in [
                (
                    "velocity",
                    "limit velocity",
                    "a positive speed in rad/s; the attribute is missing (URDF requires it)",
                ),
                (
                    "effort",
                    "limit effort",
                    "an effort in N m or N; the attribute is missing (URDF requires it)",
                ),
            ] {
                if limit.get_attribute(attr, None).is_none() {
                    return Err(ModelError::BadJointValue {
                        joint: name.to_string(),
                        field,
                        value: f64::NAN,
                        expected,
                    });
                }
            }
        }
        for limits in joint.get_children("limits", Some(SONOTWIN_URDF_NS)) {
            let Some(text) = limits.get_attribute("acceleration", None) else {
                continue;
            };
            let bad = |value| ModelError::BadJointValue {
                joint: name.to_string(),
                field: "sonotwin:limits acceleration",
                value,
                expected: "a positive acceleration in rad/s^2",
            };
            let value: f64 = text.trim().parse().map_err(|_| bad(f64::NAN))?;
            if !(value.is_finite() && value > 0.0) {
                return Err(bad(value));
            }
            if ext
                .joint_acceleration
                .insert(name.to_string(), value)
                .is_some()
            {
                return Err(ModelError::DuplicateName {
                    kind: "sonotwin:limits acceleration of joint",
                    name: name.to_string(),
                });
            }
        }
    }
    Ok(ext)
}

pub(crate) fn load(robot: &urdf_rs::Robot, ext: &Extensions) -> Result<KinematicModel, ModelError> {
    // Unique names.
    let mut link_index: HashMap<&str, usize> = HashMap::new();
    for (i, l) in robot.links.iter().enumerate() {
        if link_index.insert(l.name.as_str(), i).is_some() {
            return Err(ModelError::DuplicateName {
                kind: "link",
                name: l.name.clone(),
            });
        }
    }
    let mut joint_names: HashMap<&str, usize> = HashMap::new();
    for (i, j) in robot.joints.iter().enumerate() {
        if joint_names.insert(j.name.as_str(), i).is_some() {
            return Err(ModelError::DuplicateName {
                kind: "joint",
                name: j.name.clone(),
            });
        }
    }

    // Parent joint of every link; links referenced by joints must exist.
    let mut parent_joint: Vec<Option<usize>> = vec![None; robot.links.len()];
    let mut joint_parent_link = Vec::with_capacity(robot.joints.len());
    for (ji, j) in robot.joints.iter().enumerate() {
        let p = *link_index
            .get(j.parent.link.as_str())
            .ok_or_else(|| ModelError::MissingLink {
                joint: j.name.clone(),
                role: "parent",
                link: j.parent.link.clone(),
            })?;
        let c = *link_index
            .get(j.child.link.as_str())
            .ok_or_else(|| ModelError::MissingLink {
                joint: j.name.clone(),
                role: "child",
                link: j.child.link.clone(),
            })?;
        if let Some(first) = parent_joint[c] {
            return Err(ModelError::MultipleParents {
                link: j.child.link.clone(),
                first: robot.joints[first].name.clone(),
                second: j.name.clone(),
            });
        }
        parent_joint[c] = Some(ji);
        joint_parent_link.push(p);
    }

    // Exactly one root; everything reachable from it (otherwise the rest forms a cycle).
    let roots: Vec<usize> = (0..robot.links.len())
        .filter(|&i| parent_joint[i].is_none())
        .collect();
    if roots.is_empty() {
        return Err(ModelError::Cycle {
            links: robot.links.iter().map(|l| l.name.clone()).collect(),
        });
    }
    if roots.len() > 1 {
        return Err(ModelError::RootCount {
            count: roots.len(),
            roots: roots.iter().map(|&i| robot.links[i].name.clone()).collect(),
        });
    }
    let root = roots[0];
    let mut children: Vec<Vec<usize>> = vec![Vec::new(); robot.links.len()];
    for (ji, &p) in joint_parent_link.iter().enumerate() {
        children[p].push(ji);
    }
    // Breadth-first order from the root (parents before children).
    let mut order = vec![root];
    let mut seen = vec![false; robot.links.len()];
    seen[root] = true;
    let mut head = 0;
    while head < order.len() {
        let l = order[head];
        head += 1;
        for &ji in &children[l] {
            let c = link_index[robot.joints[ji].child.link.as_str()];
            if !seen[c] {
                seen[c] = true;
                order.push(c);
            }
        }
    }
    if order.len() != robot.links.len() {
        let links = (0..robot.links.len())
            .filter(|&i| !seen[i])
            .map(|i| robot.links[i].name.clone())
            .collect();
        return Err(ModelError::Cycle { links });
    }

    // Joint validation and transforms.
    let mut joint_origin = Vec::with_capacity(robot.joints.len());
    let mut joint_axis = Vec::with_capacity(robot.joints.len());
    let mut joint_movable = Vec::with_capacity(robot.joints.len());
    for j in &robot.joints {
        joint_origin.push(pose_to_isometry(&j.origin).map_err(|(field, value)| {
            ModelError::BadOrigin {
                joint: j.name.clone(),
                field,
                value,
            }
        })?);
        let movable = match j.joint_type {
            urdf_rs::JointType::Revolute | urdf_rs::JointType::Continuous => true,
            urdf_rs::JointType::Fixed => false,
            ref other => {
                return Err(ModelError::UnsupportedJoint {
                    joint: j.name.clone(),
                    kind: format!("{other:?}").to_lowercase(),
                })
            }
        };
        joint_movable.push(movable);
        let a = j.axis.xyz.0;
        let v = Vector3::new(a[0], a[1], a[2]);
        if movable && (!v.iter().all(|x| x.is_finite()) || v.norm() < 1e-9) {
            return Err(ModelError::BadAxis {
                joint: j.name.clone(),
                axis: a,
            });
        }
        joint_axis.push(if movable {
            Unit::new_normalize(v)
        } else {
            Vector3::z_axis()
        });
    }

    // Required frames.
    let find = |name: &str, purpose: &'static str| {
        link_index
            .get(name)
            .copied()
            .ok_or_else(|| ModelError::MissingFrame {
                name: name.to_string(),
                purpose,
            })
    };
    let flange = find(FLANGE_LINK, "the vendor's end frame")?;
    let sensor = find(SENSOR_LINK, "the F/T sensor's measuring frame")?;
    let probe = find(PROBE_LINK, "the probe TCP frame")?;

    // The chain: path root -> probe.
    let mut path_joints = Vec::new();
    let mut l = probe;
    while let Some(ji) = parent_joint[l] {
        path_joints.push(ji);
        l = joint_parent_link[ji];
    }
    path_joints.reverse();
    let movable_on_path: Vec<usize> = path_joints
        .iter()
        .copied()
        .filter(|&ji| joint_movable[ji])
        .collect();
    if movable_on_path.len() != DOF {
        return Err(ModelError::JointCount {
            root: robot.links[root].name.clone(),
            end: PROBE_LINK.to_string(),
            found: movable_on_path.len(),
            expected: DOF,
            joints: movable_on_path
                .iter()
                .map(|&ji| robot.joints[ji].name.clone())
                .collect(),
        });
    }
    let chain_slot: HashMap<usize, usize> = movable_on_path
        .iter()
        .enumerate()
        .map(|(k, &ji)| (ji, k))
        .collect();

    // Placement of every link: segment (number of chain joints above it) and fixed offset.
    let mut placement = vec![
        LinkPlacement {
            segment: 0,
            offset: Isometry3::identity(),
        };
        robot.links.len()
    ];
    let mut pre = [Isometry3::identity(); DOF];
    for &li in order.iter().skip(1) {
        let ji = parent_joint[li].expect("non-root link has a parent joint");
        let parent = placement[joint_parent_link[ji]];
        let through = parent.offset * joint_origin[ji];
        if joint_movable[ji] {
            let Some(&k) = chain_slot.get(&ji) else {
                return Err(ModelError::OffChainJoint {
                    link: robot.links[li].name.clone(),
                    joint: robot.joints[ji].name.clone(),
                });
            };
            // A movable joint's parent must sit in the previous segment.
            debug_assert_eq!(parent.segment, k);
            pre[k] = through;
            placement[li] = LinkPlacement {
                segment: k + 1,
                offset: Isometry3::identity(),
            };
        } else {
            placement[li] = LinkPlacement {
                segment: parent.segment,
                offset: through,
            };
        }
    }

    let mut chain = Vec::with_capacity(DOF);
    let mut limits = Vec::with_capacity(DOF);
    for (k, &ji) in movable_on_path.iter().enumerate() {
        let j = &robot.joints[ji];
        let axis = joint_axis[ji];
        chain.push(ChainJoint {
            name: j.name.clone(),
            pre: pre[k],
            axis,
            axis_is_z: (axis.into_inner() - Vector3::z()).norm() < 1e-15,
        });
        limits.push(joint_limit(
            j,
            ext.joint_acceleration.get(&j.name).copied(),
        )?);
    }

    // Frames must lie at the end of the chain: flange, then sensor, then probe.
    for (frame, name) in [(flange, FLANGE_LINK), (sensor, SENSOR_LINK)] {
        if placement[frame].segment != DOF {
            return Err(ModelError::FrameOrder {
                frame: name.to_string(),
                after: robot.joints[movable_on_path[DOF - 1]].name.clone(),
            });
        }
    }
    if !is_ancestor(sensor, probe, &parent_joint, &joint_parent_link) {
        return Err(ModelError::FrameOrder {
            frame: PROBE_LINK.to_string(),
            after: SENSOR_LINK.to_string(),
        });
    }

    // Links.
    let mut links = Vec::with_capacity(robot.links.len());
    for (li, l) in robot.links.iter().enumerate() {
        links.push(LinkInfo {
            name: l.name.clone(),
            inertia: link_inertia(l)?,
            collision: join_capsules(
                &l.name,
                l.collision
                    .iter()
                    .map(|c| link_shape(&l.name, c.name.clone(), &c.origin, &c.geometry, None))
                    .collect::<Result<_, _>>()?,
            )?,
            visual: join_capsules(
                &l.name,
                l.visual
                    .iter()
                    .map(|v| {
                        let rgba = v
                            .material
                            .as_ref()
                            .and_then(|m| material_rgba(robot, m))
                            .map(|c| c.0);
                        link_shape(&l.name, v.name.clone(), &v.origin, &v.geometry, rgba)
                    })
                    .collect::<Result<_, _>>()?,
            )?,
            parent_joint: parent_joint[li].map(|ji| robot.joints[ji].name.clone()),
            parent_link: parent_joint[li].map(|ji| robot.joints[ji].parent.link.clone()),
        });
    }

    // Tool: every link below the sensor's measuring frame, in the sensor frame.
    let sensor_off = placement[sensor].offset;
    let mut tool = RigidInertia::ZERO;
    for li in 0..links.len() {
        if li != sensor && is_ancestor(sensor, li, &parent_joint, &joint_parent_link) {
            let sensor_from_link = sensor_off.inverse() * placement[li].offset;
            tool = tool.combined(&links[li].inertia.transformed(&sensor_from_link));
        }
    }

    let probe_face = find_probe_face(&links, &placement, probe)?;

    let order_ids = order.iter().map(|&i| LinkId(i)).collect();
    Ok(KinematicModel::from_parts(
        robot.name.clone(),
        links,
        placement,
        order_ids,
        chain.try_into().expect("exactly DOF joints"),
        limits.try_into().expect("exactly DOF limits"),
        [LinkId(flange), LinkId(sensor), LinkId(probe)],
        tool,
        probe_face,
    ))
}

fn is_ancestor(a: usize, mut b: usize, parent_joint: &[Option<usize>], jpl: &[usize]) -> bool {
    loop {
        if a == b {
            return true;
        }
        match parent_joint[b] {
            Some(ji) => b = jpl[ji],
            None => return false,
        }
    }
}

fn material_rgba(robot: &urdf_rs::Robot, m: &urdf_rs::Material) -> Option<urdf_rs::Vec4> {
    if let Some(c) = &m.color {
        return Some(c.rgba);
    }
    robot
        .materials
        .iter()
        .find(|g| g.name == m.name)
        .and_then(|g| g.color.as_ref().map(|c| c.rgba))
}

/// Joins each cylinder `N` followed by spheres `N_cap0`, `N_cap1` of its radius on its end
/// centres into the capsule they are the union of (the cylinder's origin, radius and length), in
/// the cylinder's place. Spheres so named that do not fit their cylinder are an error.
fn join_capsules(link: &str, shapes: Vec<LinkShape>) -> Result<Vec<LinkShape>, ModelError> {
    let cap_name = |s: &LinkShape, base: &str, k: usize| {
        s.name.as_deref() == Some(&format!("{base}{}", CAPSULE_CAP_SUFFIXES[k]))
    };
    let mut out = Vec::with_capacity(shapes.len());
    let mut i = 0;
    while i < shapes.len() {
        let s = &shapes[i];
        let triple = match (&s.shape, s.name.as_deref()) {
            (
                Shape::Cylinder {
                    radius_m,
                    half_length_m,
                },
                Some(base),
            ) if i + 2 < shapes.len() => {
                let caps = [&shapes[i + 1], &shapes[i + 2]];
                (cap_name(caps[0], base, 0) && cap_name(caps[1], base, 1)).then_some((
                    base,
                    *radius_m,
                    *half_length_m,
                    caps,
                ))
            }
            _ => None,
        };
        let Some((base, radius_m, half_length_m, caps)) = triple else {
            out.push(s.clone());
            i += 1;
            continue;
        };
        for (k, cap) in caps.iter().enumerate() {
            let end = if k == 0 {
                -half_length_m
            } else {
                half_length_m
            };
            let want = s.origin * nalgebra::Point3::new(0.0, 0.0, end);
            let at = cap.origin.translation.vector;
            let fits = match cap.shape {
                Shape::Sphere { radius_m: r } => {
                    (r - radius_m).abs() <= 1e-12 && (at - want.coords).norm() <= 1e-9
                }
                _ => false,
            };
            if !fits {
                return Err(ModelError::BadLink {
                    link: link.to_string(),
                    field: "geometry",
                    detail: format!(
                        "`{}` must be a sphere of radius {radius_m} m centred on the {} end of \
                         cylinder `{base}` at {:?} (a capsule's cap), found {:?} at {:?}",
                        cap.name.as_deref().unwrap_or_default(),
                        if k == 0 { "-z" } else { "+z" },
                        want.coords.as_slice(),
                        cap.shape,
                        at.as_slice(),
                    ),
                });
            }
        }
        out.push(LinkShape {
            name: s.name.clone(),
            origin: s.origin,
            shape: Shape::Capsule {
                radius_m,
                half_length_m,
            },
            rgba: s.rgba,
        });
        i += 3;
    }
    Ok(out)
}

fn joint_limit(
    j: &urdf_rs::Joint,
    ext_acceleration: Option<f64>,
) -> Result<JointLimit, ModelError> {
    let bad = |field, value, expected| ModelError::BadJointValue {
        joint: j.name.clone(),
        field,
        value,
        expected,
    };
    let l = &j.limit;
    let (lower, upper) = if j.joint_type == urdf_rs::JointType::Continuous {
        (f64::NEG_INFINITY, f64::INFINITY)
    } else {
        if !l.lower.is_finite() {
            return Err(bad("limit lower", l.lower, "a finite angle in rad"));
        }
        if !l.upper.is_finite() || l.upper < l.lower {
            return Err(bad(
                "limit upper",
                l.upper,
                "a finite angle >= lower, in rad",
            ));
        }
        (l.lower, l.upper)
    };
    if !(l.velocity.is_finite() && l.velocity > 0.0) {
        return Err(bad(
            "limit velocity",
            l.velocity,
            "a positive speed in rad/s",
        ));
    }
    // Sonotwin's extension first; a URDF 1.2 `<limit acceleration>` otherwise (infinite, i.e. no
    // limit, when neither is given).
    let acceleration = ext_acceleration.unwrap_or(l.acceleration);
    if acceleration.is_nan() || acceleration <= 0.0 {
        return Err(bad(
            "limit acceleration",
            acceleration,
            "a positive acceleration in rad/s^2 (<sonotwin:limits acceleration=\"..\"/> in the \
             joint, or URDF 1.2 <limit acceleration>)",
        ));
    }
    Ok(JointLimit {
        lower_rad: lower,
        upper_rad: upper,
        max_speed_rad_s: l.velocity,
        max_accel_rad_s2: acceleration,
    })
}

/// URDF origin (xyz, fixed-axis roll-pitch-yaw) as `parent_from_child`.
fn pose_to_isometry(p: &urdf_rs::Pose) -> Result<Isometry3<f64>, (&'static str, [f64; 3])> {
    let xyz = p.xyz.0;
    let rpy = p.rpy.0;
    if !xyz.iter().all(|v| v.is_finite()) {
        return Err(("xyz", xyz));
    }
    if !rpy.iter().all(|v| v.is_finite()) {
        return Err(("rpy", rpy));
    }
    Ok(Isometry3::from_parts(
        Translation3::new(xyz[0], xyz[1], xyz[2]),
        // URDF rpy: R = Rz(yaw) * Ry(pitch) * Rx(roll), which is nalgebra's from_euler_angles.
        UnitQuaternion::from_euler_angles(rpy[0], rpy[1], rpy[2]),
    ))
}

fn link_inertia(l: &urdf_rs::Link) -> Result<RigidInertia, ModelError> {
    let bad = |detail: String| ModelError::BadLink {
        link: l.name.clone(),
        field: "inertial",
        detail,
    };
    let i = &l.inertial;
    let m = i.mass.value;
    if !(m.is_finite() && m >= 0.0) {
        return Err(bad(format!("mass {m} must be finite and >= 0 kg")));
    }
    let origin = pose_to_isometry(&i.origin)
        .map_err(|(f, v)| bad(format!("origin {f} {v:?} must be finite")))?;
    let t = &i.inertia;
    let tensor = Matrix3::new(
        t.ixx, t.ixy, t.ixz, //
        t.ixy, t.iyy, t.iyz, //
        t.ixz, t.iyz, t.izz,
    );
    if !tensor.iter().all(|v| v.is_finite()) {
        return Err(bad("inertia has non-finite entries".into()));
    }
    if m > 0.0 {
        let (a, b, c) = (t.ixx, t.iyy, t.izz);
        let tol = 1e-12;
        if a < 0.0 || b < 0.0 || c < 0.0 || a + b + tol < c || a + c + tol < b || b + c + tol < a {
            return Err(bad(format!(
                "inertia diagonal ({a}, {b}, {c}) kg m^2 violates positivity or the triangle inequality"
            )));
        }
    }
    let body = RigidInertia {
        mass_kg: m,
        com_m: Vector3::zeros(),
        inertia_kg_m2: tensor,
    };
    Ok(body.transformed(&origin))
}

fn link_shape(
    link: &str,
    name: Option<String>,
    origin: &urdf_rs::Pose,
    g: &urdf_rs::Geometry,
    rgba: Option<[f64; 4]>,
) -> Result<LinkShape, ModelError> {
    let bad = |detail: String| ModelError::BadLink {
        link: link.to_string(),
        field: "geometry",
        detail,
    };
    let origin = pose_to_isometry(origin)
        .map_err(|(f, v)| bad(format!("origin {f} {v:?} must be finite")))?;
    let pos = |what: &str, v: f64| {
        if v.is_finite() && v > 0.0 {
            Ok(v)
        } else {
            Err(bad(format!("{what} {v} must be a positive length in m")))
        }
    };
    let shape = match g {
        urdf_rs::Geometry::Box { size } => Shape::Box {
            half_extents_m: Vector3::new(
                pos("box size x", size.0[0])? / 2.0,
                pos("box size y", size.0[1])? / 2.0,
                pos("box size z", size.0[2])? / 2.0,
            ),
        },
        urdf_rs::Geometry::Cylinder { radius, length } => Shape::Cylinder {
            radius_m: pos("cylinder radius", *radius)?,
            half_length_m: pos("cylinder length", *length)? / 2.0,
        },
        urdf_rs::Geometry::Capsule { radius, length } => Shape::Capsule {
            radius_m: pos("capsule radius", *radius)?,
            half_length_m: pos("capsule length", *length)? / 2.0,
        },
        urdf_rs::Geometry::Sphere { radius } => Shape::Sphere {
            radius_m: pos("sphere radius", *radius)?,
        },
        urdf_rs::Geometry::Mesh { filename, scale } => {
            let s = scale.map(|s| s.0).unwrap_or([1.0; 3]);
            Shape::Mesh {
                filename: filename.clone(),
                scale: Vector3::new(s[0], s[1], s[2]),
            }
        }
    };
    Ok(LinkShape {
        name,
        origin,
        shape,
        rgba,
    })
}

/// The `probe_face` collision box, if present, as a footprint in the probe frame's z = 0 plane.
fn find_probe_face(
    links: &[LinkInfo],
    placement: &[LinkPlacement],
    probe: usize,
) -> Result<Option<ProbeFace>, ModelError> {
    for (li, l) in links.iter().enumerate() {
        for s in &l.collision {
            if s.name.as_deref() != Some(PROBE_FACE_ELEMENT) {
                continue;
            }
            let bad = |detail: String| ModelError::BadLink {
                link: l.name.clone(),
                field: "collision probe_face",
                detail,
            };
            let Shape::Box { half_extents_m: h } = s.shape else {
                return Err(bad("must be a box".into()));
            };
            if placement[li].segment != placement[probe].segment {
                return Err(bad("must be rigidly attached to the probe frame".into()));
            }
            let probe_from_box =
                placement[probe].offset.inverse() * placement[li].offset * s.origin;
            let tilt = probe_from_box.rotation.angle();
            let c = probe_from_box.translation.vector;
            // The outer face of the box (its +z side) must be the probe's z = 0 plane.
            if tilt > 1e-9 || c.x.abs() > 1e-6 || c.y.abs() > 1e-6 || (c.z + h.z).abs() > 1e-6 {
                return Err(bad(format!(
                    "must be axis-aligned with the probe frame, centred on it, with its +z face on \
                     the probe's z = 0 plane (found centre {:?}, half height {}, tilt {} rad)",
                    c, h.z, tilt
                )));
            }
            return Ok(Some(ProbeFace {
                half_length_x_m: h.x,
                half_width_y_m: h.y,
            }));
        }
    }
    Ok(None)
}

/// The constructors from URDF text live beside the loader, so that the model's own module does
/// not import the loader that imports it.
impl KinematicModel {
    /// The shipped RM65-B with F/T sensor and probe (`robot_models/rm65b/rm65b.urdf`).
    pub fn rm65b() -> Result<KinematicModel, ModelError> {
        Self::from_urdf_str(RM65B_URDF)
    }

    pub fn from_urdf_str(urdf: &str) -> Result<KinematicModel, ModelError> {
        // Sonotwin's extensions and the checks urdf-rs would only report without the joint's
        // name come first.
        let ext = read_extensions(urdf)?;
        let robot = urdf_rs::read_from_string(urdf).map_err(|e| ModelError::Parse {
            detail: e.to_string(),
        })?;
        load(&robot, &ext)
    }

    pub fn from_urdf_file(path: impl AsRef<Path>) -> Result<KinematicModel, ModelError> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path).map_err(|source| ModelError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Self::from_urdf_str(&text).map_err(|e| match e {
            ModelError::Parse { detail } => ModelError::Parse {
                detail: format!("{}: {detail}", path.display()),
            },
            other => other,
        })
    }
}
