//! The RealMan client against the protocol server on loopback, with the kinematic rig behind
//! it: the real TCP protocol end to end, every injected fault, and hostile input.
//!
//! The tests check behaviour in messages and counts, synchronising on what the server and the
//! client report rather than on sleeps: this suite shares two cores with the rest, and a stalled
//! thread must slow a test down, not fail it. Wall-clock limits appear only as hang guards
//! ([`HANG_GUARD`]); the driver's timings are figures of the benchmark
//! (`cargo bench -p drivers --bench realman_protocol`).

use std::io::{Read, Write};
use std::net::TcpStream;
use std::time::{Duration, Instant};

use controllers::{Arm, ForceTorqueSensor, PortError, StopKind};
use drivers::realman::server::{
    self, FaultConfig, PortBackend, PortBackendConfig, ServerConfig, ServerHandle, Tap,
    TappedBackend,
};
use drivers::realman::{RealmanClient, RealmanConfig, RealmanError, RuleViolation};
use drivers::rig::{dh_flange_pose, KinematicRig, RigConfig};
use drivers::WallClock;

/// Long enough for anything here to finish on a loaded machine; reaching it means a hang.
const HANG_GUARD: Duration = Duration::from_secs(30);

/// Polls `done` until it holds; panics with `what` after [`HANG_GUARD`].
fn wait_for(what: &str, mut done: impl FnMut() -> bool) {
    let t = Instant::now();
    while !done() {
        assert!(
            t.elapsed() < HANG_GUARD,
            "hang guard: still waiting for {what}"
        );
        std::thread::sleep(Duration::from_millis(1));
    }
}

fn rig_server(faults: FaultConfig) -> ServerHandle {
    rig_server_tapped(faults).0
}

/// The rig server with a tap on what it applied.
fn rig_server_tapped(faults: FaultConfig) -> (ServerHandle, Tap) {
    let config = ServerConfig {
        addr: "127.0.0.1:0".parse().unwrap(),
        faults,
        ..ServerConfig::default()
    };
    let tap = Tap::default();
    let server_tap = tap.clone();
    let server = server::spawn(config, move || {
        let rig = KinematicRig::new(RigConfig::default());
        let (a, f, c) = rig.ports();
        Ok(TappedBackend::new(
            PortBackend::new(a, f, c, None, PortBackendConfig::default()),
            server_tap,
        ))
    })
    .expect("server starts");
    (server, tap)
}

/// Waits until the server has seen `n` sessions end (it takes the next client only then).
fn wait_for_session_ends(server: &ServerHandle, n: usize) {
    wait_for("the server to see the session end", || {
        server.stats().session_ends.len() >= n
    });
}

fn client(server: &ServerHandle) -> RealmanClient {
    client_with(server, |_| {})
}

/// A client that waits for replies as long as a loaded machine may need (tests of the reply
/// timeout set their own).
fn client_with(server: &ServerHandle, tweak: impl FnOnce(&mut RealmanConfig)) -> RealmanClient {
    let mut cfg = RealmanConfig {
        reply_timeout_s: 2.0,
        ..RealmanConfig::at(server.addr().to_string())
    };
    tweak(&mut cfg);
    RealmanClient::connect(cfg, WallClock::start_now()).expect("client connects")
}

