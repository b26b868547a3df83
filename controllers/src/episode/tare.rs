//! The tare stage: the F/T offset, averaged while the arm holds still in free air at the start.
//!
//! A strain-gauge sensor drifts by a few newtons between power-ups and with temperature; the
//! controller regulates a 4 N contact, so an offset left in would be a wrong setpoint. The real
//! arm clears it the same way (`clear_force_data`). An offset far above any drift means the probe
//! already touches something (or the sensor is faulty), and then the trial must not start.

use super::types::{EndReason, EpisodeConfig};
use crate::wrench::Wrench;

/// Ticks this close before the window's end already belong after it: the clock is stepped as
/// `start + n * period`, which can land a rounding error short of an end it should meet.
const WINDOW_SLACK_S: f64 = 1e-9;

/// The tare's running state.
#[derive(Clone, Debug)]
pub(super) struct Tare {
    end_s: f64,
    max_force_n: f64,
    sum: Wrench,
    samples: u32,
    /// What the contact wrenches lose: zero until the window has ended.
    offset: Wrench,
    averaged: bool,
}

impl Tare {
    /// A tare window of `cfg.tare_time_s` from `start_s` (the trial's first clock reading).
    pub(super) fn new(start_s: f64, cfg: &EpisodeConfig) -> Tare {
        Tare {
            end_s: start_s + cfg.tare_time_s,
            max_force_n: cfg.tare_max_force_n,
            sum: Wrench::ZERO,
            samples: 0,
            offset: Wrench::ZERO,
            averaged: false,
        }
    }

    /// When the window ends (the settle stage starts).
    pub(super) fn end_s(&self) -> f64 {
        self.end_s
    }

    /// Books the tick at `now_s`. Inside the window a good sample's contact wrench is summed (a
    /// failed one is left out; its `raw_contact` means nothing). On the first tick after the
    /// window the average becomes the offset, or the trial ends: an average above
    /// `tare_max_force_n` is a [`EndReason::PortFailure`]. Without a good sample nothing is
    /// removed. Returns whether the tick is inside the window (the arm holds still).
    pub(super) fn on_tick(
        &mut self,
        now_s: f64,
        raw_contact: &Wrench,
        sample_ok: bool,
    ) -> Result<bool, EndReason> {
        let taring = now_s < self.end_s - WINDOW_SLACK_S;
        if taring && sample_ok {
            self.sum = self.sum + *raw_contact;
            self.samples += 1;
        } else if !taring && self.samples > 0 && !self.averaged {
            self.averaged = true;
            let n = f64::from(self.samples);
            self.offset = Wrench::new(self.sum.force_n / n, self.sum.torque_nm / n);
            let force_n = self.offset.force_n.norm();
            if force_n > self.max_force_n {
                return Err(EndReason::PortFailure {
                    detail: format!(
                        "F/T tare saw {:.2} N (> {:.2} N): the probe touches something or the sensor is faulty",
                        force_n, self.max_force_n
                    ),
                });
            }
        }
        Ok(taring)
    }

    /// The contact wrench without the offset.
    pub(super) fn remove(&self, raw_contact: &Wrench) -> Wrench {
        *raw_contact - self.offset
    }
}

#[cfg(test)]
mod tests {
    use nalgebra::Vector3;

    use super::*;

    fn pressing(force_z_n: f64, torque_x_nm: f64) -> Wrench {
        Wrench::new(
            Vector3::new(0.0, 0.0, force_z_n),
            Vector3::new(torque_x_nm, 0.0, 0.0),
        )
    }

    /// 0.1 s from t = 1 s, the 3 N limit of the defaults.
    fn tare() -> Tare {
        let cfg = EpisodeConfig {
            tare_time_s: 0.1,
            ..EpisodeConfig::default()
        };
        assert_eq!(cfg.tare_max_force_n, 3.0);
        Tare::new(1.0, &cfg)
    }

