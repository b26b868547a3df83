//! What a recording is configured with: the timelines and rates, where it goes, the layout
//! and camera, the Rerun executable and entity-path names.

use std::path::{Path, PathBuf};

use anyhow::{bail, Result};
use nalgebra::{Isometry3, Point3};
use phantoms::goals::Task;
use phantoms::Phantom;

/// Timeline of the trial clock (duration, seconds from the trial start).
pub const SIM_TIME: &str = "sim_time";
/// Timeline of policy decisions taken so far (sequence).
pub const STEP: &str = "step";
/// Buffered series go out at least this often in wall time (a real arm runs at real time; a
/// crash loses at most this much).
pub const BLOCK_WALL: std::time::Duration = std::time::Duration::from_millis(500);
/// Rate of the setpoint series (it is also logged whenever it changes).
pub const SETPOINT_HZ: f64 = 10.0;
/// Length of the contact-force arrow per newton.
pub const FORCE_ARROW_M_PER_N: f64 = 0.008;

/// Where a recording goes. Any combination; at least one.
#[derive(Clone, Debug, Default)]
pub struct RecordTargets {
    /// Save to this `.rrd` file.
    pub file: Option<PathBuf>,
    /// Start a native viewer (`rerun` from PATH, or the one `scripts/install_rerun.sh` installed)
    /// and stream to it.
    pub spawn: bool,
    /// Stream to a running viewer at this gRPC URL (`rerun+http://127.0.0.1:9876/proxy`).
    pub connect: Option<String>,
}

impl RecordTargets {
    pub fn is_empty(&self) -> bool {
        self.file.is_none() && !self.spawn && self.connect.is_none()
    }
}

/// How much is logged. Lower rates make smaller files and cost less; images are always logged at
/// the policy rate divided by `image_every`.
#[derive(Clone, Debug, PartialEq)]
pub struct RecordRates {
    /// Link, probe and anatomy transforms, contact point and force arrow (Hz of trial time).
    pub links_hz: f64,
    /// F/T and force series (Hz of trial time); at or above the control rate every tick.
    pub scalars_hz: f64,
    /// Log every n-th frame the loop captures as the B-mode image (1 = every policy step).
    pub image_every: u32,
    /// On the twin, when the loop captures no frames (a policy that does not look at images):
    /// frames the recorder renders itself, per second of trial time (at policy steps).
    pub twin_image_hz: f64,
    /// Size of those frames, pixels per side (the same aperture and depth as the scenario's
    /// probe, with proportionally fewer scanlines; 256 = the probe's own image, ~5x the cost).
    pub twin_image_px: usize,
    /// Re-texture the image plane at most this often, Hz of trial time (RGB, so a texture costs
    /// three times a frame of its size).
    pub texture_hz: f64,
    /// Longest side of the image-plane texture, pixels (the frame is box-filtered down to it).
    pub texture_px: usize,
    /// Ground truth of the active goal (distance, goal pose), Hz of trial time (at policy
    /// steps; twin only).
    pub truth_hz: f64,
    /// Buffered series go out at least this often (trial time), and at least every
    /// [`BLOCK_WALL`] of wall time: bigger blocks are cheaper and smaller files, smaller ones
    /// keep a live viewer closer to the loop.
    pub block_s: f64,
}

impl Default for RecordRates {
    fn default() -> Self {
        RecordRates {
            links_hz: 30.0,
            scalars_hz: 125.0,
            image_every: 1,
            twin_image_hz: 0.5,
            twin_image_px: 128,
            texture_hz: 1.0,
            texture_px: 64,
            truth_hz: 10.0,
            block_s: 15.0,
        }
    }
}

impl RecordRates {
    pub fn validate(&self) -> Result<()> {
        let rate = |v: f64| v.is_finite() && v > 0.0 && v <= 10_000.0;
        if !rate(self.links_hz) {
            bail!(
                "record links_hz = {}: expected 0 < rate <= 10000",
                self.links_hz
            );
        }
        if !rate(self.scalars_hz) {
            bail!(
                "record scalars_hz = {}: expected 0 < rate <= 10000",
                self.scalars_hz
            );
        }
        if !rate(self.truth_hz) {
            bail!(
                "record truth_hz = {}: expected 0 < rate <= 10000",
                self.truth_hz
            );
        }
        if !rate(self.twin_image_hz) {
            bail!(
                "record twin_image_hz = {}: expected 0 < rate <= 10000",
                self.twin_image_hz
            );
        }
        if !(16..=2048).contains(&self.twin_image_px) {
            bail!(
                "record twin_image_px = {}: expected 16..=2048",
                self.twin_image_px
            );
        }
        if !rate(self.texture_hz) {
            bail!(
                "record texture_hz = {}: expected 0 < rate <= 10000",
                self.texture_hz
            );
        }
        if self.image_every == 0 {
            bail!("record image_every: expected at least 1");
        }
        if !(8..=2048).contains(&self.texture_px) {
            bail!("record texture_px = {}: expected 8..=2048", self.texture_px);
        }
        if !(self.block_s.is_finite() && self.block_s > 0.0 && self.block_s <= 60.0) {
            bail!("record block_s = {}: expected 0 < s <= 60", self.block_s);
        }
        Ok(())
    }
}

/// What the viewer's layout needs to know up front.
#[derive(Clone, Debug)]
pub struct CampaignLayout {
    /// Shown as the recording's name.
    pub name: String,
    /// Trial indices that will be recorded (one tab each).
    pub trials: Vec<u32>,
    /// Where the close-up view's camera starts (`base` frame); `None`: [`Camera::at_goal`] for
    /// the last goal of the first trial that starts.
    pub camera: Option<Camera>,
}

/// A 3D view's eye, `base` frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Camera {
    pub position: Point3<f64>,
    pub look_target: Point3<f64>,
}

impl Camera {
    /// Looking at goal `goal_index`'s image plane face-on from the elevation side and a little
    /// outside the skin (the default close-up: where a completed trial ends, for the last goal).
    pub fn at_goal(
        phantom: &Phantom,
        task: Task,
        goal_index: usize,
        base_from_phantom: &Isometry3<f64>,
    ) -> Camera {
        let goal = base_from_phantom * phantoms::goals::target_pose(phantom, task, goal_index, 0.0);
        Camera {
            look_target: goal * Point3::new(0.0, 0.0, 0.02),
            position: goal * Point3::new(0.0, -0.13, -0.05),
        }
    }
}

/// The `rerun` CLI/viewer to spawn: `$SONOTWIN_RERUN`, else the cached install of
/// `scripts/install_rerun.sh` when present, else `rerun` from PATH.
pub fn rerun_executable() -> Option<PathBuf> {
    if let Some(p) = std::env::var_os("SONOTWIN_RERUN") {
        return Some(PathBuf::from(p));
    }
    let home = std::env::var_os("HOME")?;
    let cached = Path::new(&home)
        .join(".cache/sonotwin")
        .join(format!("rerun-sdk-{}", RERUN_VERSION))
        .join("bin/rerun");
    cached.is_file().then_some(cached)
}

/// The Rerun version this build logs with (the viewer must match it).
pub const RERUN_VERSION: &str = "0.36.3";

/// Entity path of trial `index`.
pub fn trial_root(index: u32) -> String {
    format!("trials/{index}")
}

/// Entity-path-safe name.
pub(super) fn sanitize(name: &str) -> String {
    name.chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '_' || c == '-' {
                c
            } else {
                '_'
            }
        })
        .collect()
}
