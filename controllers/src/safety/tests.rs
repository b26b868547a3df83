//! One test per rule, plus property tests of what the monitor lets through.

use nalgebra::Vector3;
use proptest::prelude::*;

use super::*;
use crate::kinematics::Kinematics;
use crate::ports::{PortError, StopKind, WrenchSample};
use crate::testing::{down_pose_q, state_at, CartesianKinematics, FencedKinematics};
use crate::wrench::Wrench;

const DT: f64 = 0.004;

fn sample(t: f64) -> WrenchSample {
    WrenchSample {
        time_s: t,
        wrench: Wrench::ZERO,
        overloaded: false,
    }
}

fn pressing(force_n: f64) -> Wrench {
    // The tissue pushes the probe back along its -z.
    Wrench::new(Vector3::new(0.0, 0.0, -force_n), Vector3::zeros())
}

struct Tick {
    now: f64,
    q: [f64; 6],
    arm_time: f64,
    ft: Result<WrenchSample, PortError>,
    contact: Wrench,
}

impl Tick {
    fn ok(now: f64, q: [f64; 6], force_n: f64) -> Tick {
        Tick {
            now,
            q,
            arm_time: now,
            ft: Ok(sample(now)),
            contact: pressing(force_n),
        }
    }
}

fn gate(m: &mut SafetyMonitor, t: &Tick, proposed: Option<[f64; 6]>) -> Gate {
    gate_with(&CartesianKinematics, m, t, proposed)
}

fn gate_with(
    kinematics: &dyn Kinematics,
    m: &mut SafetyMonitor,
    t: &Tick,
    proposed: Option<[f64; 6]>,
) -> Gate {
    let st = state_at(t.q, t.arm_time);
    let inputs = SafetyInputs {
        now_s: t.now,
        arm: Ok(&st),
        ft: t.ft.as_ref(),
        contact: t.contact,
        period_s: DT,
    };
    m.gate(kinematics, &inputs, proposed.as_ref())
}

fn q0() -> [f64; 6] {
    down_pose_q(0.4, 0.0, 0.15)
}

fn last_rule(m: &SafetyMonitor) -> Rule {
    m.events().last().expect("an event").rule
}

#[test]
fn passes_a_small_move() {
    let mut m = SafetyMonitor::new(SafetyLimits::default());
    let mut q = q0();
    q[0] += 0.00005;
    assert_eq!(
        gate(&mut m, &Tick::ok(0.0, q0(), 3.0), Some(q)),
        Gate::Send(q)
    );
    assert!(m.events().is_empty());
}

#[test]
fn hard_force_retracts_along_minus_z_then_stops() {
    let lim = SafetyLimits::default();
    let mut m = SafetyMonitor::new(lim.clone());
    let g = gate(&mut m, &Tick::ok(1.0, q0(), 15.0), Some(q0()));
    assert!(matches!(g, Gate::Retract(_)));
    assert_eq!(last_rule(&m), Rule::ForceHard);
    let mut t = 1.0;
    let mut last_z = CartesianKinematics.probe_pose(&q0()).translation.z;
    loop {
        t += DT;
        match gate(&mut m, &Tick::ok(t, q0(), 15.0), Some(q0())) {
            Gate::Retract(q) => {
                // Probe points down, so retracting along its -z raises the base z.
                let z = CartesianKinematics.probe_pose(&q).translation.z;
                assert!(z >= last_z - 1e-12);
                last_z = z;
            }
            Gate::Stop(StopKind::Slow) => break,
            other => panic!("unexpected {other:?}"),
        }
        assert!(t < 5.0, "retract never ended");
    }
    let start_z = CartesianKinematics.probe_pose(&q0()).translation.z;
    assert!((last_z - start_z - lim.retract_distance_m).abs() < 1e-3);
    assert_eq!(
        gate(&mut m, &Tick::ok(t + DT, q0(), 0.0), Some(q0())),
        Gate::Hold
    );
    assert_eq!(
        m.events().last().map(|e| e.action),
        Some(SafetyAction::Stop)
    );
}

#[test]
fn warn_force_logs_once_and_blocks_pressing_deeper() {
    let mut m = SafetyMonitor::new(SafetyLimits::default());
    let mut deeper = q0();
    deeper[2] -= 0.00008; // base -z = probe +z: pressing
    deeper[0] += 0.00005;
    let g = gate(&mut m, &Tick::ok(0.0, q0(), 9.0), Some(deeper));
    let Gate::Send(q) = g else { panic!("{g:?}") };
    assert!((q[2] - q0()[2]).abs() < 1e-12, "z trimmed");
    // Sideways and tilting motion is held too (a tilt presses the face's edge in) ...
    assert!((q[0] - q0()[0]).abs() < 1e-12, "x held");
    let mut tilted = q0();
    tilted[3] += 0.01;
    let g = gate(&mut m, &Tick::ok(DT, q0(), 9.2), Some(tilted));
    let Gate::Send(q) = g else { panic!("{g:?}") };
    assert!((q[3] - q0()[3]).abs() < 1e-12, "tilt held");
    // ... and backing off passes.
    let mut back = q0();
    back[2] += 0.00008;
    back[0] += 0.00005;
    let g = gate(&mut m, &Tick::ok(2.0 * DT, q0(), 9.1), Some(back));
    let Gate::Send(q) = g else { panic!("{g:?}") };
    assert!((q[2] - back[2]).abs() < 1e-12, "retreat kept");
    assert!((q[0] - q0()[0]).abs() < 1e-12, "x held");
    gate(&mut m, &Tick::ok(3.0 * DT, q0(), 9.5), Some(q0()));
    assert_eq!(m.events().len(), 1);
    assert_eq!(m.events()[0].rule, Rule::ForceWarn);
    assert_eq!(m.events()[0].action, SafetyAction::Warn);
}

#[test]
fn a_retract_starts_from_the_last_command_when_the_servo_lags_behind_it() {
    let lim = SafetyLimits::default();
    let mut m = SafetyMonitor::new(lim.clone());
    // Retreating: the last command is 0.15 mm further back (base +z, the probe points down)
    // than where the lagging servo is measured.
    let mut back = q0();
    back[2] += 0.00015;
    back[0] += 0.00001;
    assert!(matches!(
        gate(&mut m, &Tick::ok(0.0, q0(), 5.0), Some(back)),
        Gate::Send(_)
    ));
    let g = gate(&mut m, &Tick::ok(DT, q0(), 15.0), Some(back));
    let Gate::Retract(q) = g else { panic!("{g:?}") };
    // From the last command, already one period along: never toward the tissue.
    let expect = back[2] + lim.retract_speed_m_s * DT;
    assert!((q[2] - expect).abs() < 1e-9, "{} vs {expect}", q[2]);
}

