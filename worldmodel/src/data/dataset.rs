//! A whole dataset: the manifest and every trajectory, loaded and cross-checked.

use std::path::{Path, PathBuf};

use controllers::primitives::RelativeMotion;

use super::error::DataError;
use super::meta::{read_toml, write_toml, DatasetManifest, Group, Split};
use super::trajectory::Trajectory;

/// The manifest's file name.
pub const MANIFEST_FILE: &str = "dataset.toml";

/// Smallest action scale (m or rad): a dimension that never moves must not divide by zero.
pub const MIN_ACTION_SCALE: f64 = 1e-6;

#[derive(Clone, Debug, PartialEq)]
pub struct Dataset {
    pub root: PathBuf,
    pub manifest: DatasetManifest,
    pub trajectories: Vec<Trajectory>,
}

/// Counts for `sonotwin dataset info` and logs.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct GroupSummary {
    pub trajectories: usize,
    pub frames: usize,
    pub duration_s: f64,
    pub goal_arrivals: usize,
}

impl Dataset {
    /// Reads `<root>/dataset.toml` and every trajectory it lists, validating all of it.
    pub fn load(root: &Path) -> Result<Dataset, DataError> {
        let manifest_path = root.join(MANIFEST_FILE);
        let manifest: DatasetManifest = read_toml(&manifest_path)?;
        manifest.validate(&manifest_path)?;
        let mut trajectories = Vec::with_capacity(manifest.trajectories.len());
        for id in &manifest.trajectories {
            let dir = root.join(id);
            if !dir.is_dir() {
                return Err(DataError::Mismatch {
                    path: manifest_path.clone(),
                    message: format!(
                        "lists trajectory {id:?} but {} is not a folder",
                        dir.display()
                    ),
                });
            }
            let t = Trajectory::load(&dir)?;
            let meta_path = dir.join(super::trajectory::META_FILE);
            if t.meta.image_px != manifest.image_px {
                return Err(DataError::field(
                    meta_path,
                    "image_px",
                    format!(
                        "{}: expected {} as in {MANIFEST_FILE}",
                        t.meta.image_px, manifest.image_px
                    ),
                ));
            }
            let rel =
                (t.meta.frame_rate_hz - manifest.frame_rate_hz).abs() / manifest.frame_rate_hz;
            if rel > 1e-9 {
                return Err(DataError::field(
                    meta_path,
                    "frame_rate_hz",
                    format!(
                        "{}: expected {} as in {MANIFEST_FILE}",
                        t.meta.frame_rate_hz, manifest.frame_rate_hz
                    ),
                ));
            }
            trajectories.push(t);
        }
        Ok(Dataset {
            root: root.to_path_buf(),
            manifest,
            trajectories,
        })
    }

    /// The trajectories of one split.
    pub fn split(&self, s: Split) -> impl Iterator<Item = &Trajectory> {
        self.trajectories.iter().filter(move |t| t.meta.split == s)
    }

    /// Indices into `trajectories` of a split (any if `None`) and groups (any if empty).
    pub fn indices(&self, split: Option<Split>, groups: &[Group]) -> Vec<usize> {
        self.trajectories
            .iter()
            .enumerate()
            .filter(|(_, t)| split.is_none_or(|s| t.meta.split == s))
            .filter(|(_, t)| groups.is_empty() || groups.contains(&t.meta.group))
            .map(|(i, _)| i)
            .collect()
    }

    pub fn image_px(&self) -> usize {
        self.manifest.image_px
    }

    pub fn frame_rate_hz(&self) -> f64 {
        self.manifest.frame_rate_hz
    }

    /// Every one-frame step a(i->i+1) of a split (e.g. to fit the policy's
    /// `ActionCalibration` on the training split).
    pub fn step_motions(&self, s: Split) -> Vec<RelativeMotion> {
        self.split(s)
            .flat_map(|t| t.step_motions().map(RelativeMotion))
            .collect()
    }

    /// Per-dimension action scales `[x, y, z, rx, ry, rz]` (m, rad) that normalise actions for
    /// the networks: the root mean square of each component of the one-frame steps a(i->i+1)
    /// over the training split (motions are signed and centred on rest, so the RMS is their
    /// spread about zero; it weights the typical step, not the rare slip, like a standard
    /// deviation). Falls back to all trajectories when there is no training split; floored at
    /// [`MIN_ACTION_SCALE`].
    pub fn action_scales(&self) -> [f64; 6] {
        let mut steps = self.step_motions(Split::Train);
        if steps.is_empty() {
            steps = self
                .trajectories
                .iter()
                .flat_map(|t| t.step_motions().map(RelativeMotion))
                .collect();
        }
        rms_scales(steps.iter().map(|m| &m.0))
    }

    /// Counts per (group, split), in `Group::ALL` x (train, test) order, skipping empty ones.
    pub fn summary(&self) -> Vec<(Group, Split, GroupSummary)> {
        let mut out = Vec::new();
        for g in Group::ALL {
            for s in [Split::Train, Split::Test] {
                let mut sum = GroupSummary::default();
                for t in self
                    .trajectories
                    .iter()
                    .filter(|t| t.meta.group == g && t.meta.split == s)
                {
                    sum.trajectories += 1;
                    sum.frames += t.len();
                    sum.duration_s += t.duration_s();
                    sum.goal_arrivals += t.meta.goal_arrivals.len();
                }
                if sum.trajectories > 0 {
                    out.push((g, s, sum));
                }
            }
        }
        out
    }

    /// Total frames.
    pub fn frame_count(&self) -> usize {
        self.trajectories.iter().map(Trajectory::len).sum()
    }
}

/// RMS per component, floored at [`MIN_ACTION_SCALE`].
pub fn rms_scales<'a>(steps: impl Iterator<Item = &'a [f64; 6]>) -> [f64; 6] {
    let mut sum = [0.0f64; 6];
    let mut n = 0usize;
    for a in steps {
        for d in 0..6 {
            sum[d] += a[d] * a[d];
        }
        n += 1;
    }
    let mut out = [MIN_ACTION_SCALE; 6];
    if n > 0 {
        for d in 0..6 {
            out[d] = (sum[d] / n as f64).sqrt().max(MIN_ACTION_SCALE);
        }
    }
    out
}

/// Writes `<root>/dataset.toml` after validating it (write the trajectories with
/// [`super::write_trajectory`]).
pub fn write_manifest(root: &Path, manifest: &DatasetManifest) -> Result<(), DataError> {
    let path = root.join(MANIFEST_FILE);
    manifest.validate(&path)?;
    std::fs::create_dir_all(root).map_err(|e| DataError::io(root, e))?;
    write_toml(&path, manifest)
}
