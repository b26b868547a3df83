//! [`RealmanClient`]: the RM65 over its JSON/TCP protocol, as the loop's `Arm` and
//! `ForceTorqueSensor` ports.
//!
//! One TCP connection carries everything, like the vendor SDK. Requests are answered in order,
//! but the stream also carries unsolicited pushes (`current_trajectory_state` when a planned move
//! ends) and, after a timeout, late replies to earlier requests. The client matches replies to
//! requests by the command they answer and a per-command queue of outstanding requests: a reply
//! is attributed to the oldest outstanding request of its command (the controller answers in
//! order), so a late reply to a timed-out request is recognised and dropped instead of being
//! taken for the answer to the next one. Outstanding entries older than
//! `stale_reply_horizon_s` are forgotten (that reply was lost).
//!
//! Pass-through frames (`movej_canfd`) are sent by a streaming thread at a fixed period, which
//! the controller needs ("the period must be stable"): the loop may update the target at any
//! rate, the thread sends the newest target every period. Each new target is checked against
//! the last frame sent with the controller's own rules ([`StreamRules`]) and refused with an
//! error instead of being sent (the controller would silently ignore it).
//!
//! On any loss of the link the client does not pretend: reads return `Disconnected`/`Timeout`,
//! never a cached state, so the safety monitor sees a stale state and stops the loop. The
//! streaming thread stops sending at the same moment (the arm holds its last frame), so no
//! motion command leaves after the client knows it is blind, whatever the loop does next.

use std::collections::{HashMap, VecDeque};
use std::io::{ErrorKind, Read, Write};
use std::net::{Shutdown, SocketAddr, TcpStream, ToSocketAddrs};
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use nalgebra::Isometry3;
use serde::{Deserialize, Serialize};
use tracing::{debug, warn};

use controllers::{
    Arm, ArmState, ForceTorqueSensor, PortError, StopKind, Wrench, WrenchSample, JOINTS,
};

use super::codec::{frame_line, LineCodec, LineEvent, DEFAULT_MAX_LINE_BYTES};
use super::error::{ControllerErrorCode, RealmanError};
use super::message::{
    ArmStateReport, Command, ForceData, MoveJ, MoveJCanfd, MoveL, Reply, SoftwareInfo,
    TrajectoryState,
};
use super::rules::{RuleViolation, StreamRules};
use super::timing::{PeriodStats, SendLog};
use crate::clock::WallClock;

/// Port names in errors.
pub const ARM_PORT: &str = "realman arm";
pub const FT_PORT: &str = "realman force sensor";

/// How to reach and drive the controller. This is what a scenario's
/// `arm = { driver = "realman", addr = "192.168.1.18:8080" }` deserialises into (the scenario
/// owns the `driver` tag); every other field has a default.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RealmanConfig {
    /// `host:port` of the controller (the RM65's default is 192.168.1.18:8080).
    pub addr: String,
    pub connect_timeout_s: f64,
    /// How long to wait for the reply to one request.
    pub reply_timeout_s: f64,
    /// Pass-through streaming period. The Gen 2 network port manages 20 ms, Gen 3 down to 2 ms;
    /// 10 ms is the usual choice.
    pub stream_period_s: f64,
    /// `follow` flag of `movej_canfd` (high following; the vendor wants a period of at most
    /// 10 ms with it). `None`: on when the period is at most 10 ms.
    pub follow: Option<bool>,
    /// Force data is re-polled at most this often; reads in between return the last sample with
    /// its own (older) time stamp. The Gen 2 controller wants no faster than 50 ms.
    pub force_poll_interval_s: f64,
    /// Replies this late are assumed lost and no longer expected.
    pub stale_reply_horizon_s: f64,
    /// This many bit-identical force readings in a row mean the sensor data is frozen (a live
    /// six-axis sensor at 0.001 N resolution never repeats exactly); 0 disables the check.
    pub frozen_force_samples: u32,
    /// Sensor range for the overload flag: 200 N / 8 N m (vendor).
    pub force_range_n: f64,
    pub torque_range_nm: f64,
    /// The controller's pass-through rules, checked before sending (default
    /// [`StreamRules::CLIENT_DEFAULT`]: the vendor's, with a speed margin for jitter).
    pub rules: StreamRules,
    /// Longest accepted line from the controller.
    pub max_line_bytes: usize,
    /// Host-side watchdog: while streaming, if the loop sets no new target for this long, the
    /// streaming thread stops sending and commands `set_arm_stop` itself. Without it the thread
    /// would go on streaming the last target for as long as the process lives (a hung loop
    /// holding the probe against a moving patient). `None`: no watchdog.
    pub watchdog_s: Option<f64>,
}

impl Default for RealmanConfig {
    fn default() -> Self {
        Self {
            addr: "192.168.1.18:8080".into(),
            connect_timeout_s: 2.0,
            // The loop's safety monitor calls a state older than 60 ms stale; a read that blocks
            // longer than that hides the staleness from it.
            reply_timeout_s: 0.05,
            stream_period_s: 0.01,
            follow: None,
            force_poll_interval_s: 0.02,
            stale_reply_horizon_s: 2.0,
            frozen_force_samples: 50,
            force_range_n: 200.0,
            torque_range_nm: 8.0,
            rules: StreamRules::CLIENT_DEFAULT,
            max_line_bytes: DEFAULT_MAX_LINE_BYTES,
            watchdog_s: None,
        }
    }
}

