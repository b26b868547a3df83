//! The report's frame strip: a small B-mode image of the twin at the start, at each goal the
//! trial reaches and at a failed end, for the first [`STRIP_TRIALS`] trials of a campaign.
//!
//! The strip renders its own frames from the twin (as the Rerun recorder does), so a trial's
//! outcome is the same with or without it: the loop's imager, its noise streams and its capture
//! decisions are untouched. The images are the physics twin's B-mode, also for a policy that
//! looks through the world model. Size budget: at most `2 + goals` frames of
//! [`STRIP_PX`] x [`STRIP_PX`] grey PNG (about 3-6 kB of base64 each) per strip trial.

use base64::Engine as _;
use std::sync::Arc;

use controllers::episode::{EpisodeObserver, EpisodeOutcome, TickRecord};
use controllers::safety::SafetyEvent;
use controllers::{Decision, Frame};
use nalgebra::Isometry3;
use phantoms::render::{BModeRenderer, ProbeConfig};
use phantoms::Phantom;
use sim::{BModeImager, SharedTwin};

use crate::record::preview_probe;
use crate::results::StripFrame;

/// Trials `0..STRIP_TRIALS` of a campaign carry a strip (the same trials in every shard split).
pub const STRIP_TRIALS: u32 = 3;
/// Pixels per side of a strip frame.
pub const STRIP_PX: usize = 96;

/// Collects one trial's strip while the loop runs (attach with [`Tee`]).
pub struct FrameStrip {
    /// Reads the true probe pose off the twin (its own rendering is not used).
    eye: BModeImager,
    renderer: BModeRenderer,
    phantom: Arc<Phantom>,
    /// The probe in the phantom frame, the indentation and the time at the last decision: where
    /// the loop left the probe before its lift-off, which the end frames show.
    last_view: Option<(Isometry3<f64>, f64, f64)>,
    goal_names: Vec<String>,
    /// The goal the last decision worked on; `None` before the first decision.
    active: Option<usize>,
    frames: Vec<StripFrame>,
}

impl FrameStrip {
    /// The strip of trial `index` (imaged on `twin` over `phantom`), or `None` when the trial
    /// carries none.
    pub fn for_trial(
        index: u32,
        twin: &SharedTwin,
        phantom: &Arc<Phantom>,
        base_from_phantom: Isometry3<f64>,
        goal_names: &[String],
    ) -> Option<FrameStrip> {
        if index >= STRIP_TRIALS {
            return None;
        }
        let probe = preview_probe(&ProbeConfig::default(), STRIP_PX);
        let renderer = BModeRenderer::new(probe.clone()).ok()?;
        let eye = BModeImager::new(twin.clone(), phantom.clone(), probe, base_from_phantom).ok()?;
        Some(FrameStrip {
            eye,
            renderer,
            phantom: phantom.clone(),
            last_view: None,
            goal_names: goal_names.to_vec(),
            active: None,
            frames: Vec::new(),
        })
    }

    /// A frame of the probe as the last decision saw it.
    fn snap(&mut self, label: String, goal_index: usize, reached: bool) {
        let Some((pose, indentation_m, time_s)) = self.last_view else {
            return;
        };
        let img = self
            .renderer
            .render(&self.phantom, &pose, indentation_m, time_s);
        let frame = Frame {
            time_s,
            width: img.width,
            height: img.height,
            pixels: img.pixels,
        };
        let Some(png_base64) = png_base64(&frame) else {
            return;
        };
        self.frames.push(StripFrame {
            label,
            time_s,
            goal_index,
            reached,
            png_base64,
        });
    }

    fn goal_label(&self, k: usize) -> String {
        match self.goal_names.get(k) {
            Some(name) => format!("goal {} reached ({name})", k + 1),
            None => format!("goal {} reached", k + 1),
        }
    }

