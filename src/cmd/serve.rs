//! `sonotwin serve-rm65`: the twin behind the RealMan RM65 controller protocol.
//!
//! Anything that drives a real RM65 over JSON/TCP (the vendor SDK, `sonotwin run` with
//! `arm = { driver = "realman", addr = ... }`) can drive the twin through this, in real time.
//! It binds loopback unless `--addr` says otherwise, serves one client at a time (a second one is
//! told `busy`), drops a client silent for `--idle-timeout-s`, and can inject faults for safety
//! tests. Ctrl-C or SIGTERM stops it cleanly: no new clients, the client's connection closed with
//! a `shutdown` notice, the summary printed and the `--report` written (marked
//! `"stopped_by": "signal"`); a second signal quits at once without a report.
//! `--bench-client` measures the driver's streaming period and jitter on loopback instead of
//! serving.

use std::io::Write;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use clap::ValueEnum;
use serde::Serialize;

use drivers::realman::bench::{self, BenchConfig};
use drivers::realman::server::{
    self, ControllerBackend, FaultConfig, PortBackend, PortBackendConfig, ServerConfig,
    ServerStats, Tap, TapRecord, TappedBackend,
};
use drivers::rig::{KinematicRig, RigConfig};

use crate::output::OutputPath;

/// What stands behind the protocol.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum BackendKind {
    /// The physics twin (servo-driven arm, F/T sensor model).
    Twin,
    /// A kinematic rig without physics (protocol tests, benchmarks).
    Rig,
}

#[derive(clap::Args, Debug)]
pub struct ServeArgs {
    /// Address to listen on. Loopback by default: anything that can reach the port can move the
    /// (simulated) arm.
    #[arg(long, default_value = "127.0.0.1:8080")]
    pub addr: SocketAddr,
    /// Serve a deployment scenario's twin: its first subject's phantom placed by
    /// `[placement]`, with tissue contact, and the station (frames from the twin's scanner and
    /// its goal verdicts) on --station-addr, so `sonotwin run` of the same scenario runs the
    /// whole deployment path against it. Without it: the bare twin in free air.
    #[arg(long)]
    pub scenario: Option<PathBuf>,
    /// Where the station listens (with --scenario); port 0 picks a free one. The second line
    /// of stdout says where it is.
    #[arg(long, default_value = "127.0.0.1:0")]
    pub station_addr: SocketAddr,
    /// The payload the controller reports (kg) instead of the probe's (with --scenario): a
    /// wrongly configured tool, which preflight must catch.
    #[arg(long)]
    pub payload_kg: Option<f64>,
    #[arg(long, value_enum, default_value_t = BackendKind::Twin)]
    pub backend: BackendKind,
    /// Trial seed of the twin (F/T noise streams).
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Simulated seconds per wall second.
    #[arg(long, default_value_t = 1.0)]
    pub time_scale: f64,
    /// Stop serving after this many seconds.
    #[arg(long)]
    pub duration_s: Option<f64>,
    /// Stop serving when the first client disconnects.
    #[arg(long)]
    pub exit_after_session: bool,
    /// Drop a client that sends nothing for this many seconds, so a crashed or forgotten client
    /// does not hold the only client slot; 0: no bound (it holds the slot until it disconnects).
    #[arg(long, default_value_t = server::DEFAULT_IDLE_TIMEOUT_S)]
    pub idle_timeout_s: f64,
    /// Write a JSON report on exit (also on Ctrl-C / SIGTERM): server counters, what was served,
    /// the arm's final state, why serving stopped. Checked before serving, written atomically
    /// (`crate::output`).
    #[arg(long)]
    pub report: Option<PathBuf>,

    /// Fault injection: RNG seed for jitter, drops and late replies.
    #[arg(long, default_value_t = 0)]
    pub fault_seed: u64,
    /// Added latency of every reply, ms.
    #[arg(long, default_value_t = 0.0)]
    pub latency_ms: f64,
    /// Uniform +- jitter on the latency, ms.
    #[arg(long, default_value_t = 0.0)]
    pub jitter_ms: f64,
    /// Probability that a reply is never sent.
    #[arg(long, default_value_t = 0.0)]
    pub drop_prob: f64,
    /// Probability that a reply is held back by --late-ms.
    #[arg(long, default_value_t = 0.0)]
    pub late_prob: f64,
    #[arg(long, default_value_t = 0.0)]
    pub late_ms: f64,
    /// Close the connection this long after the client connected.
    #[arg(long)]
    pub disconnect_after_s: Option<f64>,
    /// Go silent (read nothing, answer nothing) this long after connect.
    #[arg(long)]
    pub silence_after_s: Option<f64>,
    /// Report a controller system error from this time on.
    #[arg(long)]
    pub error_after_s: Option<f64>,
    /// The system error code to report (decimal or 0x hex), default 0x1007 joint overspeed.
    #[arg(long, value_parser = parse_code, default_value = "0x1007")]
    pub error_code: u16,
    /// Freeze the force data this long after connect.
    #[arg(long)]
    pub freeze_force_after_s: Option<f64>,

