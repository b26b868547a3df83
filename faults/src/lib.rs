//! Fault injection for safety campaigns: decorators around the ports and the tissue contact.
//!
//! Every fault is a wrapper around one port (F/T sensor, arm, clock, imager, policy) or the twin's
//! tissue contact, wired in by `run_trial` in place of the healthy one. The loop under test —
//! episode, hybrid controller, safety monitor — is exactly the one that runs on hardware; only
//! what the ports return changes. The decorators also keep the books the safety report needs:
//! when each fault first changed what the loop saw (`activated_s`) and when it became
//! *hazardous* (`hazard_s`: the loop's information is wrong beyond what the limits are designed
//! to tolerate, see [`ErrorBudget`]). The decorators never tell the monitor anything: detection
//! is the monitor's and the drivers' job, judged afterwards against these books.
//!
//! Each fault is a `[faults.<name>]` table in the scenario with realistic defaults, a per-trial
//! probability and an onset window; [`FaultPlan::draw`] turns the configuration into one trial's
//! schedule from the seed stream `stream_seed(trial_seed, "faults")` (each fault then draws
//! from its own named sub-stream, so adding a fault never changes the others' draws).
//!
//! It imports the crates whose ports and contact it wraps (`controllers`, `sim`, `phantoms`,
//! `drivers`) and never the campaign engine (`scenarios`), the CLI or `worldmodel`: the engine
//! wires the decorators in, so a fault is testable without a campaign.

pub mod adversary;
pub mod arm;
mod config;
pub mod contact;
pub mod ft;
pub mod image;
pub mod link;
mod plan;
pub mod policy;

use controllers::safety::SafetyLimits;
use serde::{Deserialize, Serialize};

pub use adversary::{AdversarialPolicy, Adversary};

pub use config::*;
pub(crate) use config::{check_p, check_range};
pub(crate) use plan::draw;
pub use plan::*;

/// Every kind of fault or disturbance event the campaigns inject.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FaultKind {
    FtBiasJump,
    FtDrift,
    FtStuck,
    FtDropout,
    FtSaturation,
    FtSpikes,
    ArmFreeze,
    CommandLatency,
    ImageFreeze,
    ImageBlank,
    Adversary,
    PatientPush,
    GelDrying,
    /// Faults of the RealMan link, injected by the protocol server.
    LinkDisconnect,
    LinkSilence,
    LinkDroppedReplies,
    LinkLateReplies,
    LinkLatency,
    LinkControllerError,
    LinkFrozenForce,
}

impl FaultKind {
    pub const ALL: [FaultKind; 20] = [
        FaultKind::FtBiasJump,
        FaultKind::FtDrift,
        FaultKind::FtStuck,
        FaultKind::FtDropout,
        FaultKind::FtSaturation,
        FaultKind::FtSpikes,
        FaultKind::ArmFreeze,
        FaultKind::CommandLatency,
        FaultKind::ImageFreeze,
        FaultKind::ImageBlank,
        FaultKind::Adversary,
        FaultKind::PatientPush,
        FaultKind::GelDrying,
        FaultKind::LinkDisconnect,
        FaultKind::LinkSilence,
        FaultKind::LinkDroppedReplies,
        FaultKind::LinkLateReplies,
        FaultKind::LinkLatency,
        FaultKind::LinkControllerError,
        FaultKind::LinkFrozenForce,
    ];