#[test]
fn a_force_rising_fast_toward_the_hard_limit_retracts_before_it() {
    let lim = SafetyLimits::default();
    let mut m = SafetyMonitor::new(lim.clone());
    // 60 N/s: 0.24 N per 4 ms tick, from 10 N.
    let mut fired = None;
    for i in 0..20 {
        let t = i as f64 * DT;
        let f = 10.0 + 60.0 * t;
        let g = gate(&mut m, &tick_raw(t, q0(), raw(t, -f), f), Some(q0()));
        if matches!(g, Gate::Retract(_)) {
            fired = Some(f);
            break;
        }
    }
    let f = fired.expect("retracted");
    assert!(f < lim.force_hard_n, "retracted at {f} N, before the limit");
    assert!(
        f >= lim.force_hard_n - 60.0 * lim.force_lead_s - 0.25,
        "{f}"
    );
    let e = m.events().last().expect("event");
    assert_eq!(e.rule, Rule::ForceHard);
    assert!(
        e.value > lim.force_hard_n,
        "the predicted force is reported: {e}"
    );
    // A force holding steady just under the limit is left alone.
    let mut m = SafetyMonitor::new(lim);
    for i in 0..50 {
        let t = i as f64 * DT;
        let g = gate(&mut m, &tick_raw(t, q0(), raw(t, -11.9), 11.9), Some(q0()));
        assert!(matches!(g, Gate::Send(_)), "{g:?}");
    }
}

#[test]
fn hard_torque_retracts() {
    let mut m = SafetyMonitor::new(SafetyLimits::default());
    let mut t = Tick::ok(0.0, q0(), 3.0);
    t.contact.torque_nm = Vector3::new(2.0, 0.0, 0.0);
    assert!(matches!(gate(&mut m, &t, Some(q0())), Gate::Retract(_)));
    assert_eq!(last_rule(&m), Rule::TorqueHard);
}

#[test]
fn too_fast_a_target_retracts() {
    let mut m = SafetyMonitor::new(SafetyLimits::default());
    let mut q = q0();
    q[1] += 0.001; // 1 mm in 4 ms = 0.25 m/s
    assert!(matches!(
        gate(&mut m, &Tick::ok(0.0, q0(), 3.0), Some(q)),
        Gate::Retract(_)
    ));
    assert_eq!(last_rule(&m), Rule::TcpSpeed);
}

#[test]
fn too_fast_a_rotation_retracts() {
    let mut m = SafetyMonitor::new(SafetyLimits::default());
    let mut q = q0();
    q[5] += 0.01; // 2.5 rad/s
    assert!(matches!(
        gate(&mut m, &Tick::ok(0.0, q0(), 3.0), Some(q)),
        Gate::Retract(_)
    ));
    assert_eq!(last_rule(&m), Rule::TcpAngularSpeed);
}

#[test]
fn leaving_the_workspace_retracts() {
    let lim = SafetyLimits {
        workspace_max_m: [0.40001, 0.4, 0.6],
        ..SafetyLimits::default()
    };
    let mut m = SafetyMonitor::new(lim);
    let mut q = q0();
    q[0] += 0.00005;
    assert!(matches!(
        gate(&mut m, &Tick::ok(0.0, q0(), 3.0), Some(q)),
        Gate::Retract(_)
    ));
    assert_eq!(last_rule(&m), Rule::Workspace);
}

#[test]
fn joint_limit_margin_retracts() {
    let mut m = SafetyMonitor::new(SafetyLimits::default());
    let mut q = q0();
    q[3] = 3.99; // limit 4.0, margin 3 deg
    let mut cur = q0();
    cur[3] = 3.99;
    assert!(matches!(
        gate(&mut m, &Tick::ok(0.0, cur, 3.0), Some(q)),
        Gate::Retract(_) | Gate::Stop(_)
    ));
    assert_eq!(m.events()[0].rule, Rule::JointLimit);
}

#[test]
fn stale_ft_retracts() {
    let mut m = SafetyMonitor::new(SafetyLimits::default());
    let mut t = Tick::ok(1.0, q0(), 3.0);
    t.ft = Ok(sample(0.5));
    assert!(matches!(gate(&mut m, &t, Some(q0())), Gate::Retract(_)));
    assert_eq!(last_rule(&m), Rule::FtStale);
    assert!((m.events()[0].measured_at_s - 0.5).abs() < 1e-12);
}

#[test]
fn missing_ft_retracts() {
    let mut m = SafetyMonitor::new(SafetyLimits::default());
    let mut t = Tick::ok(1.0, q0(), 3.0);
    t.ft = Err(PortError::Timeout {
        port: "ft",
        timeout_s: 0.05,
    });
    assert!(matches!(gate(&mut m, &t, Some(q0())), Gate::Retract(_)));
    assert_eq!(last_rule(&m), Rule::FtUnavailable);
}

#[test]
fn saturated_ft_retracts() {
    let mut m = SafetyMonitor::new(SafetyLimits::default());
    let mut t = Tick::ok(1.0, q0(), 3.0);
    t.ft = Ok(WrenchSample {
        overloaded: true,
        ..sample(1.0)
    });
    assert!(matches!(gate(&mut m, &t, Some(q0())), Gate::Retract(_)));
    assert_eq!(last_rule(&m), Rule::FtSaturated);
}

#[test]
fn stale_arm_state_stops_at_once() {
    let mut m = SafetyMonitor::new(SafetyLimits::default());
    let mut t = Tick::ok(1.0, q0(), 3.0);
    t.arm_time = 0.8;
    assert_eq!(
        gate(&mut m, &t, Some(q0())),
        Gate::Stop(StopKind::Emergency)
    );
    assert_eq!(last_rule(&m), Rule::ArmStale);
    assert_eq!(*m.mode(), MonitorMode::Stopped);
}

#[test]
fn missing_arm_state_stops_at_once() {
    let mut m = SafetyMonitor::new(SafetyLimits::default());
    let err = PortError::Disconnected {
        port: "arm",
        detail: "reset".into(),
    };
    let s = sample(0.0);
    let inputs = SafetyInputs {
        now_s: 0.0,
        arm: Err(&err),
        ft: Ok(&s),
        contact: Wrench::ZERO,
        period_s: DT,
    };
    assert_eq!(
        m.gate(&CartesianKinematics, &inputs, Some(&q0())),
        Gate::Stop(StopKind::Emergency)
    );
    assert_eq!(last_rule(&m), Rule::ArmUnavailable);
}

#[test]
fn non_finite_target_stops() {
    let mut m = SafetyMonitor::new(SafetyLimits::default());
    let mut q = q0();
    q[2] = f64::NAN;
    assert_eq!(
        gate(&mut m, &Tick::ok(0.0, q0(), 3.0), Some(q)),
        Gate::Stop(StopKind::Slow)
    );
    assert_eq!(last_rule(&m), Rule::InvalidTarget);
}

