//! Stage 2: the pulse walks down each scanline; interfaces reflect, tissue scatters, the
//! amplitude is attenuated and transmitted. Output: a complex (baseband) echo field.

use super::psf::Tables;
use super::scan::reference_depth;
use super::scratch::Scratch;
use super::ProbeConfig;
use crate::anatomy::Group;
use crate::material::{Material, MATERIAL_COUNT};
use crate::phantom::Phantom;

/// Relative strength of specular echoes against diffuse scattering (renderer calibration:
/// makes a perpendicular gel/skin or vessel-wall interface a few dB brighter than the
/// brightest parenchyma, as on clinical images).
const SPECULAR_GAIN: f32 = 2.2;
/// Scale of diffuse scattering (renderer calibration, sets the parenchyma's display level).
const SCATTER_GAIN: f32 = 0.55;
/// Exponent of the incidence-cosine weighting of specular echoes: near/far walls of a vessel
/// are bright, side walls drop out.
const SPECULAR_COS_POWER: i32 = 3;
/// Weighting used at label changes without an analytic normal (rare: internal boundaries).
const DEFAULT_COS: f32 = 0.35;
/// Amplitude ratio of successive reverberations between the face and a tracheal air wall.
const REVERB_RATIO: f32 = 0.35;

#[derive(Clone, Copy)]
pub struct LabelParams {
    z: f32,
    sheath: f32,
    att: f32,
    gain: f32,
    mu0: f32,
    mu1: f32,
    sigma: f32,
    air: bool,
    fibrous: bool,
    lifted: bool,
    seed: u64,
}

/// Floor to integer without a libm call (baseline x86-64 has no SSE4.1 round).
#[inline(always)]
fn ifloor(v: f32) -> i32 {
    let i = v as i32;
    i - ((v < i as f32) as i32)
}

#[inline]
fn cell_hash(ix: i32, iy: i32, iz: i32, seed: u64) -> u64 {
    let mut h = seed
        ^ (ix as u32 as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)
        ^ (iy as u32 as u64)
            .wrapping_mul(0xC2B2_AE3D_27D4_EB4F)
            .rotate_left(21)
        ^ (iz as u32 as u64)
            .wrapping_mul(0x1656_67B1_9E37_79F9)
            .rotate_left(42);
    h ^= h >> 32;
    h = h.wrapping_mul(0xd6e8_feb8_6659_fd93);
    h ^ (h >> 32)
}

pub fn label_params(cfg: &ProbeConfig, phantom: &Phantom, dz_m: f64) -> Vec<LabelParams> {
    let f = cfg.center_frequency_mhz;
    let dz_cm = dz_m * 100.0;
    phantom
        .anatomy()
        .labels
        .iter()
        .map(|li| {
            let a = li.material.acoustic();
            let att_db = 2.0 * a.attenuation_db_cm_mhz * f * dz_cm;
            LabelParams {
                z: a.impedance_mrayl as f32,
                sheath: a.sheath_reflection as f32,
                att: 10f64.powf(-att_db / 20.0) as f32,
                gain: (a.echo_gain as f32) * SCATTER_GAIN,
                mu0: a.mu0 as f32,
                mu1: a.mu1 as f32,
                sigma: a.sigma as f32,
                air: li.material == Material::Air,
                fibrous: li.fibrous,
                lifted: li.group == Group::Laryngeal,
                seed: 0x51ec_0000_0000_0000 ^ ((li.material as u64 + 1) * 0x9E37_79B9),
            }
        })
        .collect()
}

pub fn echo(cfg: &ProbeConfig, tables: &Tables, s: &mut Scratch, phantom: &Phantom) {
    let (w, h) = (s.w, s.h);
    let pad = tables.pad;
    let dz = (cfg.depth_m / h as f64) as f32;
    let lp = label_params(cfg, phantom, dz as f64);
    let _ = MATERIAL_COUNT;
    s.re.fill(0.0);
    s.im.fill(0.0);
    let inv_cell = 1.0 / cfg.scatterer_cell_m as f32;
    // Muscle fibres run roughly along the neck: cells five times longer along z give the
    // fibrillar texture (streaks in longitudinal views, dots in transverse ones).
    let inv_cell_fibre_z = inv_cell / 5.0;
    let ez = s.ez;
    let lift = s.lift;
    for j in 0..w {
        if !s.coupled[j] {
            continue;
        }
        let labels = &s.labels[j * h..(j + 1) * h];
        let edge = &s.edge[j * h..(j + 1) * h];
        let base = (j + pad) * h;
        let re = &mut s.re[base..base + h];
        let im = &mut s.im[base..base + h];
        let delta = s.delta[j] as f32;
        let x0 = s.xcol[j];
        let mut amp = 1.0f32;
        let mut prev = labels[0];
        for i in 0..h {
            let l = labels[i];
            let p = &lp[l as usize];
            if l != prev {
                let q = &lp[prev as usize];
                let r = (p.z - q.z) / (p.z + q.z);
                let r_echo = r.abs().max(p.sheath.max(q.sheath));
                let c = if i > 0 {
                    edge[i].max(edge[i - 1])
                } else {
                    edge[i]
                };
                let c = if c > 0.0 { c } else { DEFAULT_COS };
                let spec = amp * r_echo * c.powi(SPECULAR_COS_POWER) * SPECULAR_GAIN;
                re[i] += spec;
                amp *= 1.0 - r * r;
                if p.air {
                    // The air wall reverberates between itself and the face.
                    let mut rev = spec;
                    for k in 2..=4 {
                        rev *= REVERB_RATIO;
                        let ii = i * k;
                        if ii < h {
                            re[ii] += rev;
                        }
                    }
                    break;
                }
                prev = l;
            }
            amp *= p.att;
            if p.gain > 0.0 {
                let z_img = (i as f32 + 0.5) * dz;
                let sr = reference_depth(z_img, delta).max(0.0);
                let mut x = [x0[0] + sr * ez[0], x0[1] + sr * ez[1], x0[2] + sr * ez[2]];
                if p.lifted {
                    x[2] -= lift;
                }
                let izc = if p.fibrous {
                    inv_cell_fibre_z
                } else {
                    inv_cell
                };
                let hsh = cell_hash(
                    ifloor(x[0] * inv_cell),
                    ifloor(x[1] * inv_cell),
                    ifloor(x[2] * izc),
                    p.seed,
                );
                let u = (hsh & 0xffff) as f32 * (1.0 / 65536.0);
                if u >= p.mu1 {
                    let g = (((hsh >> 16) & 0xff)
                        + ((hsh >> 24) & 0xff)
                        + ((hsh >> 32) & 0xff)
                        + ((hsh >> 40) & 0xff)) as f32;
                    let gauss = (g - 510.0) * (1.0 / 147.8);
                    let mut a = (p.mu0 + p.sigma * gauss).max(0.0) * p.gain * amp;
                    if p.fibrous {
                        // Fascicles: a coarse tissue-fixed modulation of brightness.
                        let hc = cell_hash(
                            (x[0] * inv_cell * 0.2).floor() as i32,
                            (x[1] * inv_cell * 0.2).floor() as i32,
                            (x[2] * inv_cell * 0.04).floor() as i32,
                            p.seed ^ 0xfa5c,
                        );
                        a *= 0.45 + 1.1 * ((hc & 0xff) as f32 * (1.0 / 255.0));
                    }
                    let (c, sn) = tables.phase[(hsh >> 56) as usize];
                    re[i] += a * c;
                    im[i] += a * sn;
                }
            }
            if amp < 1e-5 {
                break;
            }
        }
    }
}
