//! The twin station: the twin served over the RealMan protocol, with a sidecar context on the
//! server thread that sees the same twin. What the client reads through the protocol and what the
//! sidecar sees of the twin agree, and moves streamed through the driver show up in both.
//!
//! Motion is paced by what the client reports sent, not by the wall clock, and waits poll for
//! the outcome they expect; wall-clock limits are only hang guards ([`HANG_GUARD`]).

use std::time::{Duration, Instant};

use controllers::{Arm, Frame, GoalJudge, GoalVerdict, Imager, PortError};
use drivers::realman::server::{RemoteImager, RemoteJudge, ServerConfig};
use drivers::realman::{RealmanClient, RealmanConfig};
use drivers::WallClock;
use scenarios::station::serve_twin_station;

type Ctx = sim::SharedTwin;

/// Long enough for anything here on a loaded machine; reaching it means a hang.
const HANG_GUARD: Duration = Duration::from_secs(30);

/// A client that waits for replies as long as a loaded machine may need.
fn patient(addr: std::net::SocketAddr) -> RealmanConfig {
    RealmanConfig {
        reply_timeout_s: 2.0,
        ..RealmanConfig::at(addr.to_string())
    }
}

fn true_pose(x: &mut Ctx) -> (f64, nalgebra::Isometry3<f64>) {
    let t = x.borrow();
    (t.time_s(), t.true_probe_pose())
}

fn frame(x: &mut Ctx) -> Result<Frame, PortError> {
    Ok(Frame {
        time_s: x.borrow().time_s(),
        width: 4,
        height: 4,
        pixels: vec![7; 16],
    })
}

fn judge(x: &mut Ctx, goal: usize) -> Result<GoalVerdict, PortError> {
    let z = x.borrow().true_probe_pose().translation.vector.z;
    Ok(GoalVerdict {
        reached: goal == 0,
        distance: z,
    })
}

fn no_truth(_: &mut Ctx, _: usize) -> Option<controllers::GroundTruth> {
    None
}

#[test]
fn sidecar_sees_the_twin_the_protocol_serves() {
    let station = serve_twin_station(
        ServerConfig {
            addr: "127.0.0.1:0".parse().unwrap(),
            ..ServerConfig::default()
        },
        None,
        || {
            let model = std::sync::Arc::new(
                robot_models::KinematicModel::rm65b().map_err(|e| e.to_string())?,
            );
            let mut twin = sim::Twin::new(
                model.clone(),
                sim::TwinConfig::default(),
                Box::new(sim::NoContact),
                5,
            )
            .map_err(|e| e.to_string())?;
            twin.set_joint_positions(&robot_models::RM65B_NECK_HOME_DEG.map(f64::to_radians))
                .map_err(|e| e.to_string())?;
            let shared = sim::share(twin);
            Ok((shared.clone(), model, shared))
        },
    )
    .expect("station starts");
    let mut client = RealmanClient::connect(patient(station.server.addr()), WallClock::start_now())
        .expect("connects");

    let served = client.read_state().unwrap();
    let (t0, pose) = station.sidecar.call(1.0, true_pose).unwrap();
    assert!(
        (served.tcp_pose.translation.vector - pose.translation.vector).norm() < 2e-6,
        "protocol {:?} vs twin {:?}",
        served.tcp_pose.translation,
        pose.translation
    );
    assert!(served.tcp_pose.rotation.angle_to(&pose.rotation) < 2e-3);

    // Stream a small move of joint 1 through the driver (0.1 rad in 20 frames of 5 mrad, each on
    // the wire before the next is set, so a stalled thread slows the move instead of making a
    // frame jump past the streaming rules); the sidecar sees the twin follow.
    let mut target = served.joint_positions_rad;
    for _ in 0..20 {
        target[0] += 0.005;
        client.stream_joint_target(&target).unwrap();
        let sent = client.frames_sent();
        let t = Instant::now();
        while client.frames_sent() < sent + 2 {
            assert!(
                t.elapsed() < HANG_GUARD,
                "hang guard: the target is never sent"
            );
            std::thread::sleep(Duration::from_millis(1));
        }
        client.read_state().unwrap();
    }
    // Wait for the arm to arrive and come to rest (the twin's true pose still to 0.1 um over
    // 5 ms), so that the protocol and the sidecar see the same pose.
    let t = Instant::now();
    let mut previous = station.sidecar.call(1.0, true_pose).unwrap().1;
    loop {
        std::thread::sleep(Duration::from_millis(5));
        let now = station.sidecar.call(1.0, true_pose).unwrap().1;
        let s = client.read_state().unwrap();
        let arrived = (s.joint_positions_rad[0] - target[0]).abs() < 0.2f64.to_radians();
        let still = (now.translation.vector - previous.translation.vector).norm() < 1e-7;
        if arrived && still {
            break;
        }
        assert!(
            t.elapsed() < HANG_GUARD,
            "joint 1 at {} rad, target {} rad",
            s.joint_positions_rad[0],
            target[0]
        );
        previous = now;
    }
    let moved = client.read_state().unwrap();
    assert!((moved.joint_positions_rad[0] - target[0]).abs() < 0.2f64.to_radians());
    let (t1, pose1) = station.sidecar.call(1.0, true_pose).unwrap();
    assert!(t1 > t0, "twin time advanced: {t0} -> {t1}");
    let gap = (moved.tcp_pose.translation.vector - pose1.translation.vector).norm();
    assert!(
        gap < 2e-6,
        "protocol and sidecar differ by {gap} m, twin time {t1}, joints {:?} vs target {:?}",
        moved.joint_positions_rad,
        target
    );
    assert!((pose1.translation.vector - pose.translation.vector).norm() > 0.01);

    // Client-side imager and judge backed by the sidecar.
    let mut imager = RemoteImager::new(station.sidecar.clone(), 1.0, frame);
    let f1 = imager.capture().unwrap();
    std::thread::sleep(Duration::from_millis(20));
    let f2 = imager.capture().unwrap();
    assert!(f2.time_s > f1.time_s);
    let mut j = RemoteJudge::new(station.sidecar.clone(), 1.0, judge, no_truth);
    let v = j.judge(0).unwrap();
    assert!(v.reached && (v.distance - pose1.translation.vector.z).abs() < 1e-3);
    assert!(!j.judge(1).unwrap().reached);
    assert!(j.ground_truth(0).is_none());

    client.close();
    let sidecar = station.sidecar.clone();
    drop(station);
    assert!(matches!(
        RemoteImager::new(sidecar, 0.5, frame).capture(),
        Err(PortError::Disconnected { .. })
    ));
}

