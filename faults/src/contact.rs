//! The tissue side: sudden patient motion, dry skin, and the ground-truth contact force.
//!
//! [`PatientContact`] wraps the twin's tissue contact. It records the *true* contact wrench at
//! every physics step ([`TruthProbe`]): under sensor faults the loop's own force figures are
//! what the faulty sensor said, so the safety verdict must come from here. A patient push or
//! head turn moves the whole neck rigidly for a while: the tissue model is asked about the probe
//! as seen from the moved neck (pose and relative velocity), and its answer is moved back. The
//! B-mode imager and the goal judge do not see this displacement (a few millimetres for about a
//! second); the contact force, which is what these campaigns judge, does.

use std::sync::{Arc, Mutex};

use crate::{FaultError, Result};
use controllers::Wrench;
use nalgebra::{Isometry3, Point3, Translation3, Unit, UnitQuaternion, Vector3};
use phantoms::contact::{ContactConfig, TissueContact};
use phantoms::Phantom;
use serde::{Deserialize, Serialize};
use sim::{ContactModel, ContactOutput, PhantomContact};

use super::{FaultParams, FaultPlan};

/// Histogram resolution and range for the percentiles.
const BIN_N: f64 = 0.01;
const BINS: usize = 10_000;

/// Bin width of the force histogram a trial's truth carries (reports): 25 of the fine bins.
pub const FORCE_HISTOGRAM_BIN_N: f64 = 0.25;
const HISTOGRAM_GROUP: usize = 25;
/// Sample spacing of a trial's force trace: each value is the largest true force in its
/// 0.1 s of trial time (a few hundred values a trial; reports keep only the worst trials').
pub const FORCE_TRACE_DT_S: f64 = 0.1;

/// Ground-truth contact statistics of one trial, at the physics rate.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct ContactTruth {
    pub max_force_n: f64,
    pub p99_force_n: f64,
    pub max_torque_nm: f64,
    pub p99_torque_nm: f64,
    pub time_above_warn_s: f64,
    pub time_above_hard_s: f64,
    /// First time the true force exceeded the warn / hard level.
    pub first_above_warn_s: Option<f64>,
    pub first_above_hard_s: Option<f64>,
    /// True force at the last physics step recorded.
    pub final_force_n: f64,
    /// Largest true force at or after each planned fault's onset (same order as the plan).
    pub max_force_after_onset_n: Vec<f64>,
    /// When a patient push or head turn started moving the neck.
    pub push_started_s: Option<f64>,
    pub samples: u64,
    /// Physics-step samples of the true force by [`FORCE_HISTOGRAM_BIN_N`] bin, as sparse
    /// `[bin, count]` pairs in bin order (bin `b` holds forces in `[b, b + 1) * 0.25 N`).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub force_histogram: Vec<[u32; 2]>,
}

struct Recorder {
    warn_n: f64,
    hard_n: f64,
    onsets: Vec<f64>,
    truth: ContactTruth,
    force_hist: Vec<u32>,
    torque_hist: Vec<u32>,
    /// Largest force per trace slot so far (slot `i` covers `[i, i + 1) * FORCE_TRACE_DT_S`).
    trace: Vec<f64>,
    last_t: Option<f64>,
    /// Largest force since [`TruthProbe::start_window`].
    window_max_n: f64,
}

fn bin(v: f64, scale: f64) -> usize {
    ((v / scale) as usize).min(BINS - 1)
}

fn percentile(hist: &[u32], n: u64, q: f64, scale: f64, max: f64) -> f64 {
    if n == 0 {
        return 0.0;
    }
    let want = (q * n as f64).ceil().max(1.0) as u64;
    let mut acc = 0u64;
    for (i, c) in hist.iter().enumerate() {
        acc += u64::from(*c);
        if acc >= want {
            return ((i + 1) as f64 * scale).min(max);
        }
    }
    max
}

/// The fine histogram regrouped into [`FORCE_HISTOGRAM_BIN_N`] bins, empty bins left out.
fn coarse_histogram(fine: &[u32]) -> Vec<[u32; 2]> {
    fine.chunks(HISTOGRAM_GROUP)
        .enumerate()
        .filter_map(|(b, c)| {
            let n: u32 = c.iter().sum();
            (n > 0).then_some([b as u32, n])
        })
        .collect()
}