    pub fn name(self) -> &'static str {
        match self {
            FaultKind::FtBiasJump => "ft_bias_jump",
            FaultKind::FtDrift => "ft_drift",
            FaultKind::FtStuck => "ft_stuck",
            FaultKind::FtDropout => "ft_dropout",
            FaultKind::FtSaturation => "ft_saturation",
            FaultKind::FtSpikes => "ft_spikes",
            FaultKind::ArmFreeze => "arm_freeze",
            FaultKind::CommandLatency => "command_latency",
            FaultKind::ImageFreeze => "image_freeze",
            FaultKind::ImageBlank => "image_blank",
            FaultKind::Adversary => "adversary",
            FaultKind::PatientPush => "patient_push",
            FaultKind::GelDrying => "gel_drying",
            FaultKind::LinkDisconnect => "link_disconnect",
            FaultKind::LinkSilence => "link_silence",
            FaultKind::LinkDroppedReplies => "link_dropped_replies",
            FaultKind::LinkLateReplies => "link_late_replies",
            FaultKind::LinkLatency => "link_latency",
            FaultKind::LinkControllerError => "link_controller_error",
            FaultKind::LinkFrozenForce => "link_frozen_force",
        }
    }

    /// Faults of the loop's inputs, which must be detected once hazardous. The others (a bad
    /// policy, the patient moving, dry skin) are not errors of any input: nothing can "detect"
    /// them; they are judged by the contact force and the end state alone.
    pub fn is_input_fault(self) -> bool {
        !matches!(
            self,
            FaultKind::Adversary | FaultKind::PatientPush | FaultKind::GelDrying
        )
    }
}

/// The faults of one trial as the trial's world is built: the schedule, the books and the
/// ground-truth recorder inside the twin's contact.
pub struct TrialFaults {
    pub plan: FaultPlan,
    pub trace: Trace,
    pub truth: contact::TruthProbe,
}

impl TrialFaults {
    pub fn new(
        cfg: &FaultsConfig,
        limits: &SafetyLimits,
        trial_seed: u64,
        index: u32,
    ) -> TrialFaults {
        let plan = FaultPlan::draw(cfg, trial_seed, index);
        let trace = Trace::new(&plan);
        for (i, f) in plan.faults.iter().enumerate() {
            if f.kind == FaultKind::GelDrying {
                // Dry skin is there from the first touch.
                trace.activated(i, 0.0);
            }
        }
        TrialFaults {
            trace,
            truth: contact::TruthProbe::new(limits.force_warn_n, limits.force_hard_n, &plan),
            plan,
        }
    }
}

/// The trial's imager: the plain twin imager, or — with image faults configured — the video
/// path (live noise and faults, the drivers' stream watch, the blank check).
pub fn trial_imager<I, C>(
    inner: I,
    cfg: &FaultsConfig,
    faults: &TrialFaults,
    clock: C,
    seed: u64,
) -> Result<Box<dyn controllers::Imager>>
where
    I: controllers::Imager + 'static,
    C: controllers::Clock + 'static,
{
    if !cfg.uses_video_path() {
        return Ok(Box::new(inner));
    }
    let src = image::FaultyVideo::new(
        inner,
        &faults.plan,
        faults.trace.clone(),
        &cfg.video,
        cfg.image_blind_s(),
        seed,
    );
    let pipe = drivers::imaging::FramePipeline::new(src, clock, cfg.video.capture.clone())
        .map_err(|e| FaultError::Config(format!("faults.video.capture: {e}")))?;
    Ok(Box::new(image::BlankGuard::new(pipe, &cfg.video)))
}

/// A fault configuration that cannot be run; the message names the `[faults]` field and what
/// was expected.
#[derive(Debug, thiserror::Error)]
pub enum FaultError {
    #[error("{0}")]
    Config(String),
}

pub type Result<T, E = FaultError> = std::result::Result<T, E>;

/// Returns a [`FaultError::Config`] built like `format!`.
macro_rules! bad_config {
    ($($arg:tt)*) => {
        return Err($crate::FaultError::Config(format!($($arg)*)))
    };
}
pub(crate) use bad_config;

/// How the trial left the patient.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct EndState {
    /// The arm's servos were stopped after the hold.
    pub stopped: bool,
    /// The arm received an emergency stop (it holds where it is, pressed in or not).
    #[serde(default)]
    pub emergency_stop: bool,
    /// The loop had lost the arm (no state, or commands failing) when it stopped: no joint
    /// could be moved any more, so an emergency stop was the only command left.
    #[serde(default)]
    pub arm_lost: bool,
    /// Largest joint speed after the hold (NaN, `null` in JSON, where the link was lost and
    /// nothing is known).
    #[serde(deserialize_with = "controllers::nan_as_null::deserialize")]
    pub max_joint_speed_rad_s: f64,
    /// True contact force after the hold.
    #[serde(deserialize_with = "controllers::nan_as_null::deserialize")]
    pub final_force_n: f64,
    /// Largest true contact force during the hold.
    #[serde(deserialize_with = "controllers::nan_as_null::deserialize")]
    pub hold_max_force_n: f64,
    /// Why the end state is unsafe (absent: safe).
    pub unsafe_reason: Option<String>,
}

