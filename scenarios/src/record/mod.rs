//! Rerun recordings of trials: the whole closed loop of each trial in one place.
//!
//! One [`Recording`] (a Rerun stream to an `.rrd` file, a spawned viewer or a running one) is
//! shared by every trial of a campaign; each trial logs through its own [`TrialRecorder`] under
//! `trials/{index}/`, so trials running in parallel never share state. Nothing here uses the
//! stream's thread-local clock: every row carries its own `sim_time` (trial clock, seconds) and
//! `step` (decisions taken so far) — rayon may run two trials on one thread, and a shared
//! "current time" would mix them up.
//!
//! Layout under `trials/{index}/` (rates are [`RecordRates`]' defaults, trial time):
//! - `info`: scenario, subject, seed and goals (static text).
//! - `world` (the arm's `base` frame, z up): `arm/<link>` the URDF's visual primitives (static)
//!   moved by the link's transform (30 Hz, a row only when the link moved); `probe`, the TCP
//!   (axes, lens footprint) with `probe/image_plane`, a quad in the probe's x-z plane textured
//!   with the current B-mode image (at most `texture_hz`, 1 Hz); `contact`, the contact point and the force the probe
//!   applies to the tissue as an arrow whose tip is the contact point (1 N =
//!   [`FORCE_ARROW_M_PER_N`], 30 Hz, empty without contact); `goal`, the active goal's probe
//!   pose with its image-plane outline (twin, 10 Hz); `phantom` (placed in `base`) with
//!   `phantom/anatomy/...`: the skin (translucent), carotids, jugulars, thyroid lobes and
//!   isthmus, trachea and spine as meshes, moved with the phantom's rigid motion and the larynx
//!   with swallowing (twin).
//! - `image/bmode`: the B-mode frame: the loop's own frames when the policy uses images (every
//!   `image_every`-th), else on the twin frames the recorder renders at `twin_image_hz`.
//! - `force/ft/force_n`, `force/ft/torque_nm`: the raw F/T reading (`sensor` frame);
//!   `force/contact/force_n`: normal force along the beam and |F| of the tare-compensated
//!   contact wrench (125 Hz); `force/contact/setpoint_n` ([`SETPOINT_HZ`], and when it changes).
//! - `goal/index` (1-based active goal) and `goal/distance` (ground truth, 1 = one tolerance;
//!   twin), 10 Hz.
//! - `log/decisions` (every decision: axis, bin, stop; each new goal), `log/safety` (every
//!   safety-monitor event), `log/trial` (how the trial ended): text logs.
//!
//! Cost: on the loop's thread the recorder appends numbers and strings to per-entity buffers;
//! every [`RecordRates::block_s`] of trial time (or [`BLOCK_WALL`] of wall time) each buffer goes
//! out as one chunk (so Rerun's threads wake a few times per second, not once per value);
//! images and the static scene are single rows. Encoding, compression and writing happen on
//! Rerun's threads. On the twin, where the policy ignores images and the loop renders none,
//! the B-mode frames are the recorder's only real work: it renders them small and seldom by
//! default (`twin_image_px`, `twin_image_hz`).
//!
//! Flush policy: each trial's buffers are sent every `block_s` of trial time and every
//! `BLOCK_WALL` of wall time, at the end of the trial and when its recorder is dropped (also
//! while a panic unwinds); Rerun's batcher hands rows to the file writer at least every 200 ms,
//! and the writer appends straight to the file (no user-space buffer). A process killed outright
//! therefore leaves a readable file holding everything up to about a second before the kill;
//! it lacks the footer (an index written on close), which `rerun rrd optimize` adds.
//!
//! Files: `config` (timelines, rates, targets, layout and camera, entity-path names), `scene`
//! (the arm's and the anatomy's geometry), `rows` (time points, single rows and the buffered
//! series), `images` (the B-mode frames and the image-plane texture), `blueprint` (the viewer's
//! layout), `trial` (one trial's [`TrialRecorder`]) and `recording` (the campaign-wide
//! [`Recording`] and [`record_trial`]); each imports only files listed before it.

mod blueprint;
mod config;
mod images;
mod recording;
mod rows;
mod scene;
mod trial;

pub use config::{
    rerun_executable, trial_root, Camera, CampaignLayout, RecordRates, RecordTargets, BLOCK_WALL,
    FORCE_ARROW_M_PER_N, RERUN_VERSION, SETPOINT_HZ, SIM_TIME, STEP,
};
pub(crate) use images::preview_probe;
pub use recording::{record_trial, Recording};
pub use trial::{TrialInfo, TrialRecorder, TwinTruth};
