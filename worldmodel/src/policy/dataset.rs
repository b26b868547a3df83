//! Labelled training windows for the policy, cut from latent trajectories.
//!
//! The policy never sees pixels: the integrator encodes each recording's frames with the frozen
//! VAE and hands over latents, per-frame relative motions and goal arrivals. A window at frame t
//! holds the c context latents ending at t, the c relative actions that led into them, and the
//! labels of the H steps t, t+s, .., t+(H-1)s (s = `stride_frames`).

use controllers::primitives::{ActionCalibration, RelativeMotion};
use tch::{Device, Kind, Tensor};

use super::labels::{check_arrivals, composed_motion, frame_labels, normalised, StepLabel};
use super::{PolicyError, AXES};

/// One demonstration in latent space.
pub struct PolicyTrajectory {
    /// Latents `[N, C, h, w]` (VAE mean times the scale factor), any device (kept on CPU).
    pub latents: Tensor,
    /// `motions[i]` = a(i -> i+1) in the probe frame at i (N - 1 entries).
    pub motions: Vec<RelativeMotion>,
    /// `(goal, frame)`: frame at which goal k of the task was reached, goals 0, 1, .. in order.
    pub goal_arrivals: Vec<(usize, usize)>,
    /// Index of the task's goal 0 in the goal bank (banks may hold several tasks' goals).
    pub goal_offset: usize,
    /// Number of goals of the task (the recording's `goal_names`); 0 = one more than the largest
    /// goal in `goal_arrivals`.
    pub goal_count: usize,
    /// The expert's label at each frame where it was asked rather than followed (DAgger data,
    /// `labels.csv`); `None`: labels follow from `motions` and `goal_arrivals`.
    pub expert_labels: Option<Vec<Option<StepLabel>>>,
}

impl PolicyTrajectory {
    /// From a dataset trajectory and its frames' latents `[N, C, h, w]` (encoded by the caller
    /// with the frozen VAE).
    pub fn from_data(
        t: &crate::data::Trajectory,
        latents: Tensor,
        goal_offset: usize,
    ) -> Result<Self, PolicyError> {
        let n = latents.size().first().copied().unwrap_or(0) as usize;
        if n != t.len() {
            return Err(PolicyError::Data(format!(
                "trajectory {}: {n} latents for {} frames",
                t.meta.id,
                t.len()
            )));
        }
        Ok(PolicyTrajectory {
            latents,
            motions: t.step_motions().map(RelativeMotion).collect(),
            goal_arrivals: t
                .meta
                .goal_arrivals
                .iter()
                .map(|a| (a.goal, a.frame))
                .collect(),
            goal_offset,
            goal_count: t.meta.goal_names.len(),
            expert_labels: t.labels.as_ref().map(|l| {
                l.iter()
                    .map(|f| {
                        f.goal.map(|goal| StepLabel {
                            axis: f.axis as usize,
                            bin: f.bin as usize,
                            stop: f.stop,
                            goal,
                        })
                    })
                    .collect()
            }),
        })
    }

    /// The task's number of goals.
    pub fn task_goals(&self) -> usize {
        if self.goal_count > 0 {
            self.goal_count
        } else {
            self.goal_arrivals
                .iter()
                .map(|a| a.0 + 1)
                .max()
                .unwrap_or(0)
        }
    }
}

#[derive(Clone, Debug)]
struct Window {
    traj: usize,
    frame: usize,
    context_rows: Vec<i64>,
    prev_actions: Vec<[f32; AXES]>,
    /// H labels; `None` past the task's end (masked).
    steps: Vec<Option<StepLabel>>,
    goal_offset: usize,
    goal_count: usize,
}

/// The labelled windows of a set of trajectories.
pub struct PolicyDataset {
    latents: Tensor,
    windows: Vec<Window>,
    context_frames: usize,
    horizon: usize,
    latent_shape: [i64; 3],
}

