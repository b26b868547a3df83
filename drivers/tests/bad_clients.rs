//! The protocol server against clients that misbehave (issue 17: bad input never costs a user
//! their run without telling them why): frames it refuses are answered, logged and counted; a
//! second client is told the arm is busy; a silent client is dropped after the idle timeout and
//! the slot frees; a stopping server tells its client before closing.
//!
//! As in `loopback.rs`, the tests synchronise on what the server reports, not on sleeps;
//! wall-clock limits are hang guards only. Warnings are captured by a small global `tracing`
//! subscriber and told apart per test by the client's address (`peer`), so tests may run in
//! parallel.

use std::fmt::Write as _;
use std::io::{Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::sync::{Mutex, Once};
use std::time::{Duration, Instant};

use controllers::Arm;
use drivers::realman::rules::StreamRules;
use drivers::realman::server::{self, FaultConfig, PortBackend, PortBackendConfig, ServerConfig};
use drivers::realman::server::{ServerHandle, SessionEnd};
use drivers::realman::{RealmanClient, RealmanConfig, RealmanError};
use drivers::rig::{KinematicRig, RigConfig};
use drivers::WallClock;

const HANG_GUARD: Duration = Duration::from_secs(30);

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

// --- warnings, captured ---------------------------------------------------------------------

/// Every WARN event as "message field=value ...", in order.
static WARNINGS: Mutex<Vec<String>> = Mutex::new(Vec::new());
static CAPTURE: Once = Once::new();

struct Capture;

struct Fields(String);

impl tracing::field::Visit for Fields {
    fn record_debug(&mut self, field: &tracing::field::Field, value: &dyn std::fmt::Debug) {
        let _ = write!(self.0, "{}={:?} ", field.name(), value);
    }
}

impl tracing::Subscriber for Capture {
    fn enabled(&self, _: &tracing::Metadata<'_>) -> bool {
        true
    }
    fn new_span(&self, _: &tracing::span::Attributes<'_>) -> tracing::span::Id {
        tracing::span::Id::from_u64(1)
    }
    fn record(&self, _: &tracing::span::Id, _: &tracing::span::Record<'_>) {}
    fn record_follows_from(&self, _: &tracing::span::Id, _: &tracing::span::Id) {}
    fn event(&self, event: &tracing::Event<'_>) {
        if *event.metadata().level() == tracing::Level::WARN {
            let mut f = Fields(String::new());
            event.record(&mut f);
            if let Ok(mut w) = WARNINGS.lock() {
                w.push(f.0);
            }
        }
    }
    fn enter(&self, _: &tracing::span::Id) {}
    fn exit(&self, _: &tracing::span::Id) {}
}

fn capture_warnings() {
    CAPTURE.call_once(|| {
        tracing::subscriber::set_global_default(Capture).expect("no other subscriber");
    });
}

/// Warnings about the client at `peer` that contain `text`.
fn warnings(peer: SocketAddr, text: &str) -> Vec<String> {
    let peer = format!("peer={peer} ");
    WARNINGS
        .lock()
        .map(|w| {
            w.iter()
                .filter(|l| l.contains(&peer) && l.contains(text))
                .cloned()
                .collect()
        })
        .unwrap_or_default()
}

// --- servers and raw clients ----------------------------------------------------------------

fn rig_server_with(
    tweak: impl FnOnce(&mut ServerConfig),
    backend: PortBackendConfig,
) -> ServerHandle {
    capture_warnings();
    let mut config = ServerConfig {
        addr: "127.0.0.1:0".parse().expect("address"),
        faults: FaultConfig::default(),
        ..ServerConfig::default()
    };
    tweak(&mut config);
    server::spawn(config, move || {
        let rig = KinematicRig::new(RigConfig::default());
        let (a, f, c) = rig.ports();
        Ok(PortBackend::new(a, f, c, None, backend))
    })
    .expect("server starts")
}

fn rig_server() -> ServerHandle {
    rig_server_with(|_| {}, PortBackendConfig::default())
}

fn client(server: &ServerHandle) -> RealmanClient {
    let cfg = RealmanConfig {
        reply_timeout_s: 2.0,
        ..RealmanConfig::at(server.addr().to_string())
    };
    RealmanClient::connect(cfg, WallClock::start_now()).expect("client connects")
}

/// Reads complete lines until `n` arrived, the peer closed, or the hang guard; returns them
/// and whether the peer closed.
fn read_lines(s: &mut TcpStream, n: usize) -> (Vec<String>, bool) {
    s.set_read_timeout(Some(Duration::from_millis(50)))
        .expect("timeout");
    let deadline = Instant::now() + HANG_GUARD;
    let mut buf = Vec::new();
    let mut chunk = [0u8; 4096];
    let mut closed = false;
    loop {
        let text = String::from_utf8_lossy(&buf).into_owned();
        let mut lines: Vec<String> = text.split("\r\n").map(str::to_string).collect();
        // The last piece is incomplete (or empty after a final terminator).
        lines.pop();
        if lines.len() >= n || closed || Instant::now() > deadline {
            return (lines, closed);
        }
        match s.read(&mut chunk) {
            Ok(0) => closed = true,
            Ok(k) => buf.extend_from_slice(&chunk[..k]),
            Err(e)
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                ) => {}
            Err(_) => closed = true,
        }
    }
}

/// Waits for the peer to close; panics at the hang guard. Returns what arrived before.
fn read_to_close(s: &mut TcpStream) -> Vec<String> {
    let (lines, closed) = read_lines(s, usize::MAX);
    assert!(closed, "the server did not close the connection: {lines:?}");
    lines
}

// --- 1. refused pass-through frames ---------------------------------------------------------

#[test]
fn an_over_limit_frame_is_answered_logged_and_counted() {
    let server = rig_server();
    let mut s = TcpStream::connect(server.addr()).expect("connect");
    let me = s.local_addr().expect("local address");
    // The rig starts at [0, -20, 100, 0, 80, 0] deg. In one write (so the backend judges the
    // last two frames at one instant): joint 5 past its 128 deg limit; a good frame (joint 6
    // +0.5 deg); joint 6 another 5 deg at once, far over 180 deg/s; then a state query.
    s.write_all(
        b"{\"command\":\"movej_canfd\",\"joint\":[0,-20000,100000,0,130000,0],\"follow\":false}\r\n\
          {\"command\":\"movej_canfd\",\"joint\":[0,-20000,100000,0,80000,500],\"follow\":false}\r\n\
          {\"command\":\"movej_canfd\",\"joint\":[0,-20000,100000,0,80000,5500],\"follow\":false}\r\n\
          {\"command\":\"get_current_arm_state\"}\r\n",
    )
    .expect("write");
    let (lines, _) = read_lines(&mut s, 3);
    assert_eq!(lines.len(), 3, "{lines:?}");
    // The refusals come in order, in the server's error-reply form, naming the rule.
    assert!(
        lines[0].contains("\"command\":\"movej_canfd\"")
            && lines[0].contains(
                "\"error\":\"frame refused: joint 5 target 130.000 deg is outside +-128 deg\""
            ),
        "{}",
        lines[0]
    );
    assert!(
        lines[1].contains("\"command\":\"movej_canfd\"")
            && lines[1].contains("frame refused: joint 6 would move at"),
        "{}",
        lines[1]
    );
    // The good frame is not answered (as on a Gen 3 controller): the next line is the state.
    assert!(lines[2].contains("current_arm_state"), "{}", lines[2]);
    drop(s);
    let stats = server.shutdown();
    assert_eq!(stats.frames_ignored, 2, "{stats:?}");
    assert_eq!(stats.frames_applied, 1, "{stats:?}");
    let logged = warnings(me, "pass-through frame refused");
    assert_eq!(
        logged.len(),
        1,
        "one warning, the rest within its second: {logged:?}"
    );
    assert!(logged[0].contains("outside +-128 deg"), "{}", logged[0]);
}

#[test]
fn a_stream_of_refused_frames_is_warned_about_at_a_bounded_rate() {
    let server = rig_server();
    let mut s = TcpStream::connect(server.addr()).expect("connect");
    let me = s.local_addr().expect("local address");
    let bad = b"{\"command\":\"movej_canfd\",\"joint\":[0,-20000,100000,0,130000,0],\"follow\":false}\r\n";
    let started = Instant::now();
    let mut all = Vec::new();
    for _ in 0..200 {
        all.extend_from_slice(bad);
    }
    s.write_all(&all).expect("write");
    let (lines, _) = read_lines(&mut s, 200);
    let elapsed_s = started.elapsed().as_secs_f64();
    // Every frame is answered...
    assert_eq!(lines.len(), 200);
    assert!(lines.iter().all(|l| l.contains("frame refused")));
    drop(s);
    let stats = server.shutdown();
    assert_eq!(stats.frames_ignored, 200);
    // ...but the log gets one warning per second at most (plus the first).
    let logged = warnings(me, "pass-through frame refused");
    assert!(
        !logged.is_empty() && logged.len() as f64 <= 1.0 + elapsed_s.ceil(),
        "{} warnings in {elapsed_s} s",
        logged.len()
    );
}

#[test]
fn the_client_counts_frames_the_controller_refused() {
    // A server stricter than the client's rules (steps of at most 0.1 deg): the client sends
    // frames it thinks fine, the server refuses them, and the client counts the refusals.
    let backend = PortBackendConfig {
        rules: StreamRules {
            max_step_deg: 0.1,
            ..StreamRules::VENDOR
        },
        ..PortBackendConfig::default()
    };
    let server = rig_server_with(|_| {}, backend);
    let mut c = client(&server);
    let mut target = c.read_state().expect("state").joint_positions_rad;
    target[5] += 0.5f64.to_radians();
    c.stream_joint_target(&target)
        .expect("the client's rules pass it");
    wait_for("the client to read a refusal", || {
        let _ = c.read_state();
        c.stats().frames_refused >= 1
    });
    drop(c);
    assert!(server.shutdown().frames_ignored >= 1);
}

// --- 2. a second client ---------------------------------------------------------------------

#[test]
fn a_second_client_is_told_busy_before_the_close() {
    let server = rig_server();
    let mut first = client(&server);
    let mut second = TcpStream::connect(server.addr()).expect("connect");
    let second_addr = second.local_addr().expect("local address");
    // A command sent before the refusal arrives must not reset the connection under the reply.
    second
        .write_all(b"{\"command\":\"get_current_arm_state\"}\r\n")
        .expect("write");
    let lines = read_to_close(&mut second);
    assert_eq!(lines.len(), 1, "{lines:?}");
    let v: serde_json::Value = serde_json::from_str(&lines[0]).expect("one JSON object");
    assert_eq!(v["command"], "connect", "{v}");
    let msg = v["error"].as_str().expect("an error string");
    assert!(
        msg.starts_with("busy: another client holds the arm"),
        "{msg}"
    );
    assert!(msg.contains("silent for 60 s is dropped"), "{msg}");
    // Our own client says so in its error.
    let cfg = RealmanConfig {
        reply_timeout_s: 2.0,
        ..RealmanConfig::at(server.addr().to_string())
    };
    match RealmanClient::connect(cfg, WallClock::start_now()) {
        Err(RealmanError::Disconnected { detail }) => {
            assert!(detail.contains("busy: another client"), "{detail}")
        }
        other => panic!("{:?}", other.map(|_| ())),
    }
    // The first client was never disturbed.
    first
        .read_state()
        .expect("the first client still drives the arm");
    drop(first);
    let stats = server.shutdown();
    assert_eq!(stats.refused_busy, 2, "{stats:?}");
    assert_eq!(stats.sessions, 1, "{stats:?}");
    assert!(!warnings(second_addr, "refusing a second client").is_empty());
}

// --- 3. a silent client ---------------------------------------------------------------------

#[test]
fn a_silent_client_is_dropped_after_the_idle_timeout_and_the_slot_frees() {
    let idle_s = 0.3;
    let server = rig_server_with(
        |c| c.idle_timeout_s = Some(idle_s),
        PortBackendConfig::default(),
    );
    let connected = Instant::now();
    let mut silent = TcpStream::connect(server.addr()).expect("connect");
    let silent_addr = silent.local_addr().expect("local address");
    wait_for("the server to take the silent client", || {
        server.stats().sessions == 1
    });
    // Dropped: the server closes, no sooner than the timeout (a lower bound; load only adds).
    let lines = read_to_close(&mut silent);
    assert!(lines.is_empty(), "{lines:?}");
    assert!(connected.elapsed().as_secs_f64() >= idle_s);
    wait_for("the server to record the end", || {
        !server.stats().session_ends.is_empty()
    });
    assert_eq!(
        server.stats().session_ends,
        vec![format!("{:?}", SessionEnd::Idle)]
    );
    let logged = warnings(silent_addr, "idle timeout");
    assert_eq!(logged.len(), 1, "{logged:?}");
    assert!(logged[0].contains("idle_timeout_s=0.3"), "{}", logged[0]);
    // The slot is free: the next client connects and is served.
    let mut next = client(&server);
    next.read_state().expect("served");
    drop(next);
    let stats = server.shutdown();
    assert_eq!(stats.sessions, 2, "{stats:?}");
    assert_eq!(stats.refused_busy, 0, "{stats:?}");
}

#[test]
fn an_idle_timeout_that_is_not_positive_is_a_config_error() {
    for bad in [0.0, -1.0, f64::NAN] {
        let config = ServerConfig {
            idle_timeout_s: Some(bad),
            ..ServerConfig::default()
        };
        assert!(config.validate().is_err(), "{bad}");
    }
    assert_eq!(
        ServerConfig::default().idle_timeout_s,
        Some(server::DEFAULT_IDLE_TIMEOUT_S)
    );
}

// --- 4. a stopping server -------------------------------------------------------------------

#[test]
fn a_stopping_server_tells_its_client_before_closing() {
    let server = rig_server();
    let mut s = TcpStream::connect(server.addr()).expect("connect");
    s.write_all(b"{\"command\":\"get_joint_degree\"}\r\n")
        .expect("write");
    let (first, _) = read_lines(&mut s, 1);
    assert!(first[0].contains("joint"), "{first:?}");
    let stats = server.shutdown();
    let lines = read_to_close(&mut s);
    assert_eq!(lines.len(), 1, "{lines:?}");
    assert!(
        lines[0].contains("\"command\":\"shutdown\"") && lines[0].contains("server is stopping"),
        "{}",
        lines[0]
    );
    assert_eq!(
        stats.session_ends,
        vec![format!("{:?}", SessionEnd::Shutdown)]
    );
}

#[test]
fn a_realman_client_of_a_stopping_server_says_so() {
    let server = rig_server();
    let mut c = client(&server);
    c.read_state().expect("state");
    drop(server);
    let t = Instant::now();
    let err = loop {
        match c.read_state() {
            Err(e) => break e,
            Ok(_) => assert!(t.elapsed() < HANG_GUARD, "still answered"),
        }
    };
    assert!(err.to_string().contains("server is stopping"), "{err}");
}
