//! Goal-plane ground truth: where each standard plane of the protocol is on a phantom, and how
//! far a probe pose is from it.
//!
//! Carotid goal 1 is the transverse plane through the flow divider (where the internal and
//! external carotid lumens part: the two lumens touch in the image), with it centred
//! laterally; goal 2 the longitudinal plane containing the common carotid axis through the flow
//! divider. Thyroid goals are on the right lobe: 1 the transverse plane at the lobe's
//! mid-height with the section centred, 2 a transverse plane just beyond the upper pole (no
//! thyroid in the imaged plane: see [`IMAGED_SLAB_M`]), 3 the transverse plane of the largest
//! section, 4 the
//! longitudinal plane through the lobe's axis at that section.
//!
//! Both tasks are scanned on the **patient's right side** (phantom -x), as in the usual
//! right-handed sonographer's routine; [`Task::SIDE`] names it. Goal indices are 0-based in the
//! API (`goal_index = 0` is the paper's "Goal 1").
//!
//! Display conventions, as sonographers use them and as the goal images of the paper show:
//! transverse views have the patient's right on the image's left (probe +x toward the midline
//! on the right side of the neck); longitudinal views have the head on the image's left
//! (probe +x toward the feet). A mirrored probe is *not* on the goal.
//!
//! Each goal is a set of error terms, each with a tolerance; the verdict's `distance` is the
//! root-sum-square of error / tolerance (dimensionless, smooth, 1.0 = on the tolerance
//! ellipsoid) and `reached` requires `distance <= 1` and the goal's hard conditions (probe in
//! contact, target in the field of view, and for thyroid goal 2 no thyroid in the slab).
//! Canonical target poses have the face centre on the skin. Longitudinal goals: +z along the
//! inward skin normal at the skin point nearest the target (whose normal passes through it).
//! Transverse goals: the probe is rocked in elevation (heel-toe) from that normal just enough
//! for the image plane to be perpendicular to the target's axis, and slid so that the beam
//! still passes through the target, as a sonographer does on a neck whose surface is not
//! parallel to the vessel.

use nalgebra::{Isometry3, Point3, Vector3};
use serde::{Deserialize, Serialize};

use crate::anatomy::{Group, Side, StructureKind};
use crate::error::PhantomError;
use crate::phantom::{frame_pose, Phantom};

#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Task {
    Carotid,
    Thyroid,
}

const CAROTID_GOALS: [&str; 2] = ["bifurcation_transverse", "longitudinal"];
const THYROID_GOALS: [&str; 4] = [
    "lobe_centred_transverse",
    "cranial_until_disappears",
    "largest_transverse_section",
    "longitudinal",
];

impl Task {
    /// The side of the neck both tasks are scanned on.
    pub const SIDE: Side = Side::Right;

    pub fn goal_count(self) -> usize {
        self.goal_names().len()
    }

    pub fn goal_names(self) -> &'static [&'static str] {
        match self {
            Task::Carotid => &CAROTID_GOALS,
            Task::Thyroid => &THYROID_GOALS,
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Task::Carotid => "carotid",
            Task::Thyroid => "thyroid",
        }
    }

    /// Parses `"carotid"` / `"thyroid"`.
    pub fn parse(text: &str) -> Result<Task, PhantomError> {
        match text.trim().to_ascii_lowercase().as_str() {
            "carotid" => Ok(Task::Carotid),
            "thyroid" => Ok(Task::Thyroid),
            other => Err(PhantomError::Config {
                what: "task".into(),
                message: format!("`{other}`: expected `carotid` or `thyroid`"),
            }),
        }
    }

    /// Parses `"carotid:1"` (1-based goal number, as in the paper) into the task and the
    /// 0-based goal index.
    pub fn parse_goal(text: &str) -> Result<(Task, usize), PhantomError> {
        let (t, k) = text.split_once(':').ok_or_else(|| PhantomError::Config {
            what: "goal".into(),
            message: format!("`{text}`: expected TASK:K, e.g. carotid:1 or thyroid:3"),
        })?;
        let task = Task::parse(t)?;
        let count = task.goal_count();
        let k = k.trim();
        let number: u64 = k.parse().map_err(|_| PhantomError::Config {
            what: "goal".into(),
            message: format!("`{k}` is not a goal number; expected 1..={count}"),
        })?;
        if number == 0 || number > count as u64 {
            return Err(PhantomError::BadGoalNumber {
                task: task.name().into(),
                number,
                count,
            });
        }
        Ok((task, number as usize - 1))
    }
}