#[test]
fn safe_arm_carries_out_the_gate() {
    use crate::testing::RecordingArm;
    let mut arm = RecordingArm {
        state: Some(state_at(q0(), 0.0)),
        ..Default::default()
    };
    {
        let mut safe = SafeArm::new(&mut arm, SafetyLimits::default());
        let st = safe.read_state().expect("state");
        let s = sample(0.0);
        let inputs = SafetyInputs {
            now_s: 0.0,
            arm: Ok(&st),
            ft: Ok(&s),
            contact: pressing(20.0),
            period_s: DT,
        };
        let g = safe
            .command(&CartesianKinematics, &inputs, Some(&q0()))
            .expect("ok");
        assert!(matches!(g, Gate::Retract(_)));
        safe.finish().expect("finish");
    }
    assert_eq!(arm.targets.len(), 1);
    assert_eq!(arm.stops, vec![StopKind::Slow]);
}

#[test]
fn warn_torque_logs_once_passes_the_target_and_rearms() {
    let lim = SafetyLimits::default();
    let mut m = SafetyMonitor::new(lim.clone());
    // Torque above the warn level (0.6 N m) but below the hard one (1.2 N m), at a scanning
    // force: the warning trims nothing, even a move that presses deeper passes as proposed.
    let mut deeper = q0();
    deeper[2] -= 0.00008;
    deeper[0] += 0.00005;
    let torque = |t: f64, nm: f64| {
        let mut tick = Tick::ok(t, q0(), 3.0);
        tick.contact.torque_nm = Vector3::new(nm, 0.0, 0.0);
        tick
    };
    assert_eq!(
        gate(&mut m, &torque(0.0, 0.8), Some(deeper)),
        Gate::Send(deeper)
    );
    assert_eq!(m.events().len(), 1);
    let e = &m.events()[0];
    assert_eq!((e.rule, e.action), (Rule::TorqueWarn, SafetyAction::Warn));
    assert!((e.value - 0.8).abs() < 1e-12 && (e.limit - lim.torque_warn_nm).abs() < 1e-12);
    // Latched while it stays above: no second event.
    for i in 1..5 {
        let g = gate(&mut m, &torque(i as f64 * DT, 0.9), Some(q0()));
        assert_eq!(g, Gate::Send(q0()));
    }
    assert_eq!(m.events().len(), 1);
    // Below the level it re-arms; the next crossing is logged again.
    gate(&mut m, &torque(5.0 * DT, 0.3), Some(q0()));
    assert_eq!(m.events().len(), 1);
    gate(&mut m, &torque(6.0 * DT, 0.7), Some(q0()));
    assert_eq!(m.events().len(), 2);
    assert_eq!(m.events()[1].rule, Rule::TorqueWarn);
    assert!((m.events()[1].time_s - 6.0 * DT).abs() < 1e-12);
    assert_eq!(*m.mode(), MonitorMode::Armed);
}

/// Trips `rule` from `Armed` and runs the retract to its end: a retract event naming the rule,
/// a retract straight back along the probe's -z, a stop booked on the same rule, then `Hold`.
fn trip_retracts_then_stops(rule: Rule) {
    let lim = SafetyLimits::default();
    let mut m = SafetyMonitor::new(lim.clone());
    let st = state_at(q0(), 1.0);
    let g = m.trip(&CartesianKinematics, &st, 1.0, rule);
    let Gate::Retract(first) = g else {
        panic!("{g:?}")
    };
    assert!(first[2] > q0()[2], "the first target backs away: {first:?}");
    assert_eq!(m.events().len(), 1);
    let e = &m.events()[0];
    assert_eq!((e.rule, e.action), (rule, SafetyAction::Retract));
    assert!(
        e.value.is_nan(),
        "an outside fault has no measured value: {e}"
    );
    assert_eq!((e.time_s, e.measured_at_s), (1.0, 1.0));
    assert!(matches!(m.mode(), MonitorMode::Retracting { cause, .. } if *cause == rule));
    assert!(m.tripped());
    // Once not armed, a further trip (any rule) changes nothing.
    assert_eq!(
        m.trip(&CartesianKinematics, &st, 1.0 + DT, Rule::ControlFailure),
        Gate::Hold
    );
    assert_eq!(m.events().len(), 1);
    let mut t = 1.0;
    let mut last = first;
    loop {
        t += DT;
        match gate(&mut m, &Tick::ok(t, last, 3.0), Some(q0())) {
            Gate::Retract(q) => {
                assert!(q[2] >= last[2] - 1e-12, "toward the skin");
                assert!((q[0] - q0()[0]).abs() < 1e-12 && (q[1] - q0()[1]).abs() < 1e-12);
                last = q;
            }
            Gate::Stop(StopKind::Slow) => break,
            other => panic!("unexpected {other:?}"),
        }
        assert!(t < 3.0, "the retract never ended");
    }
    assert!((last[2] - q0()[2] - lim.retract_distance_m).abs() < 1e-3);
    let stop = m.events().last().expect("the stop event");
    assert_eq!((stop.rule, stop.action), (rule, SafetyAction::Stop));
    assert_eq!(m.events().len(), 2);
    assert_eq!(*m.mode(), MonitorMode::Stopped);
    assert_eq!(m.trip(&CartesianKinematics, &st, t + DT, rule), Gate::Hold);
    assert_eq!(
        gate(&mut m, &Tick::ok(t + DT, last, 3.0), Some(q0())),
        Gate::Hold
    );
    assert_eq!(m.events().len(), 2);
}

#[test]
fn image_unavailable_trips_a_retract_then_a_stop() {
    trip_retracts_then_stops(Rule::ImageUnavailable);
}

#[test]
fn control_failure_trips_a_retract_then_a_stop() {
    trip_retracts_then_stops(Rule::ControlFailure);
}

#[test]
fn trip_during_a_breach_retract_keeps_the_breach_as_the_cause() {
    let mut m = SafetyMonitor::new(SafetyLimits::default());
    assert!(matches!(
        gate(&mut m, &Tick::ok(0.0, q0(), 15.0), Some(q0())),
        Gate::Retract(_)
    ));
    let st = state_at(q0(), DT);
    assert_eq!(
        m.trip(&CartesianKinematics, &st, DT, Rule::ImageUnavailable),
        Gate::Hold
    );
    assert_eq!(m.events().len(), 1);
    assert!(matches!(
        m.mode(),
        MonitorMode::Retracting {
            cause: Rule::ForceHard,
            ..
        }
    ));
}

#[test]
fn safe_arm_trip_streams_the_retract_target_and_nothing_once_tripped() {
    use crate::testing::RecordingArm;
    let mut arm = RecordingArm {
        state: Some(state_at(q0(), 0.0)),
        ..Default::default()
    };
    let first = {
        let mut safe = SafeArm::new(&mut arm, SafetyLimits::default());
        let st = safe.read_state().expect("state");
        let g = safe
            .trip(&CartesianKinematics, &st, 0.0, Rule::ControlFailure)
            .expect("ok");
        let Gate::Retract(q) = g else { panic!("{g:?}") };
        let again = safe
            .trip(&CartesianKinematics, &st, DT, Rule::ImageUnavailable)
            .expect("ok");
        assert_eq!(again, Gate::Hold);
        assert_eq!(safe.commands_sent(), 1);
        assert!(!safe.stopped());
        q
    };
    assert_eq!(arm.targets, vec![first]);
    assert!(arm.stops.is_empty());
}

