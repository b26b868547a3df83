//! The observer that records a trajectory: at a fixed rate of trial time, the B-mode frame at the
//! true probe pose (rendered at the renderer's size and box-averaged down), that pose in the
//! phantom frame, the time and the contact wrench on the probe.
//!
//! Frames are rendered here on the control tick rather than by the loop's imager at every policy
//! step, so only the frames kept are rendered.

use controllers::episode::{EpisodeObserver, TickRecord};
use controllers::{Decision, Imager};
use nalgebra::Isometry3;
use sim::BModeImager;
pub use worldmodel::imager::box_downsample_into;

pub struct FrameRecorder {
    imager: BModeImager,
    period_s: f64,
    image_px: usize,
    /// Time of the next frame; `None` until the policy's first decision (contact is made then).
    next_s: Option<f64>,
    pub frames: Vec<u8>,
    pub times_s: Vec<f64>,
    pub poses: Vec<Isometry3<f64>>,
    pub wrenches: Vec<[f64; 6]>,
    /// The first render or resampling error, if any (the trajectory is then discarded).
    pub error: Option<String>,
}

impl FrameRecorder {
    pub fn new(imager: BModeImager, frame_rate_hz: f64, image_px: usize) -> Self {
        FrameRecorder {
            imager,
            period_s: 1.0 / frame_rate_hz,
            image_px,
            next_s: None,
            frames: Vec::new(),
            times_s: Vec::new(),
            poses: Vec::new(),
            wrenches: Vec::new(),
            error: None,
        }
    }

    fn record(&mut self, tick: &TickRecord<'_>) -> Result<(), String> {
        let (pose, _, time_s) = self.imager.probe_in_phantom();
        let frame = self.imager.capture().map_err(|e| e.to_string())?;
        box_downsample_into(&frame, self.image_px, &mut self.frames)?;
        self.times_s.push(time_s);
        self.poses.push(pose);
        self.wrenches.push(tick.contact.to_array());
        Ok(())
    }
}

impl EpisodeObserver for FrameRecorder {
    fn on_decision(&mut self, time_s: f64, _step: u64, _d: &Decision, _goal: usize) {
        self.next_s.get_or_insert(time_s);
    }

    fn on_tick(&mut self, tick: &TickRecord<'_>) {
        let Some(next) = self.next_s else { return };
        if self.error.is_some() || tick.time_s + 1e-9 < next {
            return;
        }
        // The next frame is due one period after this one was due (no drift with the tick).
        self.next_s = Some(next + self.period_s);
        if let Err(e) = self.record(tick) {
            self.error = Some(e);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use controllers::Frame;

    #[test]
    fn box_average_rounds_and_checks_the_factor() {
        let frame = Frame {
            time_s: 0.0,
            width: 4,
            height: 4,
            pixels: vec![
                0, 2, 10, 10, //
                4, 5, 10, 11, //
                255, 255, 0, 0, //
                255, 255, 0, 1, //
            ],
        };
        let mut out = Vec::new();
        box_downsample_into(&frame, 2, &mut out).unwrap();
        // (0+2+4+5)/4 = 2.75 -> 3; (10+10+10+11)/4 = 10.25 -> 10; 255; 0.25 -> 0.
        assert_eq!(out, vec![3, 10, 255, 0]);
        let mut same = Vec::new();
        box_downsample_into(&frame, 4, &mut same).unwrap();
        assert_eq!(same, frame.pixels);
        assert!(box_downsample_into(&frame, 3, &mut out)
            .unwrap_err()
            .contains("divisor"));
    }
}