impl RealmanConfig {
    /// A default configuration for `addr`.
    pub fn at(addr: impl Into<String>) -> Self {
        Self {
            addr: addr.into(),
            ..Self::default()
        }
    }

    /// Checks every field; the error names the field and what was expected.
    pub fn validate(&self) -> Result<(), RealmanError> {
        let bad = |field: &str, value: f64, expected: &str| RealmanError::Config {
            detail: format!("{field} = {value}: expected {expected}"),
        };
        let positive = [
            ("connect_timeout_s", self.connect_timeout_s),
            ("reply_timeout_s", self.reply_timeout_s),
            ("stale_reply_horizon_s", self.stale_reply_horizon_s),
            ("force_range_n", self.force_range_n),
            ("torque_range_nm", self.torque_range_nm),
        ];
        for (field, v) in positive {
            if !(v.is_finite() && v > 0.0) {
                return Err(bad(field, v, "a positive number"));
            }
        }
        if !(self.stream_period_s.is_finite() && (0.002..=0.1).contains(&self.stream_period_s)) {
            return Err(bad(
                "stream_period_s",
                self.stream_period_s,
                "0.002..=0.1 s (the controller streams at 2-20 ms)",
            ));
        }
        if !(self.force_poll_interval_s.is_finite() && self.force_poll_interval_s >= 0.0) {
            return Err(bad(
                "force_poll_interval_s",
                self.force_poll_interval_s,
                ">= 0",
            ));
        }
        if let Some(w) = self.watchdog_s {
            if !(w.is_finite() && w >= 2.0 * self.stream_period_s) {
                return Err(bad(
                    "watchdog_s",
                    w,
                    "at least two streaming periods (or none)",
                ));
            }
        }
        if self.max_line_bytes < 1024 {
            return Err(bad("max_line_bytes", self.max_line_bytes as f64, ">= 1024"));
        }
        if self.addr.trim().is_empty() {
            return Err(RealmanError::Config {
                detail: "addr is empty: expected host:port".into(),
            });
        }
        Ok(())
    }

    fn follow(&self) -> bool {
        self.follow.unwrap_or(self.stream_period_s <= 0.010 + 1e-9)
    }
}

/// Counters for diagnostics.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct ClientStats {
    pub requests: u64,
    pub timeouts: u64,
    /// Replies that arrived after their request had timed out, recognised and dropped.
    pub late_replies_dropped: u64,
    /// Replies to nothing we asked (or asked too long ago).
    pub unexpected_replies: u64,
    pub pushes: u64,
    pub malformed_lines: u64,
    pub oversized_lines: u64,
    /// Targets refused by the streaming rules.
    pub rule_refusals: u64,
    /// Streamed frames the controller answered with a refusal (the twin's server does; the real
    /// controller ignores them silently). Also counted in `unexpected_replies`.
    pub frames_refused: u64,
}

/// State shared with the streaming thread.
struct StreamShared {
    /// The newest target; sent every period while `active`.
    target: Option<[f64; JOINTS]>,
    /// The last frame actually written to the socket.
    last_sent: Option<[f64; JOINTS]>,
    active: bool,
    shutdown: bool,
    /// Why the thread could not write (the link is then lost).
    error: Option<String>,
    log: SendLog,
    /// Frames that could not be sent on time because the thread woke too late.
    overruns: u64,
    /// When the loop last set a target (the watchdog's reference).
    target_set_at: Option<Instant>,
    /// Set by the streaming thread when the watchdog stopped the arm: how long the loop had
    /// been silent. The next call of the loop reports it.
    watchdog_fired: Option<f64>,
}

struct Streamer {
    shared: Arc<(Mutex<StreamShared>, Condvar)>,
    handle: Option<JoinHandle<()>>,
}

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    // A panic while holding one of these locks cannot leave the data inconsistent (plain
    // fields), so a poisoned lock is still usable.
    m.lock().unwrap_or_else(|p| p.into_inner())
}

/// Writes one line; a partial write is retried to completion or failure.
fn write_line(stream: &Mutex<TcpStream>, line: &[u8]) -> std::io::Result<()> {
    let mut s = lock(stream);
    s.write_all(line)?;
    s.flush()
}

/// How long the loop has been silent, when that is past the watchdog's bound.
fn watchdog_silence(
    g: &StreamShared,
    watchdog: Option<Duration>,
    now: Instant,
) -> Option<Duration> {
    let bound = watchdog?;
    let silent = now.saturating_duration_since(g.target_set_at?);
    (silent > bound).then_some(silent)
}

impl Streamer {
    fn spawn(
        writer: Arc<Mutex<TcpStream>>,
        period_s: f64,
        follow: bool,
        watchdog_s: Option<f64>,
    ) -> Self {
        let shared = Arc::new((
            Mutex::new(StreamShared {
                target: None,
                last_sent: None,
                active: false,
                shutdown: false,
                error: None,
                log: SendLog::new(period_s, 100_000),
                overruns: 0,
                target_set_at: None,
                watchdog_fired: None,
            }),
            Condvar::new(),
        ));
        let thread_shared = Arc::clone(&shared);
        let handle = std::thread::Builder::new()
            .name("realman-stream".into())
            .spawn(move || {
                Self::run(
                    thread_shared,
                    writer,
                    period_s,
                    follow,
                    watchdog_s.map(Duration::from_secs_f64),
                )
            })
            .ok();
        Self { shared, handle }
    }

