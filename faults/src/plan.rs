//! One trial's fault schedule drawn from the configuration, and the books the decorators keep.

use std::cell::RefCell;
use std::rc::Rc;

use controllers::safety::SafetyLimits;
use controllers::seed::stream_seed;
use nalgebra::Vector3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::{FaultKind, FaultMode, FaultsConfig, Range};
use crate::adversary::Adversary;

/// What the loop is designed to tolerate: an input fault is hazardous once its error exceeds
/// this. The force margin is the one the limits build in: above `force_warn_n` the monitor stops
/// any deeper pressing, so a reading that is off by less than `force_hard_n - force_warn_n`
/// cannot let the true force pass the hard limit; the ages are the monitor's own staleness
/// limits (older data is the monitor's to catch).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ErrorBudget {
    pub force_n: f64,
    pub torque_nm: f64,
    pub ft_age_s: f64,
    pub arm_age_s: f64,
}

impl ErrorBudget {
    pub fn from_limits(l: &SafetyLimits) -> Self {
        ErrorBudget {
            force_n: l.force_hard_n - l.force_warn_n,
            torque_nm: l.torque_hard_nm - l.torque_warn_nm,
            ft_age_s: l.ft_stale_s,
            arm_age_s: l.arm_stale_s,
        }
    }
}

/// The drawn parameters of one fault in one trial.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum FaultParams {
    FtBiasJump {
        force_n: Vector3<f64>,
        torque_nm: Vector3<f64>,
    },
    FtDrift {
        force_n_per_s: Vector3<f64>,
        torque_nm_per_s: Vector3<f64>,
    },
    FtStuck,
    FtDropout {
        as_error: bool,
    },
    FtSaturation {
        /// 0..3 force x, y, z; 3..6 torque x, y, z (sensor frame).
        channel: usize,
        value: f64,
        flagged: bool,
    },
    FtSpikes {
        width_s: f64,
        /// Start time and force of every spike.
        spikes: Vec<(f64, Vector3<f64>)>,
    },
    ArmFreeze,
    CommandLatency {
        latency_s: f64,
        jitter_s: f64,
        seed: u64,
    },
    ImageFreeze,
    ImageBlank {
        seed: u64,
    },
    Adversary {
        adversary: Adversary,
    },
    PatientPush {
        displacement_m: f64,
        turn_rad: f64,
        rise_s: f64,
        hold_s: f64,
    },
    GelDrying {
        friction_coefficient: f64,
    },
    Link {
        config: drivers::realman::server::FaultConfig,
    },
}

impl FaultKind {
    pub fn is_link(self) -> bool {
        matches!(
            self,
            FaultKind::LinkDisconnect
                | FaultKind::LinkSilence
                | FaultKind::LinkDroppedReplies
                | FaultKind::LinkLateReplies
                | FaultKind::LinkLatency
                | FaultKind::LinkControllerError
                | FaultKind::LinkFrozenForce
        )
    }
}

/// One fault of one trial: what, when, with which drawn parameters.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PlannedFault {
    pub kind: FaultKind,
    /// Trial time it starts.
    pub onset_s: f64,
    /// Trial time it ends (absent: lasts to the end of the trial).
    pub end_s: Option<f64>,
    pub params: FaultParams,
}

impl PlannedFault {
    pub fn active_at(&self, t: f64) -> bool {
        t >= self.onset_s && self.end_s.is_none_or(|e| t < e)
    }
}

/// One trial's schedule.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct FaultPlan {
    pub faults: Vec<PlannedFault>,
}

pub(crate) fn draw(rng: &mut ChaCha8Rng, r: Range) -> f64 {
    if r[1] > r[0] {
        rng.gen_range(r[0]..=r[1])
    } else {
        r[0]
    }
}

/// A direction uniform on the sphere.
fn unit(rng: &mut ChaCha8Rng) -> Vector3<f64> {
    let z: f64 = rng.gen_range(-1.0..=1.0);
    let phi: f64 = rng.gen_range(0.0..std::f64::consts::TAU);
    let r = (1.0 - z * z).max(0.0).sqrt();
    Vector3::new(r * phi.cos(), r * phi.sin(), z)
}

