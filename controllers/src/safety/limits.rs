//! The limits the safety monitor enforces, with where each default comes from.

use serde::{Deserialize, Serialize};

/// Safety limits. Forces and torques are the contact wrench on the probe (gravity compensated),
/// speeds are of the probe TCP, the workspace box is in the `base` frame.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SafetyLimits {
    /// Warn level of the contact force magnitude. Twice the 4 N scanning setpoint: above it the
    /// monitor logs and refuses any command that would press deeper.
    pub force_warn_n: f64,
    /// Hard level: retract. Robotic carotid scanners limit probe force to ~10 N by design and
    /// neck scans need a few newtons, so 12 N leaves room for swallowing and pulsation transients
    /// without allowing the 20-35 N used on the abdomen.
    pub force_hard_n: f64,
    /// The hard force rule looks this far ahead: it retracts when the force, extrapolated
    /// from its rise over the last 20 ms, would pass the hard limit within this time. A
    /// retract needs about this long to turn a rising force around (the servo's start-up), so
    /// a trigger at the limit itself lets the true force overshoot it (0.1-0.2 N in the push
    /// campaigns); 20 ms of lead at the fastest pushes (~60 N/s) means retracting at ~10.8 N.
    /// A force holding steady near the limit is unaffected. 0: no lead.
    pub force_lead_s: f64,
    /// Warn level of the contact torque magnitude about the TCP (a 38 mm face rocking on skin
    /// makes ~0.1-0.3 N m at scanning force).
    pub torque_warn_nm: f64,
    /// Hard torque level: the probe edge is digging in.
    pub torque_hard_nm: f64,
    /// TCP speed limit: a sonographer rarely exceeds ~50 mm/s on the neck; the vendor's 1.8 m/s
    /// arm limit is far above anything safe on a person.
    pub max_tcp_speed_m_s: f64,
    /// TCP angular speed limit (~45 deg/s).
    pub max_tcp_angular_speed_rad_s: f64,
    /// Workspace box in `base` (m): the probe TCP must stay in it. Scenarios set it around the
    /// neck; the default is the reachable region in front of the arm above the table.
    pub workspace_min_m: [f64; 3],
    pub workspace_max_m: [f64; 3],
    /// Keep every joint this far inside its limits (the vendor controller stops hard at them).
    pub joint_limit_margin_rad: f64,
    /// F/T samples older than this are stale. The Gen2 controller's force data may be polled no
    /// faster than every 50 ms, so 0.12 s tolerates one late poll but not two.
    pub ft_stale_s: f64,
    /// Arm states older than this are stale (streaming runs at 10-20 ms periods).
    pub arm_stale_s: f64,
    /// How far to retract along -z of the probe on a breach, and how fast. The retract must
    /// outrun a patient moving toward the probe (a cough or a startle: 5 mm in 0.3 s peaks at
    /// ~26 mm/s), or the force keeps rising while the probe backs away: at 20 mm/s the safety
    /// campaigns saw 0.75 % of such pushes end above the hard limit. Moving away from the
    /// patient, the TCP speed limit (50 mm/s) is the bound; 15 mm then take 0.3 s.
    pub retract_distance_m: f64,
    pub retract_speed_m_s: f64,
    /// F/T plausibility: between two consecutive distinct samples the raw force may change by at
    /// most `ft_max_step_n + ft_max_rate_n_s * dt`. Tissue cannot do more: at the 50 mm/s speed
    /// limit and the stiffest neck contact at the hard limit (~6 N/mm with the exponential law)
    /// force changes by ~300 N/s, 1.2 N per 4 ms control tick; the 2 N step covers sensor noise
    /// (0.05 N), quantisation and inertial loads of the probe. A faster change is a bias jump, a
    /// spike or a broken gauge, never contact. 0 disables the rule.
    pub ft_max_step_n: f64,
    pub ft_max_rate_n_s: f64,
    /// The same for the torque: rocking a 38 mm face changes the contact torque by < 0.3 N m/s,
    /// but the probe's own inertia under a jerky command stream (a jittery link) moves the
    /// reading by ~0.15 N m per tick; 0.25 N m stays inside the 0.6 N m torque margin.
    pub ft_max_step_nm: f64,
    pub ft_max_rate_nm_s: f64,
    /// Bit-identical raw readings for this long while the TCP moves at least
    /// `ft_frozen_motion_m` mean a stuck sensor: a live strain-gauge sensor never repeats all six
    /// channels (noise ~0.05 N against a 0.001 N resolution), and staleness cannot see it because
    /// the time stamps keep advancing. 0.1 s is 50 samples at 500 Hz (the vendor driver's own
    /// frozen-data check waits 50 polls). 0 disables the rule.
    pub ft_frozen_s: f64,
    pub ft_frozen_motion_m: f64,
    /// Bit-identical raw readings for this long mean a stuck sensor even while the probe holds
    /// still: then only the patient moves the contact, and breathing against a held probe can
    /// add several newtons that a stuck reading hides. Off by default (0) because a noise-free
    /// sensor (an ideal twin sensor, a controller resending one cached sample) repeats itself
    /// legitimately on a still probe; turn it on where the sensor is known to be live, as the
    /// safety campaigns do (0.5 s: 250 samples at 500 Hz, 25 of the RealMan driver's 20 ms polls).
    pub ft_frozen_static_s: f64,
}