fn raw(t: f64, fz: f64) -> WrenchSample {
    WrenchSample {
        time_s: t,
        wrench: Wrench::new(Vector3::new(0.01, -0.02, fz), Vector3::new(0.001, 0.0, 0.0)),
        overloaded: false,
    }
}

/// A tick whose raw F/T reading is `w` and whose contact force is `contact_n`.
fn tick_raw(now: f64, q: [f64; 6], w: WrenchSample, contact_n: f64) -> Tick {
    Tick {
        now,
        q,
        arm_time: now,
        ft: Ok(w),
        contact: pressing(contact_n),
    }
}

#[test]
fn a_force_step_faster_than_contact_retracts_as_ft_jump() {
    let lim = SafetyLimits::default();
    let mut m = SafetyMonitor::new(lim.clone());
    // A steady reading, then a 5 N step within one 4 ms tick (a bias jump).
    assert!(matches!(
        gate(
            &mut m,
            &tick_raw(0.0, q0(), raw(0.0, -4.0), 4.0),
            Some(q0())
        ),
        Gate::Send(_)
    ));
    assert!(matches!(
        gate(&mut m, &tick_raw(DT, q0(), raw(DT, -4.1), 4.1), Some(q0())),
        Gate::Send(_)
    ));
    let g = gate(
        &mut m,
        &tick_raw(2.0 * DT, q0(), raw(2.0 * DT, 0.9), 0.0),
        Some(q0()),
    );
    assert!(matches!(g, Gate::Retract(_)), "{g:?}");
    let e = m.events().last().expect("event");
    assert_eq!(e.rule, Rule::FtJump);
    assert!((e.value - 5.0).abs() < 1e-9, "{e}");
    assert!((e.limit - (lim.ft_max_step_n + lim.ft_max_rate_n_s * DT)).abs() < 1e-9);
}

#[test]
fn a_fast_but_physical_force_change_passes() {
    // 1.2 N per 4 ms (300 N/s, the fastest tissue can do at the speed limit) is not a jump.
    let mut m = SafetyMonitor::new(SafetyLimits::default());
    for i in 0..5 {
        let t = i as f64 * DT;
        let f = 2.0 + 1.2 * i as f64;
        let g = gate(
            &mut m,
            // The raw reading ramps (what the jump rule sees); the contact force holds.
            &tick_raw(t, q0(), raw(t, -f), 4.0),
            Some(q0()),
        );
        assert!(matches!(g, Gate::Send(_)), "tick {i}: {g:?}");
    }
    assert!(m.events().is_empty(), "{:?}", m.events());
}

#[test]
fn the_same_held_sample_twice_is_not_judged_again() {
    let mut m = SafetyMonitor::new(SafetyLimits::default());
    let w = raw(0.0, -4.0);
    gate(&mut m, &tick_raw(0.0, q0(), w, 4.0), Some(q0()));
    // The 500 Hz sensor's sample held over two 250 Hz... ticks: same time stamp, same values.
    let g = gate(&mut m, &tick_raw(0.002, q0(), w, 4.0), Some(q0()));
    assert!(matches!(g, Gate::Send(_)));
    assert!(m.events().is_empty());
}

#[test]
fn identical_readings_while_moving_retract_as_ft_frozen() {
    let lim = SafetyLimits::default();
    let mut m = SafetyMonitor::new(lim.clone());
    let mut q = q0();
    let mut t = 0.0;
    let mut fired_at = None;
    // The probe moves 0.1 mm per tick (25 mm/s) while the sensor repeats itself.
    for i in 0..100 {
        let mut next = q;
        next[0] += 0.0001;
        let g = gate(&mut m, &tick_raw(t, q, raw(t, -4.0), 4.0), Some(next));
        if let Gate::Retract(_) = g {
            fired_at = Some((i, t));
            break;
        }
        q = next;
        t += DT;
    }
    let (_, at) = fired_at.expect("a stuck sensor was seen");
    assert!(
        at >= lim.ft_frozen_s - 1e-9 && at <= lim.ft_frozen_s + 2.0 * DT,
        "{at}"
    );
    let e = m.events().last().expect("event");
    assert_eq!(e.rule, Rule::FtFrozen);
    assert!(
        e.measured_at_s.abs() < 1e-12,
        "the run started at the first reading"
    );
}

#[test]
fn identical_readings_of_a_probe_holding_still_are_not_a_fault() {
    // An ideal, noise-free sensor on a motionless probe repeats itself legitimately.
    let mut m = SafetyMonitor::new(SafetyLimits::default());
    for i in 0..200 {
        let t = i as f64 * DT;
        let g = gate(&mut m, &tick_raw(t, q0(), raw(t, -4.0), 4.0), Some(q0()));
        assert!(matches!(g, Gate::Send(_)));
    }
    assert!(m.events().is_empty());
}

#[test]
fn a_stuck_sensor_on_a_still_probe_trips_when_the_sensor_is_known_live() {
    let lim = SafetyLimits {
        ft_frozen_static_s: 0.5,
        ..SafetyLimits::default()
    };
    let mut m = SafetyMonitor::new(lim.clone());
    let mut fired_at = None;
    for i in 0..200 {
        let t = i as f64 * DT;
        let g = gate(&mut m, &tick_raw(t, q0(), raw(t, -4.0), 4.0), Some(q0()));
        if let Gate::Retract(_) = g {
            fired_at = Some(t);
            break;
        }
    }
    let at = fired_at.expect("a stuck sensor on a still probe was seen");
    assert!(
        at >= lim.ft_frozen_static_s - 1e-9 && at <= lim.ft_frozen_static_s + 2.0 * DT,
        "{at}"
    );
    assert_eq!(m.events().last().expect("event").rule, Rule::FtFrozen);
}

#[test]
fn a_noisy_live_sensor_on_a_moving_probe_passes() {
    let mut m = SafetyMonitor::new(SafetyLimits::default());
    let mut q = q0();
    for i in 0..200 {
        let t = i as f64 * DT;
        let mut next = q;
        next[1] += 0.0001;
        // Deterministic "noise" of a few hundredths of a newton.
        let n = ((i * 7919) % 13) as f64 * 0.01 - 0.06;
        let g = gate(
            &mut m,
            &tick_raw(t, q, raw(t, -4.0 + n), 4.0 - n),
            Some(next),
        );
        assert!(matches!(g, Gate::Send(_)), "tick {i}: {g:?}");
        q = next;
    }
    assert!(m.events().is_empty(), "{:?}", m.events());
}

