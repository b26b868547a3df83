//! Visual-policy datasets: one row per decision, as the learner would have seen it in the loop
//! (the 64 px frame and the measured motion since the last decision) with the labeller's answer
//! (hard label, every candidate's gain, the stop label, the goal's error terms).
//!
//! On disk a dataset is a folder: `steps.safetensors` (`frames`: u8 `[N, 64*64]`; `table`: f32
//! `[N, COLUMNS]`, columns in [`Col`] order) and `dataset.toml` ([`Manifest`]). Rows of one
//! trajectory are consecutive and in decision order; the inputs of a row (its frame difference,
//! its motion cue) are rebuilt from the rows before it by [`super::features::History`], exactly
//! as the policy builds them online.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use tch::{Device, Kind, Tensor};

use super::features::{fill_image, FeatureConfig, History, IMAGE_CHANNELS, IMAGE_PX, VECTOR_DIM};
use super::net::AUX_DIM;
use super::VisualError;
use crate::checkpoint::{read_config, read_tensors, write_config, write_tensors};

/// Layout version of visual datasets.
pub const VERSION: u32 = 1;
const PIXELS: usize = IMAGE_PX * IMAGE_PX;

/// Stop labels: positive inside the goal region, negative outside, ignored in the band around
/// the tolerance boundary (where neither answer is clearly right from a frame).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct StopBand {
    /// Reached and below this distance: stop (positive).
    pub inside_below: f64,
    /// Above this distance, or not reached below `inside_below`: keep moving (negative).
    pub outside_above: f64,
}

impl Default for StopBand {
    fn default() -> Self {
        StopBand {
            inside_below: 0.7,
            outside_above: 1.3,
        }
    }
}

/// A stop label.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum StopLabel {
    Stop,
    Move,
    /// In the band: no stop loss.
    Ignore,
}

impl StopBand {
    /// The label of a state whose verdict is `reached` at `distance` (1.0 = the tolerance).
    pub fn label(&self, reached: bool, distance: f64) -> StopLabel {
        if distance < self.inside_below {
            if reached {
                StopLabel::Stop
            } else {
                // Inside the ellipsoid but a hard condition fails (target not in the slab,
                // thyroid still in goal 2's slab): not a goal, whatever the distance says.
                StopLabel::Move
            }
        } else if distance <= self.outside_above {
            StopLabel::Ignore
        } else {
            StopLabel::Move
        }
    }
}

/// One recorded decision.
#[derive(Clone, Debug, PartialEq)]
pub struct Step {
    /// The frame at `IMAGE_PX`, row-major.
    pub pixels: Vec<u8>,
    /// Measured motion since the previous decision, in [`super::features::motion_units`].
    pub motion: [f32; 6],
    pub goal: u8,
    /// The labeller's hard answer (a stop or a hold is axis x, bin none).
    pub axis: u8,
    pub bin: u8,
    pub stop: StopLabel,
    /// The goal's distance at the decision.
    pub distance: f32,
    /// Gain of every `(axis, bin)` (row-major 6 x 5); NaN where not scored.
    pub gains: [f32; 30],
    /// The goal's first error terms over their tolerances (clamped to +-5).
    pub aux: [f32; AUX_DIM],
}

/// Table columns.
#[derive(Clone, Copy)]
#[repr(usize)]
pub enum Col {
    Trajectory = 0,
    Motion = 1,
    Goal = 7,
    Axis = 8,
    Bin = 9,
    Stop = 10,
    Distance = 11,
    Gains = 12,
    Aux = 42,
}
/// Columns of the table.
pub const COLUMNS: usize = 42 + AUX_DIM;

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Manifest {
    pub kind: String,
    pub version: u32,
    pub image_px: usize,
    pub trajectories: usize,
    pub steps: usize,
    pub task: String,
    pub goal_count: usize,
    pub features: FeatureConfig,
    /// The command (and seed) that made it.
    pub source: String,
}

/// A dataset in memory: trajectories of steps.
#[derive(Clone, Debug, Default)]
pub struct VisualDataset {
    pub task: String,
    pub goal_count: usize,
    pub source: String,
    pub trajectories: Vec<Vec<Step>>,
}

fn steps_path(dir: &Path) -> PathBuf {
    dir.join("steps.safetensors")
}

fn manifest_path(dir: &Path) -> PathBuf {
    dir.join("dataset.toml")
}