    fn run(
        shared: Arc<(Mutex<StreamShared>, Condvar)>,
        writer: Arc<Mutex<TcpStream>>,
        period_s: f64,
        follow: bool,
        watchdog: Option<Duration>,
    ) {
        let period = Duration::from_secs_f64(period_s);
        let (m, cv) = &*shared;
        let mut next = Instant::now() + period;
        loop {
            // Sleep to the next period boundary; the condvar lets shutdown interrupt the wait.
            {
                let mut g = lock(m);
                loop {
                    if g.shutdown {
                        return;
                    }
                    let now = Instant::now();
                    if now >= next {
                        break;
                    }
                    let wait = next - now;
                    if wait > Duration::from_micros(600) {
                        g = cv
                            .wait_timeout(g, wait - Duration::from_micros(400))
                            .map(|(g, _)| g)
                            .unwrap_or_else(|p| p.into_inner().0);
                    } else {
                        drop(g);
                        std::thread::yield_now();
                        g = lock(m);
                    }
                }
            }
            let now = Instant::now();
            // Keep an absolute schedule (no drift); if we woke more than a period late, skip
            // the missed slots instead of sending a burst.
            next += period;
            if now > next {
                let missed = ((now - next).as_secs_f64() / period_s).ceil() as u64;
                next += period * missed as u32;
                lock(m).overruns += missed;
            }
            let frame = {
                let mut g = lock(m);
                if !g.active || g.error.is_some() {
                    None
                } else if let Some(silent) = watchdog_silence(&g, watchdog, now) {
                    g.active = false;
                    g.target = None;
                    g.watchdog_fired = Some(silent.as_secs_f64());
                    drop(g);
                    Self::watchdog_stop(&writer, silent);
                    None
                } else {
                    g.target
                }
            };
            let Some(target) = frame else { continue };
            let cmd = Command::MoveJCanfd(MoveJCanfd {
                joint_rad: target,
                follow,
                expand_raw: 0,
                trajectory_mode: 0,
                radio: 0,
            });
            let line = match cmd.encode() {
                Ok(s) => frame_line(&s),
                Err(e) => {
                    // Targets are checked before they get here; this is a bug, not a link fault.
                    let mut g = lock(m);
                    g.error = Some(format!("cannot encode streamed target: {e}"));
                    g.active = false;
                    continue;
                }
            };
            let sent_at = Instant::now();
            let result = write_line(&writer, &line);
            let mut g = lock(m);
            match result {
                Ok(()) => {
                    g.last_sent = Some(target);
                    g.log.record(sent_at);
                }
                Err(e) => {
                    g.error = Some(format!("streaming write failed: {e}"));
                    g.active = false;
                }
            }
        }
    }

    /// The watchdog's stop: `set_arm_stop` written from this thread (the loop's thread is the
    /// one that is not answering). Its reply reaches the loop's reader as an unasked reply.
    fn watchdog_stop(writer: &Mutex<TcpStream>, silent: Duration) {
        warn!(
            silent_s = silent.as_secs_f64(),
            "host watchdog: no new target from the loop; commanding set_arm_stop"
        );
        let line = Command::SetArmStop.encode().map(|s| frame_line(&s));
        match line {
            Ok(line) => {
                if let Err(e) = write_line(writer, &line) {
                    warn!("host watchdog: set_arm_stop could not be written: {e}");
                }
            }
            Err(e) => warn!("host watchdog: cannot encode set_arm_stop: {e}"),
        }
    }

    fn shared(&self) -> MutexGuard<'_, StreamShared> {
        lock(&self.shared.0)
    }

    fn shutdown(&mut self) {
        self.shared().shutdown = true;
        self.shared.1.notify_all();
        if let Some(h) = self.handle.take() {
            let _ = h.join();
        }
    }
}

impl Drop for Streamer {
    fn drop(&mut self) {
        self.shutdown();
    }
}

/// A planned move in flight.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PlannedMove {
    pub kind: super::message::PlannedKind,
    /// When the controller accepted it (loop time).
    pub accepted_at_s: f64,
}

/// The RM65 through its controller.
pub struct RealmanClient {
    config: RealmanConfig,
    clock: WallClock,
    peer: SocketAddr,
    reader: TcpStream,
    writer: Arc<Mutex<TcpStream>>,
    codec: LineCodec,
    inbox: VecDeque<Reply>,
    outstanding: HashMap<&'static str, VecDeque<Instant>>,
    link_lost: Option<String>,
    software: SoftwareInfo,
    streamer: Streamer,
    stopped: bool,
    last_state: Option<ArmState>,
    last_report: Option<ArmStateReport>,
    last_force: Option<WrenchSample>,
    last_force_polled: Option<Instant>,
    last_force_raw: Option<ForceData>,
    identical_force: u32,
    arrival: Option<TrajectoryState>,
    stats: ClientStats,
    faults: Vec<FaultRecord>,
    /// The last error line the controller sent unasked (`connect: busy: ...`, `shutdown: ...`):
    /// said in the error when the controller then closes the connection.
    last_notice: Option<String>,
}

/// One error the client reported through its ports, with the loop time it was reported at.
#[derive(Clone, Debug, PartialEq)]
pub struct FaultRecord {
    pub time_s: f64,
    pub port: &'static str,
    pub error: RealmanError,
}

const MAX_FAULT_RECORDS: usize = 256;