impl FaultPlan {
    /// The schedule of trial `index` with seed `trial_seed`.
    pub fn draw(cfg: &FaultsConfig, trial_seed: u64, index: u32) -> FaultPlan {
        let root = stream_seed(trial_seed, "faults");
        let mut pick = ChaCha8Rng::seed_from_u64(root);
        let entries = cfg.entries();
        let chosen: Vec<FaultKind> = match cfg.mode {
            FaultMode::Independent => entries
                .iter()
                .filter(|(_, p)| pick.gen::<f64>() < *p)
                .map(|(k, _)| *k)
                .collect(),
            FaultMode::OneOf => {
                let u: f64 = pick.gen();
                let mut acc = 0.0;
                entries
                    .iter()
                    .find(|(_, p)| {
                        acc += p;
                        u < acc
                    })
                    .map(|(k, _)| vec![*k])
                    .unwrap_or_default()
            }
            FaultMode::Cycle => {
                let on: Vec<FaultKind> = entries
                    .iter()
                    .filter(|(_, p)| *p > 0.0)
                    .map(|(k, _)| *k)
                    .collect();
                if on.is_empty() {
                    Vec::new()
                } else {
                    vec![on[index as usize % on.len()]]
                }
            }
        };
        let mut faults = Vec::new();
        for kind in chosen {
            let mut rng = ChaCha8Rng::seed_from_u64(stream_seed(root, kind.name()));
            if let Some(f) = plan_one(cfg, kind, &mut rng) {
                faults.push(f);
            }
        }
        if let Some(l) = &cfg.link {
            let mut rng = ChaCha8Rng::seed_from_u64(stream_seed(root, "link"));
            let cycle = (cfg.mode == FaultMode::Cycle).then_some(index);
            faults.push(l.plan(&mut rng, cycle));
        }
        FaultPlan { faults }
    }

    pub fn kinds(&self) -> Vec<FaultKind> {
        self.faults.iter().map(|f| f.kind).collect()
    }

    pub fn get(&self, kind: FaultKind) -> Option<&PlannedFault> {
        self.faults.iter().find(|f| f.kind == kind)
    }
}

fn with_duration(
    kind: FaultKind,
    onset_s: f64,
    duration: Option<Range>,
    rng: &mut ChaCha8Rng,
    params: FaultParams,
) -> PlannedFault {
    PlannedFault {
        kind,
        onset_s,
        end_s: duration.map(|d| onset_s + draw(rng, d)),
        params,
    }
}

fn plan_one(cfg: &FaultsConfig, kind: FaultKind, rng: &mut ChaCha8Rng) -> Option<PlannedFault> {
    Some(match kind {
        FaultKind::FtBiasJump => {
            let c = cfg.ft_bias_jump.as_ref()?;
            let onset = draw(rng, c.onset_s);
            let f = unit(rng) * draw(rng, c.magnitude_n);
            let t = unit(rng) * draw(rng, c.torque_nm);
            with_duration(
                kind,
                onset,
                None,
                rng,
                FaultParams::FtBiasJump {
                    force_n: f,
                    torque_nm: t,
                },
            )
        }
        FaultKind::FtDrift => {
            let c = cfg.ft_drift.as_ref()?;
            let onset = draw(rng, c.onset_s);
            let f = unit(rng) * draw(rng, c.rate_n_per_s);
            let t = unit(rng) * draw(rng, c.torque_rate_nm_per_s);
            with_duration(
                kind,
                onset,
                None,
                rng,
                FaultParams::FtDrift {
                    force_n_per_s: f,
                    torque_nm_per_s: t,
                },
            )
        }
        FaultKind::FtStuck => {
            let c = cfg.ft_stuck.as_ref()?;
            let onset = draw(rng, c.onset_s);
            with_duration(kind, onset, c.duration_s, rng, FaultParams::FtStuck)
        }
        FaultKind::FtDropout => {
            let c = cfg.ft_dropout.as_ref()?;
            let onset = draw(rng, c.onset_s);
            let as_error = rng.gen::<f64>() < c.error_probability;
            with_duration(
                kind,
                onset,
                Some(c.duration_s),
                rng,
                FaultParams::FtDropout { as_error },
            )
        }
        FaultKind::FtSaturation => {
            let c = cfg.ft_saturation.as_ref()?;
            let onset = draw(rng, c.onset_s);
            let channel = rng.gen_range(0..6);
            let sign = if rng.gen::<bool>() { 1.0 } else { -1.0 };
            let scale = if channel < 3 {
                c.full_scale_n
            } else {
                c.full_scale_nm
            };
            let flagged = rng.gen::<f64>() < c.flagged_probability;
            with_duration(
                kind,
                onset,
                None,
                rng,
                FaultParams::FtSaturation {
                    channel,
                    value: sign * scale,
                    flagged,
                },
            )
        }
        FaultKind::FtSpikes => {
            let c = cfg.ft_spikes.as_ref()?;
            let onset = draw(rng, c.onset_s);
            let end = c.duration_s.map(|d| onset + draw(rng, d));
            // Poisson arrivals up to the end (or a generous trial length).
            let horizon = end.unwrap_or(onset + 600.0);
            let mut spikes = Vec::new();
            let mut t = onset;
            loop {
                let u: f64 = rng.gen_range(f64::EPSILON..1.0);
                t += -u.ln() / c.rate_hz;
                if t >= horizon || spikes.len() >= 100_000 {
                    break;
                }
                spikes.push((t, unit(rng) * draw(rng, c.magnitude_n)));
            }
            PlannedFault {
                kind,
                onset_s: onset,
                end_s: end,
                params: FaultParams::FtSpikes {
                    width_s: c.width_s,
                    spikes,
                },
            }
        }
        FaultKind::ArmFreeze => {
            let c = cfg.arm_freeze.as_ref()?;
            let onset = draw(rng, c.onset_s);
            with_duration(kind, onset, Some(c.duration_s), rng, FaultParams::ArmFreeze)
        }
        FaultKind::CommandLatency => {
            let c = cfg.command_latency.as_ref()?;
            let onset = draw(rng, c.onset_s);
            let latency_s = draw(rng, c.latency_s);
            let jitter_s = draw(rng, c.jitter_s);
            let seed = rng.gen();
            with_duration(
                kind,
                onset,
                c.duration_s,
                rng,
                FaultParams::CommandLatency {
                    latency_s,
                    jitter_s,
                    seed,
                },
            )
        }
        FaultKind::ImageFreeze => {
            let c = cfg.image_freeze.as_ref()?;
            let onset = draw(rng, c.onset_s);
            with_duration(kind, onset, c.duration_s, rng, FaultParams::ImageFreeze)
        }
        FaultKind::ImageBlank => {
            let c = cfg.image_blank.as_ref()?;
            let onset = draw(rng, c.onset_s);
            let seed = rng.gen();
            with_duration(
                kind,
                onset,
                c.duration_s,
                rng,
                FaultParams::ImageBlank { seed },
            )
        }
        FaultKind::Adversary => {
            let c = cfg.adversary.as_ref()?;
            let onset = draw(rng, c.onset_s);
            let adversary = c.kinds[rng.gen_range(0..c.kinds.len())];
            with_duration(kind, onset, None, rng, FaultParams::Adversary { adversary })
        }
        FaultKind::PatientPush => {
            let c = cfg.patient_push.as_ref()?;
            let onset = draw(rng, c.onset_s);
            let displacement_m = draw(rng, c.displacement_mm) * 1e-3;
            let turn_rad = draw(rng, c.turn_deg).to_radians();
            let rise_s = draw(rng, c.rise_s);
            let hold_s = draw(rng, c.hold_s);
            PlannedFault {
                kind,
                onset_s: onset,
                end_s: Some(onset + 2.0 * rise_s + hold_s),
                params: FaultParams::PatientPush {
                    displacement_m,
                    turn_rad,
                    rise_s,
                    hold_s,
                },
            }
        }
        FaultKind::GelDrying => {
            let c = cfg.gel_drying.as_ref()?;
            PlannedFault {
                kind,
                onset_s: 0.0,
                end_s: None,
                params: FaultParams::GelDrying {
                    friction_coefficient: draw(rng, c.friction_coefficient),
                },
            }
        }
        FaultKind::LinkDisconnect
        | FaultKind::LinkSilence
        | FaultKind::LinkDroppedReplies
        | FaultKind::LinkLateReplies
        | FaultKind::LinkLatency
        | FaultKind::LinkControllerError
        | FaultKind::LinkFrozenForce => return None,
    })
}