impl VisualDataset {
    pub fn len(&self) -> usize {
        self.trajectories.iter().map(Vec::len).sum()
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Writes the folder `dir` (created; existing files of a dataset are replaced).
    pub fn save(&self, dir: &Path, features: &FeatureConfig) -> Result<(), VisualError> {
        let n = self.len();
        let mut frames = Vec::with_capacity(n * PIXELS);
        let mut table = Vec::with_capacity(n * COLUMNS);
        for (t, traj) in self.trajectories.iter().enumerate() {
            for s in traj {
                if s.pixels.len() != PIXELS {
                    return Err(VisualError::Data(format!(
                        "a step of trajectory {t} has {} pixels, expected {PIXELS}",
                        s.pixels.len()
                    )));
                }
                frames.extend_from_slice(&s.pixels);
                table.push(t as f32);
                table.extend_from_slice(&s.motion);
                table.push(f32::from(s.goal));
                table.push(f32::from(s.axis));
                table.push(f32::from(s.bin));
                table.push(match s.stop {
                    StopLabel::Stop => 1.0,
                    StopLabel::Move => 0.0,
                    StopLabel::Ignore => -1.0,
                });
                table.push(s.distance);
                table.extend_from_slice(&s.gains);
                table.extend_from_slice(&s.aux);
            }
        }
        let n = n as i64;
        write_tensors(
            &steps_path(dir),
            &[
                (
                    "frames".into(),
                    Tensor::from_slice(&frames).view([n, PIXELS as i64]),
                ),
                (
                    "table".into(),
                    Tensor::from_slice(&table).view([n, COLUMNS as i64]),
                ),
            ],
        )?;
        write_config(
            &manifest_path(dir),
            &Manifest {
                kind: "visual_dataset".into(),
                version: VERSION,
                image_px: IMAGE_PX,
                trajectories: self.trajectories.len(),
                steps: self.len(),
                task: self.task.clone(),
                goal_count: self.goal_count,
                features: features.clone(),
                source: self.source.clone(),
            },
        )?;
        Ok(())
    }

    /// Reads a folder written by [`VisualDataset::save`], checking its manifest and shapes.
    pub fn load(dir: &Path) -> Result<Self, VisualError> {
        let mpath = manifest_path(dir);
        let m: Manifest = read_config(&mpath)?;
        let bad = |detail: String| VisualError::Dataset {
            path: mpath.display().to_string(),
            detail,
        };
        if m.kind != "visual_dataset" || m.version != VERSION {
            return Err(bad(format!(
                "kind {:?} version {}: expected \"visual_dataset\" version {VERSION}",
                m.kind, m.version
            )));
        }
        if m.image_px != IMAGE_PX {
            return Err(bad(format!(
                "image_px = {}: expected {IMAGE_PX}",
                m.image_px
            )));
        }
        let spath = steps_path(dir);
        let tensors = read_tensors(&spath)?;
        let get = |name: &str| {
            tensors
                .iter()
                .find(|(k, _)| k == name)
                .map(|(_, t)| t.shallow_clone())
                .ok_or_else(|| VisualError::Dataset {
                    path: spath.display().to_string(),
                    detail: format!("no tensor `{name}`"),
                })
        };
        let frames_t = get("frames")?;
        let table_t = get("table")?;
        let n = m.steps as i64;
        if frames_t.size() != [n, PIXELS as i64] || frames_t.kind() != Kind::Uint8 {
            return Err(VisualError::Dataset {
                path: spath.display().to_string(),
                detail: format!(
                    "`frames` is {:?} {:?}, expected Uint8 [{n}, {PIXELS}] (dataset.toml says {n} steps)",
                    frames_t.kind(),
                    frames_t.size()
                ),
            });
        }
        if table_t.size() != [n, COLUMNS as i64] || table_t.kind() != Kind::Float {
            return Err(VisualError::Dataset {
                path: spath.display().to_string(),
                detail: format!(
                    "`table` is {:?} {:?}, expected Float [{n}, {COLUMNS}]",
                    table_t.kind(),
                    table_t.size()
                ),
            });
        }
        let frames = Vec::<u8>::try_from(frames_t.flatten(0, -1))?;
        let table = Vec::<f32>::try_from(table_t.flatten(0, -1))?;
        let mut trajectories: Vec<Vec<Step>> = Vec::new();
        let mut last_traj = -1f32;
        for i in 0..m.steps {
            let r = &table[i * COLUMNS..(i + 1) * COLUMNS];
            if r[Col::Trajectory as usize] != last_traj {
                trajectories.push(Vec::new());
                last_traj = r[Col::Trajectory as usize];
            }
            let mut motion = [0f32; 6];
            motion.copy_from_slice(&r[Col::Motion as usize..Col::Motion as usize + 6]);
            let mut gains = [0f32; 30];
            gains.copy_from_slice(&r[Col::Gains as usize..Col::Gains as usize + 30]);
            let mut aux = [0f32; AUX_DIM];
            aux.copy_from_slice(&r[Col::Aux as usize..Col::Aux as usize + AUX_DIM]);
            let goal = r[Col::Goal as usize];
            let (axis, bin) = (r[Col::Axis as usize], r[Col::Bin as usize]);
            if !(0.0..m.goal_count.max(1) as f32).contains(&goal)
                || !(0.0..6.0).contains(&axis)
                || !(0.0..5.0).contains(&bin)
            {
                return Err(VisualError::Dataset {
                    path: spath.display().to_string(),
                    detail: format!(
                        "row {i}: goal {goal}, axis {axis}, bin {bin}: expected goal < {}, axis < 6, bin < 5",
                        m.goal_count
                    ),
                });
            }
            let stop = match r[Col::Stop as usize] {
                v if v > 0.5 => StopLabel::Stop,
                v if v < -0.5 => StopLabel::Ignore,
                _ => StopLabel::Move,
            };
            trajectories.last_mut().expect("pushed above").push(Step {
                pixels: frames[i * PIXELS..(i + 1) * PIXELS].to_vec(),
                motion,
                goal: goal as u8,
                axis: axis as u8,
                bin: bin as u8,
                stop,
                distance: r[Col::Distance as usize],
                gains,
                aux,
            });
        }
        Ok(VisualDataset {
            task: m.task,
            goal_count: m.goal_count,
            source: m.source,
            trajectories,
        })
    }
}

/// The rows of one or more datasets flattened for training: per row, where its lagged frame
/// is and its vector features, replayed through [`History`] as the policy would have built them.
pub struct Flattened<'a> {
    pub steps: Vec<&'a Step>,
    /// Index (into `steps`) of the frame each row is differenced with.
    pub lag: Vec<usize>,
    /// `[rows * VECTOR_DIM]`.
    pub vectors: Vec<f32>,
}

