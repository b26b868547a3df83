//! Stage 3: point-spread function, envelope, time-gain compensation, log compression.

use super::scratch::Scratch;
use super::{GrayImage, ProbeConfig};

/// Display calibration: echo level (dB) that maps to full white before gain and TGC.
const WHITE_DB: f32 = 14.0;
/// Rayleigh-like length of the lateral beam around the transmit focus (dynamic receive focus
/// keeps it longer than a single-focus beam).
const LATERAL_DEPTH_OF_FIELD_M: f64 = 0.02;
const MAX_LATERAL_RADIUS: usize = 10;

pub struct Tables {
    pub pad: usize,
    axial: Vec<f32>,
    /// `lateral[k * h + i]`: weight of column offset `k - pad` at row `i`.
    lateral: Vec<f32>,
    /// TGC plus gain, per row (dB).
    tgc_db: Vec<f32>,
    pub phase: Vec<(f32, f32)>,
}

fn gaussian(radius: usize, sigma: f64) -> Vec<f32> {
    let mut k: Vec<f64> = (0..=2 * radius)
        .map(|i| {
            let x = i as f64 - radius as f64;
            (-0.5 * x * x / (sigma * sigma)).exp()
        })
        .collect();
    // Unit energy: the speckle level does not depend on the PSF width.
    let e = k.iter().map(|v| v * v).sum::<f64>().sqrt();
    for v in &mut k {
        *v /= e;
    }
    k.into_iter().map(|v| v as f32).collect()
}

impl Tables {
    pub fn new(cfg: &ProbeConfig) -> Tables {
        let (w, h) = (cfg.scanlines(), cfg.height_px);
        let dz = cfg.depth_m / h as f64;
        let dx = cfg.aperture_m() / w as f64;
        let fwhm = 2.0 * (2.0f64.ln() * 2.0).sqrt();
        let sig_ax = (cfg.axial_resolution_m / fwhm / dz).max(0.3);
        let ra = ((2.5 * sig_ax).ceil() as usize).max(1);
        let axial = gaussian(ra, sig_ax);
        let sig0 = cfg.lateral_resolution_m / fwhm;
        let sig_at = |z: f64| {
            sig0 * (1.0 + ((z - cfg.lateral_focus_m) / LATERAL_DEPTH_OF_FIELD_M).powi(2)).sqrt()
        };
        let sig_max = (0..h)
            .map(|i| sig_at((i as f64 + 0.5) * dz))
            .fold(0.0, f64::max)
            / dx;
        let pad = ((2.5 * sig_max).ceil() as usize).clamp(1, MAX_LATERAL_RADIUS);
        let mut lateral = vec![0.0f32; (2 * pad + 1) * h];
        for i in 0..h {
            let sg = (sig_at((i as f64 + 0.5) * dz) / dx).max(0.3);
            let k = gaussian(pad, sg);
            for (kk, v) in k.iter().enumerate() {
                lateral[kk * h + i] = *v;
            }
        }
        let tgc_db = (0..h)
            .map(|i| {
                let z_cm = (i as f64 + 0.5) * dz * 100.0;
                (cfg.tgc_db_per_cm * z_cm + cfg.gain_db) as f32
            })
            .collect();
        let phase = (0..256)
            .map(|k| {
                let a = k as f64 / 256.0 * std::f64::consts::TAU;
                (a.cos() as f32, a.sin() as f32)
            })
            .collect();
        Tables {
            pad,
            axial,
            lateral,
            tgc_db,
            phase,
        }
    }
}

/// log2 to ~0.005 from the float's exponent and a quadratic on the mantissa.
#[inline]
fn fast_log2(x: f32) -> f32 {
    let bits = x.to_bits();
    let e = ((bits >> 23) & 0xff) as i32 - 127;
    let m = f32::from_bits((bits & 0x007f_ffff) | 0x3f80_0000);
    e as f32 + (-0.344_848_43 * m + 2.024_665_8) * m - 1.674_877_6
}