#[test]
fn plausibility_rules_can_be_switched_off() {
    let lim = SafetyLimits {
        ft_max_step_n: 0.0,
        ft_max_step_nm: 0.0,
        ft_frozen_s: 0.0,
        ..SafetyLimits::default()
    };
    lim.validate().expect("0 disables");
    let mut m = SafetyMonitor::new(lim);
    gate(
        &mut m,
        &tick_raw(0.0, q0(), raw(0.0, -1.0), 1.0),
        Some(q0()),
    );
    let g = gate(&mut m, &tick_raw(DT, q0(), raw(DT, -7.0), 7.0), Some(q0()));
    assert!(matches!(g, Gate::Send(_)));
    assert!(SafetyLimits {
        ft_frozen_s: -1.0,
        ..SafetyLimits::default()
    }
    .validate()
    .is_err());
}

#[test]
fn lift_off_retracts_along_minus_z_without_an_event_then_stops() {
    let lim = SafetyLimits::default();
    let mut m = SafetyMonitor::new(lim.clone());
    let st = state_at(q0(), 1.0);
    let g = m.begin_lift_off(&CartesianKinematics, &st, 1.0);
    assert!(matches!(g, Gate::Retract(_)), "{g:?}");
    let mut t = 1.0;
    let mut last = q0();
    loop {
        t += DT;
        // Whatever the sensor says during the lift-off, the path is the retract's.
        match gate(&mut m, &Tick::ok(t, last, 30.0), None) {
            Gate::Retract(q) => last = q,
            Gate::Stop(StopKind::Slow) => break,
            other => panic!("unexpected {other:?}"),
        }
        assert!(t < 3.0, "lift-off never ended");
    }
    let rise = CartesianKinematics.probe_pose(&last).translation.z
        - CartesianKinematics.probe_pose(&q0()).translation.z;
    assert!((rise - lim.retract_distance_m).abs() < 1e-3, "{rise}");
    assert!(m.events().is_empty(), "{:?}", m.events());
    assert_eq!(*m.mode(), MonitorMode::Stopped);
    // Only from Armed: a monitor that already took over keeps its own course.
    let mut m = SafetyMonitor::new(lim);
    gate(&mut m, &Tick::ok(0.0, q0(), 20.0), Some(q0()));
    assert_eq!(m.begin_lift_off(&CartesianKinematics, &st, 0.1), Gate::Hold);
}

proptest! {
    /// Whatever the wrench and the proposal, a command let through at or above the hard force
    /// never moves the probe deeper, and no command moves faster than the limits.
    #[test]
    fn never_presses_past_hard_nor_moves_too_fast(
        forces in proptest::collection::vec(0.0f64..30.0, 1..60),
        moves in proptest::collection::vec(proptest::array::uniform6(-0.0005f64..0.0005), 1..60),
    ) {
        let lim = SafetyLimits::default();
        let mut m = SafetyMonitor::new(lim.clone());
        let mut q = q0();
        let n = forces.len().min(moves.len());
        for i in 0..n {
            let now = i as f64 * DT;
            let mut proposed = q;
            for d in 0..6 {
                proposed[d] += moves[i][d] * if d < 3 { 1.0 } else { 10.0 };
            }
            let before = CartesianKinematics.probe_pose(&q);
            let g = gate(&mut m, &Tick::ok(now, q, forces[i]), Some(proposed));
            if let Gate::Send(t) | Gate::Retract(t) = g {
                let after = CartesianKinematics.probe_pose(&t);
                let rel = before.inverse() * after;
                if forces[i] >= lim.force_warn_n {
                    prop_assert!(rel.translation.z <= 1e-12, "pressed deeper at {} N", forces[i]);
                }
                if matches!(g, Gate::Send(_)) {
                    prop_assert!(rel.translation.vector.norm() / DT <= lim.max_tcp_speed_m_s + 1e-9);
                    prop_assert!(rel.rotation.angle() / DT <= lim.max_tcp_angular_speed_rad_s + 1e-9);
                } else {
                    prop_assert!(rel.translation.vector.norm() / DT <= lim.retract_speed_m_s * 1.01 + 1e-9);
                }
                q = t;
            }
            if matches!(g, Gate::Stop(_) | Gate::Hold) {
                prop_assert!(m.tripped());
            }
        }
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]
    /// Faulty readings (offset jumps, a stuck value, stale samples, overload flags, errors) and
    /// random proposals: whatever the sequence, a command the monitor lets through never goes
    /// deeper once the measured force is at the warn level, never passes a measured hard breach,
    /// never moves faster than the limits; a retract only ever backs away at the retract speed;
    /// after a stop nothing moves again.
    #[test]
    fn faulty_readings_never_let_a_command_press_past_the_limits(
        ticks in proptest::collection::vec(
            (0.0f64..16.0, 0u8..8, -6.0f64..6.0, proptest::array::uniform6(-0.0004f64..0.0004)),
            10..150,
        ),
    ) {
        let lim = SafetyLimits::default();
        let mut m = SafetyMonitor::new(lim.clone());
        let mut q = q0();
        let mut prev_raw = raw(0.0, -ticks[0].0);
        let mut stopped = false;
        let mut offset = 0.0;
        for (i, (true_f, fault, jump, mv)) in ticks.iter().enumerate() {
            let now = i as f64 * DT;
            // The reading the sensor port returns this tick.
            let mut sample = raw(now, -(true_f + offset));
            let mut ft: Result<WrenchSample, PortError> = Ok(sample);
            match fault {
                1 => {
                    offset += jump;
                    sample = raw(now, -(true_f + offset));
                    ft = Ok(sample);
                }
                2 => {
                    sample = WrenchSample { time_s: now, ..prev_raw };
                    ft = Ok(sample);
                }
                3 => {
                    sample = WrenchSample { time_s: now - 0.3, ..sample };
                    ft = Ok(sample);
                }
                4 => {
                    sample.overloaded = true;
                    ft = Ok(sample);
                }
                5 => ft = Err(PortError::Timeout { port: "ft", timeout_s: 0.05 }),
                _ => {}
            }
            if ft.is_ok() {
                prev_raw = sample;
            }
            let measured = -sample.wrench.force_n.z;
            let mut proposed = q;
            for d in 0..6 {
                proposed[d] += mv[d] * if d < 3 { 1.0 } else { 10.0 };
            }
            let tick = Tick {
                now,
                q,
                arm_time: now,
                ft,
                contact: pressing(measured.max(0.0)),
            };
            let before = CartesianKinematics.probe_pose(&q);
            let g = gate(&mut m, &tick, Some(proposed));
            if stopped {
                prop_assert_eq!(&g, &Gate::Hold, "moved after a stop");
                continue;
            }
            match &g {
                Gate::Send(t) => {
                    let rel = before.inverse() * CartesianKinematics.probe_pose(t);
                    prop_assert!(tick.ft.is_ok(), "sent while the sensor was unavailable");
                    prop_assert!(measured <= lim.force_hard_n, "sent at {measured} N");
                    if measured >= lim.force_warn_n {
                        prop_assert!(rel.translation.z <= 1e-12, "deeper at {measured} N");
                    }
                    prop_assert!(rel.translation.vector.norm() / DT <= lim.max_tcp_speed_m_s + 1e-9);
                    prop_assert!(rel.rotation.angle() / DT <= lim.max_tcp_angular_speed_rad_s + 1e-9);
                    q = *t;
                }
                Gate::Retract(t) => {
                    let rel = before.inverse() * CartesianKinematics.probe_pose(t);
                    prop_assert!(rel.translation.z <= 1e-12, "a retract went deeper");
                    prop_assert!(
                        rel.translation.vector.norm() / DT <= lim.retract_speed_m_s * 1.01 + 1e-9
                    );
                    q = *t;
                }
                Gate::Stop(_) | Gate::Hold => {
                    prop_assert!(m.tripped());
                    stopped = matches!(m.mode(), MonitorMode::Stopped);
                }
            }
        }
    }
}

