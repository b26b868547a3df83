//! The patient of the twin: a subject's anatomy plus its motion, with geometric queries.
//!
//! Two descriptions of the same anatomy live here: the analytic one (unions of elliptic
//! capsules, used by the renderer, the contact model and the point classifier because it is
//! fast and exact) and a parry3d one built from it on first use (general queries: ray casts,
//! containment, distances, slab intersection). Tests check that they agree.
//!
//! Time: the anatomy moves rigidly (breathing, patient sway) and the laryngo-tracheal group is
//! lifted by swallowing. Every query takes `time_s` and works in the fixed phantom frame.

use std::sync::{Arc, OnceLock};

use nalgebra::{Isometry3, Matrix3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};
use parry3d::query::{PointQuery, Ray, RayCast};
use parry3d::shape::Cuboid;

use crate::anatomy::{self, label, Anatomy, Group, Side, Structure, StructureKind};
use crate::material::Material;
use crate::motion::{Motion, MotionConfig};
use crate::parry_shapes::{self, ParryShapes};
use crate::subject::Subject;

/// Axis-aligned box of a structure (m), for cheap rejection.
#[derive(Clone, Copy, Debug)]
pub struct Aabb {
    pub min: Point3<f64>,
    pub max: Point3<f64>,
}

impl Aabb {
    fn contains(&self, p: &Point3<f64>) -> bool {
        p.x >= self.min.x
            && p.y >= self.min.y
            && p.z >= self.min.z
            && p.x <= self.max.x
            && p.y <= self.max.y
            && p.z <= self.max.z
    }
}

/// The tissue at a point.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Tissue {
    pub label: u8,
    pub material: Material,
    /// The structure the point belongs to; `None` for the superficial layers, the deep
    /// connective tissue and outside the body.
    pub structure: Option<StructureKind>,
}

/// Transverse section profile of a thyroid lobe (axial planes, resting anatomy).
#[derive(Clone, Debug)]
pub struct LobeProfile {
    /// Heights of the samples (m).
    pub z_m: Vec<f64>,
    /// Section area (m^2) at each height (thyroid tissue as rendered: lobe minus the trachea,
    /// vessels and anything else painted over it).
    pub area_m2: Vec<f64>,
    /// Section centroid at each height.
    pub centroid: Vec<Point3<f64>>,
    /// Index of the largest section.
    pub max_index: usize,
    /// Lowest and highest heights with thyroid tissue.
    pub bottom_z_m: f64,
    pub top_z_m: f64,
}

impl LobeProfile {
    pub fn max_section_z_m(&self) -> f64 {
        self.z_m[self.max_index]
    }
    pub fn max_section_centroid(&self) -> Point3<f64> {
        self.centroid[self.max_index]
    }
    /// Height halfway between the poles.
    pub fn mid_z_m(&self) -> f64 {
        0.5 * (self.bottom_z_m + self.top_z_m)
    }
    /// Centroid of the section nearest to height `z`.
    pub fn centroid_at(&self, z: f64) -> Point3<f64> {
        let mut best = 0;
        for (i, zi) in self.z_m.iter().enumerate() {
            if (zi - z).abs() < (self.z_m[best] - z).abs() && self.area_m2[i] > 0.0 {
                best = i;
            }
        }
        self.centroid[best]
    }
}

/// Contact stiffness factor over the skin, tabulated on (z, theta).
#[derive(Clone, Debug)]
pub struct StiffnessMap {
    z0: f64,
    dz: f64,
    nz: usize,
    nth: usize,
    values: Vec<f32>,
}

