//! A deployment session as a world-model dataset (`worldmodel::data`): each trial becomes a
//! trajectory of `SESSION/dataset/`, so what the arm saw can train and evaluate the models the
//! same way the twin's datasets do.
//!
//! On hardware nobody knows the true probe pose in the patient: the poses are the controller's
//! measured probe poses brought into the phantom frame through the scenario's nominal
//! `[placement]` (the registration a real set-up has), and the goal arrivals are the stops the
//! judge accepted. No contact wrenches are written (the sensor's reading is not the twin's
//! contact wrench the format describes). Trajectories are in the `test` split: deployment data
//! stays out of training unless someone moves it.

use std::path::Path;

use anyhow::{anyhow, Result};
use controllers::episode::TickRecord;
use controllers::Frame;
use nalgebra::Isometry3;
use worldmodel::data::{
    write_manifest, write_trajectory, DatasetManifest, GoalArrival, Group, Split, Trajectory,
    TrajectoryMeta,
};

/// Frames are written at this size (the shipped world model's).
pub const DATASET_IMAGE_PX: usize = 64;

/// Collects one trial's trajectory as the loop runs.
pub struct TrajectoryCollector {
    phantom_from_base: Isometry3<f64>,
    last_pose: Option<Isometry3<f64>>,
    pub frames: Vec<u8>,
    pub times_s: Vec<f64>,
    pub poses: Vec<Isometry3<f64>>,
}

impl TrajectoryCollector {
    pub fn new(base_from_phantom: Isometry3<f64>) -> Self {
        TrajectoryCollector {
            phantom_from_base: base_from_phantom.inverse(),
            last_pose: None,
            frames: Vec::new(),
            times_s: Vec::new(),
            poses: Vec::new(),
        }
    }

    pub fn on_tick(&mut self, tick: &TickRecord<'_>) {
        if let Some(s) = tick.state {
            self.last_pose = Some(s.tcp_pose);
        }
    }

    /// A frame, with the last measured pose (frames before the first state are skipped, as are
    /// frames whose time does not increase).
    pub fn on_frame(&mut self, frame: &Frame) {
        let Some(pose) = self.last_pose else { return };
        if self.times_s.last().is_some_and(|t| frame.time_s <= *t) {
            return;
        }
        self.frames
            .extend(worldmodel::imager::resize_frame(frame, DATASET_IMAGE_PX));
        self.times_s.push(frame.time_s);
        self.poses.push(self.phantom_from_base * pose);
    }

    /// The trajectory, with goal arrivals at the frames of the accepted stops (`(goal, time)`).
    pub fn finish(
        self,
        meta: TrajectoryMeta,
        accepted_stops: &[(usize, f64)],
    ) -> Option<Trajectory> {
        if self.times_s.len() < 2 {
            return None;
        }
        let times = &self.times_s;
        let goal_arrivals = accepted_stops
            .iter()
            .map(|(goal, t)| GoalArrival {
                goal: *goal,
                frame: times.partition_point(|x| x <= t).saturating_sub(1),
            })
            .collect();
        Some(Trajectory {
            meta: TrajectoryMeta {
                frame_count: times.len(),
                goal_arrivals,
                ..meta
            },
            frames: self.frames,
            times_s: self.times_s,
            poses: self.poses,
            wrenches: None,
            labels: None,
        })
    }
}

/// What the trajectory's `meta.toml` says besides its data.
pub fn trajectory_meta(
    trial: u32,
    subject: &str,
    task: crate::scenario::TaskKind,
    goal_names: &[String],
    frame_rate_hz: f64,
    source: String,
) -> TrajectoryMeta {
    TrajectoryMeta {
        id: format!("trial-{trial:03}"),
        subject: subject.to_string(),
        split: Split::Test,
        group: match task {
            crate::scenario::TaskKind::Carotid => Group::Carotid,
            crate::scenario::TaskKind::Thyroid => Group::Thyroid,
        },
        task: Some(task.name().to_lowercase()),
        frame_rate_hz,
        image_px: DATASET_IMAGE_PX,
        frame_count: 0,
        seed: 0,
        source,
        goal_names: goal_names.to_vec(),
        goal_arrivals: Vec::new(),
    }
}

/// Writes `trajectory` into `SESSION/dataset/` and rewrites the manifest to list every
/// trajectory there (so the dataset is loadable after every trial).
pub fn append(session: &Path, trajectory: &Trajectory, ids: &mut Vec<String>) -> Result<()> {
    let root = session.join("dataset");
    write_trajectory(&root, trajectory).map_err(|e| anyhow!("session dataset: {e}"))?;
    ids.push(trajectory.meta.id.clone());
    let mut manifest =
        DatasetManifest::new(DATASET_IMAGE_PX, trajectory.meta.frame_rate_hz, ids.clone());
    manifest.source = trajectory.meta.source.clone();
    write_manifest(&root, &manifest).map_err(|e| anyhow!("session dataset: {e}"))
}
