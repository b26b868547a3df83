//! Loopback measurement of what the driver achieves: the `movej_canfd` streaming period and its
//! jitter, and the state-query round trip, while a loop-like caller streams a smooth trajectory
//! and polls state and force. `sonotwin serve-rm65 --bench-client` prints it.

use std::time::{Duration, Instant};

use serde::Serialize;

use controllers::JOINTS;

use super::client::{RealmanClient, RealmanConfig};
use super::error::RealmanError;
use super::server::{self, PortBackend, PortBackendConfig, ServerConfig, ServerStats};
use super::timing::{quantile_sorted, PeriodStats};
use crate::clock::WallClock;
use crate::rig::{KinematicRig, RigConfig};

/// What to measure.
#[derive(Clone, Debug, PartialEq)]
pub struct BenchConfig {
    /// Connect here; `None` starts an in-process server over the kinematic rig on loopback.
    pub addr: Option<String>,
    pub stream_period_s: f64,
    pub duration_s: f64,
    /// How often the caller updates the target and reads state (the loop's control tick).
    pub caller_period_s: f64,
    /// Amplitude of the sine streamed on joint 6, degrees.
    pub amplitude_deg: f64,
    /// The client's reply timeout (the loop's by default).
    pub reply_timeout_s: f64,
}

impl Default for BenchConfig {
    fn default() -> Self {
        Self {
            addr: None,
            stream_period_s: 0.01,
            duration_s: 10.0,
            caller_period_s: 0.004,
            amplitude_deg: 10.0,
            reply_timeout_s: RealmanConfig::default().reply_timeout_s,
        }
    }
}

/// Round-trip statistics of one request kind, seconds.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct RoundTrip {
    pub samples: usize,
    pub p50_s: f64,
    pub p99_s: f64,
    pub max_s: f64,
}

impl RoundTrip {
    fn from(mut v: Vec<f64>) -> Self {
        v.sort_by(f64::total_cmp);
        Self {
            samples: v.len(),
            p50_s: quantile_sorted(&v, 0.5),
            p99_s: quantile_sorted(&v, 0.99),
            max_s: v.last().copied().unwrap_or(0.0),
        }
    }
}

/// The measurement.
#[derive(Clone, Debug, Serialize)]
pub struct BenchReport {
    pub stream: PeriodStats,
    pub frames_sent: u64,
    pub stream_overruns: u64,
    pub state_round_trip: RoundTrip,
    pub force_round_trip: RoundTrip,
    /// Worst tracking error of joint 6 against the streamed target over the last half, degrees
    /// (the arm follows the stream).
    pub max_tracking_error_deg: f64,
    /// Counters of the in-process server (when one was started).
    pub server: Option<ServerStats>,
}

impl std::fmt::Display for BenchReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(f, "movej_canfd streaming: {}", self.stream)?;
        writeln!(
            f,
            "  frames sent {}, overruns {}",
            self.frames_sent, self.stream_overruns
        )?;
        for (name, r) in [
            ("get_current_arm_state", &self.state_round_trip),
            ("get_force_data", &self.force_round_trip),
        ] {
            writeln!(
                f,
                "{name} round trip: p50 {:.1} us, p99 {:.1} us, max {:.1} us ({} requests)",
                r.p50_s * 1e6,
                r.p99_s * 1e6,
                r.max_s * 1e6,
                r.samples
            )?;
        }
        writeln!(
            f,
            "tracking error of the streamed joint: max {:.3} deg",
            self.max_tracking_error_deg
        )?;
        if let Some(s) = &self.server {
            writeln!(
                f,
                "server: frames applied {}, ignored {}, commands {}, backend real-time factor {:.0}x",
                s.frames_applied,
                s.frames_ignored,
                s.commands,
                s.realtime_factor()
            )?;
        }
        Ok(())
    }
}