/// Tolerances of the goal terms. Defaults and the reason for each:
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GoalTolerances {
    /// 3 mm: a target is "centred" within ~8 % of the 38 mm field, about the size of the
    /// carotid's radius; sonographers re-centre beyond that.
    pub lateral_m: f64,
    /// 3 mm along the vessel: the bulb/bifurcation region is ~10 mm long and the slice is
    /// 5 mm thick, so within 3 mm the image still shows the bifurcation (two lumens or bulb).
    pub bifurcation_height_m: f64,
    /// 12 deg between the image plane and the transverse/longitudinal ideal: a vessel cut
    /// 12 deg off looks 2 % elongated, not yet oblique to the eye.
    pub tilt_rad: f64,
    /// 25 deg of in-plane inclination for longitudinal views: vessels and lobes run obliquely
    /// in such views (the carotid deepens toward the thorax) and still cross the whole image;
    /// what defines the view is that the plane contains the axis (`tilt`, `out_of_plane_m`).
    pub rotation_rad: f64,
    /// 25 deg around the target between the probe's beam and the canonical approach: views
    /// from slightly more anterior or lateral are equally standard; beyond that the anatomy
    /// around the target looks different.
    pub approach_rad: f64,
    /// 5 mm along the image for longitudinal views: the bifurcation (or the lobe's largest
    /// section) in the central quarter of the 38 mm field, so both sides of it are in view.
    pub longitudinal_lateral_m: f64,
    /// 1.5 mm out of the plane for longitudinal views: half the carotid radius, the lumen
    /// still shows at >85 % of its diameter.
    pub out_of_plane_m: f64,
    /// 8 mm around the lobe's mid-height for "thyroid centred": the middle third of a lobe.
    pub lobe_height_m: f64,
    /// 3 mm around the height of the largest section: the section area is within a few
    /// percent of its maximum there.
    pub section_height_m: f64,
    /// Goal 2 of the thyroid: the plane must be just beyond the upper pole, within this band.
    pub beyond_pole_m: f64,
    /// 1 mm: lifting the probe that far breaks the gel coupling.
    pub lift_m: f64,
    /// 10 mm: deeper indentation deforms the anatomy beyond a diagnostic view (and is unsafe).
    pub max_indentation_m: f64,
}

impl Default for GoalTolerances {
    fn default() -> Self {
        GoalTolerances {
            lateral_m: 3e-3,
            bifurcation_height_m: 3e-3,
            tilt_rad: 12f64.to_radians(),
            rotation_rad: 25f64.to_radians(),
            approach_rad: 25f64.to_radians(),
            longitudinal_lateral_m: 5e-3,
            out_of_plane_m: 1.5e-3,
            lobe_height_m: 8e-3,
            section_height_m: 3e-3,
            beyond_pole_m: 2.5e-3,
            lift_m: 1e-3,
            max_indentation_m: 10e-3,
        }
    }
}

/// One error term of a goal.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GoalTerm {
    pub name: &'static str,
    /// Signed error in SI units (m or rad).
    pub error: f64,
    pub tolerance: f64,
}

#[derive(Clone, Debug, PartialEq)]
pub struct GoalVerdict {
    pub reached: bool,
    /// sqrt(sum((error / tolerance)^2)): <= 1 inside the tolerance ellipsoid, smooth.
    pub distance: f64,
    pub terms: Vec<GoalTerm>,
    /// Whether the target structure is in the imaged slab (for thyroid goal 2 it must not be).
    pub target_in_slab: bool,
}

impl GoalVerdict {
    pub fn term(&self, name: &str) -> Option<&GoalTerm> {
        self.terms.iter().find(|t| t.name == name)
    }
}

/// Image width, depth and slice thickness used by the goals' view checks (the default probe).
#[derive(Clone, Copy, Debug)]
pub struct ViewGeometry {
    pub width_m: f64,
    pub depth_m: f64,
    pub elevation_m: f64,
}