/// A batch of windows, as tensors on one device.
pub struct PolicyBatch {
    /// `[B, c, C, h, w]` context latents, oldest first.
    pub latents: Tensor,
    /// `[B, c, 6]` previous relative actions a(f-s -> f) into each context frame, normalised by
    /// the calibration scales (zero before the recording starts).
    pub prev_actions: Tensor,
    /// `[B, H]` int64: bank index of the goal scheduled at each horizon step.
    pub goal_index: Tensor,
    /// `[B, H]` int64 dominant-axis labels.
    pub axis: Tensor,
    /// `[B, H]` int64 bin labels of the dominant axis.
    pub bin: Tensor,
    /// `[B, H]` float 1 where a goal arrival falls on the step.
    pub stop: Tensor,
    /// `[B, H]` float 1 where the step is inside the task (0 past its last goal).
    pub valid: Tensor,
    /// `[B]` int64: one past the bank index of the window's task's last goal.
    pub goal_end: Tensor,
}

impl PolicyDataset {
    /// Cuts every window of every trajectory: frames t from 0 up to the last goal arrival whose
    /// first horizon step has a label.
    pub fn new(
        trajectories: &[PolicyTrajectory],
        cal: &ActionCalibration,
        context_frames: usize,
        horizon: usize,
        stride_frames: usize,
    ) -> Result<Self, PolicyError> {
        if trajectories.is_empty() {
            return Err(PolicyError::Data("no trajectories".into()));
        }
        if context_frames == 0 || horizon == 0 || stride_frames == 0 {
            return Err(PolicyError::Data(
                "context_frames, horizon and stride_frames must be >= 1".into(),
            ));
        }
        let mut all = Vec::with_capacity(trajectories.len());
        let mut windows = Vec::new();
        let mut base = 0i64;
        let mut shape: Option<[i64; 3]> = None;
        for (ti, t) in trajectories.iter().enumerate() {
            let size = t.latents.size();
            if size.len() != 4 {
                return Err(PolicyError::Data(format!(
                    "trajectory {ti}: latents have shape {size:?}, expected [N, C, h, w]"
                )));
            }
            let s = [size[1], size[2], size[3]];
            if let Some(prev) = shape {
                if prev != s {
                    return Err(PolicyError::Data(format!(
                        "trajectory {ti}: latent shape {s:?} differs from {prev:?}"
                    )));
                }
            }
            shape = Some(s);
            let n = size[0] as usize;
            if t.motions.len() + 1 != n {
                return Err(PolicyError::Data(format!(
                    "trajectory {ti}: {} motions for {n} frames, expected {}",
                    t.motions.len(),
                    n.saturating_sub(1)
                )));
            }
            check_arrivals(&t.goal_arrivals, n, t.task_goals())
                .map_err(|e| PolicyError::Data(format!("trajectory {ti}: {e}")))?;
            let (labels, last_frame) = match &t.expert_labels {
                Some(l) if l.len() != n => {
                    return Err(PolicyError::Data(format!(
                        "trajectory {ti}: {} expert labels for {n} frames",
                        l.len()
                    )))
                }
                // Asked of the expert at every frame the learner visited: all of them count.
                Some(l) => (l.clone(), n - 1),
                None => {
                    let Some(&(_, last_arrival)) = t.goal_arrivals.last() else {
                        // A recording without goals (random sweeps) has nothing to imitate.
                        continue;
                    };
                    (
                        frame_labels(cal, &t.motions, &t.goal_arrivals, n, stride_frames),
                        last_arrival,
                    )
                }
            };
            let k = t.task_goals();
            for frame in 0..=last_frame {
                let steps: Vec<Option<StepLabel>> = (0..horizon)
                    .map(|h| labels.get(frame + h * stride_frames).copied().flatten())
                    .collect();
                if steps[0].is_none() {
                    continue;
                }
                let mut rows = Vec::with_capacity(context_frames);
                let mut prev = Vec::with_capacity(context_frames);
                for i in 0..context_frames {
                    let back = (context_frames - 1 - i) * stride_frames;
                    let f = frame.saturating_sub(back);
                    rows.push(base + f as i64);
                    let into = if frame >= back + stride_frames {
                        normalised(
                            cal,
                            &composed_motion(&t.motions, f - stride_frames, stride_frames),
                        )
                    } else {
                        [0.0; AXES]
                    };
                    prev.push(into);
                }
                windows.push(Window {
                    traj: ti,
                    frame,
                    context_rows: rows,
                    prev_actions: prev,
                    steps,
                    goal_offset: t.goal_offset,
                    goal_count: k,
                });
            }
            all.push(t.latents.to_device(Device::Cpu).to_kind(Kind::Float));
            base += n as i64;
        }
        if windows.is_empty() {
            return Err(PolicyError::Data(
                "no labelled windows: no trajectory has goal arrivals".into(),
            ));
        }
        Ok(PolicyDataset {
            latents: Tensor::cat(&all, 0),
            windows,
            context_frames,
            horizon,
            latent_shape: shape.unwrap_or([4, 8, 8]),
        })
    }