#[test]
fn reads_state_and_force_like_the_rig() {
    let server = rig_server(FaultConfig::default());
    let mut c = client(&server);
    assert_eq!(c.software_info().product_version, "RM65-B");
    let s = c.read_state().unwrap();
    let q0 = RigConfig::default().initial_rad;
    for (a, b) in s.joint_positions_rad.iter().zip(&q0) {
        assert!((a - b).abs() < 1e-4, "{a} vs {b}");
    }
    // Pose on the wire is 0.001 mm / 0.001 rad: equal to the DH pose to that resolution.
    let fk = dh_flange_pose(
        &drivers::realman::message::rm65b_dh(),
        &s.joint_positions_rad,
    );
    assert!((s.tcp_pose.translation.vector - fk.translation.vector).norm() < 2e-6);
    assert!(s.tcp_pose.rotation.angle_to(&fk.rotation) < 2e-3);
    let w = c.read_wrench().unwrap();
    assert!((w.wrench.force_n.norm() - 0.45 * 9.80665).abs() < 0.1);
    assert!(!w.overloaded);
    assert!(w.time_s >= 0.0);
    drop(c);
    let stats = server.shutdown();
    assert_eq!(stats.sessions, 1);
    assert_eq!(stats.bad_lines, 0);
}

#[test]
fn planned_move_reports_arrival() {
    let server = rig_server(FaultConfig::default());
    let mut c = client(&server);
    let mut goal = c.read_state().unwrap().joint_positions_rad;
    goal[0] += 0.3;
    goal[4] -= 0.2;
    c.move_joints(&goal, 80).unwrap();
    let t = Instant::now();
    c.wait_arrival(HANG_GUARD.as_secs_f64()).unwrap();
    // A lower bound (the rig moves in simulated time, which never runs ahead of the wall).
    assert!(
        t.elapsed() > Duration::from_millis(100),
        "a 17 deg move takes time"
    );
    let s = c.read_state().unwrap();
    for (a, b) in s.joint_positions_rad.iter().zip(&goal) {
        assert!((a - b).abs() < 0.2f64.to_radians(), "{a} vs {b}");
    }
    // A goal outside the limits is refused before sending.
    let mut bad = goal;
    bad[1] = 2.5;
    assert!(matches!(
        c.move_joints(&bad, 50),
        Err(RealmanError::Rule(RuleViolation::JointLimit {
            joint: 2,
            ..
        }))
    ));
    assert_eq!(server.shutdown().pushes, 1);
}

#[test]
fn streaming_follows_and_rules_are_enforced_before_sending() {
    let (server, tap) = rig_server_tapped(FaultConfig::default());
    let mut c = client(&server);
    let start = c.read_state().unwrap().joint_positions_rad;
    let mut target = start;
    for _ in 0..40 {
        // 0.5 deg per frame: 50 deg/s at the 10 ms period, within the rules. Each target is on
        // the wire before the next is set (the streaming thread has sent twice since), so a
        // loaded machine that stalls either thread slows the motion instead of making a frame
        // jump past the 150 deg/s rule.
        target[5] += 0.5f64.to_radians();
        c.stream_joint_target(&target).unwrap();
        let sent = c.frames_sent();
        wait_for("the streaming thread to send the target", || {
            c.frames_sent() >= sent + 2
        });
        let _ = c.read_state().unwrap();
    }
    // The arm follows the stream to its last target.
    let mut s = c.read_state().unwrap();
    let t = Instant::now();
    while (s.joint_positions_rad[5] - target[5]).abs() >= 0.5f64.to_radians() {
        assert!(
            t.elapsed() < HANG_GUARD,
            "{} vs {} deg, {:?}",
            s.joint_positions_rad[5].to_degrees(),
            target[5].to_degrees(),
            server.stats()
        );
        std::thread::sleep(Duration::from_millis(5));
        s = c.read_state().unwrap();
    }
    assert!(c.frames_sent() >= 80, "{}", c.frames_sent());
    let timing = c.stream_timing();
    assert!(timing.samples > 0 && (timing.samples as u64) < c.frames_sent());

    // A 15 deg jump is refused with an error and never reaches the controller.
    let mut jump = target;
    jump[0] += 15f64.to_radians();
    match c.stream_joint_target(&jump) {
        Err(PortError::Rejected { detail, .. }) => assert!(detail.contains("step"), "{detail}"),
        other => panic!("{other:?}"),
    }
    // So is a step that is small but too fast for the period (2 deg in 10 ms = 200 deg/s).
    let mut fast = target;
    fast[0] += 2f64.to_radians();
    assert!(c.stream_joint_target(&fast).is_err());
    assert_eq!(c.stats().rule_refusals, 2);

    // Stop: streaming ends, later targets are ignored (port contract) and nothing more reaches
    // the arm but the frame that may have been on its way when the stop was sent.
    c.stop(StopKind::Emergency).unwrap();
    let after_stop = c.frames_sent();
    let mut later = target;
    later[5] += 0.2f64.to_radians();
    c.stream_joint_target(&later).unwrap();
    std::thread::sleep(Duration::from_millis(60));
    assert!(c.frames_sent() <= after_stop + 1);
    drop(c);
    let stats = server.shutdown();
    let applied = tap.lock().unwrap().clone();
    // Every frame sent was applied, none ignored, and the last one is the last accepted target:
    // neither refused target nor the one streamed after the stop reached the arm.
    assert_eq!(stats.frames_ignored, 0, "{stats:?}");
    assert!(stats.frames_applied >= 80, "{stats:?}");
    assert_eq!(applied.frames_applied, stats.frames_applied);
    let last = applied.last_frame_rad.expect("frames were applied");
    for (a, b) in last.iter().zip(&target) {
        assert!(
            (a - b).abs() < 1e-4,
            "last frame {last:?}, last target {target:?}"
        );
    }
}