impl Default for SafetyLimits {
    fn default() -> Self {
        SafetyLimits {
            force_warn_n: 8.0,
            force_hard_n: 12.0,
            force_lead_s: 0.02,
            torque_warn_nm: 0.6,
            torque_hard_nm: 1.2,
            max_tcp_speed_m_s: 0.05,
            max_tcp_angular_speed_rad_s: 0.8,
            workspace_min_m: [0.10, -0.40, -0.10],
            workspace_max_m: [0.70, 0.40, 0.60],
            joint_limit_margin_rad: 3f64.to_radians(),
            ft_stale_s: 0.12,
            arm_stale_s: 0.06,
            retract_distance_m: 0.015,
            retract_speed_m_s: 0.05,
            ft_max_step_n: 2.0,
            ft_max_rate_n_s: 300.0,
            ft_max_step_nm: 0.25,
            ft_max_rate_nm_s: 5.0,
            ft_frozen_s: 0.1,
            ft_frozen_motion_m: 0.5e-3,
            ft_frozen_static_s: 0.0,
        }
    }
}

impl SafetyLimits {
    /// Every limit positive and finite, warn below hard, a non-empty box.
    pub fn validate(&self) -> Result<(), String> {
        let pos = [
            ("force_warn_n", self.force_warn_n),
            ("force_hard_n", self.force_hard_n),
            ("torque_warn_nm", self.torque_warn_nm),
            ("torque_hard_nm", self.torque_hard_nm),
            ("max_tcp_speed_m_s", self.max_tcp_speed_m_s),
            (
                "max_tcp_angular_speed_rad_s",
                self.max_tcp_angular_speed_rad_s,
            ),
            ("ft_stale_s", self.ft_stale_s),
            ("arm_stale_s", self.arm_stale_s),
            ("retract_distance_m", self.retract_distance_m),
            ("retract_speed_m_s", self.retract_speed_m_s),
        ];
        for (name, v) in pos {
            if !(v.is_finite() && v > 0.0) {
                return Err(format!("safety.{name} = {v}: expected a finite value > 0"));
            }
        }
        if !(self.force_lead_s.is_finite() && (0.0..=1.0).contains(&self.force_lead_s)) {
            return Err(format!(
                "safety.force_lead_s = {}: expected 0 <= lead <= 1 s",
                self.force_lead_s
            ));
        }
        for (name, v) in [
            ("ft_max_step_n", self.ft_max_step_n),
            ("ft_max_rate_n_s", self.ft_max_rate_n_s),
            ("ft_max_step_nm", self.ft_max_step_nm),
            ("ft_max_rate_nm_s", self.ft_max_rate_nm_s),
            ("ft_frozen_s", self.ft_frozen_s),
            ("ft_frozen_motion_m", self.ft_frozen_motion_m),
            ("ft_frozen_static_s", self.ft_frozen_static_s),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(format!(
                    "safety.{name} = {v}: expected a finite value >= 0 (0 disables the rule)"
                ));
            }
        }
        if !(self.joint_limit_margin_rad.is_finite() && self.joint_limit_margin_rad >= 0.0) {
            return Err("safety.joint_limit_margin_rad: expected a finite value >= 0".into());
        }
        if self.force_warn_n >= self.force_hard_n {
            return Err(format!(
                "safety.force_warn_n = {} must be below force_hard_n = {}",
                self.force_warn_n, self.force_hard_n
            ));
        }
        if self.torque_warn_nm >= self.torque_hard_nm {
            return Err(format!(
                "safety.torque_warn_nm = {} must be below torque_hard_nm = {}",
                self.torque_warn_nm, self.torque_hard_nm
            ));
        }
        for i in 0..3 {
            if self.workspace_min_m[i] >= self.workspace_max_m[i] {
                return Err(format!(
                    "safety.workspace_min_m[{i}] = {} must be below workspace_max_m[{i}] = {}",
                    self.workspace_min_m[i], self.workspace_max_m[i]
                ));
            }
        }
        Ok(())
    }
}
