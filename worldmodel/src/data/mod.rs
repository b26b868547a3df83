//! Trajectory datasets for the world model and the policy (paper section III: frame sequences
//! with synchronised 6-DoF probe poses, in three groups, split by person).
//!
//! The twin writes them (`sonotwin dataset generate`); real recordings are converted into the
//! same layout, and [`Dataset::load`] validates everything before training sees it.
//!
//! # On-disk format (version 1)
//!
//! ```text
//! <root>/dataset.toml            the manifest
//! <root>/<id>/frames.npy         uint8 [N, H, W], numpy format 1.0, C order (H = W = image_px)
//! <root>/<id>/poses.csv          one row per frame: time and probe pose (+ wrench)
//! <root>/<id>/meta.toml          subject, split, group, goal arrivals
//! <root>/<id>/labels.csv         optional: the expert's action at each frame (DAgger data)
//! ```
//!
//! `dataset.toml` (unknown keys are errors):
//! ```toml
//! format = "sonotwin-trajectories"
//! version = 1
//! image_px = 64                  # every frame is image_px x image_px, a multiple of 8
//! frame_rate_hz = 10.0           # nominal; every trajectory has the same
//! source = "sonotwin dataset generate --seed 1"   # optional free text
//! trajectories = ["carotid_000", "thyroid_000", "random_000"]   # folder names, load order
//! ```
//!
//! `<id>/frames.npy`: the B-mode frames, single channel, rows = depth (probe +z), columns =
//! lateral (probe +x). `np.save(path, frames.astype(np.uint8))` writes it.
//!
//! `<id>/poses.csv`: header `t_s,x_m,y_m,z_m,qx,qy,qz,qw` or, with the contact wrench on the
//! probe (probe frame), `t_s,x_m,y_m,z_m,qx,qy,qz,qw,fx_n,fy_n,fz_n,tx_nm,ty_nm,tz_nm`. Row `i`
//! is frame `i`: its time stamp (s, strictly increasing, any origin) and the pose of the probe
//! (TCP: face centre, +z along the beam, +x along the array) in the phantom / patient frame, a
//! translation in metres and a unit quaternion (norm within 1e-3; normalised on load). The
//! number of rows equals the number of frames.
//!
//! `<id>/labels.csv` (optional): the expert's action at every frame, for data where the executed
//! motion is not the label (DAgger: a learner drives, the expert answers); see [`labels`].
//!
//! `<id>/meta.toml` (unknown keys are errors):
//! ```toml
//! id = "carotid_000"             # = the folder name
//! subject = "s01"                # person; a person's trajectories all go in one split
//! split = "train"                # "train" | "test"
//! group = "carotid"              # "carotid" | "thyroid" | "random"
//! task = "carotid"               # optional: the protocol (random sweeps: region started in)
//! frame_rate_hz = 10.0
//! image_px = 64
//! frame_count = 400              # = frames.npy's N = rows of poses.csv
//! seed = 12345                   # optional (0 for recordings)
//! source = "twin"                # optional free text
//! goal_names = ["bifurcation_transverse", "longitudinal"]   # optional, protocol order
//!
//! [[goal_arrivals]]              # optional, in time order: goal k reached at frame f
//! goal = 0
//! frame = 57
//!
//! [[goal_arrivals]]
//! goal = 1
//! frame = 131
//! ```
//! The goal schedule of a directed scan follows from the arrivals: at frame `f` the active goal
//! is the goal of the first arrival at or after `f` ([`Trajectory::active_goal`]), and the
//! policy's stop label is 1 exactly at arrival frames ([`Trajectory::is_arrival`]). A goal can
//! appear more than once (the scan repeats the protocol). Frames after the last arrival have no
//! active goal; they still train the world model.
//!
//! Actions are never stored: a(i->j) is derived from the absolute poses,
//! `pose_i.inverse() * pose_j` as (translation in the probe frame at i, rotation vector), see
//! [`Trajectory::relative_motion`].
//!
//! Reading one trajectory with Python and numpy:
//! ```python
//! import numpy as np, tomllib
//! root, tid = "data/twin", "carotid_000"
//! frames = np.load(f"{root}/{tid}/frames.npy")                      # uint8 [N, H, W]
//! rows = np.genfromtxt(f"{root}/{tid}/poses.csv", delimiter=",", names=True)
//! t, xyz = rows["t_s"], np.stack([rows["x_m"], rows["y_m"], rows["z_m"]], 1)
//! quat_xyzw = np.stack([rows["qx"], rows["qy"], rows["qz"], rows["qw"]], 1)
//! meta = tomllib.load(open(f"{root}/{tid}/meta.toml", "rb"))
//! assert len(frames) == len(rows) == meta["frame_count"]
//! ```
//! Converting a recording is the reverse: resample frames to `image_px` square, write them with
//! `np.save`, write the CSV with the header above, and a `meta.toml`; list the folder in
//! `dataset.toml`.

mod dataset;
mod error;
pub mod labels;
mod meta;
pub mod npy;
pub mod poses;
mod sampler;
mod trajectory;

#[cfg(test)]
mod tests;

pub use dataset::{
    rms_scales, write_manifest, Dataset, GroupSummary, MANIFEST_FILE, MIN_ACTION_SCALE,
};
pub use error::DataError;
pub use labels::{FrameLabel, LABELS_FILE};
pub use meta::{
    DatasetManifest, GoalArrival, Group, Split, TrajectoryMeta, FORMAT_NAME, FORMAT_VERSION,
};
pub use sampler::{PolicyWindow, PolicyWindowSpec, WindowSampler, WmWindow, WmWindowSpec};
pub use trajectory::{write_trajectory, Trajectory, FRAMES_FILE, META_FILE, POSES_FILE};
