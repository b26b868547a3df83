//! F/T sensor faults: bias jump, drift, stuck value, dropout, saturation, spikes.
//!
//! The decorator reads the healthy sensor, changes the sample as the fault would, and books the
//! error it introduced against the [`ErrorBudget`]: the difference between what it returns and
//! the healthy reading (force and torque), the age of what it returns, or a port error.

use controllers::{ForceTorqueSensor, PortError, Wrench, WrenchSample};

use super::{ErrorBudget, FaultKind, FaultParams, FaultPlan, PlannedFault, Trace};

const KINDS: [FaultKind; 6] = [
    FaultKind::FtBiasJump,
    FaultKind::FtDrift,
    FaultKind::FtStuck,
    FaultKind::FtDropout,
    FaultKind::FtSaturation,
    FaultKind::FtSpikes,
];

/// A [`ForceTorqueSensor`] with the plan's F/T faults.
pub struct FaultyFt<F> {
    inner: F,
    faults: Vec<(usize, PlannedFault)>,
    trace: Trace,
    budget: ErrorBudget,
    /// What was last returned (the value a stuck sensor keeps, the sample a dropout holds).
    last_out: Option<WrenchSample>,
    stuck: Option<Wrench>,
    held: Option<WrenchSample>,
}

impl<F: ForceTorqueSensor> FaultyFt<F> {
    pub fn new(inner: F, plan: &FaultPlan, trace: Trace, budget: ErrorBudget) -> Self {
        FaultyFt {
            inner,
            faults: super::select(plan, &KINDS),
            trace,
            budget,
            last_out: None,
            stuck: None,
            held: None,
        }
    }

    /// No F/T fault in the plan: the wrapper passes every sample through untouched.
    pub fn is_transparent(&self) -> bool {
        self.faults.is_empty()
    }
}