impl StiffnessMap {
    /// Bilinear lookup at height `z` and angle `theta` (rad, from +y toward +x).
    #[inline]
    pub fn at(&self, z: f64, theta: f64) -> f64 {
        let fz = ((z - self.z0) / self.dz).clamp(0.0, (self.nz - 1) as f64 - 1e-9);
        let th = theta.rem_euclid(std::f64::consts::TAU);
        let fth = th / std::f64::consts::TAU * self.nth as f64;
        let iz = fz as usize;
        let ith = (fth as usize) % self.nth;
        let ith1 = (ith + 1) % self.nth;
        let (wz, wt) = ((fz - iz as f64) as f32, (fth - fth.floor()) as f32);
        let iz1 = (iz + 1).min(self.nz - 1);
        let g = |a: usize, b: usize| self.values[a * self.nth + b];
        let v = (1.0 - wz) * ((1.0 - wt) * g(iz, ith) + wt * g(iz, ith1))
            + wz * ((1.0 - wt) * g(iz1, ith) + wt * g(iz1, ith1));
        v as f64
    }
}

/// A subject's neck in the phantom frame, with its motion. Everything but the motion depends on
/// the subject alone and is shared (`Arc`) by [`Phantom::with_motion`]: building it (anatomy,
/// lobe sections, stiffness map) costs tens of milliseconds, which a campaign would otherwise pay
/// for every trial.
#[derive(Clone)]
pub struct Phantom {
    subject: Arc<Subject>,
    anatomy: Arc<Anatomy>,
    motion: Motion,
    aabbs: Arc<Vec<Aabb>>,
    /// Sampled on first use (thyroid goals ask for one side; carotid trials never do), then
    /// shared by every clone: sampling both costs more than the rest of `Phantom::new`.
    lobe_profiles: Arc<[OnceLock<LobeProfile>; 2]>,
    stiffness: Arc<StiffnessMap>,
    parry: Arc<ParryShapes>,
}

impl std::fmt::Debug for Phantom {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Phantom")
            .field("subject", &self.subject.name)
            .field("structures", &self.anatomy.structures.len())
            .finish()
    }
}

impl Phantom {
    /// Builds the anatomy of `subject` (a few tens of milliseconds) with the given motion.
    pub fn new(subject: &Subject, motion: MotionConfig) -> Phantom {
        let anatomy = anatomy::build(subject);
        let parry = ParryShapes::new(&anatomy);
        let aabbs = anatomy
            .structures
            .iter()
            .map(|s| {
                let mut min = Point3::new(f64::MAX, f64::MAX, f64::MAX);
                let mut max = Point3::new(f64::MIN, f64::MIN, f64::MIN);
                for c in &s.pieces {
                    let r = c.bounding_radius_m();
                    let ce = c.centre();
                    for k in 0..3 {
                        min[k] = min[k].min(ce[k] - r);
                        max[k] = max[k].max(ce[k] + r);
                    }
                }
                Aabb { min, max }
            })
            .collect();
        let mut p = Phantom {
            subject: Arc::new(subject.clone()),
            anatomy: Arc::new(anatomy),
            motion: Motion::new(motion),
            aabbs: Arc::new(aabbs),
            lobe_profiles: Arc::new([OnceLock::new(), OnceLock::new()]),
            stiffness: Arc::new(StiffnessMap {
                z0: 0.0,
                dz: 1.0,
                nz: 1,
                nth: 1,
                values: vec![1.0],
            }),
            parry: Arc::new(parry),
        };
        p.stiffness = Arc::new(p.compute_stiffness_map());
        p
    }

    /// The same neck with other motion (another trial's patient sway): shares the geometry, so
    /// it costs a `MotionConfig`, not a rebuild. Identical to `Phantom::new(subject, motion)`.
    pub fn with_motion(&self, motion: MotionConfig) -> Phantom {
        Phantom {
            motion: Motion::new(motion),
            ..self.clone()
        }
    }

    pub fn subject(&self) -> &Subject {
        &self.subject
    }
    pub fn anatomy(&self) -> &Anatomy {
        &self.anatomy
    }
    pub fn motion(&self) -> &Motion {
        &self.motion
    }
    pub fn stiffness_map(&self) -> &StiffnessMap {
        &self.stiffness
    }
    pub(crate) fn structure_aabb(&self, index: usize) -> &Aabb {
        &self.aabbs[index]
    }

