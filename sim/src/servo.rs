//! Joint servo model: how the RM65-B's controller moves a joint toward streamed targets.
//!
//! A position-controlled industrial arm follows pass-through targets (`movej_canfd`) through
//! stiff cascaded servos. Modelled per joint: the controller interpolates each new target over
//! the observed frame period (so a 50 Hz stream moves smoothly), a position loop with velocity
//! feed-forward feeds a velocity loop, and the result is clamped to the vendor speed and
//! acceleration limits, with a braking profile toward the final target so that the joint stops
//! without overshoot. Links are then driven kinematically (measurements.md): the contact and the
//! tissue model do the dynamics.

use controllers::StopKind;
use robot_models::JointLimit;
use serde::{Deserialize, Serialize};

use crate::error::SimError;

/// Servo parameters, shared by all joints.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ServoConfig {
    /// Position-loop bandwidth, Hz (proportional gain 2 pi f on the position error).
    pub position_bandwidth_hz: f64,
    /// Velocity-loop bandwidth, Hz (first-order tracking of the commanded velocity).
    pub velocity_bandwidth_hz: f64,
    /// Fraction of the URDF (vendor) speed limits the servos may use.
    pub speed_scale: f64,
    /// Fraction of the URDF acceleration limits the servos may use.
    pub accel_scale: f64,
    /// Interpolate each streamed target over the observed frame period (the controller's
    /// follow mode); off means step targets.
    pub interpolate_stream: bool,
    /// Longest frame period used for interpolation, s (a stream paused longer is a new start).
    pub max_interpolation_period_s: f64,
    /// Deceleration of an emergency stop, rad/s^2 (a slow stop uses the acceleration limit).
    pub emergency_decel_rad_s2: f64,
}

impl Default for ServoConfig {
    fn default() -> Self {
        Self {
            position_bandwidth_hz: 12.0,
            velocity_bandwidth_hz: 60.0,
            speed_scale: 1.0,
            accel_scale: 1.0,
            interpolate_stream: true,
            max_interpolation_period_s: 0.1,
            emergency_decel_rad_s2: 60.0,
        }
    }
}

impl ServoConfig {
    pub(crate) fn validate(&self, step_s: f64) -> Result<(), SimError> {
        let pos = |field, v: f64, expected| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(SimError::BadConfig {
                    field,
                    value: v.to_string(),
                    expected,
                })
            }
        };
        pos(
            "servo.position_bandwidth_hz",
            self.position_bandwidth_hz,
            "a positive frequency",
        )?;
        pos(
            "servo.velocity_bandwidth_hz",
            self.velocity_bandwidth_hz,
            "a positive frequency",
        )?;
        pos("servo.speed_scale", self.speed_scale, "a positive fraction")?;
        pos("servo.accel_scale", self.accel_scale, "a positive fraction")?;
        pos(
            "servo.max_interpolation_period_s",
            self.max_interpolation_period_s,
            "a positive period",
        )?;
        pos(
            "servo.emergency_decel_rad_s2",
            self.emergency_decel_rad_s2,
            "a positive deceleration",
        )?;
        // Explicit integration of the velocity loop is stable for kv * dt < 2; keep margin.
        let kv_dt = 2.0 * std::f64::consts::PI * self.velocity_bandwidth_hz * step_s;
        if kv_dt > 1.0 {
            return Err(SimError::BadConfig {
                field: "servo.velocity_bandwidth_hz",
                value: self.velocity_bandwidth_hz.to_string(),
                expected: "at most 1 / (2 pi step_s) for a stable discrete velocity loop",
            });
        }
        if self.position_bandwidth_hz * 3.0 > self.velocity_bandwidth_hz {
            return Err(SimError::BadConfig {
                field: "servo.position_bandwidth_hz",
                value: self.position_bandwidth_hz.to_string(),
                expected: "at most a third of velocity_bandwidth_hz (cascade separation)",
            });
        }
        Ok(())
    }
}

#[derive(Clone, Copy, Debug, PartialEq)]
enum Mode {
    Tracking,
    Stopping { decel_rad_s2: f64 },
    Stopped,
}

