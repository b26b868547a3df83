//! One trajectory in memory, its validation, and its folder on disk.

use std::path::Path;

use controllers::primitives::RelativeMotion;
use nalgebra::Isometry3;

use super::error::DataError;
use super::labels::{self, FrameLabel, LABELS_FILE};
use super::meta::{read_toml, write_toml, TrajectoryMeta};
use super::{npy, poses};

/// File names inside a trajectory folder.
pub const FRAMES_FILE: &str = "frames.npy";
pub const POSES_FILE: &str = "poses.csv";
pub const META_FILE: &str = "meta.toml";

/// Frames, time stamps, probe poses (phantom frame) and optionally contact wrenches, row `i` of
/// each belonging to frame `i`.
#[derive(Clone, Debug, PartialEq)]
pub struct Trajectory {
    pub meta: TrajectoryMeta,
    /// `frame_count * image_px * image_px` bytes: frame-major, then rows (depth), then columns
    /// (lateral), as `frames.npy` stores them.
    pub frames: Vec<u8>,
    /// Seconds, strictly increasing (from any origin; only differences matter).
    pub times_s: Vec<f64>,
    /// Probe (TCP) pose in the phantom frame at each frame.
    pub poses: Vec<Isometry3<f64>>,
    /// Contact wrench on the probe in the probe frame, `[fx, fy, fz, tx, ty, tz]` (N, N m).
    pub wrenches: Option<Vec<[f64; 6]>>,
    /// The expert's answer at each frame (`labels.csv`, written by `sonotwin dataset dagger`);
    /// `None`: labels follow from the poses and the goal arrivals.
    pub labels: Option<Vec<FrameLabel>>,
}

impl Trajectory {
    /// Number of frames.
    pub fn len(&self) -> usize {
        self.times_s.len()
    }

    pub fn is_empty(&self) -> bool {
        self.times_s.is_empty()
    }

    /// Bytes per frame (`image_px^2`).
    pub fn frame_pixels(&self) -> usize {
        self.meta.image_px * self.meta.image_px
    }

    /// Frame `i`, row-major `image_px x image_px`. Panics if `i >= len()`.
    pub fn frame(&self, i: usize) -> &[u8] {
        let n = self.frame_pixels();
        &self.frames[i * n..(i + 1) * n]
    }

    /// Seconds from the first to the last frame.
    pub fn duration_s(&self) -> f64 {
        match (self.times_s.first(), self.times_s.last()) {
            (Some(a), Some(b)) => b - a,
            _ => 0.0,
        }
    }

    /// a(i->j): the motion of the probe from frame `i` to frame `j` in the probe frame at `i`
    /// (translation m, rotation vector rad), as the world model and the policy use it.
    /// Panics if an index is out of range.
    pub fn relative_motion(&self, i: usize, j: usize) -> [f64; 6] {
        RelativeMotion::between(&self.poses[i], &self.poses[j]).0
    }