    /// The parry3d skin mesh (closed; built on first use).
    pub fn parry_skin(&self) -> &parry3d::shape::TriMesh {
        self.parry.skin(&self.anatomy)
    }

    /// A structure as a parry3d compound of convex pieces (resting anatomy; built on first
    /// use).
    pub fn parry_structure(&self, kind: StructureKind) -> Option<&parry3d::shape::Compound> {
        self.parry.structure(&self.anatomy, kind)
    }

    /// Pose of the resting anatomy in the phantom frame at `time_s` (rigid motion).
    pub fn anatomy_pose(&self, time_s: f64) -> Isometry3<f64> {
        self.motion.rigid(time_s)
    }

    /// Translation of a motion group relative to the rest of the anatomy (anatomy frame).
    pub fn group_offset(&self, group: Group, time_s: f64) -> Vector3<f64> {
        match group {
            Group::Static => Vector3::zeros(),
            Group::Laryngeal => Vector3::new(0.0, 0.0, self.motion.swallow_lift_m(time_s)),
        }
    }

    /// A point of the resting anatomy, moved to where it is at `time_s` (phantom frame).
    pub fn moved_point(&self, rest: &Point3<f64>, group: Group, time_s: f64) -> Point3<f64> {
        self.anatomy_pose(time_s) * (rest + self.group_offset(group, time_s))
    }

    /// A direction of the resting anatomy at `time_s`.
    pub fn moved_vector(&self, rest: &Vector3<f64>, time_s: f64) -> Vector3<f64> {
        self.anatomy_pose(time_s).rotation * rest
    }

    // ----- skin -----

    /// Skin point and outward unit normal of the resting neck at height `z_m` and angle
    /// `angle_rad` around the neck axis (0 = anterior midline, positive toward the patient's
    /// left, so the patient's right side is at negative angles).
    pub fn skin_point_and_normal(&self, z_m: f64, angle_rad: f64) -> (Point3<f64>, Vector3<f64>) {
        self.anatomy.skin.point_and_normal(z_m, angle_rad)
    }

    /// As [`Phantom::skin_point_and_normal`], moved to `time_s`.
    pub fn skin_point_and_normal_at(
        &self,
        z_m: f64,
        angle_rad: f64,
        time_s: f64,
    ) -> (Point3<f64>, Vector3<f64>) {
        let (p, n) = self.skin_point_and_normal(z_m, angle_rad);
        let m = self.anatomy_pose(time_s);
        (m * p, m.rotation * n)
    }

    /// A probe pose with its face centre on the skin at (`z_m`, `angle_rad`), +z along the
    /// inward normal, pressed `indentation_m` into the tissue. `spin_rad` turns the probe about
    /// its z axis: 0 is a transverse view with +x pointing toward increasing angle (so the
    /// image's left is the patient's right, as sonographers display transverse views);
    /// `-pi/2` is a longitudinal view with +x toward the feet (head on the image's left).
    pub fn probe_pose_on_skin(
        &self,
        z_m: f64,
        angle_rad: f64,
        spin_rad: f64,
        indentation_m: f64,
        time_s: f64,
    ) -> Isometry3<f64> {
        let (p, n) = self.skin_point_and_normal_at(z_m, angle_rad, time_s);
        let z_axis = -n;
        let tan = Vector3::z().cross(&n);
        let x0 = if tan.norm() > 1e-9 {
            -tan.normalize()
        } else {
            Vector3::x()
        };
        let x0 = (x0 - z_axis * x0.dot(&z_axis)).normalize();
        let y0 = z_axis.cross(&x0);
        let (s, c) = spin_rad.sin_cos();
        let x = x0 * c + y0 * s;
        let y = z_axis.cross(&x);
        frame_pose(p + z_axis * indentation_m, x, y, z_axis)
    }

    /// Depth of a phantom-frame point below the skin at `time_s` (positive inside).
    pub fn skin_depth_m(&self, p: &Point3<f64>, time_s: f64) -> f64 {
        let q = self.anatomy_pose(time_s).inverse() * p;
        self.anatomy.skin.depth_and_normal(&q).0
    }