    fn refusal(r: Result<bool, EndReason>) -> String {
        match r {
            Err(EndReason::PortFailure { detail }) => detail,
            other => panic!("expected a refused tare, got {other:?}"),
        }
    }

    #[test]
    fn the_averaged_offset_is_removed_after_the_window() {
        let mut t = tare();
        assert_eq!(t.on_tick(1.0, &pressing(-2.0, 0.01), true), Ok(true));
        assert_eq!(t.on_tick(1.05, &pressing(-2.2, 0.03), true), Ok(true));
        // Nothing is removed inside the window.
        assert_eq!(t.remove(&pressing(-2.0, 0.0)), pressing(-2.0, 0.0));
        assert_eq!(t.on_tick(1.1, &pressing(-9.0, 0.0), true), Ok(false));
        let avg = pressing((-2.0 + -2.2) / 2.0, (0.01 + 0.03) / 2.0);
        assert_eq!(t.offset, avg);
        let raw = pressing(-6.0, 0.5);
        assert_eq!(t.remove(&raw), raw - avg);
        // Later samples do not move it.
        assert_eq!(t.on_tick(1.2, &pressing(-1.0, 0.0), true), Ok(false));
        assert_eq!(t.offset, avg);
    }

    #[test]
    fn an_offset_over_tare_max_force_n_refuses_the_trial() {
        let mut t = tare();
        assert_eq!(t.on_tick(1.0, &pressing(-5.0, 0.0), true), Ok(true));
        let detail = refusal(t.on_tick(1.1, &Wrench::ZERO, true));
        assert_eq!(
            detail,
            "F/T tare saw 5.00 N (> 3.00 N): the probe touches something or the sensor is faulty"
        );
        // The limit itself is accepted.
        let mut t = tare();
        t.on_tick(1.0, &pressing(3.0, 0.0), true).expect("taring");
        assert_eq!(t.on_tick(1.1, &Wrench::ZERO, true), Ok(false));
        assert_eq!(t.offset.force_n.norm(), 3.0);
    }

    #[test]
    fn failed_samples_are_left_out_of_the_average() {
        let mut t = tare();
        t.on_tick(1.0, &pressing(-2.0, 0.0), true).expect("taring");
        // A failed read leaves the loop a zero wrench: counted, it would halve the offset.
        assert_eq!(t.on_tick(1.05, &Wrench::ZERO, false), Ok(true));
        assert_eq!(t.on_tick(1.1, &Wrench::ZERO, true), Ok(false));
        assert_eq!(t.offset, pressing(-2.0, 0.0));
    }

    #[test]
    fn without_a_good_sample_or_a_window_nothing_is_removed() {
        let mut t = tare();
        assert_eq!(t.on_tick(1.0, &pressing(-5.0, 0.0), false), Ok(true));
        assert_eq!(t.on_tick(1.1, &pressing(-5.0, 0.0), true), Ok(false));
        assert_eq!(t.offset, Wrench::ZERO);

        let cfg = EpisodeConfig {
            tare_time_s: 0.0,
            ..EpisodeConfig::default()
        };
        let mut t = Tare::new(1.0, &cfg);
        assert_eq!(t.end_s(), 1.0);
        assert_eq!(t.on_tick(1.0, &pressing(-5.0, 0.0), true), Ok(false));
        assert_eq!(t.remove(&pressing(-5.0, 0.0)), pressing(-5.0, 0.0));
    }

    #[test]
    fn a_tick_a_rounding_error_short_of_the_end_is_after_the_window() {
        let mut t = tare();
        assert_eq!(t.end_s(), 1.1);
        t.on_tick(1.0, &pressing(-1.0, 0.0), true).expect("taring");
        assert_eq!(t.on_tick(1.1 - 2e-9, &pressing(-2.0, 0.0), true), Ok(true));
        assert_eq!(
            t.on_tick(1.1 - 0.5e-9, &pressing(-9.0, 0.0), true),
            Ok(false)
        );
        assert_eq!(t.offset, pressing(-1.5, 0.0));
    }
}