impl<'a> Flattened<'a> {
    pub fn new(datasets: &[&'a VisualDataset], features: &FeatureConfig) -> Self {
        let mut steps = Vec::new();
        let mut lag = Vec::new();
        let mut vectors = Vec::new();
        let mut vector = vec![0f32; VECTOR_DIM];
        for d in datasets {
            for traj in &d.trajectories {
                let start = steps.len();
                let mut h = History::new(features.clone());
                for (k, s) in traj.iter().enumerate() {
                    // Only the vector part is kept; the image is rebuilt per batch from `lag`.
                    h.push(Vec::new(), s.motion);
                    h.write_vector(usize::from(s.goal), &mut vector);
                    vectors.extend_from_slice(&vector);
                    lag.push(start + k - k.min(features.diff_lag));
                    steps.push(s);
                }
            }
        }
        Flattened {
            steps,
            lag,
            vectors,
        }
    }

    pub fn len(&self) -> usize {
        self.steps.len()
    }

    pub fn is_empty(&self) -> bool {
        self.steps.is_empty()
    }

    /// The network inputs of `rows`: `([B, 2, 64, 64], [B, VECTOR_DIM])`.
    pub fn inputs(&self, rows: &[usize], device: Device) -> (Tensor, Tensor) {
        let b = rows.len();
        let mut image = vec![0f32; b * IMAGE_CHANNELS * PIXELS];
        let mut vector = Vec::with_capacity(b * VECTOR_DIM);
        for (j, &i) in rows.iter().enumerate() {
            let out = &mut image[j * IMAGE_CHANNELS * PIXELS..(j + 1) * IMAGE_CHANNELS * PIXELS];
            fill_image(&self.steps[i].pixels, &self.steps[self.lag[i]].pixels, out);
            vector.extend_from_slice(&self.vectors[i * VECTOR_DIM..(i + 1) * VECTOR_DIM]);
        }
        let b = b as i64;
        (
            Tensor::from_slice(&image)
                .view([b, IMAGE_CHANNELS as i64, IMAGE_PX as i64, IMAGE_PX as i64])
                .to_device(device),
            Tensor::from_slice(&vector)
                .view([b, VECTOR_DIM as i64])
                .to_device(device),
        )
    }
}

/// Soft action targets of a step (row-major 6 x 5, summing to one): `1 - spread` on the hard
/// answer, `spread` shared among the other candidates whose gain is positive and within
/// `tie_margin` of the answer's; a stop or a hold keeps its one-hot.
pub fn soft_target(step: &Step, spread: f32, tie_margin: f32) -> [f32; 30] {
    let mut q = [0f32; 30];
    let hard = usize::from(step.axis) * 5 + usize::from(step.bin);
    let g0 = step.gains[hard];
    if step.bin == 2 || !g0.is_finite() {
        q[hard] = 1.0;
        return q;
    }
    let ties: Vec<usize> = (0..30)
        .filter(|&i| {
            let g = step.gains[i];
            i != hard && g.is_finite() && g > 0.0 && g >= g0 - tie_margin
        })
        .collect();
    if ties.is_empty() {
        q[hard] = 1.0;
        return q;
    }
    q[hard] = 1.0 - spread;
    for i in &ties {
        q[*i] = spread / ties.len() as f32;
    }
    q
}

#[cfg(test)]
mod tests {
    use super::*;