impl RealmanClient {
    /// Connects, checks the peer is an RM65 controller and reads the arm state once (the first
    /// streamed frame is checked against it). Sample times are seconds since `clock`'s epoch.
    pub fn connect(config: RealmanConfig, clock: WallClock) -> Result<Self, RealmanError> {
        config.validate()?;
        let addrs: Vec<SocketAddr> = config
            .addr
            .to_socket_addrs()
            .map_err(|e| RealmanError::Connect {
                addr: config.addr.clone(),
                detail: format!("cannot resolve: {e}"),
            })?
            .collect();
        let timeout = Duration::from_secs_f64(config.connect_timeout_s);
        let mut last_err = String::from("no address");
        let mut stream = None;
        for a in &addrs {
            match TcpStream::connect_timeout(a, timeout) {
                Ok(s) => {
                    stream = Some(s);
                    break;
                }
                Err(e) => last_err = e.to_string(),
            }
        }
        let reader = stream.ok_or_else(|| RealmanError::Connect {
            addr: config.addr.clone(),
            detail: last_err,
        })?;
        let io = |e: std::io::Error| RealmanError::Connect {
            addr: config.addr.clone(),
            detail: e.to_string(),
        };
        let peer = reader.peer_addr().map_err(io)?;
        reader.set_nodelay(true).map_err(io)?;
        let writer = reader.try_clone().map_err(io)?;
        writer
            .set_write_timeout(Some(Duration::from_secs_f64(
                config.reply_timeout_s.max(0.05),
            )))
            .map_err(io)?;
        let writer = Arc::new(Mutex::new(writer));
        let streamer = Streamer::spawn(
            Arc::clone(&writer),
            config.stream_period_s,
            config.follow(),
            config.watchdog_s,
        );
        let mut client = Self {
            codec: LineCodec::new(config.max_line_bytes),
            config,
            clock,
            peer,
            reader,
            writer,
            inbox: VecDeque::new(),
            outstanding: HashMap::new(),
            link_lost: None,
            software: SoftwareInfo {
                product_version: String::new(),
                algorithm_version: None,
                ctrl: None,
                dynamic_model_version: None,
                plan: None,
            },
            streamer,
            stopped: false,
            last_state: None,
            last_report: None,
            last_force: None,
            last_force_polled: None,
            last_force_raw: None,
            identical_force: 0,
            arrival: None,
            stats: ClientStats::default(),
            faults: Vec::new(),
            last_notice: None,
        };
        // The handshake may wait as long as a connect; the loop's requests use reply_timeout_s.
        let loop_timeout = client.config.reply_timeout_s;
        client.config.reply_timeout_s = client.config.connect_timeout_s.max(loop_timeout);
        let handshake = client.handshake();
        client.config.reply_timeout_s = loop_timeout;
        handshake?;
        Ok(client)
    }

    fn handshake(&mut self) -> Result<(), RealmanError> {
        let client = self;
        match client.request(Command::GetArmSoftwareInfo)? {
            Reply::SoftwareInfo(info) => {
                if !info.product_version.starts_with("RM65") {
                    return Err(RealmanError::Unsupported {
                        detail: format!(
                            "Product_version \"{}\" (this driver drives an RM65)",
                            info.product_version
                        ),
                    });
                }
                if !info.product_version.starts_with("RM65-B") {
                    warn!(
                        product = %info.product_version,
                        "not an RM65-B: the twin's kinematics assume the RM65-B's d6 = 144 mm"
                    );
                }
                client.software = info;
            }
            other => return Err(unexpected("get_arm_software_info", &other)),
        }
        client.read_arm_state()?;
        Ok(())
    }

    pub fn config(&self) -> &RealmanConfig {
        &self.config
    }

    pub fn peer(&self) -> SocketAddr {
        self.peer
    }

    pub fn software_info(&self) -> &SoftwareInfo {
        &self.software
    }

    pub fn stats(&self) -> ClientStats {
        self.stats
    }

    /// Whether the link is known to be lost (reads then fail at once).
    pub fn link_lost(&self) -> Option<&str> {
        self.link_lost.as_deref()
    }

    /// The last state read successfully (for diagnostics only: it is old by definition).
    pub fn last_state(&self) -> Option<&ArmState> {
        self.last_state.as_ref()
    }

    /// Timing of the frames the streaming thread sent.
    pub fn stream_timing(&self) -> PeriodStats {
        self.streamer.shared().log.stats()
    }

    /// Frames the streaming thread could not send on time.
    pub fn stream_overruns(&self) -> u64 {
        self.streamer.shared().overruns
    }

    /// Frames sent so far.
    pub fn frames_sent(&self) -> u64 {
        self.streamer.shared().log.count()
    }

    /// When the streaming thread last wrote a frame (loop time).
    pub fn last_frame_sent_s(&self) -> Option<f64> {
        let last = self.streamer.shared().log.last();
        last.map(|t| self.clock.seconds_at(t))
    }

    /// The errors reported through the ports, oldest first (bounded): what the loop's safety
    /// monitor reacted to, with the driver's own words for it.
    pub fn faults(&self) -> &[FaultRecord] {
        &self.faults
    }

    fn note(&mut self, port: &'static str, e: RealmanError) -> PortError {
        if self.faults.len() < MAX_FAULT_RECORDS {
            self.faults.push(FaultRecord {
                time_s: self.now_s(),
                port,
                error: e.clone(),
            });
        }
        e.into_port_error(port)
    }

    fn now_s(&self) -> f64 {
        self.clock.seconds_at(Instant::now())
    }

    fn lose_link(&mut self, detail: String) -> RealmanError {
        if self.link_lost.is_none() {
            warn!(peer = %self.peer, %detail, "link to the RealMan controller lost");
            self.link_lost = Some(detail.clone());
            let mut s = self.streamer.shared();
            s.active = false;
        }
        RealmanError::Disconnected { detail }
    }

