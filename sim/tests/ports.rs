//! The controllers' ports over the twin: what the closed loop sees.

mod common;

use common::*;
use controllers::{Arm, Clock, ForceTorqueSensor, PortError, StopKind};
use robot_models::FrameId;
use sim::{ports, share, NoContact};

#[test]
fn arm_state_ft_and_clock_through_the_ports() {
    let twin = share(twin_with(Box::new(NoContact), ideal_config(), 1));
    twin.borrow_mut().set_joint_positions(&home()).unwrap();
    let (mut arm, mut ft, mut clock) = ports(&twin);
    assert_eq!(clock.now_s(), 0.0);
    let s0 = arm.read_state().unwrap();
    assert_eq!(s0.joint_positions_rad, home());
    let model = twin.borrow().model().clone();
    assert!(
        (s0.tcp_pose.translation.vector - model.fk(&home(), FrameId::Probe).translation.vector)
            .norm()
            < 1e-15
    );

    // Stream 2 s of a slow joint-1 move at 50 Hz through the ports.
    let mut target = home();
    for k in 1..=100 {
        target[0] = home()[0] + 0.2 * (k as f64 / 100.0);
        arm.stream_joint_target(&target).unwrap();
        clock.wait_until(k as f64 * 0.02).unwrap();
        assert!(
            (clock.now_s() - k as f64 * 0.02).abs() < 1e-9,
            "waits land on the step grid"
        );
        let w = ft.read_wrench().unwrap();
        assert!(
            clock.now_s() - w.time_s < 0.0021,
            "F/T sample is at most one period old"
        );
    }
    clock.wait_until(3.0).unwrap();
    let s = arm.read_state().unwrap();
    assert!((s.joint_positions_rad[0] - target[0]).abs() < 1e-6);
    assert_eq!(s.time_s, clock.now_s());
    // Waiting for the past returns at once; a NaN time is an error, not a hang.
    clock.wait_until(1.0).unwrap();
    assert_eq!(clock.now_s(), 3.0);
    assert!(matches!(
        clock.wait_until(f64::NAN),
        Err(PortError::Other { port: "clock", .. })
    ));
}

#[test]
fn out_of_limit_frames_are_rejected_by_the_arm_port() {
    let twin = share(twin_with(Box::new(NoContact), ideal_config(), 2));
    let (mut arm, _, _) = ports(&twin);
    let mut t = home();
    t[2] = -3.0;
    match arm.stream_joint_target(&t) {
        Err(PortError::Rejected {
            port: "arm",
            detail,
        }) => assert!(detail.contains("joint 3"), "{detail}"),
        other => panic!("expected Rejected, got {other:?}"),
    }
}

#[test]
fn slow_stop_decelerates_then_frames_are_ignored_until_a_new_trial() {
    let twin = share(twin_with(Box::new(NoContact), ideal_config(), 3));
    twin.borrow_mut().set_joint_positions(&home()).unwrap();
    let (mut arm, _, mut clock) = ports(&twin);
    // Get joint 1 moving fast with a stream, then stop.
    let mut target = home();
    for k in 1..=20 {
        target[0] += 8f64.to_radians();
        arm.stream_joint_target(&target).unwrap();
        clock.wait_until(k as f64 * 0.05).unwrap();
    }
    let v0 = arm.read_state().unwrap().joint_velocities_rad_s[0];
    assert!(v0 > 2.0, "moving at {v0} rad/s");
    arm.stop(StopKind::Slow).unwrap();
    let a_max = twin.borrow().servo_accel_limits_rad_s2()[0];
    let t0 = clock.now_s();
    let mut prev = v0;
    loop {
        clock.wait_until(clock.now_s() + 0.001).unwrap();
        let v = arm.read_state().unwrap().joint_velocities_rad_s[0];
        assert!(v <= prev + 1e-12, "monotone deceleration");
        prev = v;
        if v == 0.0 {
            break;
        }
        assert!(
            clock.now_s() - t0 < v0 / a_max + 0.01,
            "stops within v / a_max"
        );
    }
    let q_stop = arm.read_state().unwrap().joint_positions_rad;
    arm.stream_joint_target(&home()).unwrap(); // ignored, not an error
    clock.wait_until(clock.now_s() + 0.5).unwrap();
    assert_eq!(arm.read_state().unwrap().joint_positions_rad, q_stop);
    assert_eq!(twin.borrow().stats().frames_while_stopped, 1);
    // A new trial (teleport) clears the stop.
    twin.borrow_mut().set_joint_positions(&home()).unwrap();
    let mut t = home();
    t[0] += 0.05;
    arm.stream_joint_target(&t).unwrap();
    clock.wait_until(clock.now_s() + 1.0).unwrap();
    assert!((arm.read_state().unwrap().joint_positions_rad[0] - t[0]).abs() < 1e-6);
}

