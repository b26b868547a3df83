//! Deployment on the real arm: a scenario with `[arm] driver = "realman"` runs through the
//! RealMan driver, one trial at a time in real time, with the same loop and safety monitor as
//! the twin campaigns.
//!
//! - [`config`]: the `[arm]`, `[judge]` settings of a deployment scenario, checked on load
//!   with the rest of the scenario (`Scenario::validate`, which also checks that the arm, imager,
//!   judge and policy fit together).
//! - [`info`]: what the results file says of the session.
//! - [`preflight`]: the checks before anything moves (controller, tool, sensor, reach, link).
//! - [`judges`]: goals without ground truth: the served twin, the operator, or a recording.
//! - [`session`]: the recorded session, flushed every second; [`dataset`]: its trials as
//!   world-model trajectories.
//! - [`ports`]: a trial's imager, judge, observer and policy on hardware; [`approach`]: the
//!   move to each trial's start pose.
//! - [`run`]: the session's order of stages.
//! - [`label`]: verdicts given afterwards for a session recorded with `[judge] kind = "record"`.

pub mod approach;
pub mod config;
pub mod dataset;
pub mod info;
pub mod judges;
pub mod label;
pub mod ports;
pub mod preflight;
pub mod run;
pub mod session;

pub use config::{JudgeSpec, RealmanSpec};
pub use info::DeploymentInfo;
pub use run::{preflight_only, run_session, DeployOptions, SessionOutcome};
