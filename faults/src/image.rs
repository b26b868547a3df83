//! Image faults on the twin's video path: a frozen or a blank scanner image.
//!
//! With image faults configured, the twin's frames take the deployment path: [`FaultyVideo`] is
//! a `drivers` [`FrameSource`] over the B-mode imager that adds the electronic noise live
//! B-mode always has (the renderer's speckle is tissue-fixed, so a still probe would otherwise
//! look frozen) and injects the faults; the drivers' [`FramePipeline`] watches it for missing
//! and frozen streams exactly as it watches a capture card; [`BlankGuard`] then refuses frames
//! that show no tissue. The guard looks at pixels only — it knows nothing of the injector.
//!
//! [`FramePipeline`]: drivers::imaging::FramePipeline

use controllers::{Frame, Imager, PortError};
use drivers::imaging::{CaptureError, FrameSource, PixelFormat, RawFrame};
use rand::{RngCore, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::{FaultKind, FaultParams, FaultPlan, PlannedFault, Trace, VideoConfig};

const KINDS: [FaultKind; 2] = [FaultKind::ImageFreeze, FaultKind::ImageBlank];

/// The twin's imager as a video source, with the plan's image faults.
pub struct FaultyVideo<I> {
    inner: I,
    faults: Vec<(usize, PlannedFault)>,
    trace: Trace,
    blind_s: f64,
    live_noise: u8,
    blank_noise: u8,
    noise: ChaCha8Rng,
    sequence: u64,
    last: Option<Vec<u8>>,
    frozen: Option<Vec<u8>>,
    bad_since: Option<f64>,
    buf: Vec<u8>,
}

impl<I: Imager> FaultyVideo<I> {
    /// `seed` drives the live and blank noise; `blind_s` is how long bad frames may be seen
    /// before the fault is hazardous.
    pub fn new(
        inner: I,
        plan: &FaultPlan,
        trace: Trace,
        video: &VideoConfig,
        blind_s: f64,
        seed: u64,
    ) -> Self {
        FaultyVideo {
            inner,
            faults: super::select(plan, &KINDS),
            trace,
            blind_s,
            live_noise: video.live_noise_gray,
            blank_noise: video.blank_noise_gray,
            noise: ChaCha8Rng::seed_from_u64(seed),
            sequence: 0,
            last: None,
            frozen: None,
            bad_since: None,
            buf: Vec::new(),
        }
    }

    /// Adds triangular noise of peak `k` (or, `signed = false`, uniform 0..=k for a black frame).
    fn noisy(&mut self, pixels: &mut [u8], k: u8, signed: bool) {
        if k == 0 {
            return;
        }
        self.buf.resize(pixels.len() * 2, 0);
        self.noise.fill_bytes(&mut self.buf);
        let m = k as i32 + 1;
        for (i, p) in pixels.iter_mut().enumerate() {
            let a = self.buf[2 * i] as i32 % m;
            let n = if signed {
                a - self.buf[2 * i + 1] as i32 % m
            } else {
                a
            };
            *p = (*p as i32 + n).clamp(0, 255) as u8;
        }
    }
}

impl<I: Imager> FrameSource for FaultyVideo<I> {
    fn latest(&mut self) -> Result<Option<RawFrame>, CaptureError> {
        let frame = self.inner.capture().map_err(|e| CaptureError::Device {
            device: "twin B-mode renderer".into(),
            detail: e.to_string(),
        })?;
        let t = frame.time_s;
        let Frame {
            width,
            height,
            mut pixels,
            ..
        } = frame;
        let mut bad: Option<usize> = None;
        let freeze = self.faults.iter().find_map(|(i, f)| {
            (f.active_at(t) && matches!(f.params, FaultParams::ImageFreeze)).then_some(*i)
        });
        let blank = self.faults.iter().find_map(|(i, f)| {
            (f.active_at(t) && matches!(f.params, FaultParams::ImageBlank { .. })).then_some(*i)
        });
        if let Some(i) = freeze {
            let last = self.last.clone();
            let f = self
                .frozen
                .get_or_insert_with(|| last.unwrap_or_else(|| pixels.clone()));
            pixels = f.clone();
            bad = Some(i);
        } else {
            self.frozen = None;
            if let Some(i) = blank {
                pixels.iter_mut().for_each(|p| *p = 0);
                let k = self.blank_noise;
                self.noisy(&mut pixels, k, false);
                bad = Some(i);
            } else {
                let k = self.live_noise;
                self.noisy(&mut pixels, k, true);
            }
        }
        match bad {
            Some(i) => {
                self.trace.activated(i, t);
                let since = *self.bad_since.get_or_insert(t);
                self.trace.error(i, t - since);
                if t - since >= self.blind_s {
                    self.trace.hazard(i, t);
                }
            }
            None => self.bad_since = None,
        }
        self.last = Some(pixels.clone());
        self.sequence += 1;
        Ok(Some(RawFrame {
            time_s: t,
            sequence: self.sequence,
            width,
            height,
            format: PixelFormat::Gray8,
            data: pixels,
        }))
    }

    fn describe(&self) -> String {
        "the twin's B-mode renderer (video path)".into()
    }
}

/// Refuses frames that show no tissue: `after_frames` consecutive frames with a mean of at most
/// `mean_gray` and at most `bright_fraction` of the pixels above `bright_gray`. A probe on skin
/// always shows speckle far brighter than that; a blank screen (scanner fault, probe lifted
/// off) does not, whatever its capture noise.
pub struct BlankGuard<I> {
    inner: I,
    mean_gray: f64,
    bright_gray: u8,
    bright_fraction: f64,
    after_frames: u32,
    run: u32,
}

impl<I: Imager> BlankGuard<I> {
    pub fn new(inner: I, video: &VideoConfig) -> Self {
        BlankGuard {
            inner,
            mean_gray: video.blank_mean_gray,
            bright_gray: video.blank_bright_gray,
            bright_fraction: video.blank_bright_fraction,
            after_frames: video.blank_after_frames,
            run: 0,
        }
    }

    /// Whether `f` shows no tissue.
    pub fn is_blank(&self, f: &Frame) -> bool {
        if f.pixels.is_empty() {
            return true;
        }
        let n = f.pixels.len() as f64;
        let mean = f.pixels.iter().map(|p| *p as f64).sum::<f64>() / n;
        let bright = f.pixels.iter().filter(|p| **p > self.bright_gray).count() as f64 / n;
        mean <= self.mean_gray && bright <= self.bright_fraction
    }
}

impl<I: Imager> Imager for BlankGuard<I> {
    fn capture(&mut self) -> Result<Frame, PortError> {
        let f = self.inner.capture()?;
        if self.after_frames == 0 {
            return Ok(f);
        }
        if self.is_blank(&f) {
            self.run += 1;
            if self.run >= self.after_frames {
                return Err(PortError::Fault {
                    port: "imager",
                    detail: format!(
                        "blank image: {} consecutive frames show no tissue (mean <= {} gray)",
                        self.run, self.mean_gray
                    ),
                });
            }
        } else {
            self.run = 0;
        }
        Ok(f)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use controllers::Clock;
    use drivers::imaging::{CaptureConfig, FramePipeline};
    use std::cell::Cell;
    use std::rc::Rc;

    /// A static "probe on tissue": the same bright speckle every frame, 30 fps.
    #[derive(Clone)]
    struct Still(Rc<Cell<f64>>);
    impl Imager for Still {
        fn capture(&mut self) -> Result<Frame, PortError> {
            let t = self.0.get() + 1.0 / 30.0;
            self.0.set(t);
            Ok(Frame {
                time_s: t,
                width: 16,
                height: 16,
                pixels: (0..256).map(|i| (i * 37 % 200 + 30) as u8).collect(),
            })
        }
    }
    #[derive(Clone)]
    struct C(Rc<Cell<f64>>);
    impl Clock for C {
        fn now_s(&self) -> f64 {
            self.0.get()
        }
        fn wait_until(&mut self, _: f64) -> Result<(), PortError> {
            Ok(())
        }
    }

    fn chain(plan: &FaultPlan) -> (BlankGuard<FramePipeline<FaultyVideo<Still>, C>>, Trace) {
        let t = Rc::new(Cell::new(0.0));
        let trace = Trace::new(plan);
        let video = VideoConfig::default();
        let src = FaultyVideo::new(Still(t.clone()), plan, trace.clone(), &video, 0.6, 5);
        let pipe = FramePipeline::new(src, C(t), CaptureConfig::default()).expect("pipeline");
        (BlankGuard::new(pipe, &video), trace)
    }

    fn first_error(
        g: &mut BlankGuard<FramePipeline<FaultyVideo<Still>, C>>,
        frames: usize,
    ) -> Option<(usize, PortError)> {
        (0..frames).find_map(|i| g.capture().err().map(|e| (i, e)))
    }

    #[test]
    fn a_still_probe_with_live_noise_is_never_frozen() {
        let (mut g, _) = chain(&FaultPlan::default());
        assert!(first_error(&mut g, 300).is_none());
    }

    #[test]
    fn a_frozen_image_is_caught_by_the_pipeline_within_the_blind_time() {
        let plan = FaultPlan {
            faults: vec![PlannedFault {
                kind: FaultKind::ImageFreeze,
                onset_s: 1.0,
                end_s: None,
                params: FaultParams::ImageFreeze,
            }],
        };
        let (mut g, trace) = chain(&plan);
        let (i, e) = first_error(&mut g, 300).expect("frozen stream detected");
        let t = (i + 1) as f64 / 30.0;
        assert!(t > 1.0 && t <= 1.0 + 0.6, "{t}: {e}");
        assert!(matches!(e, PortError::Fault { .. }), "{e}");
        assert!(trace.snapshot()[0].activated_s.is_some());
    }

    #[test]
    fn a_blank_image_with_capture_noise_is_caught_by_the_guard() {
        let plan = FaultPlan {
            faults: vec![PlannedFault {
                kind: FaultKind::ImageBlank,
                onset_s: 1.0,
                end_s: Some(3.0),
                params: FaultParams::ImageBlank { seed: 1 },
            }],
        };
        let (mut g, _) = chain(&plan);
        let (i, e) = first_error(&mut g, 300).expect("blank detected");
        let t = (i + 1) as f64 / 30.0;
        assert!(t > 1.0 && t < 1.0 + 0.15, "{t}");
        assert!(e.to_string().contains("blank"), "{e}");
    }
}