impl Default for ViewGeometry {
    fn default() -> Self {
        let p = crate::render::ProbeConfig::default();
        ViewGeometry {
            width_m: p.aperture_m(),
            depth_m: p.depth_m,
            elevation_m: p.elevation_m,
        }
    }
}

/// What a goal aims at, moved to `time_s`.
struct Aim {
    /// Point that must be centred (bifurcation, lobe section centroid).
    point: Point3<f64>,
    /// Unit direction of the anatomy the plane is oriented by (vessel axis, lobe axis),
    /// pointing cranially.
    axis: Vector3<f64>,
    transverse: bool,
}

fn check_goal(task: Task, goal_index: usize) -> Result<(), PhantomError> {
    if goal_index >= task.goal_count() {
        return Err(PhantomError::BadGoal {
            task: task.name().into(),
            index: goal_index,
            count: task.goal_count(),
        });
    }
    Ok(())
}

/// Skin point (resting anatomy) nearest to an interior point, as (z, angle).
fn nearest_skin(phantom: &Phantom, p: &Point3<f64>) -> (f64, f64) {
    let skin = &phantom.anatomy().skin;
    let f = |z: f64, th: f64| (skin.point(z, th) - p).norm_squared();
    let mut z = p.z;
    let mut th = p.x.atan2(p.y);
    let mut step = (0.004, 0.08);
    let mut best = f(z, th);
    // Pattern search with shrinking steps: robust and cheap (a few hundred evaluations).
    for _ in 0..60 {
        let mut improved = false;
        for (dz, dt) in [(step.0, 0.0), (-step.0, 0.0), (0.0, step.1), (0.0, -step.1)] {
            let v = f(z + dz, th + dt);
            if v < best {
                best = v;
                z += dz;
                th += dt;
                improved = true;
            }
        }
        if !improved {
            step = (step.0 * 0.5, step.1 * 0.5);
            if step.0 < 1e-6 {
                break;
            }
        }
    }
    (z, th)
}

fn aim(phantom: &Phantom, task: Task, goal_index: usize, time_s: f64, view: &ViewGeometry) -> Aim {
    let side = Task::SIDE;
    match task {
        Task::Carotid => {
            let c = phantom.anatomy().carotid(side);
            Aim {
                point: phantom.moved_point(&c.flow_divider, Group::Static, time_s),
                axis: phantom.moved_vector(&c.cca_axis, time_s),
                transverse: goal_index == 0,
            }
        }
        Task::Thyroid => {
            let prof = phantom.lobe_profile(side);
            let lobe = phantom.anatomy().lobe(side);
            let axis = lobe.axis;
            let rest = match goal_index {
                0 => prof.centroid_at(prof.mid_z_m()),
                1 => {
                    let top = prof.centroid_at(prof.top_z_m - 0.002);
                    let h = target_beyond_pole_z(phantom, view);
                    top + axis * ((h - top.z) / axis.z)
                }
                _ => prof.max_section_centroid(),
            };
            Aim {
                point: phantom.moved_point(&rest, Group::Laryngeal, time_s),
                axis: phantom.moved_vector(&axis, time_s),
                transverse: goal_index != 3,
            }
        }
    }
}

/// Thickness of the slab thyroid goal 2 ("no thyroid in the image") is judged on: what the beam
/// images. The B-mode renderer samples one elevation plane (`render` module docs), so judging
/// the 5 mm slice would demand a clearance the image cannot show (the last millimetres above
/// the pole look the same); 0.5 mm is the plane and its speckle cell.
pub const IMAGED_SLAB_M: f64 = 0.5e-3;

/// Height (resting anatomy) of thyroid goal 2's plane: beyond the upper pole by half the imaged
/// slab plus half the tolerance band.
fn target_beyond_pole_z(phantom: &Phantom, view: &ViewGeometry) -> f64 {
    let prof = phantom.lobe_profile(Task::SIDE);
    prof.top_z_m + 0.5 * imaged_slab_m(view) + GoalTolerances::default().beyond_pole_m
}

/// The imaged slab of a view: the renderer's one plane, never thicker than the slice.
fn imaged_slab_m(view: &ViewGeometry) -> f64 {
    IMAGED_SLAB_M.min(view.elevation_m)
}