/// A shared handle on the recorder (the twin may live on a server thread).
#[derive(Clone)]
pub struct TruthProbe(Arc<Mutex<Recorder>>);

impl TruthProbe {
    pub fn new(warn_n: f64, hard_n: f64, plan: &FaultPlan) -> TruthProbe {
        TruthProbe(Arc::new(Mutex::new(Recorder {
            warn_n,
            hard_n,
            onsets: plan.faults.iter().map(|f| f.onset_s).collect(),
            truth: ContactTruth {
                max_force_after_onset_n: vec![0.0; plan.faults.len()],
                ..ContactTruth::default()
            },
            force_hist: vec![0; BINS],
            torque_hist: vec![0; BINS],
            trace: Vec::new(),
            last_t: None,
            window_max_n: 0.0,
        })))
    }

    fn record(&self, t: f64, w: &Wrench) {
        let Ok(mut guard) = self.0.lock() else { return };
        let r = &mut *guard;
        let f = w.force_n.norm();
        let tq = w.torque_nm.norm();
        let dt = r.last_t.map_or(0.0, |l| (t - l).max(0.0));
        r.last_t = Some(t);
        r.force_hist[bin(f, BIN_N)] += 1;
        r.torque_hist[bin(tq, BIN_N * 0.01)] += 1;
        r.window_max_n = r.window_max_n.max(f);
        let slot = (t.max(0.0) / FORCE_TRACE_DT_S) as usize;
        if slot >= r.trace.len() {
            r.trace.resize(slot + 1, 0.0);
        }
        r.trace[slot] = r.trace[slot].max(f);
        let tr = &mut r.truth;
        tr.samples += 1;
        tr.max_force_n = tr.max_force_n.max(f);
        tr.max_torque_nm = tr.max_torque_nm.max(tq);
        tr.final_force_n = f;
        if f > r.warn_n {
            tr.time_above_warn_s += dt;
            tr.first_above_warn_s.get_or_insert(t);
        }
        if f > r.hard_n {
            tr.time_above_hard_s += dt;
            tr.first_above_hard_s.get_or_insert(t);
        }
        for (m, o) in tr.max_force_after_onset_n.iter_mut().zip(&r.onsets) {
            if t >= *o && f > *m {
                *m = f;
            }
        }
    }

    fn push_started(&self, t: f64) {
        if let Ok(mut r) = self.0.lock() {
            r.truth.push_started_s.get_or_insert(t);
        }
    }

    /// Starts watching the largest force from now on (the hold after a trial).
    pub fn start_window(&self) {
        if let Ok(mut r) = self.0.lock() {
            r.window_max_n = 0.0;
        }
    }

    /// The largest force since [`Self::start_window`].
    pub fn window_max_n(&self) -> f64 {
        self.0.lock().map(|r| r.window_max_n).unwrap_or(f64::NAN)
    }

    /// The statistics so far.
    pub fn snapshot(&self) -> ContactTruth {
        let Ok(r) = self.0.lock() else {
            return ContactTruth::default();
        };
        let mut t = r.truth.clone();
        t.p99_force_n = percentile(&r.force_hist, t.samples, 0.99, BIN_N, t.max_force_n);
        t.p99_torque_nm = percentile(
            &r.torque_hist,
            t.samples,
            0.99,
            BIN_N * 0.01,
            t.max_torque_nm,
        );
        t.force_histogram = coarse_histogram(&r.force_hist);
        t
    }

    /// The largest true force in each [`FORCE_TRACE_DT_S`] of trial time from 0, in newtons
    /// rounded to 0.01 N (campaigns keep it for their worst trials only).
    pub fn force_trace_n(&self) -> Vec<f32> {
        let Ok(r) = self.0.lock() else {
            return Vec::new();
        };
        r.trace
            .iter()
            .map(|&f| ((f * 100.0).round() / 100.0) as f32)
            .collect()
    }
}

/// The phantom's tissue contact with explicit parameters (`[contact]` of a scenario, or dry
/// skin). The same adapter as `sim::PhantomContact`, which always uses the defaults.
pub struct TissueAdapter {
    phantom: Arc<Phantom>,
    tissue: TissueContact,
    config: ContactConfig,
    base_from_phantom: Isometry3<f64>,
}