#[test]
fn planned_linear_move_on_the_twin_arrives_on_a_straight_line() {
    let station = serve_twin_station(
        ServerConfig {
            addr: "127.0.0.1:0".parse().unwrap(),
            ..ServerConfig::default()
        },
        None,
        || {
            let model = std::sync::Arc::new(
                robot_models::KinematicModel::rm65b().map_err(|e| e.to_string())?,
            );
            let mut twin = sim::Twin::new(
                model.clone(),
                sim::TwinConfig::default(),
                Box::new(sim::NoContact),
                5,
            )
            .map_err(|e| e.to_string())?;
            twin.set_joint_positions(&robot_models::RM65B_NECK_HOME_DEG.map(f64::to_radians))
                .map_err(|e| e.to_string())?;
            let shared = sim::share(twin);
            Ok((shared.clone(), model, shared))
        },
    )
    .expect("station starts");
    let mut client = RealmanClient::connect(patient(station.server.addr()), WallClock::start_now())
        .expect("connects");
    let start = client.read_state().unwrap().tcp_pose;
    let goal = nalgebra::Isometry3::from_parts(
        nalgebra::Translation3::from(
            start.translation.vector + nalgebra::Vector3::new(0.01, 0.0, 0.005),
        ),
        start.rotation,
    );
    client.move_linear(&goal, 50).unwrap();
    // Sample the path while it runs: every point stays on the segment start -> goal.
    let axis = (goal.translation.vector - start.translation.vector).normalize();
    let mut max_off_line: f64 = 0.0;
    let t = Instant::now();
    loop {
        if let Some(reached) = client.poll_arrival().unwrap() {
            assert!(reached, "movel reported failure");
            break;
        }
        assert!(t.elapsed() < HANG_GUARD, "no arrival report");
        let p = client.read_state().unwrap().tcp_pose.translation.vector - start.translation.vector;
        max_off_line = max_off_line.max((p - axis * p.dot(&axis)).norm());
        std::thread::sleep(Duration::from_millis(10));
    }
    let end = client.read_state().unwrap().tcp_pose;
    assert!(
        (end.translation.vector - goal.translation.vector).norm() < 1e-3,
        "ended {:?}, goal {:?}",
        end.translation,
        goal.translation
    );
    assert!(end.rotation.angle_to(&goal.rotation) < 0.5f64.to_radians());
    assert!(max_off_line < 1e-3, "left the line by {max_off_line} m");
}