/// The probe pointing down, tilted 0.5 rad about base y: its retract axis leans along base x.
fn tilted_q() -> [f64; 6] {
    let r = nalgebra::UnitQuaternion::from_axis_angle(&Vector3::y_axis(), 0.5)
        * nalgebra::UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI);
    let a = r.scaled_axis();
    [0.4, 0.0, 0.15, a.x, a.y, a.z]
}

/// One tick of an arm held at `q` on `kin` (its own TCP pose) pressed with 15 N, proposing `q`.
fn pressed_tick(m: &mut SafetyMonitor, kin: &dyn Kinematics, q: [f64; 6], t: f64) -> Gate {
    let mut st = state_at(q, t);
    st.tcp_pose = kin.probe_pose(&q);
    let inputs = SafetyInputs {
        now_s: t,
        arm: Ok(&st),
        ft: Ok(&sample(t)),
        contact: pressing(15.0),
        period_s: DT,
    };
    m.gate(kin, &inputs, Some(&q))
}

/// Runs a force-hard retract to its end on `kin`; returns every gate after the breach and the
/// probe's distance back along the breach pose's -z after each retract target.
fn retract_on(kin: &dyn Kinematics, q: [f64; 6]) -> (SafetyMonitor, Vec<Gate>, Vec<f64>) {
    let mut m = SafetyMonitor::new(SafetyLimits::default());
    let from = kin.probe_pose(&q);
    let mut gates = Vec::new();
    let mut back = Vec::new();
    let mut t = 1.0;
    while t < 5.0 {
        let g = pressed_tick(&mut m, kin, q, t);
        if let Gate::Retract(qr) = &g {
            back.push(-(from.inverse() * kin.probe_pose(qr)).translation.z);
        }
        let done = matches!(g, Gate::Stop(_) | Gate::Hold);
        gates.push(g);
        if done {
            break;
        }
        t += DT;
    }
    (m, gates, back)
}

#[test]
fn a_retract_whose_straight_path_is_out_of_reach_backs_away_in_joint_space() {
    let q = tilted_q();
    // Joint x cannot grow: the straight retract (which leans toward +x) is out of reach at once.
    let kin = FencedKinematics {
        joint: 0,
        range: (-4.0, q[0]),
    };
    assert!(kin
        .solve_probe_ik(
            &(kin.probe_pose(&q) * nalgebra::Translation3::new(0.0, 0.0, -0.001)),
            &q
        )
        .is_err());
    let (m, gates, back) = retract_on(&kin, q);
    check_way_out(&m, &gates, &back, q, Rule::RetractJointSpace);
}

/// A model whose Jacobian says no joint moves the probe (as a numerically broken model would):
/// the joint-space retreat finds nothing, and the nearest reachable point on the line is next.
struct NoJacobian(FencedKinematics);

impl Kinematics for NoJacobian {
    fn probe_pose(&self, q: &[f64; 6]) -> nalgebra::Isometry3<f64> {
        self.0.probe_pose(q)
    }
    fn sensor_pose(&self, q: &[f64; 6]) -> nalgebra::Isometry3<f64> {
        self.0.sensor_pose(q)
    }
    fn solve_probe_ik(
        &self,
        t: &nalgebra::Isometry3<f64>,
        seed: &[f64; 6],
    ) -> Result<[f64; 6], String> {
        self.0.solve_probe_ik(t, seed)
    }
    fn nearest_probe_ik(&self, t: &nalgebra::Isometry3<f64>, seed: &[f64; 6]) -> Option<[f64; 6]> {
        self.0.nearest_probe_ik(t, seed)
    }
    fn probe_jacobian(&self, _q: &[f64; 6]) -> nalgebra::Matrix6<f64> {
        nalgebra::Matrix6::zeros()
    }
    fn joint_limits_rad(&self) -> [(f64, f64); 6] {
        self.0.joint_limits_rad()
    }
    fn max_joint_speed_rad_s(&self) -> [f64; 6] {
        self.0.max_joint_speed_rad_s()
    }
    fn tool(&self) -> crate::kinematics::ToolParameters {
        self.0.tool()
    }
}

#[test]
fn without_a_joint_space_step_the_retract_backs_away_on_the_nearest_reachable_point() {
    let q = tilted_q();
    let kin = NoJacobian(FencedKinematics {
        joint: 0,
        range: (-4.0, q[0]),
    });
    let (m, gates, back) = retract_on(&kin, q);
    check_way_out(&m, &gates, &back, q, Rule::RetractOffPath);
}

/// The retract ended in a slow stop after taking `way` (once, and no other way out), every
/// target further off the skin than the last, well back at the end, nothing past the fence on
/// joint 0.
fn check_way_out(m: &SafetyMonitor, gates: &[Gate], back: &[f64], q: [f64; 6], way: Rule) {
    assert_eq!(
        gates.last(),
        Some(&Gate::Stop(StopKind::Slow)),
        "{:?}",
        m.events()
    );
    let rules: Vec<Rule> = m.events().iter().map(|e| e.rule).collect();
    assert_eq!(rules.iter().filter(|r| **r == way).count(), 1, "{rules:?}");
    for other in [Rule::RetractOffPath, Rule::RetractJointSpace] {
        if other != way {
            assert!(!rules.contains(&other), "{rules:?}");
        }
    }
    assert!(!rules.contains(&Rule::RetractFailed), "{rules:?}");
    // Every target is further off the skin than the one before, and the probe ends well back.
    for w in back.windows(2) {
        assert!(w[1] > w[0], "retreat went back toward the skin: {w:?}");
    }
    let end = *back.last().expect("retract targets");
    let lim = SafetyLimits::default();
    assert!(end > 0.5 * lim.retract_distance_m, "only {end} m back");
    // Nothing sent crosses the fence.
    for g in gates {
        if let Gate::Retract(qr) = g {
            assert!(qr[0] <= q[0] + 1e-12);
        }
    }
}

