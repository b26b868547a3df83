//! The driver's hot paths: what every control tick and every streamed frame costs in protocol
//! work (encode a `movej_canfd` frame, decode an arm-state reply, frame a read of several
//! replies), and a state round trip over loopback against the kinematic rig.
//!
//! After those, under `cargo bench` only, the driver's timings as figures (the tests check the
//! behaviour behind them in messages, never these numbers): the streaming period and jitter a
//! loop-like caller gets (`drivers::realman::bench`, as `sonotwin serve-rm65 --bench-client`), and
//! how long the client takes to notice each injected link fault.
//!
//! `cargo bench -p drivers --bench realman_protocol -- --warm-up-time 1 --measurement-time 3`

use std::time::{Duration, Instant};

use criterion::{black_box, criterion_group, Criterion};

use controllers::{Arm, ForceTorqueSensor, PortError};
use drivers::realman::bench::{self, BenchConfig};
use drivers::realman::codec::LineCodec;
use drivers::realman::message::{Command, MoveJCanfd, Reply};
use drivers::realman::server::{self, FaultConfig, PortBackend, PortBackendConfig, ServerConfig};
use drivers::realman::{RealmanClient, RealmanConfig};
use drivers::rig::{KinematicRig, RigArm, RigClock, RigConfig, RigFt};
use drivers::WallClock;

const STATE: &[u8] = br#"{"state":"current_arm_state","arm_state":{"joint":[100,-36360,-34350,400,-109280,-90000],"pose":[350037,0,200032,3141,0,1571],"err":[0]}}"#;

fn protocol(c: &mut Criterion) {
    let frame = Command::MoveJCanfd(MoveJCanfd {
        joint_rad: [0.1, -0.6, -0.6, 0.0, -1.9, -1.57],
        follow: true,
        expand_raw: 0,
        trajectory_mode: 0,
        radio: 0,
    });
    c.bench_function("encode movej_canfd", |b| {
        b.iter(|| black_box(&frame).encode().unwrap())
    });
    c.bench_function("decode current_arm_state", |b| {
        b.iter(|| Reply::decode(black_box(STATE)).unwrap())
    });
    let mut burst = Vec::new();
    for _ in 0..8 {
        burst.extend_from_slice(STATE);
        burst.extend_from_slice(b"\r\n");
    }
    c.bench_function("frame 8 replies in one read", |b| {
        let mut codec = LineCodec::default();
        b.iter(|| codec.feed(black_box(&burst)))
    });
}

/// A kinematic rig behind the protocol, for a server's backend factory.
fn rig_backend() -> Result<PortBackend<RigArm, RigFt, RigClock>, String> {
    let rig = KinematicRig::new(RigConfig::default());
    let (a, f, c) = rig.ports();
    Ok(PortBackend::new(
        a,
        f,
        c,
        None,
        PortBackendConfig::default(),
    ))
}

fn round_trip(c: &mut Criterion) {
    let server = server::spawn(
        ServerConfig {
            addr: "127.0.0.1:0".parse().unwrap(),
            ..ServerConfig::default()
        },
        rig_backend,
    )
    .expect("server");
    let mut client = RealmanClient::connect(
        RealmanConfig::at(server.addr().to_string()),
        WallClock::start_now(),
    )
    .expect("client");
    c.bench_function("get_current_arm_state round trip (loopback, rig)", |b| {
        b.iter(|| client.read_arm_state().unwrap())
    });
}

/// How long after an injected fault's onset the client reports it, to a caller that streams and
/// reads state every 4 ms (force every fifth tick) like the loop. The onset is on the server's
/// session clock, which starts during the connect: the figures carry the handshake's few
/// hundred microseconds of uncertainty.
fn fault_reaction(name: &str, faults: FaultConfig, onset_s: f64, tweak: fn(&mut RealmanConfig)) {
    let server = server::spawn(
        ServerConfig {
            addr: "127.0.0.1:0".parse().unwrap(),
            faults,
            ..ServerConfig::default()
        },
        rig_backend,
    )
    .expect("server");
    let mut cfg = RealmanConfig::at(server.addr().to_string());
    tweak(&mut cfg);
    let connect = Instant::now();
    let mut client = RealmanClient::connect(cfg, WallClock::start_now()).expect("client");
    let start = client.read_state().expect("state").joint_positions_rad;
    let mut k = 0u64;
    let err: PortError = loop {
        let r = client
            .stream_joint_target(&start)
            .and_then(|_| client.read_state().map(|_| ()))
            .and_then(|_| {
                if k % 5 == 0 {
                    client.read_wrench().map(|_| ())
                } else {
                    Ok(())
                }
            });
        if let Err(e) = r {
            break e;
        }
        assert!(
            connect.elapsed() < Duration::from_secs(30),
            "{name}: never noticed"
        );
        k += 1;
        std::thread::sleep(Duration::from_millis(4));
    };
    let after_ms = (connect.elapsed().as_secs_f64() - onset_s) * 1e3;
    println!("{name}: reported {after_ms:.1} ms after the onset: {err}");
}

/// The figures behind the tests' behaviour checks, printed (see the module docs).
fn driver_figures() {
    let r = bench::run(&BenchConfig {
        duration_s: 3.0,
        ..BenchConfig::default()
    })
    .expect("streaming measurement");
    println!("\n{r}");
    let at = 0.3;
    fault_reaction(
        "disconnect",
        FaultConfig {
            disconnect_after_s: Some(at),
            ..FaultConfig::default()
        },
        at,
        |_| {},
    );
    fault_reaction(
        "silence (reply timeout 50 ms)",
        FaultConfig {
            silence_after_s: Some(at),
            ..FaultConfig::default()
        },
        at,
        |_| {},
    );
    fault_reaction(
        "controller error",
        FaultConfig {
            error_after_s: Some(at),
            ..FaultConfig::default()
        },
        at,
        |_| {},
    );
    fault_reaction(
        "frozen force (5 identical readings, polled every 20 ms)",
        FaultConfig {
            freeze_force_after_s: Some(at),
            ..FaultConfig::default()
        },
        at,
        |c| c.frozen_force_samples = 5,
    );
}

criterion_group!(benches, protocol, round_trip);

fn main() {
    benches();
    Criterion::default().configure_from_args().final_summary();
    // `cargo bench` passes --bench; `cargo test --benches` runs this binary without it, to check
    // that each benchmark runs once, and the figures take seconds.
    if std::env::args().any(|a| a == "--bench") {
        driver_figures();
    }
}