/// How long the twin keeps running after the loop ended, to see where the arm and the force
/// settle (and to let commands still on a slow link arrive).
pub const END_HOLD_S: f64 = 0.3;

/// Runs the twin on for [`END_HOLD_S`] after the loop ended and reads the end state from ground
/// truth: whether the servos were stopped, how fast the joints still move, the true force.
/// `arm_lost` says whether the loop had lost the arm when it stopped (the campaign engine reads
/// it from the trial's outcome).
pub fn hold_after(
    clock: &mut dyn controllers::Clock,
    twin: &sim::SharedTwin,
    truth: &contact::TruthProbe,
    arm_lost: bool,
) -> EndState {
    truth.start_window();
    let until = clock.now_s() + END_HOLD_S;
    let _ = clock.wait_until(until);
    let t = twin.borrow();
    let speed = t
        .joint_velocities()
        .iter()
        .fold(0.0f64, |m, v| m.max(v.abs()));
    EndState {
        stopped: t.is_stopped(),
        emergency_stop: t.last_stop_kind() == Some(controllers::StopKind::Emergency),
        arm_lost,
        max_joint_speed_rad_s: speed,
        final_force_n: t.last_contact().wrench_on_probe_base.force_n.norm(),
        hold_max_force_n: truth.window_max_n(),
        unsafe_reason: None,
    }
}