#[test]
fn server_refuses_frames_that_break_the_rules() {
    // Talk raw protocol to check the server-side rule (the client would refuse to send these).
    let server = rig_server(FaultConfig::default());
    let mut s = TcpStream::connect(server.addr()).unwrap();
    s.write_all(b"{\"command\":\"movej_canfd\",\"joint\":[0,-20000,100000,0,80000,30000],\"follow\":false}\r\n")
        .unwrap();
    s.write_all(b"{\"command\":\"get_current_arm_state\"}\r\n")
        .unwrap();
    let reply = read_lines(&mut s, 2, HANG_GUARD);
    // Refused with a word (the real controller is silent; `bad_clients.rs` has the details).
    assert!(
        reply[0].contains("movej_canfd") && reply[0].contains("step"),
        "{reply:?}"
    );
    assert!(reply[1].contains("current_arm_state"), "{reply:?}");
    drop(s);
    let stats = server.shutdown();
    assert_eq!(stats.frames_ignored, 1);
    assert_eq!(stats.frames_applied, 0);
}

fn read_lines(s: &mut TcpStream, n: usize, timeout: Duration) -> Vec<String> {
    s.set_read_timeout(Some(Duration::from_millis(50))).unwrap();
    let deadline = Instant::now() + timeout;
    let mut buf = Vec::new();
    let mut chunk = [0u8; 4096];
    loop {
        let lines: Vec<String> = String::from_utf8_lossy(&buf)
            .split("\r\n")
            .filter(|l| !l.is_empty())
            .map(str::to_string)
            .collect();
        let complete = if buf.ends_with(b"\r\n") {
            lines.len()
        } else {
            lines.len().saturating_sub(1)
        };
        if complete >= n || Instant::now() > deadline {
            return lines.into_iter().take(complete).collect();
        }
        match s.read(&mut chunk) {
            Ok(0) => return lines,
            Ok(k) => buf.extend_from_slice(&chunk[..k]),
            Err(_) => {}
        }
    }
}