    /// Where a ray (phantom frame, `dir` need not be unit) first meets the skin from outside,
    /// via parry3d: `(distance along the unit direction, point, outward normal)`.
    pub fn cast_ray_to_skin(
        &self,
        origin: &Point3<f64>,
        dir: &Vector3<f64>,
        max_m: f64,
        time_s: f64,
    ) -> Option<(f64, Point3<f64>, Vector3<f64>)> {
        let m = self.anatomy_pose(time_s);
        let o = m.inverse() * origin;
        let d = (m.inverse().rotation * dir).normalize();
        let ray = Ray::new(parry_shapes::pt(&o), parry_shapes::v(&d));
        let hit = self
            .parry_skin()
            .cast_local_ray_and_get_normal(&ray, max_m as f32, false)?;
        let toi = hit.time_of_impact as f64;
        let n = parry_shapes::to_vector(hit.normal).normalize();
        Some((toi, m * (o + d * toi), m.rotation * n))
    }

    // ----- tissue classification (analytic, undeformed) -----

    /// The tissue at a phantom-frame point at `time_s`, without probe compression: the same
    /// paint order as the renderer (superficial layers over structures, later structures over
    /// earlier ones).
    pub fn classify(&self, p: &Point3<f64>, time_s: f64) -> Tissue {
        let q = self.anatomy_pose(time_s).inverse() * p;
        let lift = self.motion.swallow_lift_m(time_s);
        self.classify_anatomy(&q, lift)
    }

    /// As `classify`, for a point already in the anatomy frame with the given swallow lift.
    pub fn classify_anatomy(&self, q: &Point3<f64>, lift_m: f64) -> Tissue {
        let skin = &self.anatomy.skin;
        let (depth, _) = skin.depth_and_normal(q);
        let mk = |label: u8, structure| Tissue {
            label,
            material: self.anatomy.labels[label as usize].material,
            structure,
        };
        if depth < 0.0 {
            return mk(label::GAP_AIR, None);
        }
        let rho = (q.x * q.x + q.y * q.y).sqrt().max(1e-9);
        let (s, c) = (q.x / rho, q.y / rho);
        let st = skin.skin_thickness_m();
        let fat = st + skin.fat_thickness_m(q.z, c);
        let plat = fat + skin.platysma_thickness_m(c, s);
        if depth < st {
            return mk(label::SKIN, None);
        }
        if depth < fat {
            return mk(label::FAT, None);
        }
        if depth < plat {
            return mk(label::PLATYSMA, None);
        }
        self.deep_label(q, lift_m)
    }

    fn deep_label(&self, q: &Point3<f64>, lift_m: f64) -> Tissue {
        let lifted = Vector3::new(0.0, 0.0, lift_m);
        let mut out = Tissue {
            label: label::DEEP,
            material: Material::Connective,
            structure: None,
        };
        for (i, st) in self.anatomy.structures.iter().enumerate().rev() {
            let qq = match st.group {
                Group::Static => *q,
                Group::Laryngeal => q - lifted,
            };
            if !self.aabbs[i].contains(&qq) {
                continue;
            }
            if let Some(piece) = st.pieces.iter().find(|c| c.contains(&qq)) {
                let l = st.label_at(&qq, piece);
                out = Tissue {
                    label: l,
                    material: self.anatomy.labels[l as usize].material,
                    structure: Some(st.kind),
                };
                break;
            }
        }
        out
    }

    /// Whether structure `i` claims anatomy-frame point `q` (no lift) the way [`Self::deep_label`]
    /// tests it: inside its box and one of its pieces.
    fn hits_structure(&self, i: usize, q: &Point3<f64>) -> bool {
        self.aabbs[i].contains(q)
            && self.anatomy.structures[i]
                .pieces
                .iter()
                .any(|c| c.contains(q))
    }