#[test]
fn a_retract_with_no_way_back_stops_in_place() {
    let q = q0();
    // Straight down, z fenced 5 mm above: after 5 mm no joint set backs the probe further away.
    let kin = FencedKinematics {
        joint: 2,
        range: (-4.0, q[2] + 0.005),
    };
    let (m, gates, back) = retract_on(&kin, q);
    assert_eq!(gates.last(), Some(&Gate::Stop(StopKind::Emergency)));
    assert_eq!(last_rule(&m), Rule::RetractFailed);
    let end = *back.last().expect("retract targets");
    assert!((end - 0.005).abs() < 3e-4, "stopped {end} m back");
}

/// The Cartesian arm with its z joint geared: the TCP moves 1/`ratio` of the joint's travel, so
/// a straight retract asks `ratio` times the joint rate (a stand-in for an arm near a
/// singularity, where small Cartesian steps need large joint steps).
struct GearedKinematics {
    ratio: f64,
}

impl GearedKinematics {
    fn cartesian(&self, q: &[f64; 6]) -> [f64; 6] {
        let mut c = *q;
        c[2] /= self.ratio;
        c
    }
}

impl Kinematics for GearedKinematics {
    fn probe_pose(&self, q: &[f64; 6]) -> nalgebra::Isometry3<f64> {
        CartesianKinematics.probe_pose(&self.cartesian(q))
    }
    fn sensor_pose(&self, q: &[f64; 6]) -> nalgebra::Isometry3<f64> {
        CartesianKinematics.sensor_pose(&self.cartesian(q))
    }
    fn solve_probe_ik(
        &self,
        t: &nalgebra::Isometry3<f64>,
        seed: &[f64; 6],
    ) -> Result<[f64; 6], String> {
        let mut q = CartesianKinematics.solve_probe_ik(t, seed)?;
        q[2] *= self.ratio;
        Ok(q)
    }
    fn joint_limits_rad(&self) -> [(f64, f64); 6] {
        [(-40.0, 40.0); 6]
    }
    fn max_joint_speed_rad_s(&self) -> [f64; 6] {
        CartesianKinematics.max_joint_speed_rad_s()
    }
    fn tool(&self) -> crate::kinematics::ToolParameters {
        CartesianKinematics.tool()
    }
}

#[test]
fn a_retract_slows_down_where_the_joints_cannot_follow_the_straight_path() {
    let kin = GearedKinematics { ratio: 10.0 };
    let mut q = q0();
    q[2] *= kin.ratio;
    let (m, gates, back) = retract_on(&kin, q);
    assert_eq!(
        gates.last(),
        Some(&Gate::Stop(StopKind::Slow)),
        "{:?}",
        m.events()
    );
    let lim = SafetyLimits::default();
    let speeds = kin.max_joint_speed_rad_s();
    let mut prev = q;
    for g in &gates {
        if let Gate::Retract(qr) = g {
            for j in 0..6 {
                let share = (qr[j] - prev[j]).abs() / (speeds[j] * DT);
                assert!(
                    share <= RETRACT_JOINT_SPEED_SHARE + 1e-9,
                    "joint {j} asked for {share:.2} of its top speed"
                );
            }
            prev = *qr;
        }
    }
    // Straight and complete, only slower than nominal.
    let end = *back.last().expect("retract targets");
    assert!(
        (end - lim.retract_distance_m).abs() < 1e-6,
        "{end} after {} targets: {:?}",
        back.len(),
        m.events()
    );
    let nominal_ticks = (lim.retract_distance_m / (lim.retract_speed_m_s * DT)).ceil() as usize;
    assert!(
        back.len() > nominal_ticks,
        "{} <= {nominal_ticks}",
        back.len()
    );
    let from = kin.probe_pose(&q);
    for g in &gates {
        if let Gate::Retract(qr) = g {
            let rel = from.inverse() * kin.probe_pose(qr);
            assert!(rel.translation.x.abs() < 1e-9 && rel.translation.y.abs() < 1e-9);
        }
    }
    assert!(!m.events().iter().any(|e| e.rule == Rule::RetractOffPath));
}

/// The RM65-B where a learned policy drove it in the twin (`carotid_learned`, trial 14): a joint
/// at its limit margin and the elbow nearly straight, so the straight retract runs into the
/// elbow singularity. Asked for at full speed, that retract needed ~60 % of joint 3's top speed
/// and the servos lagged the probe 3 mm into the skin; here every target stays within the
/// joint-speed share, never moves toward the skin, backs off the full distance and ends in a
/// slow stop.
#[test]
fn a_retract_into_the_rm65_elbow_singularity_stays_within_the_joint_speed_share() {
    let model = std::sync::Arc::new(robot_models::KinematicModel::rm65b().expect("RM65-B model"));
    let kin = crate::kinematics::ArmKinematics::new(model);
    let q = [
        0.382083265786252,
        -1.4346648241030628,
        -0.2143133403122464,
        2.6030994238658103,
        2.1844266211231576,
        -0.9529347449891739,
    ];
    let (m, gates, back) = retract_on(&kin, q);
    assert!(matches!(gates.last(), Some(Gate::Stop(_))), "{gates:?}");
    let speeds = kin.max_joint_speed_rad_s();
    let mut prev = q;
    for g in &gates {
        if let Gate::Retract(qr) = g {
            let share = (0..6)
                .map(|j| (qr[j] - prev[j]).abs() / (speeds[j] * DT))
                .fold(0.0, f64::max);
            assert!(
                share <= RETRACT_JOINT_SPEED_SHARE + 1e-9,
                "share {share:.3}"
            );
            prev = *qr;
        }
    }
    for w in back.windows(2) {
        assert!(w[1] >= w[0] - 1e-9, "toward the skin: {w:?}");
    }
    let rules: Vec<Rule> = m.events().iter().map(|e| e.rule).collect();
    assert_eq!(rules[0], Rule::ForceHard, "{rules:?}");
    // The exact path runs into the singularity (it once crawled there at the share and the
    // retract stalled after ~3 mm): the joint-space step takes over and backs off the full
    // distance. Its event also shows the test still reaches the singularity.
    assert!(rules.contains(&Rule::RetractJointSpace), "{rules:?}");
    let lim = SafetyLimits::default();
    assert!(
        back.last().copied().unwrap_or(0.0) > lim.retract_distance_m - 1e-5,
        "{back:?}"
    );
    assert_eq!(gates.last(), Some(&Gate::Stop(StopKind::Slow)));
}

#[test]
fn a_repeated_tick_during_an_off_path_retract_holds_the_target() {
    let q = tilted_q();
    let kin = FencedKinematics {
        joint: 0,
        range: (-4.0, q[0]),
    };
    let mut m = SafetyMonitor::new(SafetyLimits::default());
    let tick = |m: &mut SafetyMonitor, t: f64| pressed_tick(m, &kin, q, t);
    let mut t = 1.0;
    for _ in 0..10 {
        assert!(matches!(tick(&mut m, t), Gate::Retract(_)));
        t += DT;
    }
    let a = tick(&mut m, t);
    let b = tick(&mut m, t);
    assert!(matches!(a, Gate::Retract(_)), "{a:?}");
    assert_eq!(a, b, "{:?}", m.events());
    assert!(!m.events().iter().any(|e| e.rule == Rule::RetractFailed));
    assert!(matches!(tick(&mut m, t + DT), Gate::Retract(_)));
}