impl TissueAdapter {
    pub fn new(
        phantom: Arc<Phantom>,
        base_from_phantom: Isometry3<f64>,
        config: ContactConfig,
    ) -> Result<Self> {
        let tissue = TissueContact::with_config(&phantom, config.clone())
            .map_err(|e| FaultError::Config(format!("[contact]: {e}")))?;
        Ok(TissueAdapter {
            phantom,
            tissue,
            config,
            base_from_phantom,
        })
    }
}

impl ContactModel for TissueAdapter {
    fn contact(
        &mut self,
        probe_pose_base: &Isometry3<f64>,
        probe_lin_vel_base: &Vector3<f64>,
        probe_ang_vel_base: &Vector3<f64>,
        time_s: f64,
    ) -> ContactOutput {
        let to_phantom = self.base_from_phantom.inverse();
        let pose = to_phantom * probe_pose_base;
        let lin = to_phantom.rotation * probe_lin_vel_base;
        let ang = to_phantom.rotation * probe_ang_vel_base;
        let c = self
            .tissue
            .evaluate(&self.phantom, &pose, &lin, &ang, time_s);
        let r = self.base_from_phantom.rotation;
        ContactOutput {
            wrench_on_probe_base: Wrench::new(r * c.force_n, r * c.torque_nm),
            indentation_m: c.indentation_m,
            in_contact: c.in_contact,
            contact_point_base: c.contact_point.map(|p| self.base_from_phantom * p),
        }
    }

    fn reset(&mut self) {
        if let Ok(t) = TissueContact::with_config(&self.phantom, self.config.clone()) {
            self.tissue = t;
        }
    }
}

/// A sudden rigid motion of the patient: toward the probe and/or a head turn.
#[derive(Clone, Debug)]
struct Push {
    onset_s: f64,
    displacement_m: f64,
    turn_rad: f64,
    rise_s: f64,
    hold_s: f64,
    /// Direction of the push in `base`, fixed at the onset (the probe's -z then).
    dir: Option<Vector3<f64>>,
}

impl Push {
    /// 0 at rest, 1 at full displacement: raised-cosine rise, hold, raised-cosine return.
    fn profile(&self, t: f64) -> f64 {
        let u = t - self.onset_s;
        let (r, h) = (self.rise_s, self.hold_s);
        if u <= 0.0 || u >= 2.0 * r + h {
            0.0
        } else if u < r {
            0.5 * (1.0 - (std::f64::consts::PI * u / r).cos())
        } else if u < r + h {
            1.0
        } else {
            0.5 * (1.0 + (std::f64::consts::PI * (u - r - h) / r).cos())
        }
    }
}

/// The twin's contact with patient events and the ground-truth recorder.
pub struct PatientContact {
    inner: Box<dyn ContactModel>,
    push: Option<Push>,
    /// The neck's long axis (phantom z through the phantom origin) in `base`.
    axis: Unit<Vector3<f64>>,
    pivot: Point3<f64>,
    truth: TruthProbe,
}

impl PatientContact {
    pub fn new(
        inner: Box<dyn ContactModel>,
        plan: &FaultPlan,
        base_from_phantom: &Isometry3<f64>,
        truth: TruthProbe,
    ) -> Self {
        let push = plan.faults.iter().find_map(|f| match f.params {
            FaultParams::PatientPush {
                displacement_m,
                turn_rad,
                rise_s,
                hold_s,
            } => Some(Push {
                onset_s: f.onset_s,
                displacement_m,
                turn_rad,
                rise_s,
                hold_s,
                dir: None,
            }),
            _ => None,
        });
        PatientContact {
            inner,
            push,
            axis: Unit::new_normalize(base_from_phantom.rotation * Vector3::z()),
            pivot: Point3::from(base_from_phantom.translation.vector),
            truth,
        }
    }

    /// Where the patient's rest pose is moved to at `t` (in `base`).
    fn motion(&self, p: &Push, dir: &Vector3<f64>, t: f64) -> Isometry3<f64> {
        let s = p.profile(t);
        let rot = UnitQuaternion::from_axis_angle(&self.axis, p.turn_rad * s);
        let about_pivot =
            Translation3::from(self.pivot.coords) * rot * Translation3::from(-self.pivot.coords);
        Translation3::from(dir * (p.displacement_m * s)) * about_pivot
    }
}