    /// Whether a phantom-frame point is inside a structure's own shape (analytic; ignores
    /// what is painted over it).
    pub fn inside_structure(&self, kind: StructureKind, p: &Point3<f64>, time_s: f64) -> bool {
        let Some(st) = self.anatomy.structure(kind) else {
            return false;
        };
        let q = self.to_group_frame(st, p, time_s);
        st.pieces.iter().any(|c| c.contains(&q))
    }

    fn to_group_frame(&self, st: &Structure, p: &Point3<f64>, time_s: f64) -> Point3<f64> {
        let q = self.anatomy_pose(time_s).inverse() * p;
        q - self.group_offset(st.group, time_s)
    }

    // ----- parry3d queries -----

    /// Whether a structure contains a phantom-frame point at `time_s` (parry3d).
    pub fn structure_contains(&self, kind: StructureKind, p: &Point3<f64>, time_s: f64) -> bool {
        let (Some(st), Some(shape)) = (self.anatomy.structure(kind), self.parry_structure(kind))
        else {
            return false;
        };
        let q = self.to_group_frame(st, p, time_s);
        shape.contains_local_point(parry_shapes::pt(&q))
    }

    /// Distance from a phantom-frame point to a structure's surface (0 inside), parry3d.
    pub fn distance_to_structure(
        &self,
        kind: StructureKind,
        p: &Point3<f64>,
        time_s: f64,
    ) -> Option<f64> {
        let st = self.anatomy.structure(kind)?;
        let shape = self.parry_structure(kind)?;
        let q = self.to_group_frame(st, p, time_s);
        Some(shape.distance_to_local_point(parry_shapes::pt(&q), true) as f64)
    }

    /// First hit of a ray with a structure (parry3d): distance along the unit direction.
    pub fn cast_ray_to_structure(
        &self,
        kind: StructureKind,
        origin: &Point3<f64>,
        dir: &Vector3<f64>,
        max_m: f64,
        time_s: f64,
    ) -> Option<f64> {
        let st = self.anatomy.structure(kind)?;
        let shape = self.parry_structure(kind)?;
        let m = self.anatomy_pose(time_s).inverse();
        let o = m * origin - self.group_offset(st.group, time_s);
        let d = (m.rotation * dir).normalize();
        let ray = Ray::new(parry_shapes::pt(&o), parry_shapes::v(&d));
        shape
            .cast_local_ray(&ray, max_m as f32, true)
            .map(|t| t as f64)
    }

    /// Whether the slab imaged by a probe (its x-z plane, `width_m` along x centred on the
    /// TCP, `depth_m` along +z from the face, `elevation_m` thick along y) intersects a
    /// structure at `time_s` (parry3d shape-shape distance).
    pub fn slab_intersects(
        &self,
        kind: StructureKind,
        probe_pose: &Isometry3<f64>,
        width_m: f64,
        depth_m: f64,
        elevation_m: f64,
        time_s: f64,
    ) -> bool {
        let (Some(st), Some(shape)) = (self.anatomy.structure(kind), self.parry_structure(kind))
        else {
            return false;
        };
        let to_group = Translation3::from(-self.group_offset(st.group, time_s))
            * self.anatomy_pose(time_s).inverse();
        let slab_centre = probe_pose * Translation3::new(0.0, 0.0, 0.5 * depth_m);
        let slab = to_group * slab_centre;
        let cuboid = Cuboid::new(parry3d::math::Vector::new(
            (0.5 * width_m) as f32,
            (0.5 * elevation_m) as f32,
            (0.5 * depth_m) as f32,
        ));
        // `distance` rather than `intersection_test`: in parry3d 0.31 the latter reports
        // cuboid-polyhedron pairs a few millimetres apart as intersecting.
        parry3d::query::distance(
            &parry_shapes::pose(&slab),
            &cuboid,
            &parry3d::math::Pose::IDENTITY,
            shape,
        )
        .map(|r| r.distance <= 0.0)
        .unwrap_or(false)
    }

    // ----- derived anatomy -----