/// The canonical probe pose (phantom frame, TCP on the skin, +z along the inward skin normal)
/// that satisfies goal `goal_index` (0-based) of `task` at `time_s`. An index beyond the
/// task's goals gives the last goal's pose; [`try_target_pose`] reports it as an error instead.
pub fn target_pose(
    phantom: &Phantom,
    task: Task,
    goal_index: usize,
    time_s: f64,
) -> Isometry3<f64> {
    let k = goal_index.min(task.goal_count() - 1);
    match try_target_pose(phantom, task, k, time_s) {
        Ok(p) => p,
        Err(_) => Isometry3::identity(),
    }
}

/// As [`target_pose`], with an error for a goal index the task does not have.
pub fn try_target_pose(
    phantom: &Phantom,
    task: Task,
    goal_index: usize,
    time_s: f64,
) -> Result<Isometry3<f64>, PhantomError> {
    check_goal(task, goal_index)?;
    let view = ViewGeometry::default();
    let a = aim(phantom, task, goal_index, time_s, &view);
    // Nearest skin point in the resting anatomy, then moved.
    let m = phantom.anatomy_pose(time_s);
    let rest_aim = m.inverse() * a.point;
    let (z, th) = nearest_skin(phantom, &rest_aim);
    let (s, n) = phantom.skin_point_and_normal_at(z, th, time_s);
    let pose = if a.transverse {
        // Rock the probe in elevation (heel-toe) until the plane is perpendicular to the
        // target's axis, and slide it on the skin so the beam still passes through the target.
        let zp = (-n + a.axis * n.dot(&a.axis)).normalize();
        let skin = &phantom.anatomy().skin;
        let aim_rest = m.inverse() * a.point;
        let zr = m.inverse().rotation * zp;
        let o = aim_rest - zr * 0.08;
        let face = skin
            .entry_along(&o, &zr, 0.08 - (s - a.point).norm())
            .map(|t| m * (o + zr * t))
            .unwrap_or(s);
        let y = (a.axis - zp * a.axis.dot(&zp)).normalize();
        let x = y.cross(&zp);
        frame_pose(face, x, y, zp)
    } else {
        let zp = -n;
        let ax = (a.axis - zp * a.axis.dot(&zp)).normalize();
        let x = -ax;
        let y = zp.cross(&x);
        frame_pose(s, x, y, zp)
    };
    Ok(pose)
}

/// Whether goal `goal_index` (0-based) of `task` is reached by a probe at `probe_pose`
/// (phantom frame) indenting the tissue by `indentation_m`, and how far it is. A goal index
/// the task does not have gives an unreached verdict at infinite distance; [`try_evaluate`]
/// reports it as an error instead.
pub fn evaluate(
    phantom: &Phantom,
    task: Task,
    goal_index: usize,
    probe_pose: &Isometry3<f64>,
    indentation_m: f64,
    time_s: f64,
    tol: &GoalTolerances,
) -> GoalVerdict {
    match try_evaluate(
        phantom,
        task,
        goal_index,
        probe_pose,
        indentation_m,
        time_s,
        tol,
    ) {
        Ok(v) => v,
        Err(_) => GoalVerdict {
            reached: false,
            distance: f64::INFINITY,
            terms: Vec::new(),
            target_in_slab: false,
        },
    }
}

/// As [`evaluate`], with an error for a goal index the task does not have.
pub fn try_evaluate(
    phantom: &Phantom,
    task: Task,
    goal_index: usize,
    probe_pose: &Isometry3<f64>,
    indentation_m: f64,
    time_s: f64,
    tol: &GoalTolerances,
) -> Result<GoalVerdict, PhantomError> {
    evaluate_with_view(
        phantom,
        task,
        goal_index,
        probe_pose,
        indentation_m,
        time_s,
        tol,
        &ViewGeometry::default(),
    )
}

/// As [`evaluate`], for a probe with another field of view.
#[allow(clippy::too_many_arguments)]
pub fn evaluate_with_view(
    phantom: &Phantom,
    task: Task,
    goal_index: usize,
    probe_pose: &Isometry3<f64>,
    indentation_m: f64,
    time_s: f64,
    tol: &GoalTolerances,
    view: &ViewGeometry,
) -> Result<GoalVerdict, PhantomError> {
    let goal = GoalInstant::new(phantom, task, goal_index, time_s, view)?;
    Ok(goal.verdict(phantom, probe_pose, indentation_m, tol))
}

