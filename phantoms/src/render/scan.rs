//! Stage 1: scanline geometry. Skin entry per column, probe compression, interval casting of
//! every structure into a label buffer (column-major: `labels[col * height + row]`).

use nalgebra::{Isometry3, Matrix3, Point3, Vector3};

use super::psf::Tables;
use super::scratch::Scratch;
use super::ProbeConfig;
use crate::anatomy::{label, Deform, Group};
use crate::geometry::line_unit_capsule;
use crate::phantom::Phantom;

/// Decay length of the compression displacement with depth: tissue at depth `s` below the
/// skin is pushed by `delta * lambda / (lambda + s)` (a strip load on a soft half-space decays
/// roughly like this). 12 mm makes a 3 mm indentation thin the superficial layers by ~25 %
/// while moving a carotid at 20 mm depth by ~1.1 mm.
pub const COMPRESSION_DECAY_M: f64 = 0.012;
/// Indentation is clamped below this fraction of the decay length so that the depth map stays
/// monotonic.
const MAX_STRAIN: f64 = 0.8;
/// The flattened jugular vein never closes completely in the image (a sliver stays).
const VEIN_MIN_FRACTION: f64 = 0.06;

/// Image depth of reference depth `s` below the skin for a column indented by `delta`.
#[inline]
pub fn image_depth(s: f64, delta: f64) -> f64 {
    let lam = COMPRESSION_DECAY_M;
    if delta > 0.0 {
        s - delta + delta * lam / (lam + s.max(0.0))
    } else {
        s - delta
    }
}

/// Inverse of [`image_depth`] (closed form).
#[inline]
pub fn reference_depth(z: f32, delta: f32) -> f32 {
    let lam = COMPRESSION_DECAY_M as f32;
    if delta > 0.0 {
        let a = z + delta;
        0.5 * ((a - lam) + ((a + lam) * (a + lam) - 4.0 * lam * delta).max(0.0).sqrt())
    } else {
        z + delta
    }
}

#[inline]
fn to3(v: &Vector3<f64>) -> [f32; 3] {
    [v.x as f32, v.y as f32, v.z as f32]
}

#[inline]
fn dot3(a: [f32; 3], b: [f32; 3]) -> f32 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

/// Paints rows whose centres lie in image depth `[z0, z1)` of column `j`.
#[inline]
#[allow(clippy::too_many_arguments)]
fn paint(s: &mut Scratch, dz: f64, j: usize, z0: f64, z1: f64, lab: u8, cos0: f32, cos1: f32) {
    let h = s.h as f64;
    let r0 = ((z0 / dz) - 0.5).ceil().clamp(0.0, h) as usize;
    let r1 = ((z1 / dz) - 0.5).ceil().clamp(0.0, h) as usize;
    if r1 <= r0 {
        return;
    }
    let base = j * s.h;
    s.labels[base + r0..base + r1].fill(lab);
    s.edge[base + r0..base + r1].fill(0.0);
    s.edge[base + r0] = cos0;
    s.edge[base + r1 - 1] = cos1;
}