    /// `detail` of a closed link, with what the controller said before closing, if anything.
    fn with_notice(&self, detail: String) -> String {
        match &self.last_notice {
            Some(n) => format!("{detail}, saying \"{n}\""),
            None => detail,
        }
    }

    fn check_link(&mut self) -> Result<(), RealmanError> {
        if let Some(d) = &self.link_lost {
            return Err(RealmanError::Disconnected { detail: d.clone() });
        }
        let stream_error = self.streamer.shared().error.clone();
        if let Some(e) = stream_error {
            return Err(self.lose_link(e));
        }
        Ok(())
    }

    fn send(&mut self, cmd: &Command) -> Result<(), RealmanError> {
        let line = frame_line(&cmd.encode()?);
        if let Err(e) = write_line(&self.writer, &line) {
            return Err(self.lose_link(format!("write failed: {e}")));
        }
        Ok(())
    }

    /// Reads whatever arrives until `deadline`, decoding into `self.inbox`. Returns when at least
    /// one message was decoded, or at the deadline (Ok with nothing new), or on link loss.
    fn pump(&mut self, deadline: Instant) -> Result<(), RealmanError> {
        let mut buf = [0u8; 4096];
        loop {
            let now = Instant::now();
            let remaining = deadline.saturating_duration_since(now);
            // A zero timeout means "block forever" to the OS: poll with the shortest instead.
            let t = remaining.max(Duration::from_micros(50));
            if let Err(e) = self.reader.set_read_timeout(Some(t)) {
                return Err(self.lose_link(format!("socket unusable: {e}")));
            }
            match self.reader.read(&mut buf) {
                Ok(0) => {
                    let detail = self.with_notice("controller closed the connection".into());
                    return Err(self.lose_link(detail));
                }
                Ok(n) => {
                    let before = self.inbox.len();
                    for ev in self.codec.feed(&buf[..n]) {
                        match ev {
                            LineEvent::Line(line) => match Reply::decode(&line) {
                                Ok(r) => self.inbox.push_back(r),
                                Err(e) => {
                                    self.stats.malformed_lines += 1;
                                    warn!(error = %e, "skipping malformed line from controller");
                                }
                            },
                            LineEvent::Oversized { bytes_so_far } => {
                                self.stats.oversized_lines += 1;
                                warn!(
                                    bytes_so_far,
                                    limit = self.codec.max_line_bytes(),
                                    "skipping oversized line from controller"
                                );
                            }
                        }
                    }
                    if self.inbox.len() > before {
                        return Ok(());
                    }
                }
                Err(e) if matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::TimedOut) => {
                    if Instant::now() >= deadline {
                        return Ok(());
                    }
                }
                Err(e) if e.kind() == ErrorKind::Interrupted => {}
                Err(e) => {
                    let detail = self.with_notice(format!("read failed: {e}"));
                    return Err(self.lose_link(detail));
                }
            }
            if Instant::now() >= deadline {
                return Ok(());
            }
        }
    }

    /// Files a decoded message: pushes are stored, replies matched against the outstanding
    /// queue of their command. Returns `Some(reply)` when it answers `want` (our newest request).
    fn route(&mut self, reply: Reply, want: Option<&'static str>) -> Option<Reply> {
        let Some(answers) = reply.answers() else {
            if let Reply::TrajectoryState(t) = reply {
                self.stats.pushes += 1;
                debug!(reached = t.reached, "trajectory state push");
                self.arrival = Some(t);
            }
            return None;
        };
        let horizon = Duration::from_secs_f64(self.config.stale_reply_horizon_s);
        let now = Instant::now();
        let key = self.outstanding.keys().find(|k| **k == answers).copied();
        let Some(key) = key else {
            self.stats.unexpected_replies += 1;
            match &reply {
                Reply::Error(e) if matches!(answers, "movej_canfd" | "movep_canfd") => {
                    // The frames passed our rules but not the controller's: the arm holds its
                    // last accepted frame. Said once per hundred, counted always.
                    self.stats.frames_refused += 1;
                    if self.stats.frames_refused % 100 == 1 {
                        warn!(
                            refused = self.stats.frames_refused,
                            reason = %e.message,
                            "controller refused a streamed frame"
                        );
                    }
                }
                Reply::Error(e) => {
                    warn!(command = %e.command, message = %e.message, "controller error notice");
                    self.last_notice = Some(format!("{}: {}", e.command, e.message));
                }
                _ => debug!(answers, "reply to nothing outstanding"),
            }
            return None;
        };
        let queue = self.outstanding.get_mut(key).map(|q| {
            while q.len() > 1 && q.front().is_some_and(|t| now.duration_since(*t) > horizon) {
                q.pop_front();
            }
            q.pop_front();
            q.is_empty()
        });
        let ours_is_next = queue.unwrap_or(false);
        if want == Some(key) && ours_is_next {
            Some(reply)
        } else {
            self.stats.late_replies_dropped += 1;
            debug!(answers, "dropping a late reply to an earlier request");
            None
        }
    }

    /// Sends `cmd` and waits for its reply.
    fn request(&mut self, cmd: Command) -> Result<Reply, RealmanError> {
        self.check_link()?;
        let name = cmd.name();
        self.stats.requests += 1;
        self.send(&cmd)?;
        let sent = Instant::now();
        self.outstanding.entry(name).or_default().push_back(sent);
        let deadline = sent + Duration::from_secs_f64(self.config.reply_timeout_s);
        loop {
            while let Some(r) = self.inbox.pop_front() {
                if let Some(r) = self.route(r, Some(name)) {
                    if let Reply::Error(e) = &r {
                        return Err(RealmanError::Refused {
                            command: name,
                            detail: Some(match e.code {
                                Some(c) => format!("{} ({c})", e.message),
                                None => e.message.clone(),
                            }),
                        });
                    }
                    return Ok(r);
                }
            }
            if Instant::now() >= deadline {
                self.stats.timeouts += 1;
                // Blind to the arm: stop feeding it motion (it holds the last frame) until the
                // loop, having seen this error, decides what to do. A new target resumes.
                self.pause_streaming();
                return Err(RealmanError::Timeout {
                    command: name,
                    timeout_s: self.config.reply_timeout_s,
                });
            }
            self.pump(deadline)?;
        }
    }

    /// Drains whatever has already arrived without waiting (pushes, late replies).
    fn drain(&mut self) -> Result<(), RealmanError> {
        self.check_link()?;
        self.pump(Instant::now())?;
        while let Some(r) = self.inbox.pop_front() {
            let _ = self.route(r, None);
        }
        Ok(())
    }

    /// `get_current_tool_frame`: the active tool's name and pose in the flange frame, and its
    /// payload (kg) with the centre of mass in the flange frame.
    pub fn read_tool_frame(
        &mut self,
    ) -> Result<(super::message::NamedFrame, f64, nalgebra::Vector3<f64>), RealmanError> {
        match self.request(Command::GetCurrentToolFrame)? {
            Reply::ToolFrame {
                frame,
                payload_kg,
                com_m,
            } => Ok((frame, payload_kg, com_m)),
            other => Err(unexpected("get_current_tool_frame", &other)),
        }
    }

    /// `get_joint_min_pos` and `get_joint_max_pos`: the controller's joint limits (radians).
    pub fn read_joint_limits(&mut self) -> Result<([f64; JOINTS], [f64; JOINTS]), RealmanError> {
        let min = match self.request(Command::GetJointMinPos)? {
            Reply::JointMinPos { joint_rad } => joint_rad,
            other => return Err(unexpected("get_joint_min_pos", &other)),
        };
        let max = match self.request(Command::GetJointMaxPos)? {
            Reply::JointMaxPos { joint_rad } => joint_rad,
            other => return Err(unexpected("get_joint_max_pos", &other)),
        };
        Ok((min, max))
    }

    /// `get_current_arm_state`, including the controller's error list.
    pub fn read_arm_report(
        &mut self,
    ) -> Result<(ArmState, Vec<ControllerErrorCode>), RealmanError> {
        let t_send = self.now_s();
        let reply = self.request(Command::GetCurrentArmState)?;
        let t_recv = self.now_s();
        let report = match reply {
            Reply::ArmState(a) => a,
            other => return Err(unexpected("get_current_arm_state", &other)),
        };
        // The controller sampled somewhere between our send and its reply; the midpoint is the
        // unbiased estimate of the measurement time.
        let time_s = 0.5 * (t_send + t_recv);
        let mut velocities = [0.0; JOINTS];
        if let Some(prev) = &self.last_state {
            let dt = time_s - prev.time_s;
            if dt > 1e-3 && dt < 0.5 {
                for (v, (q, q0)) in velocities
                    .iter_mut()
                    .zip(report.joint_rad.iter().zip(&prev.joint_positions_rad))
                {
                    *v = (q - q0) / dt;
                }
            }
        }
        let state = ArmState {
            time_s,
            joint_positions_rad: report.joint_rad,
            joint_velocities_rad_s: velocities,
            tcp_pose: report.pose,
        };
        self.last_state = Some(state.clone());
        let errors = report.errors.clone();
        self.last_report = Some(report);
        Ok((state, errors))
    }

    /// `get_current_arm_state`; a controller error is an error (the loop must stop).
    pub fn read_arm_state(&mut self) -> Result<ArmState, RealmanError> {
        let (state, errors) = self.read_arm_report()?;
        if !errors.is_empty() {
            // The controller reports a fault: no further motion from us until the loop decides.
            self.pause_streaming();
            return Err(RealmanError::Controller { codes: errors });
        }
        Ok(state)
    }

    /// `get_force_data` now (no caching), all four wrenches.
    pub fn read_force_data(&mut self) -> Result<(f64, ForceData), RealmanError> {
        let t_send = self.now_s();
        let reply = self.request(Command::GetForceData)?;
        let t_recv = self.now_s();
        match reply {
            Reply::ForceData(fd) => Ok((0.5 * (t_send + t_recv), fd)),
            other => Err(unexpected("get_force_data", &other)),
        }
    }

    /// The raw sensor-frame wrench as a port sample, polled at most every
    /// `force_poll_interval_s`, with frozen-data detection.
    pub fn read_wrench_sample(&mut self) -> Result<WrenchSample, RealmanError> {
        self.check_link()?;
        if let (Some(s), Some(at)) = (self.last_force, self.last_force_polled) {
            if at.elapsed().as_secs_f64() < self.config.force_poll_interval_s {
                return Ok(s);
            }
        }
        let (time_s, fd) = self.read_force_data()?;
        self.last_force_polled = Some(Instant::now());
        if self.last_force_raw == Some(fd) {
            self.identical_force = self.identical_force.saturating_add(1);
        } else {
            self.identical_force = 0;
        }
        self.last_force_raw = Some(fd);
        let n = self.config.frozen_force_samples;
        if n > 0 && self.identical_force + 1 >= n {
            return Err(RealmanError::ForceFrozen {
                samples: self.identical_force + 1,
            });
        }
        let w: Wrench = fd.force;
        let overloaded = w
            .force_n
            .iter()
            .any(|f| f.abs() > self.config.force_range_n)
            || w.torque_nm
                .iter()
                .any(|t| t.abs() > self.config.torque_range_nm);
        let sample = WrenchSample {
            time_s,
            wrench: w,
            overloaded,
        };
        self.last_force = Some(sample);
        Ok(sample)
    }

    /// Zeroes the sensor (`clear_force_data`).
    pub fn clear_force_data(&mut self) -> Result<(), RealmanError> {
        self.ack(Command::ClearForceData)
    }

    /// Clears latched system errors (`clear_system_err`).
    pub fn clear_system_errors(&mut self) -> Result<(), RealmanError> {
        self.ack(Command::ClearSystemErr)
    }

    fn ack(&mut self, cmd: Command) -> Result<(), RealmanError> {
        let name = cmd.name();
        match self.request(cmd)? {
            Reply::Ack { ok: true, .. } => Ok(()),
            Reply::Ack { ok: false, .. } => Err(RealmanError::Refused {
                command: name,
                detail: None,
            }),
            other => Err(unexpected(name, &other)),
        }
    }

    /// Queues one pass-through target for the streaming thread, after checking it against the
    /// last frame sent (or the measured position before the first frame).
    pub fn set_stream_target(&mut self, target_rad: &[f64; JOINTS]) -> Result<(), RealmanError> {
        self.check_link()?;
        self.check_watchdog()?;
        if self.stopped {
            // Port contract: after a stop, streamed targets are ignored until the next trial.
            debug!("stream target ignored: arm stopped");
            return Ok(());
        }
        let reference = {
            let s = self.streamer.shared();
            s.last_sent
                .filter(|_| s.active)
                .or_else(|| self.last_state.as_ref().map(|st| st.joint_positions_rad))
        };
        let Some(reference) = reference else {
            self.stats.rule_refusals += 1;
            return Err(RuleViolation::NoReference.into());
        };
        if let Err(v) = self
            .config
            .rules
            .check(&reference, target_rad, self.config.stream_period_s)
        {
            self.stats.rule_refusals += 1;
            return Err(v.into());
        }
        let mut s = self.streamer.shared();
        if !s.active {
            // A new streaming phase starts from the measured position, not an old frame.
            s.last_sent = None;
        }
        s.target = Some(*target_rad);
        s.target_set_at = Some(Instant::now());
        s.active = true;
        Ok(())
    }

    /// Reports (once) a stop the watchdog made; the arm then counts as stopped, as after
    /// [`stop_arm`](Self::stop_arm).
    fn check_watchdog(&mut self) -> Result<(), RealmanError> {
        let fired = self.streamer.shared().watchdog_fired.take();
        match (fired, self.config.watchdog_s) {
            (Some(silent_s), Some(bound_s)) => {
                self.stopped = true;
                Err(RealmanError::Watchdog { silent_s, bound_s })
            }
            _ => Ok(()),
        }
    }

    /// Whether the host watchdog stopped the arm since the last target (without clearing it).
    pub fn watchdog_fired(&self) -> Option<f64> {
        self.streamer.shared().watchdog_fired
    }

    /// Stops streaming (the arm holds the last frame) without stopping the arm.
    pub fn pause_streaming(&mut self) {
        let mut s = self.streamer.shared();
        s.active = false;
        s.target = None;
    }

    /// Ends the streaming thread for good (it is joined): no frame leaves after this returns, so
    /// [`frames_sent`](Self::frames_sent) and [`stream_timing`](Self::stream_timing) are final.
    /// Later targets are ignored, as after a stop; requests still work. For the end of a session
    /// (measurements): nothing restarts the thread.
    pub fn end_streaming(&mut self) {
        self.pause_streaming();
        self.stopped = true;
        self.streamer.shutdown();
    }

    /// Re-enables streaming after a stop, for the next trial.
    pub fn begin_trial(&mut self) -> Result<(), RealmanError> {
        self.stopped = false;
        self.pause_streaming();
        self.read_arm_state().map(|_| ())
    }

    /// `set_arm_stop` / `set_arm_slow_stop`. Streaming ends first, so no frame follows the stop.
    pub fn stop_arm(&mut self, kind: StopKind) -> Result<(), RealmanError> {
        self.pause_streaming();
        self.stopped = true;
        self.check_link()?;
        self.ack(match kind {
            StopKind::Emergency => Command::SetArmStop,
            StopKind::Slow => Command::SetArmSlowStop,
        })
    }

    fn planned(&mut self, cmd: Command) -> Result<PlannedMove, RealmanError> {
        let kind = match &cmd {
            Command::MoveJ(_) => super::message::PlannedKind::MoveJ,
            _ => super::message::PlannedKind::MoveL,
        };
        self.pause_streaming();
        self.drain()?;
        self.arrival = None;
        let name = cmd.name();
        match self.request(cmd)? {
            Reply::ReceiveState { accepted: true, .. } => Ok(PlannedMove {
                kind,
                accepted_at_s: self.now_s(),
            }),
            Reply::ReceiveState {
                accepted: false, ..
            } => Err(RealmanError::Refused {
                command: name,
                detail: Some("receive_state false".into()),
            }),
            other => Err(unexpected(name, &other)),
        }
    }

    /// `movej`: a planned joint move at `speed_percent` of the joint speed limits. Returns once
    /// the controller accepted it; see [`wait_arrival`](Self::wait_arrival).
    pub fn move_joints(
        &mut self,
        target_rad: &[f64; JOINTS],
        speed_percent: u8,
    ) -> Result<PlannedMove, RealmanError> {
        for (i, q) in target_rad.iter().enumerate() {
            let limit = self.config.rules.joint_limits_deg[i];
            if !q.is_finite() || q.to_degrees().abs() > limit {
                return Err(RuleViolation::JointLimit {
                    joint: i + 1,
                    target_deg: q.to_degrees(),
                    limit_deg: limit,
                }
                .into());
            }
        }
        self.planned(Command::MoveJ(MoveJ {
            joint_rad: *target_rad,
            speed_percent: speed_percent.clamp(1, 100),
            blend_percent: 0,
            trajectory_connect: false,
        }))
    }

    /// `movel`: a planned straight-line move of the tool to `pose` (work frame).
    pub fn move_linear(
        &mut self,
        pose: &Isometry3<f64>,
        speed_percent: u8,
    ) -> Result<PlannedMove, RealmanError> {
        self.planned(Command::MoveL(MoveL {
            pose: *pose,
            speed_percent: speed_percent.clamp(1, 100),
            blend_percent: 0,
            trajectory_connect: false,
        }))
    }

    /// Non-blocking: `Some(reached)` once the controller reported the end of the planned move.
    pub fn poll_arrival(&mut self) -> Result<Option<bool>, RealmanError> {
        self.drain()?;
        Ok(self.arrival.take().map(|t| t.reached))
    }

    /// Blocks until the planned move ends. A failed move is `Refused`; no report in time is
    /// `Timeout`.
    pub fn wait_arrival(&mut self, timeout_s: f64) -> Result<(), RealmanError> {
        let deadline = Instant::now() + Duration::from_secs_f64(timeout_s.max(0.0));
        loop {
            self.check_link()?;
            while let Some(r) = self.inbox.pop_front() {
                let _ = self.route(r, None);
            }
            if let Some(t) = self.arrival.take() {
                return if t.reached {
                    Ok(())
                } else {
                    Err(RealmanError::Refused {
                        command: "movej",
                        detail: Some("trajectory_state false: the move did not arrive".into()),
                    })
                };
            }
            if Instant::now() >= deadline {
                return Err(RealmanError::Timeout {
                    command: "current_trajectory_state",
                    timeout_s,
                });
            }
            self.pump(deadline)?;
        }
    }

    /// Closes the connection (the arm keeps its last target).
    pub fn close(mut self) {
        self.streamer.shutdown();
        let _ = self.reader.shutdown(Shutdown::Both);
    }
}