    fn step(goal: u8, axis: u8, bin: u8, stop: StopLabel, shade: u8) -> Step {
        let mut gains = [f32::NAN; 30];
        gains[usize::from(axis) * 5 + usize::from(bin)] = 0.3;
        gains[1] = 0.28;
        Step {
            pixels: vec![shade; PIXELS],
            motion: [0.1, 0.0, 0.0, 0.0, 0.0, -0.2],
            goal,
            axis,
            bin,
            stop,
            distance: 2.5,
            gains,
            aux: [0.5, -1.0, 0.0, 2.0],
        }
    }

    #[test]
    fn stop_bands_label_inside_outside_and_ignore_the_boundary() {
        let b = StopBand::default();
        assert_eq!(b.label(true, 0.5), StopLabel::Stop);
        assert_eq!(
            b.label(false, 0.5),
            StopLabel::Move,
            "a hard condition fails"
        );
        assert_eq!(b.label(true, 0.95), StopLabel::Ignore);
        assert_eq!(b.label(false, 1.2), StopLabel::Ignore);
        assert_eq!(b.label(false, 1.31), StopLabel::Move);
        assert_eq!(
            b.label(true, 0.7),
            StopLabel::Ignore,
            "the band is closed below"
        );
    }

    #[test]
    fn save_load_round_trip_and_bad_manifest() {
        let d = VisualDataset {
            task: "carotid".into(),
            goal_count: 2,
            source: "test".into(),
            trajectories: vec![
                vec![
                    step(0, 0, 4, StopLabel::Move, 10),
                    step(0, 1, 0, StopLabel::Ignore, 20),
                ],
                vec![step(1, 5, 3, StopLabel::Stop, 30)],
            ],
        };
        let dir = tempfile::tempdir().unwrap();
        d.save(dir.path(), &FeatureConfig::default()).unwrap();
        let back = VisualDataset::load(dir.path()).unwrap();
        assert_eq!(back.trajectories.len(), 2);
        assert_eq!(back.len(), 3);
        let (a, b) = (&d.trajectories[0][1], &back.trajectories[0][1]);
        assert_eq!(a.pixels, b.pixels);
        assert_eq!(
            (a.axis, a.bin, a.stop, a.goal),
            (b.axis, b.bin, b.stop, b.goal)
        );
        assert_eq!(a.aux, b.aux);
        assert!(b.gains[0].is_nan() && b.gains[5] == 0.3);
        let text = std::fs::read_to_string(dir.path().join("dataset.toml")).unwrap();
        std::fs::write(
            dir.path().join("dataset.toml"),
            text.replace("steps = 3", "steps = 4"),
        )
        .unwrap();
        let e = VisualDataset::load(dir.path()).unwrap_err().to_string();
        assert!(e.contains("frames") && e.contains("4"), "{e}");
    }

    #[test]
    fn flattened_rows_lag_within_their_trajectory() {
        let d = VisualDataset {
            task: "carotid".into(),
            goal_count: 2,
            source: String::new(),
            trajectories: vec![
                (0..7)
                    .map(|k| step(0, 0, 4, StopLabel::Move, k * 10))
                    .collect(),
                (0..3).map(|k| step(1, 0, 4, StopLabel::Move, k)).collect(),
            ],
        };
        let f = Flattened::new(&[&d], &FeatureConfig::default());
        assert_eq!(f.len(), 10);
        assert_eq!(f.lag[6], 1, "5 decisions back");
        assert_eq!(f.lag[3], 0, "the oldest frame of the trajectory");
        assert_eq!(f.lag[9], 7, "never into the previous trajectory");
        // Goal one-hot of the second trajectory; motion summed over its own 3 rows only.
        let v = &f.vectors[9 * VECTOR_DIM..10 * VECTOR_DIM];
        assert!((v[0] - 0.3).abs() < 1e-6 && v[7] == 1.0);
        let (img, vec) = f.inputs(&[6, 9], Device::Cpu);
        assert_eq!(img.size(), [2, 2, 64, 64]);
        assert_eq!(vec.size(), [2, VECTOR_DIM as i64]);
    }

    #[test]
    fn soft_targets_share_among_ties() {
        let s = step(0, 0, 4, StopLabel::Move, 0);
        let q = soft_target(&s, 0.2, 0.05);
        assert!((q[4] - 0.8).abs() < 1e-6 && (q[1] - 0.2).abs() < 1e-6);
        assert!((q.iter().sum::<f32>() - 1.0).abs() < 1e-6);
        let hold = step(0, 0, 2, StopLabel::Stop, 0);
        assert_eq!(soft_target(&hold, 0.2, 0.05)[2], 1.0);
    }
}
