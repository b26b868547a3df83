//! The B-mode frames: the probe the recorder renders its own with, and the image-plane texture.

use controllers::Frame;
use phantoms::render::ProbeConfig;

/// The probe the recorder renders its own frames with: `px` x `px` pixels over the same
/// aperture and depth, scanlines scaled with the width.
pub(crate) fn preview_probe(probe: &ProbeConfig, px: usize) -> ProbeConfig {
    let elements = (probe.elements * px / probe.width_px.max(1)).clamp(8, probe.elements);
    ProbeConfig {
        width_px: px,
        height_px: px,
        elements,
        pitch_m: probe.aperture_m() / elements as f64,
        ..probe.clone()
    }
}

/// The frame box-filtered to at most `max_px` on its longer side, as RGB (Rerun textures are
/// sRGB only).
pub(super) fn texture_rgb(frame: &Frame, max_px: usize) -> (Vec<u8>, usize, usize) {
    let f = frame.width.max(frame.height).div_ceil(max_px).max(1);
    let (w, h) = (frame.width / f, frame.height / f);
    let mut out = Vec::with_capacity(w * h * 3);
    let area = (f * f) as u32;
    for r in 0..h {
        for c in 0..w {
            let mut sum = 0u32;
            for dr in 0..f {
                let row = &frame.pixels[(r * f + dr) * frame.width + c * f..][..f];
                sum += row.iter().map(|&p| u32::from(p)).sum::<u32>();
            }
            let v = (sum / area) as u8;
            out.extend([v, v, v]);
        }
    }
    (out, w, h)
}