    /// Measure the driver's streaming period and jitter against an in-process server (of
    /// --backend) on loopback, print it, and exit.
    #[arg(long)]
    pub bench_client: bool,
    #[arg(long, default_value_t = 10.0)]
    pub bench_duration_s: f64,
    #[arg(long, default_value_t = 10.0)]
    pub bench_period_ms: f64,
}

fn parse_code(s: &str) -> Result<u16, String> {
    let t = s.trim();
    let v = match t.strip_prefix("0x").or_else(|| t.strip_prefix("0X")) {
        Some(hex) => u16::from_str_radix(hex, 16),
        None => t.parse::<u16>(),
    };
    v.map_err(|e| format!("error code \"{s}\": {e} (expected e.g. 4103 or 0x1007)"))
}

impl ServeArgs {
    fn faults(&self) -> FaultConfig {
        FaultConfig {
            seed: self.fault_seed,
            latency_ms: self.latency_ms,
            jitter_ms: self.jitter_ms,
            drop_probability: self.drop_prob,
            late_probability: self.late_prob,
            late_extra_ms: self.late_ms,
            disconnect_after_s: self.disconnect_after_s,
            silence_after_s: self.silence_after_s,
            error_after_s: self.error_after_s,
            error_code: self.error_code,
            freeze_force_after_s: self.freeze_force_after_s,
        }
    }
}

fn rig_backend(seed: u64) -> Box<dyn ControllerBackend> {
    let rig = KinematicRig::new(RigConfig {
        seed,
        ..RigConfig::default()
    });
    let (a, f, c) = rig.ports();
    Box::new(PortBackend::new(
        a,
        f,
        c,
        None,
        PortBackendConfig::default(),
    ))
}

fn make_backend(kind: BackendKind, seed: u64) -> Result<Box<dyn ControllerBackend>> {
    match kind {
        BackendKind::Twin => scenarios::station::twin_backend(seed),
        BackendKind::Rig => Ok(rig_backend(seed)),
    }
}

/// Why serving stopped (the report's `stopped_by`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
enum StopReason {
    /// SIGINT (Ctrl-C) or SIGTERM.
    Signal,
    /// `--duration-s` ran out.
    Duration,
    /// `--exit-after-session`: the first client's session ended.
    SessionEnded,
}

/// What `--report` writes.
#[derive(Serialize)]
struct Report {
    addr: String,
    backend: String,
    stopped_by: StopReason,
    /// The bound on a silent client, seconds (`None`: no bound).
    idle_timeout_s: Option<f64>,
    stats: ServerStats,
    served: TapRecord,
    /// The arm after the server stopped (read directly from the backend).
    final_joint_rad: Option<[f64; 6]>,
    final_position_m: Option<[f64; 3]>,
    final_force_n: Option<[f64; 6]>,
}