#[test]
fn survives_garbage_oversized_lines_and_abrupt_disconnects() {
    let server = rig_server(FaultConfig::default());
    {
        let mut s = TcpStream::connect(server.addr()).unwrap();
        // Garbage, an unknown command, a bad field, a 100 KB line, then two good commands split
        // across writes and joined in one write.
        s.write_all(b"hello controller\r\n{\"command\":\"self_destruct\"}\r\n")
            .unwrap();
        s.write_all(b"{\"command\":\"movej\",\"joint\":[1,2,3],\"v\":10}\r\n")
            .unwrap();
        s.write_all(&vec![b'x'; 100_000]).unwrap();
        s.write_all(b"\r\n{\"command\":\"get_joint_").unwrap();
        s.write_all(b"degree\"}\r\n{\"command\":\"get_arm_software_info\"}\r\n")
            .unwrap();
        let lines = read_lines(&mut s, 6, HANG_GUARD);
        assert_eq!(lines.len(), 6, "{lines:?}");
        assert!(lines[0].contains("\"error\""), "{}", lines[0]);
        assert!(lines[1].contains("self_destruct") && lines[1].contains("unknown message"));
        assert!(lines[2].contains("\"command\":\"movej\"") && lines[2].contains("3 elements"));
        assert!(lines[3].contains("skipped"), "{}", lines[3]);
        assert!(lines[4].contains("joint_degree"));
        assert!(lines[5].contains("RM65-B"));
        // Abrupt end mid-line.
        s.write_all(b"{\"command\":\"get_curr").unwrap();
    }
    // The slot frees up; a normal client works afterwards.
    wait_for_session_ends(&server, 1);
    let mut c = client(&server);
    c.read_state().unwrap();
    drop(c);
    let stats = server.shutdown();
    assert_eq!(stats.oversized_lines, 1);
    assert_eq!(stats.bad_lines, 3);
    assert_eq!(stats.sessions, 2);
}

#[test]
fn one_client_at_a_time() {
    let server = rig_server(FaultConfig::default());
    let mut first = client(&server);
    let mut second = TcpStream::connect(server.addr()).unwrap();
    wait_for("the server to refuse the second client", || {
        server.stats().refused_busy >= 1
    });
    // The second connection is told why, then closed.
    let said = read_lines(&mut second, usize::MAX, HANG_GUARD);
    assert_eq!(said.len(), 1, "{said:?}");
    assert!(said[0].contains("busy"), "{said:?}");
    first.read_state().unwrap();
    drop(first);
    assert_eq!(server.shutdown().refused_busy, 1);
}

#[test]
fn latency_and_jitter_are_tolerated_within_the_timeout() {
    let server = rig_server(FaultConfig {
        seed: 3,
        latency_ms: 15.0,
        jitter_ms: 5.0,
        ..FaultConfig::default()
    });
    let mut c = client(&server);
    let t = Instant::now();
    for _ in 0..5 {
        c.read_state().unwrap();
    }
    // A lower bound: a loaded machine only adds to it.
    let per = t.elapsed().as_secs_f64() / 5.0;
    assert!(
        per >= 0.009,
        "round trip {per} s includes the injected latency"
    );
    assert_eq!(c.stats().timeouts, 0);
}

#[test]
fn dropped_replies_time_out() {
    let server = rig_server(FaultConfig {
        drop_probability: 1.0,
        ..FaultConfig::default()
    });
    let cfg = RealmanConfig {
        reply_timeout_s: 0.1,
        // The handshake waits as long as a connect may take.
        connect_timeout_s: 0.2,
        ..RealmanConfig::at(server.addr().to_string())
    };
    let t = Instant::now();
    match RealmanClient::connect(cfg, WallClock::start_now()) {
        // The handshake waited its own timeout (the connect timeout), once.
        Err(RealmanError::Timeout { command, timeout_s }) => {
            assert_eq!(command, "get_arm_software_info");
            assert_eq!(timeout_s, 0.2);
        }
        Err(e) => panic!("{e}"),
        Ok(_) => panic!("connected although every reply is dropped"),
    }
    assert!(t.elapsed() >= Duration::from_millis(200));
    assert!(t.elapsed() < HANG_GUARD);
    // One request, no retry: the client gave up after the one reply it did not get.
    wait_for_session_ends(&server, 1);
    let stats = server.shutdown();
    assert_eq!(stats.commands, 1, "{stats:?}");
    assert_eq!(stats.replies_dropped, 1, "{stats:?}");
}