pub fn display(cfg: &ProbeConfig, t: &Tables, s: &mut Scratch) -> GrayImage {
    let (w, h, pad) = (s.w, s.h, t.pad);
    let ra = t.axial.len() / 2;
    // Axial: re/im -> tmp (padded columns included so the lateral pass reads zeros there).
    for jp in pad..pad + w {
        let src_re = &s.re[jp * h..(jp + 1) * h];
        let src_im = &s.im[jp * h..(jp + 1) * h];
        let dst_re = &mut s.tmp_re[jp * h..(jp + 1) * h];
        let dst_im = &mut s.tmp_im[jp * h..(jp + 1) * h];
        dst_re.fill(0.0);
        dst_im.fill(0.0);
        for (k, &wk) in t.axial.iter().enumerate() {
            // dst[i] += wk * src[i + k - ra]
            let (d0, s0, n) = if k < ra {
                (ra - k, 0, h - (ra - k))
            } else {
                (0, k - ra, h - (k - ra))
            };
            for i in 0..n {
                dst_re[d0 + i] += wk * src_re[s0 + i];
                dst_im[d0 + i] += wk * src_im[s0 + i];
            }
        }
    }
    for jp in 0..pad {
        s.tmp_re[jp * h..(jp + 1) * h].fill(0.0);
        s.tmp_im[jp * h..(jp + 1) * h].fill(0.0);
        let r = (pad + w + jp) * h;
        s.tmp_re[r..r + h].fill(0.0);
        s.tmp_im[r..r + h].fill(0.0);
    }
    // Lateral (depth-dependent) into re/im, then envelope and log compression.
    let dr = cfg.dynamic_range_db as f32;
    let scale = 255.0 / dr;
    let wo = cfg.width_px;
    // Display levels (0..255 as f32) per scanline, then interpolated to the output columns.
    let mut level = vec![0.0f32; w * h];
    let mut col_re = vec![0.0f32; h];
    let mut col_im = vec![0.0f32; h];
    let db_per_log2 = 10.0 * std::f32::consts::LOG10_2;
    for j in 0..w {
        col_re.fill(0.0);
        col_im.fill(0.0);
        for k in 0..=2 * pad {
            let src = (j + k) * h;
            let wk = &t.lateral[k * h..(k + 1) * h];
            let sr = &s.tmp_re[src..src + h];
            let si = &s.tmp_im[src..src + h];
            for i in 0..h {
                col_re[i] += wk[i] * sr[i];
                col_im[i] += wk[i] * si[i];
            }
        }
        // Envelope power, smoothed over three rows (incoherent averaging, as frequency and
        // spatial compounding do on neck presets): shallower speckle nulls, granular texture.
        for i in 0..h {
            col_im[i] = col_re[i] * col_re[i] + col_im[i] * col_im[i];
        }
        for i in 0..h {
            let a = col_im[i.saturating_sub(1)];
            let b = col_im[(i + 1).min(h - 1)];
            let p = 0.5 * col_im[i] + 0.25 * (a + b);
            let db = if p > 1e-30 {
                db_per_log2 * fast_log2(p)
            } else {
                -300.0
            } + t.tgc_db[i]
                - WHITE_DB;
            level[j * h + i] = ((db + dr) * scale).clamp(0.0, 255.0);
        }
    }
    let mut pixels = vec![0u8; wo * h];
    for jo in 0..wo {
        let f = ((jo as f32 + 0.5) * w as f32 / wo as f32 - 0.5).clamp(0.0, (w - 1) as f32);
        let j0 = f as usize;
        let j1 = (j0 + 1).min(w - 1);
        let a = f - j0 as f32;
        let l0 = &level[j0 * h..(j0 + 1) * h];
        let l1 = &level[j1 * h..(j1 + 1) * h];
        for i in 0..h {
            pixels[i * wo + jo] = (l0[i] + a * (l1[i] - l0[i]) + 0.5) as u8;
        }
    }
    GrayImage {
        width: wo,
        height: h,
        pixels,
    }
}