/// State of one joint servo.
#[derive(Clone, Debug)]
pub(crate) struct JointServo {
    limit: JointLimit,
    v_max: f64,
    a_max: f64,
    kp: f64,
    kv: f64,
    pub q: f64,
    pub qd: f64,
    pub qdd: f64,
    /// Latest accepted target and the interpolation ramp toward it.
    target: f64,
    ramp_from: f64,
    ramp_start_s: f64,
    ramp_period_s: f64,
    last_arrival_s: Option<f64>,
    mode: Mode,
    /// Times the joint had to be stopped hard at a position limit.
    pub limit_hits: u64,
}

impl JointServo {
    pub fn new(limit: JointLimit, cfg: &ServoConfig, q: f64) -> Self {
        Self {
            limit,
            v_max: limit.max_speed_rad_s * cfg.speed_scale,
            a_max: limit.max_accel_rad_s2 * cfg.accel_scale,
            kp: 2.0 * std::f64::consts::PI * cfg.position_bandwidth_hz,
            kv: 2.0 * std::f64::consts::PI * cfg.velocity_bandwidth_hz,
            q,
            qd: 0.0,
            qdd: 0.0,
            target: q,
            ramp_from: q,
            ramp_start_s: 0.0,
            ramp_period_s: 0.0,
            last_arrival_s: None,
            mode: Mode::Tracking,
            limit_hits: 0,
        }
    }

    pub fn max_speed_rad_s(&self) -> f64 {
        self.v_max
    }

    pub fn max_accel_rad_s2(&self) -> f64 {
        self.a_max
    }

    pub fn target(&self) -> f64 {
        self.target
    }

    pub fn is_stopped(&self) -> bool {
        !matches!(self.mode, Mode::Tracking)
    }

    /// Whether a stop has brought the joint to rest.
    pub fn is_at_rest_after_stop(&self) -> bool {
        matches!(self.mode, Mode::Stopped)
    }

    /// Teleport (trial start): at rest at `q`, tracking `q`.
    pub fn reset(&mut self, q: f64) {
        self.q = q;
        self.qd = 0.0;
        self.qdd = 0.0;
        self.target = q;
        self.ramp_from = q;
        self.ramp_period_s = 0.0;
        self.last_arrival_s = None;
        self.mode = Mode::Tracking;
    }

    /// Accepts a new target (already checked against limits) arriving at `now_s`.
    pub fn set_target(&mut self, target: f64, now_s: f64, cfg: &ServoConfig) {
        if !matches!(self.mode, Mode::Tracking) {
            return;
        }
        let period = self
            .last_arrival_s
            .map(|t| now_s - t)
            .filter(|p| *p > 0.0 && *p <= cfg.max_interpolation_period_s);
        // Start the ramp from where the reference is now, so a new frame mid-ramp stays smooth.
        self.ramp_from = self.reference(now_s).0;
        self.target = target;
        self.ramp_start_s = now_s;
        self.ramp_period_s = if cfg.interpolate_stream {
            period.unwrap_or(0.0)
        } else {
            0.0
        };
        self.last_arrival_s = Some(now_s);
    }

    pub fn stop(&mut self, kind: StopKind, cfg: &ServoConfig) {
        let decel = match kind {
            StopKind::Slow => self.a_max,
            StopKind::Emergency => cfg.emergency_decel_rad_s2.max(self.a_max),
        };
        self.mode = Mode::Stopping {
            decel_rad_s2: decel,
        };
    }

    /// Interpolated reference position, its rate, and whether the ramp is still running at `t`.
    fn reference(&self, t: f64) -> (f64, f64, bool) {
        if self.ramp_period_s > 0.0 {
            let s = (t - self.ramp_start_s) / self.ramp_period_s;
            // The ramp's last instant still carries its rate, so a stream at the physics rate
            // is followed with feed-forward rather than treated as a string of stops.
            if s <= 1.0 + 1e-9 {
                let slope = (self.target - self.ramp_from) / self.ramp_period_s;
                let q = self.ramp_from + (self.target - self.ramp_from) * s.clamp(0.0, 1.0);
                return (q, slope, true);
            }
        }
        (self.target, 0.0, false)
    }