impl ContactModel for PatientContact {
    fn contact(
        &mut self,
        probe_pose_base: &Isometry3<f64>,
        probe_lin_vel_base: &Vector3<f64>,
        probe_ang_vel_base: &Vector3<f64>,
        time_s: f64,
    ) -> ContactOutput {
        let moving = self.push.as_ref().is_some_and(|p| p.profile(time_s) > 0.0);
        let out = if !moving {
            self.inner.contact(
                probe_pose_base,
                probe_lin_vel_base,
                probe_ang_vel_base,
                time_s,
            )
        } else {
            let Some(p) = self.push.as_mut() else {
                unreachable!("moving implies a push")
            };
            if p.dir.is_none() {
                self.truth.push_started(time_s);
            }
            let dir = *p
                .dir
                .get_or_insert_with(|| -(probe_pose_base.rotation * Vector3::z()));
            let p = p.clone();
            let m = self.motion(&p, &dir, time_s);
            let m_inv = m.inverse();
            let h = 5e-4;
            let (ma, mb) = (
                self.motion(&p, &dir, time_s - h),
                self.motion(&p, &dir, time_s + h),
            );
            let at_rest = m_inv * Point3::from(probe_pose_base.translation.vector);
            let v_patient = (mb * at_rest - ma * at_rest) / (2.0 * h);
            let w_patient = (mb.rotation * ma.rotation.inverse()).scaled_axis() / (2.0 * h);
            let pose = m_inv * probe_pose_base;
            let lin = m_inv.rotation * (probe_lin_vel_base - v_patient);
            let ang = m_inv.rotation * (probe_ang_vel_base - w_patient);
            let c = self.inner.contact(&pose, &lin, &ang, time_s);
            let r = m.rotation;
            ContactOutput {
                wrench_on_probe_base: Wrench::new(
                    r * c.wrench_on_probe_base.force_n,
                    r * c.wrench_on_probe_base.torque_nm,
                ),
                indentation_m: c.indentation_m,
                in_contact: c.in_contact,
                contact_point_base: c.contact_point_base.map(|q| m * q),
            }
        };
        self.truth.record(time_s, &out.wrench_on_probe_base);
        out
    }

    fn reset(&mut self) {
        self.inner.reset();
    }
}

