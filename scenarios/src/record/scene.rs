//! The 3D scene's geometry: the arm's links, the anatomy's meshes and the pose conversions.

use nalgebra::{Isometry3, UnitQuaternion, Vector3};
use phantoms::{Side, StructureKind};
use rerun::AsComponents;
use robot_models::{LinkId, Shape};

/// One link drawn in the scene.
pub(super) struct LinkEntity {
    pub(super) path: String,
    pub(super) id: LinkId,
}

/// A link's visual primitives as one static row of its own entity (the link frame): every
/// shape an instance with its URDF origin, so a link costs one chunk however many shapes it has.
/// Meshes are not drawn (the shipped model has none).
pub(super) fn link_visuals(
    visuals: &[robot_models::LinkShape],
) -> Option<Vec<rerun::SerializedComponentBatch>> {
    #[derive(Default)]
    struct Set {
        sizes: Vec<[f32; 3]>,
        lengths: Vec<f32>,
        radii: Vec<f32>,
        centers: Vec<[f32; 3]>,
        rotations: Vec<rerun::Quaternion>,
        colors: Vec<rerun::Color>,
    }
    let (mut boxes, mut cylinders, mut capsules, mut spheres) = (
        Set::default(),
        Set::default(),
        Set::default(),
        Set::default(),
    );
    for v in visuals {
        let color = v
            .rgba
            .map(|c| {
                rerun::Color::from_unmultiplied_rgba(
                    unit_u8(c[0]),
                    unit_u8(c[1]),
                    unit_u8(c[2]),
                    unit_u8(c[3]),
                )
            })
            .unwrap_or(rerun::Color::from_rgb(190, 190, 196));
        let add = |set: &mut Set, origin: &Isometry3<f64>| {
            set.centers.push(translation(origin));
            set.rotations.push(quaternion(&origin.rotation));
            set.colors.push(color);
        };
        match &v.shape {
            Shape::Box { half_extents_m } => {
                boxes.sizes.push(f32x3(half_extents_m));
                add(&mut boxes, &v.origin);
            }
            Shape::Cylinder {
                radius_m,
                half_length_m,
            } => {
                cylinders.lengths.push((2.0 * half_length_m) as f32);
                cylinders.radii.push(*radius_m as f32);
                add(&mut cylinders, &v.origin);
            }
            Shape::Capsule {
                radius_m,
                half_length_m,
            } => {
                // Rerun's capsule starts at its origin; URDF's is centred.
                capsules.lengths.push((2.0 * half_length_m) as f32);
                capsules.radii.push(*radius_m as f32);
                let start = v.origin * Isometry3::translation(0.0, 0.0, -half_length_m);
                add(&mut capsules, &start);
            }
            Shape::Sphere { radius_m } => {
                spheres.sizes.push([*radius_m as f32; 3]);
                add(&mut spheres, &v.origin);
            }
            Shape::Mesh { .. } => {}
        }
    }
    let mut out = Vec::new();
    if !boxes.centers.is_empty() {
        out.extend(
            rerun::Boxes3D::from_half_sizes(boxes.sizes)
                .with_centers(boxes.centers)
                .with_quaternions(boxes.rotations)
                .with_colors(boxes.colors)
                .with_fill_mode(rerun::FillMode::Solid)
                .as_serialized_batches(),
        );
    }
    if !cylinders.centers.is_empty() {
        out.extend(
            rerun::Cylinders3D::from_lengths_and_radii(cylinders.lengths, cylinders.radii)
                .with_centers(cylinders.centers)
                .with_quaternions(cylinders.rotations)
                .with_colors(cylinders.colors)
                .with_fill_mode(rerun::FillMode::Solid)
                .as_serialized_batches(),
        );
    }
    if !capsules.centers.is_empty() {
        out.extend(
            rerun::Capsules3D::from_lengths_and_radii(capsules.lengths, capsules.radii)
                .with_translations(capsules.centers)
                .with_quaternions(capsules.rotations)
                .with_colors(capsules.colors)
                .with_fill_mode(rerun::FillMode::Solid)
                .as_serialized_batches(),
        );
    }
    if !spheres.centers.is_empty() {
        out.extend(
            rerun::Ellipsoids3D::from_half_sizes(spheres.sizes)
                .with_centers(spheres.centers)
                .with_quaternions(spheres.rotations)
                .with_colors(spheres.colors)
                .with_fill_mode(rerun::FillMode::Solid)
                .as_serialized_batches(),
        );
    }
    (!out.is_empty()).then_some(out)
}

/// Name and colour of the structures drawn (the vessels, thyroid and trachea, plus the
/// spine behind them, faintly).
pub(super) fn structure_style(kind: StructureKind) -> Option<(String, rerun::Rgba32)> {
    let side = |s: Side| match s {
        Side::Left => "left",
        Side::Right => "right",
    };
    let rgba = rerun::Rgba32::from_unmultiplied_rgba;
    Some(match kind {
        StructureKind::CarotidLumen(s) => (format!("carotid_{}", side(s)), rgba(220, 30, 40, 255)),
        StructureKind::JugularLumen(s) => (format!("jugular_{}", side(s)), rgba(40, 70, 220, 255)),
        StructureKind::ThyroidLobe(s) => {
            (format!("thyroid_lobe_{}", side(s)), rgba(200, 120, 60, 255))
        }
        StructureKind::Isthmus => ("thyroid_isthmus".into(), rgba(200, 120, 60, 255)),
        StructureKind::TracheaWall => ("trachea".into(), rgba(230, 230, 205, 110)),
        StructureKind::Vertebra => ("vertebra".into(), rgba(225, 225, 215, 70)),
        _ => return None,
    })
}