    pub fn len(&self) -> usize {
        self.windows.len()
    }

    pub fn is_empty(&self) -> bool {
        self.windows.is_empty()
    }

    pub fn context_frames(&self) -> usize {
        self.context_frames
    }

    pub fn horizon(&self) -> usize {
        self.horizon
    }

    /// `[C, h, w]` of the latents.
    pub fn latent_shape(&self) -> [i64; 3] {
        self.latent_shape
    }

    /// (trajectory index, frame) of window `i`.
    pub fn window_origin(&self, i: usize) -> (usize, usize) {
        (self.windows[i].traj, self.windows[i].frame)
    }

    /// Stacks windows `indices` into a batch on `device`.
    pub fn batch(&self, indices: &[usize], device: Device) -> PolicyBatch {
        let b = indices.len() as i64;
        let c = self.context_frames as i64;
        let h = self.horizon;
        let [lc, lh, lw] = self.latent_shape;
        let mut rows = Vec::with_capacity(indices.len() * self.context_frames);
        let mut prev = Vec::with_capacity(indices.len() * self.context_frames * AXES);
        let mut goal = Vec::with_capacity(indices.len() * h);
        let mut axis = Vec::with_capacity(indices.len() * h);
        let mut bin = Vec::with_capacity(indices.len() * h);
        let mut stop = Vec::with_capacity(indices.len() * h);
        let mut valid = Vec::with_capacity(indices.len() * h);
        let mut goal_end = Vec::with_capacity(indices.len());
        for &i in indices {
            let w = &self.windows[i];
            rows.extend_from_slice(&w.context_rows);
            for a in &w.prev_actions {
                prev.extend_from_slice(a);
            }
            let mut last_goal = w.steps[0].map(|s| s.goal).unwrap_or(0);
            for s in &w.steps {
                match s {
                    Some(s) => {
                        last_goal = s.goal;
                        goal.push((w.goal_offset + s.goal) as i64);
                        axis.push(s.axis as i64);
                        bin.push(s.bin as i64);
                        stop.push(if s.stop { 1f32 } else { 0.0 });
                        valid.push(1f32);
                    }
                    None => {
                        goal.push((w.goal_offset + last_goal) as i64);
                        axis.push(0);
                        bin.push(2);
                        stop.push(0.0);
                        valid.push(0.0);
                    }
                }
            }
            goal_end.push((w.goal_offset + w.goal_count) as i64);
        }
        let rows = Tensor::from_slice(&rows);
        let latents = self
            .latents
            .index_select(0, &rows)
            .view([b, c, lc, lh, lw])
            .to_device(device);
        let hh = h as i64;
        PolicyBatch {
            latents,
            prev_actions: Tensor::from_slice(&prev)
                .view([b, c, AXES as i64])
                .to_device(device),
            goal_index: Tensor::from_slice(&goal).view([b, hh]).to_device(device),
            axis: Tensor::from_slice(&axis).view([b, hh]).to_device(device),
            bin: Tensor::from_slice(&bin).view([b, hh]).to_device(device),
            stop: Tensor::from_slice(&stop).view([b, hh]).to_device(device),
            valid: Tensor::from_slice(&valid).view([b, hh]).to_device(device),
            goal_end: Tensor::from_slice(&goal_end).to_device(device),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::policy::testutil::{synthetic_trajectories, test_calibration, ToyWorld};

    #[test]
    fn windows_and_batch_shapes() {
        let world = ToyWorld::new(8, 3);
        let trajs = synthetic_trajectories(&world, 3, 11);
        let cal = test_calibration();
        let ds = PolicyDataset::new(&trajs, &cal, 4, 3, 1).unwrap();
        assert!(ds.len() > 10);
        let b = ds.batch(&[0, 1, ds.len() - 1], Device::Cpu);
        assert_eq!(b.latents.size(), vec![3, 4, 4, 8, 8]);
        assert_eq!(b.prev_actions.size(), vec![3, 4, 6]);
        assert_eq!(b.goal_index.size(), vec![3, 3]);
        assert_eq!(b.axis.size(), vec![3, 3]);
        // Window 0 starts the recording: its context repeats frame 0 and has no previous actions.
        let first = b.latents.get(0);
        let diff = (first.get(0) - first.get(3)).abs().max().double_value(&[]);
        assert_eq!(diff, 0.0);
        assert_eq!(
            b.prev_actions
                .get(0)
                .abs()
                .sum(Kind::Float)
                .double_value(&[]),
            0.0
        );
        // The last window ends on the last goal's arrival: a stop on step 0, masked after.
        assert_eq!(b.stop.double_value(&[2, 0]), 1.0);
        assert_eq!(b.valid.double_value(&[2, 1]), 0.0);
        assert_eq!(b.goal_end.int64_value(&[0]), 2);
    }

    #[test]
    fn expert_labels_replace_the_pose_labels() {
        let world = ToyWorld::new(8, 3);
        let mut trajs = synthetic_trajectories(&world, 1, 5);
        let cal = test_calibration();
        let n = trajs[0].motions.len() + 1;
        let plain = PolicyDataset::new(&trajs, &cal, 4, 2, 1).unwrap();
        // The expert says: large -y everywhere, stop at frame 3, nothing after frame n - 3.
        trajs[0].expert_labels = Some(
            (0..n)
                .map(|f| {
                    (f < n - 2).then_some(StepLabel {
                        axis: 1,
                        bin: 0,
                        stop: f == 3,
                        goal: 0,
                    })
                })
                .collect(),
        );
        let ds = PolicyDataset::new(&trajs, &cal, 4, 2, 1).unwrap();
        assert_eq!(ds.len(), n - 2);
        assert_ne!(ds.len(), plain.len());
        let all: Vec<usize> = (0..ds.len()).collect();
        let b = ds.batch(&all, Device::Cpu);
        assert_eq!(
            b.axis.sum(Kind::Int64).int64_value(&[]),
            2 * (n as i64 - 2) - 1
        );
        assert_eq!(b.bin.double_value(&[0, 0]), 0.0);
        assert_eq!(b.stop.double_value(&[3, 0]), 1.0);
        assert_eq!(b.stop.double_value(&[2, 1]), 1.0);
        assert_eq!(b.stop.sum(Kind::Float).double_value(&[]), 2.0);
        // The last window's second step is past the labelled frames: masked.
        assert_eq!(b.valid.double_value(&[n as i64 - 3, 1]), 0.0);
        trajs[0].expert_labels.as_mut().unwrap().pop();
        let e = PolicyDataset::new(&trajs, &cal, 4, 2, 1)
            .err()
            .unwrap()
            .to_string();
        assert!(e.contains("expert labels for"), "{e}");
    }

    #[test]
    fn mismatched_motions_are_reported() {
        let world = ToyWorld::new(8, 3);
        let mut trajs = synthetic_trajectories(&world, 1, 5);
        trajs[0].motions.pop();
        let e = PolicyDataset::new(&trajs, &test_calibration(), 4, 3, 1)
            .err()
            .unwrap()
            .to_string();
        assert!(e.contains("motions for"), "{e}");
    }
}