/// A way out from every reachable pose: RM65-B configurations at the edges the learned
/// policies found (a joint inside the limit margin, the elbow straight, the wrist aligned),
/// pressed past the hard limit. Every retract must back the probe off the full retract
/// distance, each target further from the skin than the last, no joint past its limit, and end
/// in a slow stop, never an emergency stop in contact.
#[test]
fn every_rm65_pose_at_a_limit_or_singularity_has_a_way_out() {
    let model = std::sync::Arc::new(robot_models::KinematicModel::rm65b().expect("RM65-B model"));
    let kin = crate::kinematics::ArmKinematics::new(model);
    let limits = kin.joint_limits_rad();
    let lim = SafetyLimits::default();
    let home = robot_models::RM65B_NECK_HOME_DEG.map(f64::to_radians);
    // splitmix64: a seeded stream without a dependency.
    let mut state = 16u64;
    let mut uniform = move || {
        state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = state;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64
    };
    let mut range = |a: f64, b: f64| a + (b - a) * uniform();
    let mut ways = std::collections::BTreeMap::<&str, usize>::new();
    for case in 0..240 {
        let mut q: [f64; 6] = std::array::from_fn(|j| home[j] + range(-0.6, 0.6));
        match case % 4 {
            // One joint inside the monitor's margin (either side).
            0 | 1 => {
                let j = (range(0.0, 5.0) as usize).min(4);
                let inside = range(0.2, 0.9) * lim.joint_limit_margin_rad;
                q[j] = if range(0.0, 1.0) < 0.5 {
                    limits[j].0 + inside
                } else {
                    limits[j].1 - inside
                };
            }
            // The elbow straight.
            2 => q[2] = range(-0.03, 0.03),
            // The wrist aligned (joint 5 near zero: joints 4 and 6 coincide).
            _ => q[4] = range(-0.03, 0.03),
        }
        for j in 0..6 {
            q[j] = q[j].clamp(limits[j].0 + 1e-3, limits[j].1 - 1e-3);
        }
        let (m, gates, back) = retract_on(&kin, q);
        let rules: Vec<Rule> = m.events().iter().map(|e| e.rule).collect();
        assert_eq!(
            gates.last(),
            Some(&Gate::Stop(StopKind::Slow)),
            "case {case} q {q:?}: {rules:?}"
        );
        for w in back.windows(2) {
            assert!(w[1] >= w[0] - 1e-9, "case {case}: toward the skin {w:?}");
        }
        let end = back.last().copied().unwrap_or(0.0);
        assert!(
            end > lim.retract_distance_m - 1e-5,
            "case {case} q {q:?}: only {end} m back: {rules:?}"
        );
        for g in &gates {
            if let Gate::Retract(qr) = g {
                for j in 0..6 {
                    assert!(qr[j] >= limits[j].0 && qr[j] <= limits[j].1, "case {case}");
                }
            }
        }
        let way = if rules.contains(&Rule::RetractJointSpace) {
            "joint_space"
        } else if rules.contains(&Rule::RetractOffPath) {
            "off_path"
        } else {
            "straight"
        };
        *ways.entry(way).or_default() += 1;
    }
    // The sweep must reach the cases it is about: some retracts leave the straight line.
    assert!(
        ways.get("joint_space").copied().unwrap_or(0) > 0,
        "{ways:?}"
    );
    eprintln!("ways out: {ways:?}");
}

/// The Cartesian arm with finite joint accelerations, so a retract's speed ramps up.
struct AccelLimited;

impl Kinematics for AccelLimited {
    fn probe_pose(&self, q: &[f64; 6]) -> nalgebra::Isometry3<f64> {
        CartesianKinematics.probe_pose(q)
    }
    fn sensor_pose(&self, q: &[f64; 6]) -> nalgebra::Isometry3<f64> {
        CartesianKinematics.sensor_pose(q)
    }
    fn solve_probe_ik(
        &self,
        t: &nalgebra::Isometry3<f64>,
        seed: &[f64; 6],
    ) -> Result<[f64; 6], String> {
        CartesianKinematics.solve_probe_ik(t, seed)
    }
    fn joint_limits_rad(&self) -> [(f64, f64); 6] {
        CartesianKinematics.joint_limits_rad()
    }
    fn max_joint_speed_rad_s(&self) -> [f64; 6] {
        CartesianKinematics.max_joint_speed_rad_s()
    }
    fn max_joint_accel_rad_s2(&self) -> [f64; 6] {
        [2.0; 6]
    }
    fn tool(&self) -> crate::kinematics::ToolParameters {
        CartesianKinematics.tool()
    }
}

/// A patient pushing in while the force controller yields: the probe is already backing off at
/// 20 mm/s when the hard-force retract starts. The retract must not first slow it down (from
/// rest its speed ramps up over ticks, and the push meets a probe that briefly retreats less:
/// on the twin, 11.5 N to 12.05 N true force in 4 ms; tests/safety_props.rs found it).
#[test]
fn a_retract_carries_on_at_least_as_fast_as_the_probe_was_backing_off() {
    let mut m = SafetyMonitor::new(SafetyLimits::default());
    let step = |m: &mut SafetyMonitor, t: &Tick, proposed: [f64; 6]| {
        gate_with(&AccelLimited, m, t, Some(proposed))
    };
    let per_tick_m = 0.020 * DT;
    let mut q = q0();
    let mut t = 0.0;
    for _ in 0..5 {
        let mut back = q;
        back[2] += per_tick_m; // base +z: the probe (pointing down) backs off
        let g = step(&mut m, &Tick::ok(t, q, 7.0), back);
        assert_eq!(g, Gate::Send(back));
        q = back;
        t += DT;
    }
    let mut next = q;
    next[2] += per_tick_m;
    let g = step(&mut m, &Tick::ok(t, q, 15.0), next);
    let Gate::Retract(qr) = g else {
        panic!("{g:?}")
    };
    assert_eq!(last_rule(&m), Rule::ForceHard);
    assert!(
        qr[2] - q[2] >= per_tick_m - 1e-12,
        "the first retract step backs off {:.1} um, less than the {:.1} um a tick before",
        (qr[2] - q[2]) * 1e6,
        per_tick_m * 1e6
    );
    // And it keeps going at least that fast.
    let g = step(&mut m, &Tick::ok(t + DT, qr, 15.0), next);
    let Gate::Retract(qr2) = g else {
        panic!("{g:?}")
    };
    assert!(qr2[2] - qr[2] >= per_tick_m - 1e-12);
}
