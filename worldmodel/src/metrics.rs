//! Image quality metrics of the paper's evaluation (section IV-B) on grayscale images in [0, 1].
//!
//! SSIM is Wang et al. 2004: an 11x11 Gaussian window (sigma 1.5, normalised to sum 1), K1 = 0.01,
//! K2 = 0.03, data range 1, evaluated at every position where the window fits inside the image
//! ("valid", as in the authors' `ssim_index.m`), and averaged. LPIPS needs network weights and is
//! left to the evaluation code when they are given.

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MetricsError {
    #[error("image sizes differ: {a} and {b} pixels for {w}x{h}")]
    Size {
        a: usize,
        b: usize,
        w: usize,
        h: usize,
    },
    #[error("image {w}x{h} is smaller than the {window}x{window} SSIM window")]
    TooSmall { w: usize, h: usize, window: usize },
}

pub const SSIM_WINDOW: usize = 11;
pub const SSIM_SIGMA: f64 = 1.5;
const K1: f64 = 0.01;
const K2: f64 = 0.03;

/// The normalised 1-D Gaussian (the 2-D window is its outer product).
pub fn gaussian_window_1d() -> [f64; SSIM_WINDOW] {
    let r = (SSIM_WINDOW / 2) as f64;
    let mut g: [f64; SSIM_WINDOW] =
        std::array::from_fn(|i| (-(i as f64 - r).powi(2) / (2.0 * SSIM_SIGMA * SSIM_SIGMA)).exp());
    let s: f64 = g.iter().sum();
    g.iter_mut().for_each(|v| *v /= s);
    g
}

fn check(a: &[f32], b: &[f32], w: usize, h: usize) -> Result<(), MetricsError> {
    if a.len() != w * h || b.len() != w * h {
        return Err(MetricsError::Size {
            a: a.len(),
            b: b.len(),
            w,
            h,
        });
    }
    Ok(())
}

/// Valid separable filtering of `x` (`w x h`, row-major) -> `(w - 10) x (h - 10)`.
fn filter_valid(x: &[f64], w: usize, h: usize, g: &[f64; SSIM_WINDOW]) -> Vec<f64> {
    let ow = w + 1 - SSIM_WINDOW;
    let oh = h + 1 - SSIM_WINDOW;
    let mut rows = vec![0.0; ow * h];
    for y in 0..h {
        let line = &x[y * w..(y + 1) * w];
        for ox in 0..ow {
            rows[y * ow + ox] = g
                .iter()
                .zip(&line[ox..ox + SSIM_WINDOW])
                .map(|(a, b)| a * b)
                .sum();
        }
    }
    let mut out = vec![0.0; ow * oh];
    for oy in 0..oh {
        for ox in 0..ow {
            out[oy * ow + ox] = (0..SSIM_WINDOW)
                .map(|k| g[k] * rows[(oy + k) * ow + ox])
                .sum();
        }
    }
    out
}

/// Mean SSIM of two `w x h` images with values in [0, 1].
pub fn ssim(a: &[f32], b: &[f32], w: usize, h: usize) -> Result<f64, MetricsError> {
    check(a, b, w, h)?;
    if w < SSIM_WINDOW || h < SSIM_WINDOW {
        return Err(MetricsError::TooSmall {
            w,
            h,
            window: SSIM_WINDOW,
        });
    }
    let g = gaussian_window_1d();
    let x: Vec<f64> = a.iter().map(|&v| v as f64).collect();
    let y: Vec<f64> = b.iter().map(|&v| v as f64).collect();
    let xx: Vec<f64> = x.iter().map(|v| v * v).collect();
    let yy: Vec<f64> = y.iter().map(|v| v * v).collect();
    let xy: Vec<f64> = x.iter().zip(&y).map(|(p, q)| p * q).collect();
    let (mx, my) = (filter_valid(&x, w, h, &g), filter_valid(&y, w, h, &g));
    let (sxx, syy, sxy) = (
        filter_valid(&xx, w, h, &g),
        filter_valid(&yy, w, h, &g),
        filter_valid(&xy, w, h, &g),
    );
    let c1 = K1 * K1;
    let c2 = K2 * K2;
    let n = mx.len();
    let total: f64 = (0..n)
        .map(|i| {
            let (ux, uy) = (mx[i], my[i]);
            let vx = sxx[i] - ux * ux;
            let vy = syy[i] - uy * uy;
            let cxy = sxy[i] - ux * uy;
            ((2.0 * ux * uy + c1) * (2.0 * cxy + c2)) / ((ux * ux + uy * uy + c1) * (vx + vy + c2))
        })
        .sum();
    Ok(total / n as f64)
}