/// Runs the measurement.
pub fn run(config: &BenchConfig) -> Result<BenchReport, RealmanError> {
    let server = match &config.addr {
        Some(_) => None,
        None => Some(
            server::spawn(
                ServerConfig {
                    addr: "127.0.0.1:0".parse().map_err(|e| RealmanError::Config {
                        detail: format!("{e}"),
                    })?,
                    ..ServerConfig::default()
                },
                || {
                    let rig = KinematicRig::new(RigConfig::default());
                    let (a, f, c) = rig.ports();
                    Ok(PortBackend::new(
                        a,
                        f,
                        c,
                        None,
                        PortBackendConfig::default(),
                    ))
                },
            )
            .map_err(|e| RealmanError::Config {
                detail: e.to_string(),
            })?,
        ),
    };
    let addr = match (&config.addr, &server) {
        (Some(a), _) => a.clone(),
        (None, Some(s)) => s.addr().to_string(),
        (None, None) => unreachable!("a server was started when no address was given"),
    };
    let clock = WallClock::start_now();
    let mut client = RealmanClient::connect(
        RealmanConfig {
            stream_period_s: config.stream_period_s,
            reply_timeout_s: config.reply_timeout_s,
            force_poll_interval_s: 0.0,
            ..RealmanConfig::at(addr)
        },
        clock,
    )?;
    let start = client.read_arm_state()?.joint_positions_rad;
    let amp = config.amplitude_deg.to_radians();
    // Half a cycle per second keeps the speed (pi * amp / 1 s) well inside the rules.
    let omega = std::f64::consts::PI;
    let mut state_rtt = Vec::new();
    let mut force_rtt = Vec::new();
    let mut max_err: f64 = 0.0;
    let t0 = Instant::now();
    let period = Duration::from_secs_f64(config.caller_period_s);
    let mut next = t0;
    let mut k = 0u64;
    let mut history: Vec<(f64, f64)> = Vec::new();
    while t0.elapsed().as_secs_f64() < config.duration_s {
        let t = t0.elapsed().as_secs_f64();
        let mut target: [f64; JOINTS] = start;
        target[5] = start[5] + amp * (omega * t).sin();
        client.set_stream_target(&target)?;
        history.push((t, target[5]));
        let a = Instant::now();
        let s = client.read_arm_state()?;
        state_rtt.push(a.elapsed().as_secs_f64());
        if k % 5 == 0 {
            let a = Instant::now();
            client.read_force_data()?;
            force_rtt.push(a.elapsed().as_secs_f64());
        }
        if t > config.duration_s * 0.5 {
            // Compare with the target streamed ~40 ms earlier (streaming period + servo lag).
            let lagged = t - 0.04;
            if let Some((_, q)) = history.iter().rev().find(|(th, _)| *th <= lagged) {
                max_err = max_err.max((s.joint_positions_rad[5] - q).abs().to_degrees());
            }
        }
        k += 1;
        next += period;
        let now = Instant::now();
        if next > now {
            std::thread::sleep(next - now);
        }
    }
    // Counters final from here: every frame counted is on the wire, and none follows.
    client.end_streaming();
    let report = BenchReport {
        stream: client.stream_timing(),
        frames_sent: client.frames_sent(),
        stream_overruns: client.stream_overruns(),
        state_round_trip: RoundTrip::from(state_rtt),
        force_round_trip: RoundTrip::from(force_rtt),
        max_tracking_error_deg: max_err,
        server: None,
    };
    client.close();
    // The in-process server's counters are complete once it has read the session to its end.
    let server_stats = server.map(|s| {
        let t = Instant::now();
        while s.stats().session_ends.is_empty() && t.elapsed() < Duration::from_secs(10) {
            std::thread::sleep(Duration::from_millis(2));
        }
        s.shutdown()
    });
    Ok(BenchReport {
        server: server_stats,
        ..report
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The measurement runs and its report hangs together. The figures themselves (period,
    /// jitter, round trips, tracking error) are timings of whatever else the machine is doing:
    /// printed here, measured by `sonotwin serve-rm65 --bench-client` and
    /// `cargo bench -p drivers --bench realman_protocol`, never asserted.
    #[test]
    fn short_bench_measures_something() {
        let r = run(&BenchConfig {
            duration_s: 0.4,
            // Patient: a stalled thread must not end the measurement early.
            reply_timeout_s: 5.0,
            ..BenchConfig::default()
        })
        .unwrap();
        println!("{r}");
        assert!(r.frames_sent > 0, "{r}");
        assert_eq!(r.stream.nominal_s, 0.01);
        // Periods between consecutive frames (pauses left out).
        assert!((r.stream.samples as u64) < r.frames_sent, "{r}");
        let ordered = |a: f64, b: f64, c: f64| a.is_finite() && 0.0 < a && a <= b && b <= c;
        if r.stream.samples > 0 {
            assert!(
                ordered(r.stream.p50_s, r.stream.p99_s, r.stream.max_s),
                "{r}"
            );
        }
        // One state read per caller tick, a force read every fifth, each timed.
        let ticks = r.state_round_trip.samples;
        assert!(ticks > 0);
        assert_eq!(r.force_round_trip.samples, ticks.div_ceil(5), "{r}");
        for rt in [&r.state_round_trip, &r.force_round_trip] {
            assert!(ordered(rt.p50_s, rt.p99_s, rt.max_s), "{r}");
        }
        assert!(
            r.max_tracking_error_deg.is_finite() && r.max_tracking_error_deg >= 0.0,
            "{r}"
        );
        // The server read the whole session: every frame the client sent reached the arm, none
        // ignored by the rules.
        let s = r.server.unwrap();
        assert_eq!(s.frames_ignored, 0, "{s:?}");
        assert_eq!(s.frames_applied, r.frames_sent, "{s:?}");
        assert_eq!(s.backend_errors, 0);
    }
}