/// One goal at one instant: everything its verdict needs that does not depend on the probe
/// (the aim, the canonical target pose, the heights). Building it costs a skin search; scoring a
/// probe pose against it afterwards is cheap, so a labeller can score every candidate motion
/// of a decision (see `controllers::descent`) against one instant.
pub struct GoalInstant {
    task: Task,
    goal_index: usize,
    time_s: f64,
    aim: Aim,
    target: Isometry3<f64>,
    /// Target height and its tolerance selector for thyroid transverse goals (resting anatomy).
    thyroid_height_z_m: Option<f64>,
    view: ViewGeometry,
}

impl GoalInstant {
    pub fn new(
        phantom: &Phantom,
        task: Task,
        goal_index: usize,
        time_s: f64,
        view: &ViewGeometry,
    ) -> Result<Self, PhantomError> {
        check_goal(task, goal_index)?;
        let aim = aim(phantom, task, goal_index, time_s, view);
        let target = try_target_pose(phantom, task, goal_index, time_s)?;
        let thyroid_height_z_m = match (task, goal_index) {
            (Task::Thyroid, k) if k != 3 => {
                let prof = phantom.lobe_profile(Task::SIDE);
                Some(match k {
                    0 => prof.mid_z_m(),
                    1 => target_beyond_pole_z(phantom, view),
                    _ => prof.max_section_z_m(),
                })
            }
            _ => None,
        };
        Ok(GoalInstant {
            task,
            goal_index,
            time_s,
            aim,
            target,
            thyroid_height_z_m,
            view: *view,
        })
    }

    /// For a longitudinal goal, the signed turn about the probe's beam (rad, right-handed about
    /// +z) that brings the image's +x onto the anatomy's caudal direction (the display
    /// convention: the head on the image's left); `None` for a transverse goal. Unlike the
    /// verdict's terms it is well defined from any pose, a transverse one included: it says
    /// which way to turn and how far.
    pub fn turn_error(&self, probe_pose: &Isometry3<f64>) -> Option<f64> {
        if self.aim.transverse {
            return None;
        }
        let ez = probe_pose.rotation * Vector3::z();
        let ex = probe_pose.rotation * Vector3::x();
        let down = -self.aim.axis;
        let d = down - ez * down.dot(&ez);
        if d.norm() < 1e-9 {
            return None;
        }
        let ey = ez.cross(&ex);
        Some(d.dot(&ey).atan2(d.dot(&ex)))
    }

    /// The canonical probe pose (phantom frame) that satisfies the goal at this instant.
    pub fn target_pose(&self) -> &Isometry3<f64> {
        &self.target
    }

    /// The goal's error terms for a probe at `probe_pose` (phantom frame) indenting the tissue
    /// by `indentation_m`.
    pub fn terms(
        &self,
        phantom: &Phantom,
        probe_pose: &Isometry3<f64>,
        indentation_m: f64,
        tol: &GoalTolerances,
    ) -> Vec<GoalTerm> {
        let (task, goal_index, time_s, view) =
            (self.task, self.goal_index, self.time_s, &self.view);
        let a = &self.aim;
        let o = Point3::from(probe_pose.translation.vector);
        let ex = probe_pose.rotation * Vector3::x();
        let ey = probe_pose.rotation * Vector3::y();
        let ez = probe_pose.rotation * Vector3::z();
        let rel = a.point - o;
        let mut terms = Vec::with_capacity(7);
        let mut push = |name: &'static str, error: f64, tolerance: f64| {
            terms.push(GoalTerm {
                name,
                error,
                tolerance,
            })
        };