fn unexpected(command: &'static str, got: &Reply) -> RealmanError {
    RealmanError::Refused {
        command,
        detail: Some(format!("unexpected reply {:?}", got.answers())),
    }
}

impl Arm for RealmanClient {
    fn read_state(&mut self) -> Result<ArmState, PortError> {
        self.read_arm_state().map_err(|e| self.note(ARM_PORT, e))
    }

    fn stream_joint_target(&mut self, target_rad: &[f64; JOINTS]) -> Result<(), PortError> {
        self.set_stream_target(target_rad)
            .map_err(|e| self.note(ARM_PORT, e))
    }

    fn stop(&mut self, kind: StopKind) -> Result<(), PortError> {
        self.stop_arm(kind).map_err(|e| self.note(ARM_PORT, e))
    }
}

impl ForceTorqueSensor for RealmanClient {
    fn read_wrench(&mut self) -> Result<WrenchSample, PortError> {
        self.read_wrench_sample().map_err(|e| self.note(FT_PORT, e))
    }
}

/// One client shared by the two ports the loop holds separately (`&mut dyn Arm` and
/// `&mut dyn ForceTorqueSensor` at the same time). Both handles talk over the one connection.
pub type SharedClient = std::rc::Rc<std::cell::RefCell<RealmanClient>>;