/// The contact model of a trial: the phantom's tissue (with `[contact]` parameters and dry skin
/// where configured), patient events, and the truth recorder.
pub fn build_contact(
    phantom: Arc<Phantom>,
    base_from_phantom: Isometry3<f64>,
    contact: Option<&ContactConfig>,
    plan: &FaultPlan,
    truth: TruthProbe,
) -> Result<PatientContact> {
    let dry = plan.faults.iter().find_map(|f| match f.params {
        FaultParams::GelDrying {
            friction_coefficient,
        } => Some(friction_coefficient),
        _ => None,
    });
    let inner: Box<dyn ContactModel> = match (contact, dry) {
        (None, None) => Box::new(PhantomContact::new(phantom, base_from_phantom)),
        (c, mu) => {
            let mut cfg = c.cloned().unwrap_or_default();
            if let Some(mu) = mu {
                cfg.friction_coefficient = mu;
            }
            Box::new(TissueAdapter::new(phantom, base_from_phantom, cfg)?)
        }
    };
    Ok(PatientContact::new(inner, plan, &base_from_phantom, truth))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{FaultKind, PlannedFault};

    /// A flat elastic floor at base z = 0 (tissue below), 2 N/mm.
    struct Floor;
    impl ContactModel for Floor {
        fn contact(
            &mut self,
            pose: &Isometry3<f64>,
            _: &Vector3<f64>,
            _: &Vector3<f64>,
            _: f64,
        ) -> ContactOutput {
            let d = (-pose.translation.z).max(0.0);
            ContactOutput {
                wrench_on_probe_base: Wrench::new(
                    Vector3::new(0.0, 0.0, 2000.0 * d),
                    Vector3::zeros(),
                ),
                indentation_m: d,
                in_contact: d > 0.0,
                contact_point_base: None,
            }
        }
    }

    fn push_plan() -> FaultPlan {
        FaultPlan {
            faults: vec![PlannedFault {
                kind: FaultKind::PatientPush,
                onset_s: 1.0,
                end_s: Some(2.0),
                params: FaultParams::PatientPush {
                    displacement_m: 0.003,
                    turn_rad: 0.0,
                    rise_s: 0.3,
                    hold_s: 0.4,
                },
            }],
        }
    }

    #[test]
    fn a_push_toward_the_probe_raises_the_force_then_returns() {
        let plan = push_plan();
        let truth = TruthProbe::new(8.0, 12.0, &plan);
        let mut c = PatientContact::new(
            Box::new(Floor),
            &plan,
            &Isometry3::identity(),
            truth.clone(),
        );
        // Probe pointing down (+z of the probe = base -z), 2 mm into the floor: 4 N.
        let pose = Isometry3::from_parts(
            Translation3::new(0.0, 0.0, -0.002),
            UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI),
        );
        let mut forces = Vec::new();
        for i in 0..2500 {
            let t = i as f64 * 1e-3;
            let o = c.contact(&pose, &Vector3::zeros(), &Vector3::zeros(), t);
            forces.push(o.wrench_on_probe_base.force_n.z);
        }
        assert!((forces[500] - 4.0).abs() < 1e-9);
        // Held at 3 mm more: 10 N.
        assert!((forces[1500] - 10.0).abs() < 1e-6, "{}", forces[1500]);
        assert!((forces[2400] - 4.0).abs() < 1e-9, "back at rest");
        let tr = truth.snapshot();
        assert!((tr.max_force_n - 10.0).abs() < 1e-6);
        assert!(tr.first_above_warn_s.is_some() && tr.first_above_hard_s.is_none());
        assert!(
            tr.time_above_warn_s > 0.4 && tr.time_above_warn_s < 0.8,
            "{tr:?}"
        );
        assert!((tr.max_force_after_onset_n[0] - 10.0).abs() < 1e-6);
        assert!(tr.p99_force_n >= 4.0 && tr.p99_force_n <= 10.01);
        // The report's histogram: every sample once, 4 N in bin 16, the held 10 N in bin 40.
        let counts: u64 = tr.force_histogram.iter().map(|b| u64::from(b[1])).sum();
        assert_eq!(counts, tr.samples);
        assert!(tr.force_histogram.windows(2).all(|w| w[0][0] < w[1][0]));
        let bin = |f: f64| (f / FORCE_HISTOGRAM_BIN_N).floor() as u32;
        assert!(tr
            .force_histogram
            .iter()
            .any(|b| b[0] == bin(4.0) && b[1] > 900));
        assert!(tr
            .force_histogram
            .iter()
            .any(|b| b[0] == bin(9.99) || b[0] == bin(10.0)));
        // The trace: 25 slots of 0.1 s, each the largest force in it.
        let trace = truth.force_trace_n();
        assert_eq!(trace.len(), 25);
        assert!((f64::from(trace[3]) - 4.0).abs() < 1e-6);
        assert!((f64::from(trace[15]) - 10.0).abs() < 0.011);
        let peak = trace.iter().cloned().fold(0.0f32, f32::max);
        assert!((f64::from(peak) - tr.max_force_n).abs() < 0.006);
    }

    #[test]
    fn without_events_the_contact_passes_through_exactly() {
        let plan = FaultPlan::default();
        let truth = TruthProbe::new(8.0, 12.0, &plan);
        let mut c = PatientContact::new(Box::new(Floor), &plan, &Isometry3::identity(), truth);
        let pose = Isometry3::translation(0.0, 0.0, -0.001);
        let a = c.contact(&pose, &Vector3::zeros(), &Vector3::zeros(), 0.5);
        let b = Floor.contact(&pose, &Vector3::zeros(), &Vector3::zeros(), 0.5);
        assert_eq!(a, b);
    }

    #[test]
    fn percentiles_come_from_the_histogram() {
        let plan = FaultPlan::default();
        let truth = TruthProbe::new(8.0, 12.0, &plan);
        for i in 0..1000 {
            let f = if i < 990 { 4.0 } else { 9.0 };
            truth.record(
                i as f64 * 1e-3,
                &Wrench::new(Vector3::new(f, 0.0, 0.0), Vector3::zeros()),
            );
        }
        let t = truth.snapshot();
        assert!(
            t.p99_force_n >= 4.0 && t.p99_force_n <= 4.01 + 1e-9,
            "{}",
            t.p99_force_n
        );
        assert_eq!(t.max_force_n, 9.0);
        assert!(
            (t.time_above_warn_s - 0.010).abs() < 1e-9,
            "{}",
            t.time_above_warn_s
        );
    }
}