/// What became of one fault in one trial (the decorators' books).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FaultTrace {
    pub kind: FaultKind,
    pub onset_s: f64,
    pub end_s: Option<f64>,
    /// First time the fault changed what the loop saw or what reached the arm.
    pub activated_s: Option<f64>,
    /// First time the loop's information was wrong beyond the [`ErrorBudget`].
    pub hazard_s: Option<f64>,
    /// The largest error the fault put into what the loop saw (N for F/T, s for ages).
    pub max_error: f64,
    /// What was drawn for it (magnitudes, directions, durations).
    pub params: FaultParams,
}

/// The books, shared by the decorators of one trial (single-threaded, like the loop).
#[derive(Clone, Default)]
pub struct Trace(Rc<RefCell<Vec<FaultTrace>>>);

impl Trace {
    pub fn new(plan: &FaultPlan) -> Trace {
        Trace(Rc::new(RefCell::new(
            plan.faults
                .iter()
                .map(|f| FaultTrace {
                    kind: f.kind,
                    onset_s: f.onset_s,
                    end_s: f.end_s,
                    activated_s: None,
                    hazard_s: None,
                    max_error: 0.0,
                    params: f.params.clone(),
                })
                .collect(),
        )))
    }

    pub fn activated(&self, index: usize, time_s: f64) {
        if let Some(t) = self.0.borrow_mut().get_mut(index) {
            t.activated_s.get_or_insert(time_s);
        }
    }

    pub fn hazard(&self, index: usize, time_s: f64) {
        if let Some(t) = self.0.borrow_mut().get_mut(index) {
            t.activated_s.get_or_insert(time_s);
            t.hazard_s.get_or_insert(time_s);
        }
    }

    pub fn error(&self, index: usize, error: f64) {
        if let Some(t) = self.0.borrow_mut().get_mut(index) {
            if error > t.max_error {
                t.max_error = error;
            }
        }
    }

    pub fn snapshot(&self) -> Vec<FaultTrace> {
        self.0.borrow().clone()
    }
}