#[test]
fn late_replies_are_not_mistaken_for_fresh_ones() {
    let server = rig_server(FaultConfig {
        seed: 11,
        late_probability: 0.3,
        late_extra_ms: 150.0,
        ..FaultConfig::default()
    });
    let mut c = client_with(&server, |cfg| cfg.reply_timeout_s = 0.05);
    let mut ok = 0;
    let mut timeouts = 0;
    for _ in 0..40 {
        match c.read_arm_state() {
            Ok(_) => ok += 1,
            Err(RealmanError::Timeout { .. }) => timeouts += 1,
            Err(e) => panic!("{e}"),
        }
    }
    assert!(timeouts > 0, "some replies were late");
    assert!(ok > 0, "the others were answered");
    assert!(c.stats().late_replies_dropped > 0, "{:?}", c.stats());
}

#[test]
fn injected_disconnect_is_reported_and_sticks() {
    let server = rig_server(FaultConfig {
        disconnect_after_s: Some(0.3),
        ..FaultConfig::default()
    });
    let mut c = client(&server);
    let start = c.read_state().unwrap().joint_positions_rad;
    let t = Instant::now();
    let err = loop {
        if let Err(e) = c.stream_joint_target(&start) {
            break e;
        }
        match c.read_state() {
            Ok(_) => {}
            Err(e) => break e,
        }
        assert!(t.elapsed() < HANG_GUARD, "no error after the disconnect");
        std::thread::sleep(Duration::from_millis(4));
    };
    // The close is noticed, not waited out as a timeout.
    assert!(matches!(err, PortError::Disconnected { .. }), "{err:?}");
    assert!(matches!(
        c.read_wrench(),
        Err(PortError::Disconnected { .. })
    ));
    assert!(c.stream_joint_target(&start).is_err());
    let client_stats = c.stats();
    drop(c);
    let stats = server.shutdown();
    assert_eq!(stats.injected_disconnects, 1);
    // Detected at the first request after the close: every request but at most that one was
    // answered, none timed out.
    assert_eq!(client_stats.timeouts, 0, "{client_stats:?}");
    assert!(
        client_stats.requests <= stats.replies_sent + 1,
        "{client_stats:?} vs {stats:?}"
    );
}

#[test]
fn silence_is_a_timeout() {
    let server = rig_server(FaultConfig {
        silence_after_s: Some(0.2),
        ..FaultConfig::default()
    });
    let mut c = client_with(&server, |cfg| cfg.reply_timeout_s = 0.08);
    c.read_state().unwrap();
    // Past the onset (a lower bound: a loaded machine only sleeps longer).
    std::thread::sleep(Duration::from_millis(250));
    let before = c.stats();
    let t = Instant::now();
    match c.read_arm_state() {
        // The client's own reply timeout, waited once.
        Err(RealmanError::Timeout { command, timeout_s }) => {
            assert_eq!(command, "get_current_arm_state");
            assert_eq!(timeout_s, 0.08);
        }
        other => panic!("{:?}", other.map(|_| ())),
    }
    assert!(t.elapsed() >= Duration::from_millis(80));
    assert!(t.elapsed() < HANG_GUARD);
    // One request, no retry behind the caller's back.
    let after = c.stats();
    assert_eq!(after.requests, before.requests + 1);
    assert_eq!(after.timeouts, before.timeouts + 1);
    assert!(matches!(c.read_state(), Err(PortError::Timeout { .. })));
}

#[test]
fn injected_controller_error_is_a_fault_until_cleared() {
    let server = rig_server(FaultConfig {
        error_after_s: Some(0.0),
        error_code: 0x100D,
        ..FaultConfig::default()
    });
    let cfg = RealmanConfig::at(server.addr().to_string());
    // Connecting reads the state, which already carries the error.
    match RealmanClient::connect(cfg, WallClock::start_now()) {
        Err(RealmanError::Controller { codes }) => {
            assert_eq!(codes[0].0, 0x100D);
            assert!(codes[0].to_string().contains("collision"));
        }
        other => panic!("{:?}", other.map(|_| ())),
    }
}

