//! The renderer's per-frame buffers, sized once per probe and reused: every stage (scan lines,
//! echo, point-spread and display) reads and writes them, so they live below all of them.

use super::ProbeConfig;

/// One frame's buffers (column-major, `pad` zero columns each side of the complex echo).
pub struct Scratch {
    pub w: usize,
    pub h: usize,
    pub labels: Vec<u8>,
    pub edge: Vec<f32>,
    pub coupled: Vec<bool>,
    /// Ray parameter of the skin entry along +z from the face point of each column.
    pub t_skin: Vec<f64>,
    /// Indentation of each column (negative: gap between face and skin).
    pub delta: Vec<f64>,
    pub skin_cos: Vec<f32>,
    /// Reference (anatomy-frame) position of each column's skin entry point.
    pub xcol: Vec<[f32; 3]>,
    /// Beam direction in the anatomy frame.
    pub ez: [f32; 3],
    /// Laryngeal lift at this frame (anatomy z).
    pub lift: f32,
    /// Complex echo, column-major with `pad` zero columns on each side.
    pub re: Vec<f32>,
    pub im: Vec<f32>,
    pub tmp_re: Vec<f32>,
    pub tmp_im: Vec<f32>,
}

impl Scratch {
    pub fn new(cfg: &ProbeConfig, pad: usize) -> Scratch {
        let (w, h) = (cfg.scanlines(), cfg.height_px);
        let wp = w + 2 * pad;
        Scratch {
            w,
            h,
            labels: vec![0; w * h],
            edge: vec![0.0; w * h],
            coupled: vec![false; w],
            t_skin: vec![0.0; w],
            delta: vec![0.0; w],
            skin_cos: vec![1.0; w],
            xcol: vec![[0.0; 3]; w],
            ez: [0.0, 0.0, 1.0],
            lift: 0.0,
            re: vec![0.0; wp * h],
            im: vec![0.0; wp * h],
            tmp_re: vec![0.0; wp * h],
            tmp_im: vec![0.0; wp * h],
        }
    }
}