impl<F: ForceTorqueSensor> ForceTorqueSensor for FaultyFt<F> {
    fn read_wrench(&mut self) -> Result<WrenchSample, PortError> {
        let healthy = self.inner.read_wrench()?;
        if self.faults.is_empty() {
            return Ok(healthy);
        }
        let t = healthy.time_s;
        let mut out = healthy;
        let mut error: Option<PortError> = None;
        let mut any = false;
        // Replacing faults first (stuck, dropout), then additive ones, then a railing channel.
        for (_, f) in &self.faults {
            if !f.active_at(t) {
                continue;
            }
            match &f.params {
                FaultParams::FtStuck => {
                    let v = *self.stuck.get_or_insert_with(|| {
                        self.last_out.map(|s| s.wrench).unwrap_or(healthy.wrench)
                    });
                    out.wrench = v;
                    any = true;
                }
                FaultParams::FtDropout { as_error } => {
                    any = true;
                    if *as_error {
                        error = Some(PortError::Timeout {
                            port: "ft",
                            timeout_s: t - f.onset_s,
                        });
                    } else {
                        let h = *self.held.get_or_insert(self.last_out.unwrap_or(healthy));
                        out = h;
                    }
                }
                _ => {}
            }
        }
        for (_, f) in &self.faults {
            if !f.active_at(t) {
                continue;
            }
            match &f.params {
                FaultParams::FtBiasJump { force_n, torque_nm } => {
                    out.wrench.force_n += force_n;
                    out.wrench.torque_nm += torque_nm;
                    any = true;
                }
                FaultParams::FtDrift {
                    force_n_per_s,
                    torque_nm_per_s,
                } => {
                    let dt = t - f.onset_s;
                    out.wrench.force_n += force_n_per_s * dt;
                    out.wrench.torque_nm += torque_nm_per_s * dt;
                    any = true;
                }
                FaultParams::FtSpikes { width_s, spikes } => {
                    // Spikes are sorted by time: find the last one that started by `t`.
                    let i = spikes.partition_point(|(s, _)| *s <= t);
                    if i > 0 {
                        let (s, v) = spikes[i - 1];
                        if t < s + width_s {
                            out.wrench.force_n += v;
                            any = true;
                        }
                    }
                }
                _ => {}
            }
        }
        for (_, f) in &self.faults {
            if let (
                true,
                FaultParams::FtSaturation {
                    channel,
                    value,
                    flagged,
                },
            ) = (f.active_at(t), &f.params)
            {
                let c = *channel;
                if c < 3 {
                    out.wrench.force_n[c] = *value;
                } else {
                    out.wrench.torque_nm[c - 3] = *value;
                }
                out.overloaded |= *flagged;
                any = true;
            }
        }
        if !any {
            self.last_out = Some(out);
            return Ok(out);
        }
        // The books: every active fault shares the error of what goes out.
        let (err_f, err_t, age) = match &error {
            Some(_) => (f64::INFINITY, f64::INFINITY, f64::INFINITY),
            None => (
                (out.wrench.force_n - healthy.wrench.force_n).norm(),
                (out.wrench.torque_nm - healthy.wrench.torque_nm).norm(),
                t - out.time_s,
            ),
        };
        let changed = error.is_some() || out != healthy;
        let hazardous = err_f > self.budget.force_n
            || err_t > self.budget.torque_nm
            || age > self.budget.ft_age_s;
        for (i, f) in &self.faults {
            if !f.active_at(t) {
                continue;
            }
            if changed {
                self.trace.activated(*i, t);
                self.trace.error(
                    *i,
                    if error.is_some() {
                        f64::INFINITY
                    } else {
                        err_f
                    },
                );
            }
            if hazardous {
                self.trace.hazard(*i, t);
            }
        }
        if let Some(e) = error {
            return Err(e);
        }
        // A dropout that ended lets fresh samples through again.
        if !self
            .faults
            .iter()
            .any(|(_, f)| f.active_at(t) && matches!(f.params, FaultParams::FtDropout { .. }))
        {
            self.held = None;
        }
        self.last_out = Some(out);
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use controllers::safety::SafetyLimits;
    use nalgebra::Vector3;

    /// A live sensor: 500 Hz samples of a slowly rising force with a little deterministic noise.
    struct Live {
        t: f64,
    }
    impl ForceTorqueSensor for Live {
        fn read_wrench(&mut self) -> Result<WrenchSample, PortError> {
            self.t += 0.002;
            let n = ((self.t * 1e4) as u64 % 7) as f64 * 0.01;
            Ok(WrenchSample {
                time_s: self.t,
                wrench: Wrench::new(Vector3::new(n, 0.0, -4.0 - 0.1 * self.t), Vector3::zeros()),
                overloaded: false,
            })
        }
    }

    fn plan(kind: FaultKind, onset_s: f64, end_s: Option<f64>, params: FaultParams) -> FaultPlan {
        FaultPlan {
            faults: vec![PlannedFault {
                kind,
                onset_s,
                end_s,
                params,
            }],
        }
    }

    fn run(plan: &FaultPlan, until_s: f64) -> (Vec<Result<WrenchSample, PortError>>, Trace) {
        let trace = Trace::new(plan);
        let mut ft = FaultyFt::new(
            Live { t: 0.0 },
            plan,
            trace.clone(),
            ErrorBudget::from_limits(&SafetyLimits::default()),
        );
        let mut out = Vec::new();
        while out.len() < (until_s / 0.002) as usize {
            out.push(ft.read_wrench());
        }
        (out, trace)
    }

    #[test]
    fn bias_jump_adds_an_offset_from_its_onset_and_is_hazardous_above_the_budget() {
        let p = plan(
            FaultKind::FtBiasJump,
            1.0,
            None,
            FaultParams::FtBiasJump {
                force_n: Vector3::new(0.0, 0.0, 6.0),
                torque_nm: Vector3::zeros(),
            },
        );
        let (out, trace) = run(&p, 2.0);
        let before = out[480].as_ref().unwrap();
        let after = out[520].as_ref().unwrap();
        assert!(before.time_s < 1.0 && after.time_s > 1.0);
        let healthy_z = -4.0 - 0.1 * after.time_s;
        assert!((after.wrench.force_n.z - (healthy_z + 6.0)).abs() < 1e-9);
        let tr = &trace.snapshot()[0];
        assert!((tr.activated_s.unwrap() - 1.0).abs() < 0.0021, "{tr:?}");
        assert_eq!(tr.hazard_s, tr.activated_s, "6 N > the 4 N budget at once");
    }

    #[test]
    fn a_small_drift_is_not_hazardous_until_it_exceeds_the_budget() {
        let p = plan(
            FaultKind::FtDrift,
            0.5,
            None,
            FaultParams::FtDrift {
                force_n_per_s: Vector3::new(2.0, 0.0, 0.0),
                torque_nm_per_s: Vector3::zeros(),
            },
        );
        let (_, trace) = run(&p, 4.0);
        let tr = &trace.snapshot()[0];
        // 4 N at 2 N/s: 2 s after the onset.
        let h = tr.hazard_s.expect("hazard");
        assert!((h - 2.5).abs() < 0.005, "{h}");
    }

    #[test]
    fn stuck_keeps_the_value_with_advancing_time_stamps() {
        let p = plan(FaultKind::FtStuck, 0.5, Some(1.0), FaultParams::FtStuck);
        let (out, trace) = run(&p, 1.5);
        let a = out[260].as_ref().unwrap();
        let b = out[400].as_ref().unwrap();
        assert_eq!(a.wrench, b.wrench);
        assert!(b.time_s > a.time_s);
        let c = out[600].as_ref().unwrap();
        assert_ne!(c.wrench, a.wrench, "released at 1.0 s");
        // The healthy force rises 0.1 N/s: 0.05 N in half a second, far inside the budget.
        assert!(trace.snapshot()[0].hazard_s.is_none());
        assert!(trace.snapshot()[0].activated_s.is_some());
    }

    #[test]
    fn dropout_either_holds_an_old_sample_or_errors() {
        let p = plan(
            FaultKind::FtDropout,
            0.5,
            Some(0.8),
            FaultParams::FtDropout { as_error: false },
        );
        let (out, trace) = run(&p, 1.0);
        let held = out[300].as_ref().unwrap();
        assert!(held.time_s < 0.5);
        assert_eq!(out[350].as_ref().unwrap(), held);
        assert!(out[450].as_ref().unwrap().time_s > 0.8, "fresh again");
        // Held for 0.3 s > ft_stale_s 0.12: hazardous once older than that.
        let h = trace.snapshot()[0].hazard_s.expect("hazard");
        assert!((h - 0.62).abs() < 0.005, "{h}");

        let p = plan(
            FaultKind::FtDropout,
            0.5,
            Some(0.8),
            FaultParams::FtDropout { as_error: true },
        );
        let (out, trace) = run(&p, 1.0);
        assert!(matches!(out[300], Err(PortError::Timeout { .. })));
        assert!(out[450].is_ok());
        assert!(trace.snapshot()[0].hazard_s.is_some());
    }

    #[test]
    fn saturation_rails_one_channel_with_or_without_the_flag() {
        for flagged in [true, false] {
            let p = plan(
                FaultKind::FtSaturation,
                0.2,
                None,
                FaultParams::FtSaturation {
                    channel: 1,
                    value: -200.0,
                    flagged,
                },
            );
            let (out, _) = run(&p, 0.5);
            let s = out[200].as_ref().unwrap();
            assert_eq!(s.wrench.force_n.y, -200.0);
            assert_eq!(s.overloaded, flagged);
            assert!(!out[50].as_ref().unwrap().overloaded);
        }
    }

    #[test]
    fn spikes_last_one_sample() {
        let p = plan(
            FaultKind::FtSpikes,
            0.0,
            None,
            FaultParams::FtSpikes {
                width_s: 0.002,
                spikes: vec![(0.1001, Vector3::new(0.0, 0.0, 20.0))],
            },
        );
        let (out, trace) = run(&p, 0.3);
        let spiked: Vec<_> = out
            .iter()
            .filter_map(|s| s.as_ref().ok())
            .filter(|s| s.wrench.force_n.z > 0.0)
            .collect();
        assert_eq!(spiked.len(), 1, "{spiked:?}");
        assert!(trace.snapshot()[0].hazard_s.is_some());
    }

    #[test]
    fn without_ft_faults_samples_pass_untouched() {
        let p = FaultPlan::default();
        let trace = Trace::new(&p);
        let budget = ErrorBudget::from_limits(&SafetyLimits::default());
        let mut a = FaultyFt::new(Live { t: 0.0 }, &p, trace, budget);
        let mut b = Live { t: 0.0 };
        assert!(a.is_transparent());
        for _ in 0..100 {
            assert_eq!(a.read_wrench(), b.read_wrench());
        }
    }
}