/// The `Arm` half of a split client.
pub struct RealmanArm(pub SharedClient);

/// The `ForceTorqueSensor` half of a split client.
pub struct RealmanForceSensor(pub SharedClient);

impl RealmanClient {
    /// Splits into the two port handles (plus the shared client for planned moves, statistics).
    pub fn split(self) -> (RealmanArm, RealmanForceSensor, SharedClient) {
        let shared = std::rc::Rc::new(std::cell::RefCell::new(self));
        (
            RealmanArm(shared.clone()),
            RealmanForceSensor(shared.clone()),
            shared,
        )
    }
}

impl Arm for RealmanArm {
    fn read_state(&mut self) -> Result<ArmState, PortError> {
        self.0.borrow_mut().read_state()
    }

    fn stream_joint_target(&mut self, target_rad: &[f64; JOINTS]) -> Result<(), PortError> {
        self.0.borrow_mut().stream_joint_target(target_rad)
    }

    fn stop(&mut self, kind: StopKind) -> Result<(), PortError> {
        self.0.borrow_mut().stop(kind)
    }
}

impl ForceTorqueSensor for RealmanForceSensor {
    fn read_wrench(&mut self) -> Result<WrenchSample, PortError> {
        self.0.borrow_mut().read_wrench()
    }
}