    pub fn lobe_profile(&self, side: Side) -> &LobeProfile {
        self.lobe_profiles[anatomy::side_index(side)]
            .get_or_init(|| self.compute_lobe_profile(side))
    }

    fn compute_lobe_profile(&self, side: Side) -> LobeProfile {
        self.sample_lobe_profile(side, true)
    }

    /// Lobe sections sampled on a grid over the lobe's box; `skip_outside` tests the lobe's
    /// own shape before the full label walk (the same sections, several times faster; off
    /// only to check exactly that).
    fn sample_lobe_profile(&self, side: Side, skip_outside: bool) -> LobeProfile {
        let lobe = self.anatomy.lobe(side);
        let kind = StructureKind::ThyroidLobe(side);
        let idx = self
            .anatomy
            .structures
            .iter()
            .position(|s| s.kind == kind)
            .unwrap_or(0);
        // With one structure of this kind, only it can make `deep_label` name the kind.
        let unique = self
            .anatomy
            .structures
            .iter()
            .filter(|s| s.kind == kind)
            .count()
            == 1;
        let skip_outside = skip_outside && unique;
        let bb = self.aabbs[idx];
        let step = 0.0008;
        let mut z_m = Vec::new();
        let mut area_m2 = Vec::new();
        let mut centroid = Vec::new();
        let mut z = bb.min.z;
        while z <= bb.max.z {
            let mut n = 0usize;
            let mut sum = Vector3::zeros();
            let mut x = bb.min.x;
            while x <= bb.max.x {
                let mut y = bb.min.y;
                while y <= bb.max.y {
                    let q = Point3::new(x, y, z);
                    // `deep_label` names the lobe only where the lobe itself holds the point
                    // (and nothing painted over it does): the lobe's own test first skips
                    // the walk over every structure for most of the box, same result.
                    if (!skip_outside || self.hits_structure(idx, &q))
                        && self.deep_label(&q, 0.0).structure == Some(kind)
                    {
                        n += 1;
                        sum += q.coords;
                    }
                    y += step;
                }
                x += step;
            }
            z_m.push(z);
            area_m2.push(n as f64 * step * step);
            centroid.push(if n > 0 {
                Point3::from(sum / n as f64)
            } else {
                lobe.lower_pole
            });
            z += 0.001;
        }
        let max_index =
            area_m2
                .iter()
                .enumerate()
                .fold(0, |best, (i, a)| if *a > area_m2[best] { i } else { best });
        // Poles from the exact extent of the lobe's pieces (the sampled sections may miss the
        // tip, or lose it under a structure painted over it).
        let st = &self.anatomy.structures[idx];
        let extent = |sign: f64| {
            st.pieces
                .iter()
                .map(|c| {
                    let reach = ((c.a_m * c.n1.z).powi(2)
                        + (c.b_m * c.n2.z).powi(2)
                        + (c.c_m * c.t.z).powi(2))
                    .sqrt();
                    let ends = [c.p0.z, c.p1().z];
                    let e = if sign > 0.0 {
                        ends[0].max(ends[1])
                    } else {
                        ends[0].min(ends[1])
                    };
                    e + sign * reach
                })
                .fold(if sign > 0.0 { f64::MIN } else { f64::MAX }, |acc, v| {
                    if sign > 0.0 {
                        acc.max(v)
                    } else {
                        acc.min(v)
                    }
                })
        };
        LobeProfile {
            bottom_z_m: extent(-1.0),
            top_z_m: extent(1.0),
            z_m,
            area_m2,
            centroid,
            max_index,
        }
    }