pub fn run(a: ServeArgs) -> Result<()> {
    let scenario = a
        .scenario
        .as_deref()
        .map(scenarios::scenario::Scenario::load)
        .transpose()?;
    if scenario.is_some() && a.backend != BackendKind::Twin {
        bail!("--scenario serves the scenario's twin; it does not go with --backend rig");
    }
    if let Some(kg) = a.payload_kg {
        if scenario.is_none() {
            bail!("--payload-kg {kg}: needs --scenario (it configures the scenario's served tool)");
        }
        if !(kg.is_finite() && (0.0..=5.0).contains(&kg)) {
            bail!("--payload-kg {kg}: expected 0..=5 kg");
        }
    }
    let faults = a.faults();
    faults
        .validate()
        .map_err(|e| anyhow::anyhow!("fault flags: {e}"))?;
    if !(a.idle_timeout_s.is_finite() && a.idle_timeout_s >= 0.0) {
        bail!(
            "--idle-timeout-s {}: expected seconds >= 0 (0: no bound)",
            a.idle_timeout_s
        );
    }
    // A report that cannot be written is found now, not after the session it was to record.
    let report_out = OutputPath::check_optional("--report", a.report.as_deref())?;
    if a.bench_client {
        return bench_client(&a, report_out.as_ref());
    }
    let config = ServerConfig {
        addr: a.addr,
        time_scale: a.time_scale,
        idle_timeout_s: (a.idle_timeout_s > 0.0).then_some(a.idle_timeout_s),
        faults,
        ..ServerConfig::default()
    };
    config.validate()?;
    // Before the address is printed: a script that signals as soon as it reads it must find
    // the handler in place (without it, the signal kills the process and the report is lost).
    scenarios::interrupt::install();
    let tap: Tap = Arc::new(Mutex::new(TapRecord::default()));
    let (inner, station_service) = match &scenario {
        Some(s) => {
            let options = scenarios::station::ScenarioServeOptions {
                payload_kg: a.payload_kg,
            };
            let (backend, service) = scenarios::station::scenario_backend(s, &options)?;
            (backend, Some(service))
        }
        None => (make_backend(a.backend, a.seed)?, None),
    };
    let mut backend = TappedBackend::new(inner, tap.clone());
    let listener = server::bind(config.addr)?;
    let bound = listener.local_addr()?;
    let station = match station_service {
        Some(service) => {
            let l = drivers::station::bind(a.station_addr)
                .with_context(|| format!("--station-addr {}", a.station_addr))?;
            Some(drivers::station::StationServer::spawn(
                l,
                service,
                drivers::station::StationConfig::default(),
            )?)
        }
        None => None,
    };
    // First line of stdout, for scripts that bind port 0; the station's address second.
    println!("serve-rm65: listening on {bound}");
    if let Some(st) = &station {
        println!("serve-rm65: station on {}", st.addr());
    }
    std::io::stdout().flush()?;

    let shutdown = Arc::new(AtomicBool::new(false));
    let stats = Arc::new(Mutex::new(ServerStats::default()));
    // The server loop checks `shutdown` every pass (at most ~50 ms apart: its longest wait for
    // input); this thread turns the stop conditions into it every 10 ms.
    let watcher = {
        let shutdown = shutdown.clone();
        let stats = stats.clone();
        let duration = a.duration_s;
        let exit_after_session = a.exit_after_session;
        std::thread::spawn(move || -> StopReason {
            let start = Instant::now();
            loop {
                std::thread::sleep(Duration::from_millis(10));
                let reason = if scenarios::interrupt::requested() {
                    Some(StopReason::Signal)
                } else if duration.is_some_and(|d| start.elapsed().as_secs_f64() >= d) {
                    Some(StopReason::Duration)
                } else if exit_after_session
                    && stats
                        .lock()
                        .map(|s| !s.session_ends.is_empty())
                        .unwrap_or(false)
                {
                    Some(StopReason::SessionEnded)
                } else {
                    None
                };
                if let Some(r) = reason {
                    shutdown.store(true, Ordering::SeqCst);
                    return r;
                }
            }
        })
    };
    server::serve(listener, &config, &mut backend, &shutdown, &stats);
    if let Some(st) = station {
        st.shutdown();
    }
    // `serve` returns only once the watcher set `shutdown`; a panicked watcher is the only other
    // way here, and then a signal is the likeliest reason anyone stopped it.
    let stopped_by = watcher.join().unwrap_or(StopReason::Signal);
    let final_stats = stats.lock().map(|s| s.clone()).unwrap_or_default();
    eprintln!(
        "serve-rm65: stopped by {}: {} session(s), {} refused busy, {} commands, {} bad line(s), \
         {} frames applied / {} refused, backend real-time factor {:.0}x",
        match stopped_by {
            StopReason::Signal => "signal",
            StopReason::Duration => "--duration-s",
            StopReason::SessionEnded => "the end of the session (--exit-after-session)",
        },
        final_stats.sessions,
        final_stats.refused_busy,
        final_stats.commands,
        final_stats.bad_lines + final_stats.oversized_lines,
        final_stats.frames_applied,
        final_stats.frames_ignored,
        final_stats.realtime_factor()
    );
    if let Some(out) = &report_out {
        let inner = backend.inner();
        let state = inner.state().ok();
        let force = inner.force().ok().map(|f| {
            let v = f.force.to_vector6();
            [v[0], v[1], v[2], v[3], v[4], v[5]]
        });
        let report = Report {
            addr: bound.to_string(),
            backend: format!("{:?}", a.backend).to_lowercase(),
            stopped_by,
            idle_timeout_s: config.idle_timeout_s,
            stats: final_stats,
            served: tap.lock().map(|t| t.clone()).unwrap_or_default(),
            final_joint_rad: state.as_ref().map(|s| s.joint_rad),
            final_position_m: state.as_ref().map(|s| {
                let t = s.tcp_pose.translation.vector;
                [t.x, t.y, t.z]
            }),
            final_force_n: force,
        };
        out.write_json(&report)?;
        eprintln!("serve-rm65: report written to {}", out.path().display());
    }
    Ok(())
}

fn bench_client(a: &ServeArgs, report_out: Option<&OutputPath>) -> Result<()> {
    let kind = a.backend;
    let seed = a.seed;
    let handle = server::spawn(
        ServerConfig {
            addr: SocketAddr::from(([127, 0, 0, 1], 0)),
            time_scale: a.time_scale,
            faults: a.faults(),
            ..ServerConfig::default()
        },
        move || make_backend(kind, seed).map_err(|e| format!("{e:#}")),
    )?;
    let report = bench::run(&BenchConfig {
        addr: Some(handle.addr().to_string()),
        stream_period_s: a.bench_period_ms / 1000.0,
        duration_s: a.bench_duration_s,
        ..BenchConfig::default()
    })?;
    let stats = handle.shutdown();
    println!("backend: {kind:?}, loopback 127.0.0.1");
    print!("{report}");
    println!(
        "server: frames applied {}, ignored {}, commands {}, backend real-time factor {:.0}x",
        stats.frames_applied,
        stats.frames_ignored,
        stats.commands,
        stats.realtime_factor()
    );
    if let Some(out) = report_out {
        out.write_json(&report)?;
    }
    Ok(())
}