/// PSNR in dB for data range 1; `f64::INFINITY` for identical images.
pub fn psnr(a: &[f32], b: &[f32], w: usize, h: usize) -> Result<f64, MetricsError> {
    check(a, b, w, h)?;
    let mse = a
        .iter()
        .zip(b)
        .map(|(&p, &q)| (p as f64 - q as f64).powi(2))
        .sum::<f64>()
        / a.len().max(1) as f64;
    Ok(if mse == 0.0 {
        f64::INFINITY
    } else {
        -10.0 * mse.log10()
    })
}

/// u8 pixels -> [0, 1].
pub fn to_unit(pixels: &[u8]) -> Vec<f32> {
    pixels.iter().map(|&p| p as f32 / 255.0).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pattern(w: usize, h: usize) -> Vec<f32> {
        (0..w * h)
            .map(|i| {
                let (x, y) = ((i % w) as f32, (i / w) as f32);
                0.5 + 0.4 * (x * 0.7).sin() * (y * 0.3).cos()
            })
            .collect()
    }

    #[test]
    fn identical_images() {
        let a = pattern(32, 24);
        assert!((ssim(&a, &a, 32, 24).unwrap() - 1.0).abs() < 1e-12);
        assert_eq!(psnr(&a, &a, 32, 24).unwrap(), f64::INFINITY);
    }

    #[test]
    fn constant_images_closed_form() {
        // Flat images: variances and covariance vanish, SSIM is the luminance term alone.
        let (c1, c2) = (0.3f32, 0.5f32);
        let a = vec![c1; 16 * 16];
        let b = vec![c2; 16 * 16];
        let (u, v) = (c1 as f64, c2 as f64);
        let want = (2.0 * u * v + 1e-4) / (u * u + v * v + 1e-4);
        assert!((ssim(&a, &b, 16, 16).unwrap() - want).abs() < 1e-6);
        let want_psnr = -20.0 * (v - u).abs().log10();
        assert!((psnr(&a, &b, 16, 16).unwrap() - want_psnr).abs() < 1e-4);
    }

    #[test]
    fn shifted_structure_keeps_contrast_term() {
        // b = a + d: equal variances and covariance = variance, so only luminance drops.
        let a = pattern(20, 20);
        let b: Vec<f32> = a.iter().map(|v| v + 0.1).collect();
        let s = ssim(&a, &b, 20, 20).unwrap();
        assert!(s < 1.0 && s > 0.9, "{s}");
        assert!((psnr(&a, &b, 20, 20).unwrap() - 20.0).abs() < 1e-3);
    }

    #[test]
    fn single_window_hand_checked() {
        // One 11x11 window; a has a single bright centre pixel, b is black. The centre weight
        // is w0 = 1 / (sum_k exp(-k^2 / 4.5))^2 = 0.0707622 (k = -5..5), so mu_a = w0,
        // var_a = w0 - w0^2, and SSIM = C1 / (w0^2 + C1) * C2 / (var_a + C2) = 2.6437e-4.
        let mut a = vec![0.0f32; 121];
        a[60] = 1.0;
        let b = vec![0.0f32; 121];
        let g = gaussian_window_1d();
        assert!((g[5] * g[5] - 0.070_762_24).abs() < 1e-7);
        let s = ssim(&a, &b, 11, 11).unwrap();
        assert!((s - 2.643_743e-4).abs() < 1e-9, "{s}");
    }

    #[test]
    fn bad_sizes_are_errors() {
        let a = vec![0.0f32; 100];
        assert_eq!(
            ssim(&a, &a, 10, 10).unwrap_err(),
            MetricsError::TooSmall {
                w: 10,
                h: 10,
                window: 11
            }
        );
        assert!(psnr(&a, &a[..99], 10, 10).is_err());
    }
}