        if a.transverse {
            push("lateral", rel.dot(&ex), tol.lateral_m);
            // Plane tilt: elevation axis against the anatomy's axis (signed by the display
            // convention: a mirrored probe is 180 deg off).
            push(
                "tilt",
                ey.dot(&a.axis).clamp(-1.0, 1.0).acos(),
                tol.tilt_rad,
            );
            match (task, goal_index) {
                (Task::Carotid, _) => push("height", -rel.dot(&ey), tol.bifurcation_height_m),
                (Task::Thyroid, k) => {
                    // Where the plane meets the aim's axis (thyroid heights).
                    let denom = a.axis.dot(&ey);
                    let h = if denom.abs() > 1e-3 {
                        let t = (o - a.point).dot(&ey) / denom;
                        m_inv_point(phantom, &(a.point + a.axis * t), time_s).z
                    } else {
                        f64::INFINITY
                    };
                    let want = self.thyroid_height_z_m.unwrap_or(f64::INFINITY);
                    let t = match k {
                        0 => tol.lobe_height_m,
                        1 => tol.beyond_pole_m,
                        _ => tol.section_height_m,
                    };
                    push("height", (h - want).clamp(-1.0, 1.0), t);
                }
            }
        } else {
            push("out_of_plane", rel.dot(&ey), tol.out_of_plane_m);
            push("lateral", rel.dot(&ex), tol.longitudinal_lateral_m);
            let down = -a.axis;
            push(
                "rotation",
                down.dot(&ez).atan2(down.dot(&ex)),
                tol.rotation_rad,
            );
            push(
                "tilt",
                a.axis.dot(&ey).clamp(-1.0, 1.0).asin(),
                tol.tilt_rad,
            );
        }
        let tz = self.target.rotation * Vector3::z();
        push(
            "approach",
            ez.dot(&tz).clamp(-1.0, 1.0).acos(),
            tol.approach_rad,
        );
        let depth = rel.dot(&ez);
        let margin = 3e-3;
        let out_of_view = (margin - depth).max(0.0) + (depth - (view.depth_m - margin)).max(0.0);
        push("in_view", out_of_view, 1e-3);
        let skin = &phantom.anatomy().skin;
        let m_inv = phantom.anatomy_pose(time_s).inverse();
        let pose_a = m_inv * probe_pose;
        let pen0 = skin
            .entry_along(
                &Point3::from(pose_a.translation.vector),
                &(pose_a.rotation * Vector3::z()),
                0.0,
            )
            .map(|t| -t)
            .unwrap_or(-1.0);
        // Same rule as the renderer: the pose's own penetration counts, `indentation_m` adds
        // where it is larger.
        let ind = pen0 + (indentation_m - pen0.max(0.0)).max(0.0);
        let contact_err = (-ind).max(0.0) + (ind - tol.max_indentation_m).max(0.0);
        push("contact", contact_err, tol.lift_m);
        terms
    }

    /// The full verdict (terms, distance, the slab condition) for a probe at `probe_pose`.
    pub fn verdict(
        &self,
        phantom: &Phantom,
        probe_pose: &Isometry3<f64>,
        indentation_m: f64,
        tol: &GoalTolerances,
    ) -> GoalVerdict {
        let terms = self.terms(phantom, probe_pose, indentation_m, tol);
        let distance = rss(&terms);
        let (task, view) = (self.task, &self.view);
        let target_kind = match task {
            Task::Carotid => StructureKind::CarotidLumen(Task::SIDE),
            Task::Thyroid => StructureKind::ThyroidLobe(Task::SIDE),
        };
        // Thyroid goal 2 is judged on what the beam images (see `IMAGED_SLAB_M`).
        let elevation_m = match (task, self.goal_index) {
            (Task::Thyroid, 1) => imaged_slab_m(view),
            _ => view.elevation_m,
        };
        let in_slab = phantom.slab_intersects(
            target_kind,
            probe_pose,
            view.width_m,
            view.depth_m,
            elevation_m,
            self.time_s,
        );
        let hard_ok = match (task, self.goal_index) {
            (Task::Thyroid, 1) => !in_slab,
            _ => in_slab,
        };
        GoalVerdict {
            reached: distance <= 1.0 && hard_ok,
            distance,
            terms,
            target_in_slab: in_slab,
        }
    }
}

/// Root-sum-square of error / tolerance over `terms`: the verdict's distance.
pub fn rss(terms: &[GoalTerm]) -> f64 {
    terms
        .iter()
        .map(|t| (t.error / t.tolerance).powi(2))
        .sum::<f64>()
        .sqrt()
}

fn m_inv_point(phantom: &Phantom, p: &Point3<f64>, time_s: f64) -> Point3<f64> {
    // Heights are compared in the resting anatomy of the laryngeal group.
    let q = phantom.anatomy_pose(time_s).inverse() * p;
    q - phantom.group_offset(Group::Laryngeal, time_s)
}