    /// a(i->i+1) for every consecutive pair of frames.
    pub fn step_motions(&self) -> impl Iterator<Item = [f64; 6]> + '_ {
        (1..self.len()).map(|j| self.relative_motion(j - 1, j))
    }

    /// The goal being steered toward at `frame`: the goal of the first arrival at or after it.
    /// `None` after the last arrival (and always for random sweeps).
    pub fn active_goal(&self, frame: usize) -> Option<usize> {
        self.meta
            .goal_arrivals
            .iter()
            .find(|a| a.frame >= frame)
            .map(|a| a.goal)
    }

    /// Whether a goal was reached at `frame` (the policy's stop label, paper eq. for y_stop).
    pub fn is_arrival(&self, frame: usize) -> bool {
        self.meta.goal_arrivals.iter().any(|a| a.frame == frame)
    }

    /// The frame nearest to time `t_s`.
    pub fn frame_at_time(&self, t_s: f64) -> usize {
        let i = self.times_s.partition_point(|t| *t < t_s);
        if i == 0 {
            return 0;
        }
        if i >= self.len() {
            return self.len().saturating_sub(1);
        }
        if (self.times_s[i] - t_s) < (t_s - self.times_s[i - 1]) {
            i
        } else {
            i - 1
        }
    }

    /// Checks that the parts agree with each other and with the format. `dir` names the
    /// trajectory's folder in errors.
    pub fn validate(&self, dir: &Path) -> Result<(), DataError> {
        let meta_path = dir.join(META_FILE);
        self.meta.validate(&meta_path)?;
        let n = self.meta.frame_count;
        let mismatch = |file: &str, message: String| DataError::Mismatch {
            path: dir.join(file),
            message,
        };
        if self.times_s.len() != n || self.poses.len() != n {
            return Err(mismatch(
                POSES_FILE,
                format!(
                    "{} time stamps and {} poses: expected frame_count = {n} rows (meta.toml)",
                    self.times_s.len(),
                    self.poses.len()
                ),
            ));
        }
        if let Some(w) = &self.wrenches {
            if w.len() != n {
                return Err(mismatch(
                    POSES_FILE,
                    format!("{} wrenches: expected {n} (one per frame)", w.len()),
                ));
            }
            if let Some(k) = w.iter().position(|r| r.iter().any(|x| !x.is_finite())) {
                return Err(mismatch(POSES_FILE, format!("row {k}: wrench not finite")));
            }
        }
        if let Some(l) = &self.labels {
            if l.len() != n {
                return Err(mismatch(
                    LABELS_FILE,
                    format!("{} label rows: expected {n} (one per frame)", l.len()),
                ));
            }
            let goals = self.meta.goal_names.len();
            if let Some(k) = l
                .iter()
                .position(|r| r.goal.is_some_and(|g| g >= goals) || r.axis > 5 || r.bin > 4)
            {
                return Err(mismatch(
                    LABELS_FILE,
                    format!("row {k}: expected goal < {goals} (goal_names), axis 0..=5, bin 0..=4"),
                ));
            }
        }
        let expected = n * self.frame_pixels();
        if self.frames.len() != expected {
            return Err(mismatch(
                FRAMES_FILE,
                format!(
                    "{} bytes of frames: expected {n} x {px} x {px} = {expected}",
                    self.frames.len(),
                    px = self.meta.image_px
                ),
            ));
        }
        for (k, t) in self.times_s.iter().enumerate() {
            if !t.is_finite() || (k > 0 && *t <= self.times_s[k - 1]) {
                return Err(mismatch(
                    POSES_FILE,
                    format!("row {k}: t_s = {t}: expected finite, strictly increasing time stamps"),
                ));
            }
        }
        for (k, p) in self.poses.iter().enumerate() {
            let q = p.rotation.quaternion().norm();
            let finite = p.translation.vector.iter().all(|x| x.is_finite()) && q.is_finite();
            if !finite || (q - 1.0).abs() > poses::QUATERNION_NORM_TOLERANCE {
                return Err(mismatch(
                    POSES_FILE,
                    format!("row {k}: expected a finite pose with a unit quaternion (norm {q})"),
                ));
            }
        }
        Ok(())
    }

    /// Reads and validates the trajectory folder `dir` (its name must be the meta's `id`).
    pub fn load(dir: &Path) -> Result<Trajectory, DataError> {
        let meta_path = dir.join(META_FILE);
        let meta: TrajectoryMeta = read_toml(&meta_path)?;
        meta.validate(&meta_path)?;
        if let Some(name) = dir.file_name().and_then(|n| n.to_str()) {
            if name != meta.id {
                return Err(DataError::field(
                    &meta_path,
                    "id",
                    format!("{:?}: expected the folder name {name:?}", meta.id),
                ));
            }
        }
        let frames_path = dir.join(FRAMES_FILE);
        let arr = npy::read_u8(&frames_path)?;
        let want = [meta.frame_count, meta.image_px, meta.image_px];
        if arr.shape != want {
            return Err(DataError::Mismatch {
                path: frames_path,
                message: format!(
                    "shape {:?}: expected [{}, {}, {}] (frame_count and image_px in meta.toml)",
                    arr.shape, want[0], want[1], want[2]
                ),
            });
        }
        let poses_path = dir.join(POSES_FILE);
        let table = poses::read(&poses_path)?;
        if table.times_s.len() != meta.frame_count {
            return Err(DataError::Mismatch {
                path: poses_path,
                message: format!(
                    "{} pose rows: expected one per frame, frame_count = {} (meta.toml, frames.npy)",
                    table.times_s.len(),
                    meta.frame_count
                ),
            });
        }
        let labels_path = dir.join(LABELS_FILE);
        let labels = if labels_path.is_file() {
            Some(labels::read(&labels_path, meta.goal_names.len())?)
        } else {
            None
        };
        let t = Trajectory {
            meta,
            frames: arr.data,
            times_s: table.times_s,
            poses: table.poses,
            wrenches: table.wrenches,
            labels,
        };
        t.validate(dir)?;
        Ok(t)
    }
}

/// Writes `t` into `<root>/<id>/` (creating the folders) after validating it, so nothing
/// invalid reaches the disk.
pub fn write_trajectory(root: &Path, t: &Trajectory) -> Result<(), DataError> {
    let dir = root.join(&t.meta.id);
    t.validate(&dir)?;
    std::fs::create_dir_all(&dir).map_err(|e| DataError::io(&dir, e))?;
    let px = t.meta.image_px;
    npy::write_u8(&dir.join(FRAMES_FILE), [t.len(), px, px], &t.frames)?;
    poses::write(
        &dir.join(POSES_FILE),
        &t.times_s,
        &t.poses,
        t.wrenches.as_deref(),
    )?;
    if let Some(l) = &t.labels {
        labels::write(&dir.join(LABELS_FILE), l)?;
    }
    write_toml(&dir.join(META_FILE), &t.meta)
}
