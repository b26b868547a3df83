//! The contact-force statistics of a trial: booked every control tick, summarised at the finish.
//!
//! The peak force, the peak torque and the time above the monitor's warn level count over the
//! whole trial (a press during the settle hurts as much as one during the scan). The
//! distribution (mean normal force, p99) and the time outside the setpoint's band count over
//! the scan only: the settle is there to reach the setpoint, not to hold it.

use super::types::ForceStats;
use crate::wrench::Wrench;

/// The statistics' running state.
pub(super) struct ForceLog {
    scan_start_s: f64,
    setpoint_n: Option<f64>,
    band_n: f64,
    warn_n: f64,
    period_s: f64,
    stats: ForceStats,
    /// |force| of every scan tick, for the p99 (f32: a 100 s trial at 250 Hz keeps 25 000).
    forces_n: Vec<f32>,
    normal_sum_n: f64,
}

impl ForceLog {
    /// Statistics of ticks `period_s` long, whose scan starts at `scan_start_s`; the band is
    /// `setpoint_n ± band_n` where the normal force is controlled.
    pub(super) fn new(
        scan_start_s: f64,
        setpoint_n: Option<f64>,
        band_n: f64,
        warn_n: f64,
        period_s: f64,
    ) -> ForceLog {
        ForceLog {
            scan_start_s,
            setpoint_n,
            band_n,
            warn_n,
            period_s,
            stats: ForceStats::default(),
            forces_n: Vec::new(),
            normal_sum_n: 0.0,
        }
    }

    /// Books the tick at `now_s` with its (tared) contact wrench and normal force. Only ticks
    /// with an F/T sample are booked: without one the contact is unknown, not zero.
    pub(super) fn book(&mut self, now_s: f64, contact: &Wrench, normal_force_n: f64) {
        let stats = &mut self.stats;
        let f = contact.force_n.norm();
        stats.max_force_n = stats.max_force_n.max(f);
        stats.max_torque_nm = stats.max_torque_nm.max(contact.torque_nm.norm());
        if f > self.warn_n {
            stats.time_above_warn_s += self.period_s;
        }
        if now_s >= self.scan_start_s {
            self.forces_n.push(f as f32);
            self.normal_sum_n += normal_force_n;
            if let Some(sp) = self.setpoint_n {
                if (normal_force_n - sp).abs() > self.band_n {
                    stats.time_outside_band_s += self.period_s;
                }
            }
        }
    }

    /// The statistics of the booked ticks.
    pub(super) fn summary(self) -> ForceStats {
        let mut stats = self.stats;
        let mut forces_n = self.forces_n;
        stats.samples = forces_n.len() as u64;
        if !forces_n.is_empty() {
            stats.mean_normal_force_n = self.normal_sum_n / forces_n.len() as f64;
            forces_n.sort_by(|a, b| a.total_cmp(b));
            let idx = ((forces_n.len() as f64 - 1.0) * 0.99).round() as usize;
            stats.p99_force_n = forces_n[idx] as f64;
        }
        stats
    }
}

#[cfg(test)]
mod tests {
    use nalgebra::Vector3;

    use super::*;

    const PERIOD_S: f64 = 0.004;

    fn pressing(normal_n: f64) -> Wrench {
        Wrench::new(
            Vector3::new(0.0, 0.0, -normal_n),
            Vector3::new(0.1, 0.0, 0.0),
        )
    }

    /// Scan from 1 s, 4 ± 2 N, warn at 10 N.
    fn log() -> ForceLog {
        ForceLog::new(1.0, Some(4.0), 2.0, 10.0, PERIOD_S)
    }

    #[test]
    fn peaks_and_warn_time_count_from_the_start_the_rest_from_the_scan() {
        let mut l = log();
        l.book(0.5, &pressing(12.0), 12.0); // settle: a press above warn, out of band
        l.book(1.0, &pressing(4.0), 4.0);
        l.book(1.004, &pressing(7.0), 7.0); // out of band, below warn
        let s = l.summary();
        assert_eq!(s.max_force_n, 12.0);
        assert_eq!(s.max_torque_nm, 0.1);
        assert_eq!(s.time_above_warn_s, PERIOD_S);
        assert_eq!(s.time_outside_band_s, PERIOD_S);
        assert_eq!(s.samples, 2);
        assert_eq!(s.mean_normal_force_n, 5.5);
    }

    #[test]
    fn the_p99_is_the_99th_percentile_of_the_scan_ticks() {
        let mut l = log();
        for i in 0..201 {
            // 0..200 N in a shuffled order.
            let f = ((i * 37) % 201) as f64;
            l.book(1.0 + i as f64 * PERIOD_S, &pressing(f), f);
        }
        let s = l.summary();
        // round(200 * 0.99) = 198.
        assert_eq!(s.p99_force_n, 198.0);
        assert_eq!(s.samples, 201);
    }

    #[test]
    fn without_a_setpoint_there_is_no_band_and_without_scan_ticks_no_distribution() {
        let mut l = ForceLog::new(1.0, None, 2.0, 10.0, PERIOD_S);
        l.book(0.5, &pressing(7.0), 7.0);
        l.book(1.5, &pressing(9.0), 9.0);
        assert_eq!(l.summary().time_outside_band_s, 0.0);

        let mut l = log();
        l.book(0.5, &pressing(7.0), 7.0);
        let s = l.summary();
        assert_eq!(
            (s.samples, s.p99_force_n, s.mean_normal_force_n),
            (0, 0.0, 0.0)
        );
        assert_eq!(s.max_force_n, 7.0);
    }
}