    /// Advances the joint from `t_s` to `t_s + dt`.
    pub fn step(&mut self, t_s: f64, dt: f64) {
        let qd0 = self.qd;
        let accel = match self.mode {
            Mode::Tracking => {
                let (q_ref, v_ff, ramping) = self.reference(t_s + dt);
                let mut v_des = v_ff + self.kp * (q_ref - self.q);
                // Once the reference rests on the target (a single jump, or a stream that
                // stopped), brake toward it: never faster than what stops the joint on it.
                let d = self.target - self.q;
                if !ramping && v_des * d > 0.0 {
                    // The velocity loop trails its command by ~1/kv: leave that distance spare,
                    // and plan the stop at 85 % of the acceleration limit.
                    let d_eff = (d.abs() - qd0.abs() / self.kv).max(0.0);
                    let v_brake = (2.0 * 0.85 * self.a_max * d_eff).sqrt();
                    v_des = v_des.signum() * v_des.abs().min(v_brake);
                }
                v_des = v_des.clamp(-self.v_max, self.v_max);
                (self.kv * (v_des - qd0)).clamp(-self.a_max, self.a_max)
            }
            Mode::Stopping { decel_rad_s2 } => {
                let a = -qd0.signum() * decel_rad_s2.min(qd0.abs() / dt);
                if (qd0 + a * dt).abs() < 1e-12 {
                    self.mode = Mode::Stopped;
                }
                a
            }
            Mode::Stopped => 0.0,
        };
        let mut qd1 = (qd0 + accel * dt).clamp(-self.v_max, self.v_max);
        let mut q1 = self.q + 0.5 * (qd0 + qd1) * dt;
        if q1 > self.limit.upper_rad || q1 < self.limit.lower_rad {
            q1 = self.limit.clamp(q1);
            qd1 = 0.0;
            self.limit_hits += 1;
        }
        if matches!(self.mode, Mode::Stopped) {
            qd1 = 0.0;
        }
        self.qdd = (qd1 - qd0) / dt;
        self.qd = qd1;
        self.q = q1;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn lim() -> JointLimit {
        JointLimit {
            lower_rad: -2.0,
            upper_rad: 2.0,
            max_speed_rad_s: 3.0,
            max_accel_rad_s2: 10.0,
        }
    }

    #[test]
    fn big_step_respects_speed_and_acceleration_and_lands_on_target() {
        let cfg = ServoConfig::default();
        let mut s = JointServo::new(lim(), &cfg, 0.0);
        s.set_target(1.5, 0.0, &cfg);
        let dt = 1e-3;
        let mut vmax: f64 = 0.0;
        for k in 0..3000 {
            s.step(k as f64 * dt, dt);
            assert!(s.qd.abs() <= 3.0 + 1e-12);
            assert!(s.qdd.abs() <= 10.0 + 1e-9, "accel {}", s.qdd);
            assert!(s.q <= 1.5 + 1e-3, "overshoot {}", s.q);
            vmax = vmax.max(s.qd.abs());
        }
        assert!((s.q - 1.5).abs() < 1e-6, "settled at {}", s.q);
        assert!(
            vmax > 2.9,
            "reaches the speed limit on a long move ({vmax})"
        );
        assert_eq!(s.limit_hits, 0);
    }

    #[test]
    fn slow_and_emergency_stops_decelerate_and_hold() {
        let cfg = ServoConfig::default();
        for (kind, decel) in [(StopKind::Slow, 10.0), (StopKind::Emergency, 60.0)] {
            let mut s = JointServo::new(lim(), &cfg, -1.5);
            s.set_target(1.5, 0.0, &cfg);
            let dt = 1e-3;
            let mut t = 0.0;
            while s.qd < 2.0 {
                s.step(t, dt);
                t += dt;
            }
            s.stop(kind, &cfg);
            let mut steps = 0;
            while s.qd.abs() > 0.0 {
                s.step(t, dt);
                t += dt;
                steps += 1;
                assert!(s.qdd.abs() <= decel + 1e-9);
            }
            // 2 rad/s at `decel` stops in 2/decel s.
            assert!(
                (steps as f64 * dt - 2.0 / decel).abs() < 3e-3,
                "{kind:?} took {steps} steps"
            );
            let q = s.q;
            s.set_target(0.0, t, &cfg); // ignored after a stop
            for _ in 0..100 {
                s.step(t, dt);
                t += dt;
            }
            assert_eq!(s.q, q);
        }
    }
}