    /// Stiffness factor: thin soft tissue over cartilage, bone or air (larynx, trachea,
    /// spine) is stiffer; thick fat is softer.
    fn compute_stiffness_map(&self) -> StiffnessMap {
        let skin = &self.anatomy.skin;
        let dz = 0.003;
        let z0 = skin.z_min_m;
        let nz = (((skin.z_max_m - z0) / dz).ceil() as usize + 1).max(2);
        let nth = 90;
        let rigid: Vec<&Structure> = self
            .anatomy
            .structures
            .iter()
            .filter(|s| {
                matches!(
                    s.material,
                    Material::Cartilage | Material::Bone | Material::Air
                )
            })
            .collect();
        let mut values = Vec::with_capacity(nz * nth);
        for iz in 0..nz {
            let z = z0 + iz as f64 * dz;
            for it in 0..nth {
                let th = it as f64 / nth as f64 * std::f64::consts::TAU;
                let (p, n) = skin.point_and_normal(z, th);
                let d = -n;
                let mut h = 0.04f64;
                for st in &rigid {
                    for c in &st.pieces {
                        // Reject pieces far from the line.
                        let rel = c.centre() - p;
                        let along = rel.dot(&d);
                        if along < -c.bounding_radius_m() || along - c.bounding_radius_m() > h {
                            continue;
                        }
                        if (rel - d * along).norm() > c.bounding_radius_m() {
                            continue;
                        }
                        let m = c.normalising_matrix();
                        let o = m * (p - c.p0);
                        let dn = m * d;
                        if let Some(hit) = crate::geometry::line_unit_capsule(
                            [o.x as f32, o.y as f32, o.z as f32],
                            [dn.x as f32, dn.y as f32, dn.z as f32],
                            c.normalised_len() as f32,
                        ) {
                            if hit.t1 > 0.0 {
                                h = h.min((hit.t0 as f64).max(0.0));
                            }
                        }
                    }
                }
                let (s, cth) = th.sin_cos();
                let fat = skin.fat_thickness_m(z, cth);
                let _ = s;
                // Up to 4.5x over cartilage or the tracheal air a few millimetres down (the
                // larynx: ~10 N/mm), fading to 1x when the nearest rigid structure is 35 mm deep;
                // thick fat softens by up to ~1/2.
                let f_rigid = 1.0 + 3.5 * (1.0 - smooth(0.004, 0.035, h));
                let f_fat = 1.0 / (1.0 + ((fat - 0.005).max(0.0)) / 0.015);
                values.push((self.subject.neck.stiffness_scale * f_rigid * f_fat) as f32);
            }
        }
        StiffnessMap {
            z0,
            dz,
            nz,
            nth,
            values,
        }
    }
}

fn smooth(e0: f64, e1: f64, x: f64) -> f64 {
    let t = ((x - e0) / (e1 - e0)).clamp(0.0, 1.0);
    t * t * (3.0 - 2.0 * t)
}

/// The pose whose rotation has columns `x`, `y`, `z` (re-orthonormalised) and origin `o`.
pub fn frame_pose(
    o: Point3<f64>,
    x: Vector3<f64>,
    y: Vector3<f64>,
    z: Vector3<f64>,
) -> Isometry3<f64> {
    let m = Matrix3::from_columns(&[x, y, z]);
    let r = Rotation3::from_matrix_eps(&m, 1e-12, 50, Rotation3::identity());
    Isometry3::from_parts(
        Translation3::from(o.coords),
        UnitQuaternion::from_rotation_matrix(&r),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The fast lobe sections are the brute-force ones, bit for bit, on every shipped subject.
    #[test]
    fn lobe_sections_skip_only_points_outside_the_lobe() {
        for name in crate::subjects::list() {
            let subject = crate::subjects::load(&name).unwrap();
            let p = Phantom::new(&subject, MotionConfig::default());
            for side in [Side::Right, Side::Left] {
                let fast = p.sample_lobe_profile(side, true);
                let slow = p.sample_lobe_profile(side, false);
                assert_eq!(fast.area_m2, slow.area_m2, "{name} {side:?}");
                assert_eq!(fast.z_m, slow.z_m, "{name} {side:?}");
                assert_eq!(fast.centroid, slow.centroid, "{name} {side:?}");
                assert_eq!(fast.max_index, slow.max_index, "{name} {side:?}");
                assert!(
                    fast.area_m2.iter().any(|a| *a > 0.0),
                    "{name} {side:?}: empty lobe"
                );
            }
        }
    }
}