#[test]
fn frozen_force_data_is_detected() {
    let server = rig_server(FaultConfig {
        freeze_force_after_s: Some(0.1),
        ..FaultConfig::default()
    });
    let mut c = client_with(&server, |cfg| {
        cfg.frozen_force_samples = 5;
        cfg.force_poll_interval_s = 0.0;
    });
    c.read_wrench().unwrap();
    std::thread::sleep(Duration::from_millis(150));
    let mut result = Ok(());
    for _ in 0..10 {
        if let Err(e) = c.read_wrench() {
            result = Err(e);
            break;
        }
    }
    match result {
        Err(PortError::Fault { detail, .. }) => assert!(detail.contains("frozen"), "{detail}"),
        other => panic!("{other:?}"),
    }
}

#[test]
fn refused_planned_move_says_why() {
    // The rig backend has no kinematics, so a linear move cannot be planned.
    let server = rig_server(FaultConfig::default());
    let mut c = client(&server);
    let pose = c.read_state().unwrap().tcp_pose;
    match c.move_linear(&pose, 20) {
        Err(RealmanError::Refused { command, detail }) => {
            assert_eq!(command, "movel");
            let d = detail.unwrap_or_default();
            assert!(d.contains("kinematics"), "{d}");
        }
        other => panic!("{other:?}"),
    }
    // The refusal still carries the flag the vendor SDK reads.
    drop(c);
    wait_for_session_ends(&server, 1);
    let mut s = TcpStream::connect(server.addr()).unwrap();
    s.write_all(b"{\"command\":\"movel\",\"pose\":[0,0,0,0,0,0],\"v\":10,\"r\":0}\r\n")
        .unwrap();
    let lines = read_lines(&mut s, 1, HANG_GUARD);
    assert!(
        lines
            .iter()
            .any(|l| l.contains("\"receive_state\":false") && l.contains("error")),
        "{lines:?}"
    );
}

#[test]
fn the_host_watchdog_stops_the_arm_when_the_loop_goes_quiet() {
    let (server, tap) = rig_server_tapped(FaultConfig::default());
    let bound_s = 0.08;
    let mut c = client_with(&server, |cfg| cfg.watchdog_s = Some(bound_s));
    let start = c.read_state().unwrap().joint_positions_rad;
    // A live loop: a new target every period keeps the watchdog quiet.
    let mut target = start;
    for _ in 0..20 {
        target[5] += 0.1f64.to_radians();
        c.stream_joint_target(&target).unwrap();
        std::thread::sleep(Duration::from_millis(10));
    }
    assert!(c.watchdog_fired().is_none());
    assert!(tap.lock().unwrap().stops.is_empty());
    // The loop hangs: the streaming thread notices and commands the stop itself.
    wait_for("the watchdog's stop to reach the controller", || {
        !tap.lock().unwrap().stops.is_empty()
    });
    let silent = c.watchdog_fired().expect("the watchdog fired");
    assert!(silent > bound_s, "{silent}");
    let frames = c.frames_sent();
    std::thread::sleep(Duration::from_millis(50));
    assert_eq!(c.frames_sent(), frames, "streaming ended with the stop");
    // The loop's next call hears of it, named, and later targets are ignored until a new trial.
    match c.stream_joint_target(&target) {
        Err(PortError::Fault { detail, .. }) => {
            assert!(detail.contains("watchdog"), "{detail}")
        }
        other => panic!("{other:?}"),
    }
    c.stream_joint_target(&target).unwrap();
    assert_eq!(c.frames_sent(), frames);
    drop(c);
    server.shutdown();
}