#[test]
fn emergency_stop_is_faster_than_slow_stop() {
    let stop_time = |kind: StopKind| {
        let twin = share(twin_with(Box::new(NoContact), ideal_config(), 4));
        twin.borrow_mut().set_joint_positions(&home()).unwrap();
        let (mut arm, _, mut clock) = ports(&twin);
        let mut target = home();
        for k in 1..=20 {
            target[0] += 8f64.to_radians();
            arm.stream_joint_target(&target).unwrap();
            clock.wait_until(k as f64 * 0.05).unwrap();
        }
        arm.stop(kind).unwrap();
        let t0 = clock.now_s();
        while arm.read_state().unwrap().joint_velocities_rad_s[0] != 0.0 {
            clock.wait_until(clock.now_s() + 0.001).unwrap();
        }
        clock.now_s() - t0
    };
    let slow = stop_time(StopKind::Slow);
    let fast = stop_time(StopKind::Emergency);
    assert!(fast < 0.3 * slow, "emergency {fast} s vs slow {slow} s");
}

#[test]
fn a_stopped_arm_resumes_only_once_at_rest_and_holds_where_it_stopped() {
    let twin = share(twin_with(Box::new(NoContact), ideal_config(), 4));
    twin.borrow_mut().set_joint_positions(&home()).unwrap();
    let (mut arm, _, mut clock) = ports(&twin);
    let mut target = home();
    for k in 1..=20 {
        target[0] += 8f64.to_radians();
        arm.stream_joint_target(&target).unwrap();
        clock.wait_until(k as f64 * 0.05).unwrap();
    }
    arm.stop(StopKind::Slow).unwrap();
    // Still braking: refused, naming why.
    match arm.resume() {
        Err(PortError::Rejected { detail, .. }) => assert!(detail.contains("braking"), "{detail}"),
        other => panic!("expected a refusal while braking, got {other:?}"),
    }
    clock.wait_until(clock.now_s() + 3.0).unwrap();
    let q_stop = arm.read_state().unwrap().joint_positions_rad;
    arm.resume().unwrap();
    // Holding where it stopped, at rest, and taking frames again; the stop stays on record.
    clock.wait_until(clock.now_s() + 0.5).unwrap();
    let s = arm.read_state().unwrap();
    for (a, b) in s.joint_positions_rad.iter().zip(&q_stop) {
        assert!((a - b).abs() < 1e-9, "{a} vs {b}");
    }
    let mut t = q_stop;
    t[0] -= 0.05;
    arm.stream_joint_target(&t).unwrap();
    clock.wait_until(clock.now_s() + 1.0).unwrap();
    assert!((arm.read_state().unwrap().joint_positions_rad[0] - t[0]).abs() < 1e-6);
    assert_eq!(twin.borrow().last_stop_kind(), Some(StopKind::Slow));
    // Resuming an arm that is not stopped changes nothing.
    arm.resume().unwrap();
}