/// Structures of more pieces than this are drawn as chains (see [`capsule_mesh`]).
pub(super) const CHAIN_PIECES: usize = 8;

/// Rings around each cross-section of an elliptic capsule (as `surface_points` orders them:
/// cap, cylinder, cap, then the two poles), stitched into triangles: an exact tessellation,
/// a few dozen vertices per piece, with no hull to compute. With `cap_rings` 0 the caps are
/// cones to the poles (for pieces of a chain, whose neighbours hide them).
pub(super) fn capsule_mesh(
    piece: &phantoms::geometry::EllipticCapsule,
    cap_rings: usize,
    verts: &mut Vec<[f32; 3]>,
    tris: &mut Vec<[u32; 3]>,
) {
    const RING: usize = 12;
    let rings = 2 * cap_rings + 2;
    let pts = piece.surface_points(RING, cap_rings);
    if pts.len() != rings * RING + 2 {
        return;
    }
    let base = verts.len() as u32;
    verts.extend(pts.iter().map(|p| [p.x as f32, p.y as f32, p.z as f32]));
    let id = |r: usize, k: usize| base + (r * RING + k % RING) as u32;
    let (south, north) = (
        base + (rings * RING) as u32,
        base + (rings * RING + 1) as u32,
    );
    for r in 0..rings - 1 {
        for k in 0..RING {
            tris.push([id(r, k), id(r, k + 1), id(r + 1, k)]);
            tris.push([id(r, k + 1), id(r + 1, k + 1), id(r + 1, k)]);
        }
    }
    for k in 0..RING {
        tris.push([south, id(0, k + 1), id(0, k)]);
        tris.push([north, id(rings - 1, k), id(rings - 1, k + 1)]);
    }
}

/// The skin as a tube (a ring every 8 mm, 48 points around, with the surface's own normals),
/// open at both ends: a twentieth of the contact model's mesh, plenty to see through.
pub(super) fn skin_mesh(skin: &phantoms::skin::SkinSurface) -> rerun::Mesh3D {
    const AROUND: usize = 48;
    let nz = (((skin.z_max_m - skin.z_min_m) / 0.008).ceil() as usize).max(2);
    let mut verts = Vec::with_capacity(AROUND * (nz + 1));
    let mut normals = Vec::with_capacity(AROUND * (nz + 1));
    for iz in 0..=nz {
        let z = skin.z_min_m + (skin.z_max_m - skin.z_min_m) * iz as f64 / nz as f64;
        for k in 0..AROUND {
            let th = k as f64 / AROUND as f64 * std::f64::consts::TAU;
            let (p, n) = skin.point_and_normal(z, th);
            verts.push([p.x as f32, p.y as f32, p.z as f32]);
            normals.push([n.x as f32, n.y as f32, n.z as f32]);
        }
    }
    let id = |iz: usize, k: usize| (iz * AROUND + k % AROUND) as u32;
    let mut tris = Vec::with_capacity(2 * AROUND * nz);
    for iz in 0..nz {
        for k in 0..AROUND {
            // Counter-clockwise seen from outside.
            tris.push([id(iz, k), id(iz + 1, k), id(iz, k + 1)]);
            tris.push([id(iz, k + 1), id(iz + 1, k), id(iz + 1, k + 1)]);
        }
    }
    rerun::Mesh3D::new(verts)
        .with_triangle_indices(tris)
        .with_vertex_normals(normals)
}

/// A mesh with smooth per-vertex normals (area-weighted).
pub(super) fn mesh_of(verts: Vec<[f32; 3]>, tris: Vec<[u32; 3]>) -> rerun::Mesh3D {
    let mut normals = vec![[0.0f32; 3]; verts.len()];
    for t in &tris {
        let [a, b, c] = t.map(|i| Vector3::from(verts[i as usize]));
        let n = (b - a).cross(&(c - a));
        for &i in t {
            let e = &mut normals[i as usize];
            e[0] += n.x;
            e[1] += n.y;
            e[2] += n.z;
        }
    }
    for n in &mut normals {
        let len = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt();
        if len > 0.0 {
            n.iter_mut().for_each(|c| *c /= len);
        }
    }
    rerun::Mesh3D::new(verts)
        .with_triangle_indices(tris)
        .with_vertex_normals(normals)
}

pub(super) fn transform(pose: &Isometry3<f64>) -> rerun::Transform3D {
    rerun::Transform3D::from_translation_rotation(translation(pose), quaternion(&pose.rotation))
}

pub(super) fn translation(pose: &Isometry3<f64>) -> [f32; 3] {
    f32x3(&pose.translation.vector)
}

pub(super) fn quaternion(q: &UnitQuaternion<f64>) -> rerun::Quaternion {
    let q = q.quaternion();
    rerun::Quaternion::from_xyzw([q.i as f32, q.j as f32, q.k as f32, q.w as f32])
}

pub(super) fn f32x3(v: &Vector3<f64>) -> [f32; 3] {
    [v.x as f32, v.y as f32, v.z as f32]
}

fn unit_u8(c: f64) -> u8 {
    (c.clamp(0.0, 1.0) * 255.0).round() as u8
}