#[allow(clippy::too_many_arguments)]
pub fn geometry(
    cfg: &ProbeConfig,
    tables: &Tables,
    s: &mut Scratch,
    phantom: &Phantom,
    probe_pose: &Isometry3<f64>,
    indentation_m: f64,
    time_s: f64,
) {
    let (w, h) = (s.w, s.h);
    let dz = cfg.depth_m / h as f64;
    let finite = probe_pose.translation.vector.iter().all(|v| v.is_finite())
        && probe_pose.rotation.coords.iter().all(|v| v.is_finite())
        && indentation_m.is_finite()
        && time_s.is_finite();
    if !finite {
        // Nothing sensible to image: an uncoupled (black) frame.
        s.coupled.fill(false);
        s.labels.fill(label::GAP_AIR);
        s.edge.fill(0.0);
        return;
    }
    let anat = phantom.anatomy();
    let skin = &anat.skin;
    let motion = phantom.motion();
    let pose = phantom.anatomy_pose(time_s).inverse() * probe_pose;
    let o = Point3::from(pose.translation.vector);
    let ex = pose.rotation * Vector3::x();
    let ey = pose.rotation * Vector3::y();
    let ez = pose.rotation * Vector3::z();
    s.ez = to3(&ez);
    let lift = motion.swallow_lift_m(time_s);
    s.lift = lift as f32;
    let aperture = cfg.aperture_m();
    let u_of = |j: usize| ((j as f64 + 0.5) / w as f64 - 0.5) * aperture;

    // --- skin entry per column and the indentation field ---
    let centre_t = skin.entry_along(&o, &ez, 0.0);
    let pen0 = centre_t.map(|t| -t).unwrap_or(f64::NEG_INFINITY);
    let extra = (indentation_m - pen0.max(0.0)).max(0.0);
    let max_delta = MAX_STRAIN * COMPRESSION_DECAY_M;
    // Solve from the centre outward both ways so each Newton solve starts close.
    let mid = w / 2;
    let solve = |j: usize, guess: f64, s: &mut Scratch| -> f64 {
        let oc = o + ex * u_of(j);
        match skin.entry_along(&oc, &ez, guess) {
            Some(t) => {
                let delta = (-t + extra).min(max_delta);
                s.t_skin[j] = t;
                s.delta[j] = delta;
                s.coupled[j] = delta >= -cfg.gel_gap_m;
                let p = oc + ez * t;
                s.xcol[j] = [p.x as f32, p.y as f32, p.z as f32];
                let (_, n) = skin.depth_and_normal(&p);
                s.skin_cos[j] = n.dot(&ez).abs() as f32;
                t
            }
            None => {
                s.coupled[j] = false;
                s.t_skin[j] = 0.0;
                s.delta[j] = -1.0;
                guess
            }
        }
    };
    let start = centre_t.unwrap_or(0.0);
    let mut g = start;
    for j in mid..w {
        g = solve(j, g, s);
    }
    let mut g = s.t_skin[mid.min(w - 1)];
    if !g.is_finite() {
        g = start;
    }
    for j in (0..mid).rev() {
        g = solve(j, g, s);
    }

    // --- background: deep connective tissue everywhere ---
    s.labels.fill(label::DEEP);
    s.edge.fill(0.0);

    // --- structures in paint order ---
    let t_max = cfg.depth_m + max_delta + 0.002;
    let artery_k = motion.artery_scale(time_s);
    let vein_k = motion.jugular_scale(time_s);
    let collapse_m = phantom.subject().jugular.collapse_mm * 1e-3;
    let half_ap = 0.5 * aperture;
    for (si, st) in anat.structures.iter().enumerate() {
        let shift = match st.group {
            Group::Static => Vector3::zeros(),
            Group::Laryngeal => Vector3::new(0.0, 0.0, lift),
        };
        // Structure-level cull: AABB against the slab's bounding box.
        let bb = phantom.structure_aabb(si);
        let mut smin = Point3::new(f64::MAX, f64::MAX, f64::MAX);
        let mut smax = Point3::new(f64::MIN, f64::MIN, f64::MIN);
        for (u, t) in [
            (-half_ap, -0.01),
            (half_ap, -0.01),
            (-half_ap, t_max),
            (half_ap, t_max),
        ] {
            let p = o + ex * u + ez * t - shift;
            for k in 0..3 {
                smin[k] = smin[k].min(p[k]);
                smax[k] = smax[k].max(p[k]);
            }
        }
        if (0..3).any(|k| bb.max[k] < smin[k] - 1e-3 || bb.min[k] > smax[k] + 1e-3) {
            continue;
        }
        let rigid = st.deform != Deform::Soft;
        let o_s = o - shift;
        for piece in &st.pieces {
            let c = piece.centre();
            let r = piece.bounding_radius_m();
            let rel = c - o_s;
            if rel.dot(&ey).abs() > r {
                continue;
            }
            let uc = rel.dot(&ex);
            let tc = rel.dot(&ez);
            if uc + r < -half_ap || uc - r > half_ap || tc + r < -0.01 || tc - r > t_max {
                continue;
            }
            let mut m: Matrix3<f64> = piece.normalising_matrix();
            let mut origin_ref = o_s;
            let mut reach = r;
            match st.deform {
                Deform::Artery if artery_k != 1.0 => {
                    reach = r * artery_k;
                    for col in 0..3 {
                        m[(0, col)] /= artery_k;
                        m[(1, col)] /= artery_k;
                    }
                }
                Deform::Vein => {
                    reach = 1.4 * r * vein_k.max(1.0);
                    if vein_k != 1.0 {
                        for col in 0..3 {
                            m[(0, col)] /= vein_k;
                            m[(1, col)] /= vein_k;
                        }
                    }
                    // Local tissue displacement at the vein segment: indentation of the
                    // nearest column, decayed with depth, fading outside the face footprint.
                    let jn = (((uc / aperture) + 0.5) * w as f64)
                        .floor()
                        .clamp(0.0, (w - 1) as f64) as usize;
                    let delta = s.delta[jn].max(0.0);
                    if delta > 0.0 {
                        let depth = (tc - s.t_skin[jn]).max(0.0);
                        let fade_u = (-(uc.abs() - half_ap).max(0.0) / COMPRESSION_DECAY_M).exp();
                        let fade_y =
                            (-(rel.dot(&ey).abs() - 0.005).max(0.0) / COMPRESSION_DECAY_M).exp();
                        let local = delta * COMPRESSION_DECAY_M / (COMPRESSION_DECAY_M + depth)
                            * fade_u
                            * fade_y;
                        let k = (1.0 - local / collapse_m).max(VEIN_MIN_FRACTION);
                        if k < 1.0 {
                            let widen = 1.0 + 0.35 * (1.0 - k);
                            // Maps the flattened vein back to its resting shape about its centre.
                            let sm = Matrix3::identity()
                                + ez * ez.transpose() * (1.0 / k - 1.0)
                                + ex * ex.transpose() * (1.0 / widen - 1.0);
                            let m0 = m;
                            m *= sm;
                            // xi = m0*sm*(x - c) + m0*(c - p0): fold the centre into the origin.
                            let offset = m0 * (c - piece.p0) - m * (c - piece.p0);
                            // Express as an origin shift: m*(x - p0) + offset = m*(x - (p0 - m^-1 offset)).
                            if let Some(mi) = m.try_inverse() {
                                origin_ref = o_s + mi * offset;
                            }
                        }
                    }
                }
                _ => {}
            }
            let on = m * (origin_ref - piece.p0);
            let ou = m * ex;
            let dn = m * ez;
            let mt = m.transpose();
            let (on, ou, dnf) = (to3(&on), to3(&ou), to3(&dn));
            let len = piece.normalised_len() as f32;
            let j0 = (((uc - reach) / aperture + 0.5) * w as f64)
                .floor()
                .max(0.0) as usize;
            let j1 = ((((uc + reach) / aperture + 0.5) * w as f64).ceil().max(0.0) as usize).min(w);
            let variant = !matches!(st.variant, crate::anatomy::Variant::Plain);
            for j in j0..j1 {
                if !s.coupled[j] {
                    continue;
                }
                let u = u_of(j) as f32;
                let oj = [on[0] + u * ou[0], on[1] + u * ou[1], on[2] + u * ou[2]];
                let Some(hit) = line_unit_capsule(oj, dnf, len) else {
                    continue;
                };
                let (t0, t1) = (hit.t0 as f64, hit.t1 as f64);
                if t1 < s.t_skin[j] || t0 > t_max {
                    continue;
                }
                let delta = s.delta[j];
                let s0 = t0 - s.t_skin[j];
                let s1 = t1 - s.t_skin[j];
                let (z0, z1) = if rigid {
                    let sm = 0.5 * (s0 + s1);
                    let shift_z = image_depth(sm, delta) - sm;
                    (s0 + shift_z, s1 + shift_z)
                } else {
                    (image_depth(s0, delta), image_depth(s1, delta))
                };
                let cosf = |n: [f32; 3]| {
                    let nd = dot3(n, dnf).abs();
                    let np = mt * Vector3::new(n[0] as f64, n[1] as f64, n[2] as f64);
                    (nd as f64 / np.norm().max(1e-12)) as f32
                };
                let lab = if variant {
                    let tm = 0.5 * (t0 + t1);
                    let p = o_s + ex * u_of(j) + ez * tm;
                    st.label_at(&p, piece)
                } else {
                    st.label
                };
                paint(s, dz, j, z0, z1, lab, cosf(hit.n0), cosf(hit.n1));
            }
        }
    }

    // --- superficial layers over everything, then the gel / air gap ---
    for j in 0..w {
        if !s.coupled[j] {
            let base = j * h;
            s.labels[base..base + h].fill(label::GAP_AIR);
            s.edge[base..base + h].fill(0.0);
            continue;
        }
        let delta = s.delta[j];
        let x = s.xcol[j];
        let p = Point3::new(x[0] as f64, x[1] as f64, x[2] as f64);
        let rho = (p.x * p.x + p.y * p.y).sqrt().max(1e-9);
        let (sn, cs) = (p.x / rho, p.y / rho);
        let st = skin.skin_thickness_m();
        let fat = st + skin.fat_thickness_m(p.z, cs);
        let plat = fat + skin.platysma_thickness_m(cs, sn);
        let cosn = s.skin_cos[j];
        let z_skin = image_depth(0.0, delta);
        if plat > fat + 1e-5 {
            paint(
                s,
                dz,
                j,
                image_depth(fat, delta),
                image_depth(plat, delta),
                label::PLATYSMA,
                cosn,
                cosn,
            );
        }
        paint(
            s,
            dz,
            j,
            image_depth(st, delta),
            image_depth(fat, delta),
            label::FAT,
            cosn,
            cosn,
        );
        paint(
            s,
            dz,
            j,
            z_skin,
            image_depth(st, delta),
            label::SKIN,
            cosn,
            cosn,
        );
        if z_skin > 0.0 {
            paint(s, dz, j, -1.0, z_skin, label::GEL, 0.0, cosn);
        }
    }
    let _ = tables;
}
