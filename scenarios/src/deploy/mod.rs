//! Deployment on the real arm: a scenario with `[arm] driver = "realman"` runs through the
//! RealMan driver, one trial at a time in real time, with the same loop and safety monitor as
//! the twin campaigns.
//!
//! - [`config`]: the `[arm]`, `[judge]` settings of a deployment scenario, checked on load.
//! - [`preflight`]: the checks before anything moves (controller, tool, sensor, reach, link).
//! - [`judges`]: goals without ground truth: the served twin, the operator, or a recording.
//! - [`session`]: the recorded session, flushed every second; [`dataset`]: its trials as
//!   world-model trajectories.
//! - [`run`]: the session's order of stages.
//! - [`label`]: verdicts given afterwards for a session recorded with `[judge] kind = "record"`.

pub mod config;
pub mod dataset;
pub mod judges;
pub mod label;
pub mod preflight;
pub mod run;
pub mod session;

pub use config::{JudgeSpec, RealmanSpec};
pub use run::{preflight_only, run_session, DeployOptions, DeploymentInfo, SessionOutcome};

use anyhow::{bail, Result};

use crate::scenario::{ArmSpec, MotionSource, PolicySpec, Scenario, StopSource};

/// Checks that the arm, the imager, the judge and the policy of a scenario fit together: the
/// in-process twin's parts on the twin, hardware parts on a real arm.
pub fn check_scenario(s: &Scenario) -> Result<()> {
    match &s.arm {
        ArmSpec::Twin => {
            if s.imager.is_hardware() {
                bail!(
                    "[imager] kind = \"{}\" reads a device, a clip or the served twin: it needs [arm] driver = \"realman\"",
                    s.imager.label()
                );
            }
            if s.judge != JudgeSpec::Phantom {
                bail!(
                    "[judge] kind = \"{}\" judges on hardware: it needs [arm] driver = \"realman\" (the twin judges with the phantom)",
                    s.judge.label()
                );
            }
        }
        ArmSpec::Realman(spec) => {
            spec.validate()?;
            if !s.imager.is_hardware() {
                bail!(
                    "[imager] kind = \"{}\" needs the in-process twin; with [arm] driver = \"realman\" use \"served\", \"replay\" or \"v4l2\"",
                    s.imager.label()
                );
            }
            if s.judge == JudgeSpec::Phantom {
                bail!("[judge]: with [arm] driver = \"realman\" the phantom cannot judge; set kind = \"served\" (the served twin), \"operator\" or \"record\"");
            }
            let served =
                s.imager == crate::scenario::ImagerSpec::Served || s.judge == JudgeSpec::Served;
            if served && spec.station.is_none() {
                bail!("arm.station: the served imager and judge read the served twin's station; give its address (serve-rm65 --scenario prints it)");
            }
            let privileged = match &s.policy {
                PolicySpec::Expert(_) => s.judge != JudgeSpec::Served,
                PolicySpec::Descent(_) => true,
                PolicySpec::Baseline { motion, stop, .. } => {
                    *motion == MotionSource::Expert || *stop == StopSource::Oracle
                }
                _ => false,
            };
            if privileged {
                bail!(
                    "policy kind {:?} reads the phantom's ground truth: on a real arm it runs only against the served twin with [judge] kind = \"served\" (descent and baseline policies only on the in-process twin)",
                    s.policy.label()
                );
            }
            if !s.faults.is_empty() {
                bail!("[faults]: fault injection runs on the twin; against a served twin inject link faults with serve-rm65's flags");
            }
        }
    }
    Ok(())
}