    /// The strip after the loop, with the probe still where the loop left it: the last goal's
    /// frame when the trial reached it, else the failed end's.
    pub fn finish(mut self, outcome: &EpisodeOutcome) -> Vec<StripFrame> {
        let reached = outcome.goals.iter().take_while(|g| g.is_some()).count();
        let done = self.active.unwrap_or(0);
        for k in done..reached {
            let label = self.goal_label(k);
            self.snap(label, k, true);
        }
        if reached < outcome.goals.len() {
            let label = format!("end: {}", crate::store::end_reason_name(&outcome.end));
            self.snap(label, reached, false);
        }
        self.frames
    }
}

impl EpisodeObserver for FrameStrip {
    fn on_decision(&mut self, _time_s: f64, _step: u64, _decision: &Decision, goal_index: usize) {
        self.last_view = Some(self.eye.probe_in_phantom());
        match self.active {
            None => self.snap("start".into(), goal_index, false),
            Some(prev) => {
                for k in prev..goal_index {
                    let label = self.goal_label(k);
                    self.snap(label, k, true);
                }
            }
        }
        self.active = Some(goal_index);
    }
}

/// Two observers as one: the caller's (recorder, display) and a strip.
pub struct Tee<'a> {
    pub first: &'a mut dyn EpisodeObserver,
    pub second: &'a mut dyn EpisodeObserver,
}

impl EpisodeObserver for Tee<'_> {
    fn wants_frames(&self) -> bool {
        self.first.wants_frames() || self.second.wants_frames()
    }
    fn on_tick(&mut self, tick: &TickRecord<'_>) {
        self.first.on_tick(tick);
        self.second.on_tick(tick);
    }
    fn on_frame(&mut self, frame: &Frame, goal_index: usize) {
        self.first.on_frame(frame, goal_index);
        self.second.on_frame(frame, goal_index);
    }
    fn on_decision(&mut self, time_s: f64, step: u64, decision: &Decision, goal_index: usize) {
        self.first.on_decision(time_s, step, decision, goal_index);
        self.second.on_decision(time_s, step, decision, goal_index);
    }
    fn on_safety_event(&mut self, event: &SafetyEvent) {
        self.first.on_safety_event(event);
        self.second.on_safety_event(event);
    }
}

/// `frame` as an 8-bit grey PNG in base64.
pub(crate) fn png_base64(frame: &Frame) -> Option<String> {
    if frame.pixels.len() != frame.width * frame.height {
        return None;
    }
    let mut bytes = Vec::new();
    {
        let mut enc = png::Encoder::new(&mut bytes, frame.width as u32, frame.height as u32);
        enc.set_color(png::ColorType::Grayscale);
        enc.set_depth(png::BitDepth::Eight);
        enc.set_compression(png::Compression::Best);
        let mut w = enc.write_header().ok()?;
        w.write_image_data(&frame.pixels).ok()?;
    }
    Some(base64::engine::general_purpose::STANDARD.encode(bytes))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_frame_encodes_as_a_png_that_decodes_back() {
        let frame = Frame {
            time_s: 1.0,
            width: 4,
            height: 3,
            pixels: (0..12).map(|i| (i * 20) as u8).collect(),
        };
        let text = png_base64(&frame).expect("encodes");
        let bytes = base64::engine::general_purpose::STANDARD
            .decode(text)
            .expect("base64");
        let decoder = png::Decoder::new(std::io::Cursor::new(bytes));
        let mut reader = decoder.read_info().expect("png header");
        let mut buf = vec![0; reader.output_buffer_size()];
        let info = reader.next_frame(&mut buf).expect("png data");
        assert_eq!((info.width, info.height), (4, 3));
        assert_eq!(&buf[..12], &frame.pixels[..]);
        // A frame whose pixels do not fill it is left out, not encoded wrong.
        let bad = Frame {
            pixels: vec![0; 5],
            ..frame
        };
        assert!(png_base64(&bad).is_none());
    }
}