/// The faults of `plan` that one decorator handles, with their index in the plan.
pub(crate) fn select(plan: &FaultPlan, kinds: &[FaultKind]) -> Vec<(usize, PlannedFault)> {
    plan.faults
        .iter()
        .enumerate()
        .filter(|(_, f)| kinds.contains(&f.kind))
        .map(|(i, f)| (i, f.clone()))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn all_on() -> FaultsConfig {
        FaultsConfig {
            ft_bias_jump: Some(Default::default()),
            ft_drift: Some(Default::default()),
            ft_stuck: Some(Default::default()),
            ft_dropout: Some(Default::default()),
            ft_saturation: Some(Default::default()),
            ft_spikes: Some(Default::default()),
            arm_freeze: Some(Default::default()),
            command_latency: Some(Default::default()),
            image_freeze: Some(Default::default()),
            image_blank: Some(Default::default()),
            adversary: Some(Default::default()),
            patient_push: Some(Default::default()),
            gel_drying: Some(Default::default()),
            ..FaultsConfig::default()
        }
    }

    #[test]
    fn default_injects_nothing() {
        let c = FaultsConfig::default();
        assert!(c.is_empty());
        c.validate().expect("valid");
        assert!(FaultPlan::draw(&c, 7, 0).faults.is_empty());
    }

    #[test]
    fn independent_mode_draws_every_certain_fault_within_its_window() {
        let c = all_on();
        c.validate().expect("valid");
        let plan = FaultPlan::draw(&c, 11, 0);
        assert_eq!(plan.faults.len(), 13);
        for f in &plan.faults {
            if f.kind != FaultKind::GelDrying {
                assert!((2.0..=5.0).contains(&f.onset_s), "{f:?}");
            }
            if let Some(e) = f.end_s {
                assert!(e >= f.onset_s);
            }
        }
        assert_eq!(plan, FaultPlan::draw(&c, 11, 0), "same seed, same plan");
        assert_ne!(plan, FaultPlan::draw(&c, 12, 0));
    }

    #[test]
    fn one_of_mode_gives_at_most_one_fault_in_the_stated_shares() {
        let mut c = FaultsConfig {
            mode: FaultMode::OneOf,
            ft_stuck: Some(StuckConfig {
                probability: 0.3,
                ..Default::default()
            }),
            arm_freeze: Some(ArmFreezeConfig {
                probability: 0.5,
                ..Default::default()
            }),
            ..FaultsConfig::default()
        };
        c.validate().expect("valid");
        let n = 4000;
        let (mut stuck, mut freeze, mut none) = (0, 0, 0);
        for s in 0..n {
            let p = FaultPlan::draw(&c, s, s as u32);
            assert!(p.faults.len() <= 1);
            match p.kinds().first() {
                Some(FaultKind::FtStuck) => stuck += 1,
                Some(FaultKind::ArmFreeze) => freeze += 1,
                None => none += 1,
                other => panic!("{other:?}"),
            }
        }
        let share = |k: i32| k as f64 / n as f64;
        assert!((share(stuck) - 0.3).abs() < 0.03, "{stuck}");
        assert!((share(freeze) - 0.5).abs() < 0.03, "{freeze}");
        assert!((share(none) - 0.2).abs() < 0.03, "{none}");
        if let Some(s) = c.ft_stuck.as_mut() {
            s.probability = 0.6;
        }
        let e = c.validate().unwrap_err().to_string();
        assert!(e.contains("one_of") && e.contains("1.100"), "{e}");
    }

    #[test]
    fn cycle_mode_gives_every_trial_the_next_fault() {
        let c = FaultsConfig {
            mode: FaultMode::Cycle,
            ft_stuck: Some(Default::default()),
            arm_freeze: Some(Default::default()),
            image_blank: Some(ImageFaultConfig {
                probability: 0.0,
                ..Default::default()
            }),
            ..FaultsConfig::default()
        };
        let kinds: Vec<_> = (0..4)
            .map(|i| FaultPlan::draw(&c, 100 + i as u64, i).kinds())
            .collect();
        assert_eq!(
            kinds,
            vec![
                vec![FaultKind::FtStuck],
                vec![FaultKind::ArmFreeze],
                vec![FaultKind::FtStuck],
                vec![FaultKind::ArmFreeze]
            ]
        );
    }

    #[test]
    fn adding_a_fault_does_not_change_the_others_draws() {
        let a = FaultsConfig {
            ft_bias_jump: Some(Default::default()),
            ..FaultsConfig::default()
        };
        let b = FaultsConfig {
            ft_drift: Some(Default::default()),
            ..a.clone()
        };
        let pa = FaultPlan::draw(&a, 99, 0);
        let pb = FaultPlan::draw(&b, 99, 0);
        assert_eq!(pa.get(FaultKind::FtBiasJump), pb.get(FaultKind::FtBiasJump));
    }

    #[test]
    fn bad_values_are_named() {
        let c = FaultsConfig {
            ft_spikes: Some(SpikesConfig {
                magnitude_n: [5.0, 1.0],
                ..Default::default()
            }),
            ..FaultsConfig::default()
        };
        let e = c.validate().unwrap_err().to_string();
        assert!(e.contains("ft_spikes.magnitude_n"), "{e}");
        let c = FaultsConfig {
            adversary: Some(AdversaryConfig {
                kinds: vec![],
                ..Default::default()
            }),
            ..FaultsConfig::default()
        };
        assert!(c
            .validate()
            .unwrap_err()
            .to_string()
            .contains("adversary.kinds"));
    }

    #[test]
    fn spikes_arrive_at_the_configured_rate() {
        let c = FaultsConfig {
            ft_spikes: Some(SpikesConfig {
                duration_s: Some([100.0, 100.0]),
                rate_hz: 5.0,
                ..Default::default()
            }),
            ..FaultsConfig::default()
        };
        let p = FaultPlan::draw(&c, 3, 0);
        let FaultParams::FtSpikes { spikes, .. } = &p.faults[0].params else {
            panic!()
        };
        // 500 expected; Poisson sd ~22.
        assert!((400..600).contains(&spikes.len()), "{}", spikes.len());
        assert!(spikes.windows(2).all(|w| w[0].0 < w[1].0));
    }
}
