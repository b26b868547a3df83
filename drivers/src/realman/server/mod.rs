//! The controller's side of the RealMan protocol, over any [`ControllerBackend`].
//!
//! `sonotwin serve-rm65` runs this over the physics twin so that the vendor SDK, our own
//! [`RealmanClient`](crate::realman::RealmanClient) or any other RealMan client can drive the twin
//! exactly as it would drive the arm. Like the real controller it serves one client at a time,
//! answers the SDK's connect handshake, pushes `current_trajectory_state` when a planned move
//! ends and stays silent on pass-through frames it applies. It binds loopback unless told
//! otherwise, bounds every buffer (line length, reply queue), skips garbage with an error reply,
//! survives abrupt disconnects, and can inject faults ([`FaultConfig`]).
//!
//! Where the real controller is silent, the server speaks up, because silence costs a client
//! its run without telling it why: a second connection gets a one-line `busy` error before it is
//! closed; a pass-through frame it refuses (beyond a joint limit, a step or speed over the
//! streaming rules) is answered with an error reply and logged; a client silent for
//! [`ServerConfig::idle_timeout_s`] is dropped (logged) so the slot frees; and a stopping server
//! sends its client a `shutdown` error line before closing.
//!
//! One thread owns the backend (the twin is `Rc<RefCell<..>>`, so it is built on that thread by a
//! factory) and runs the loop: accept, advance the backend to wall-clock time (times
//! `time_scale`), wait briefly for input, execute it, send what is due. Input wakes the thread at
//! once; without input it ticks every `tick_s`.

mod backend;
pub mod fault;
pub mod planner;
mod session;
pub mod sidecar;
pub mod tap;

use std::net::{SocketAddr, TcpListener};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{mpsc, Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use serde::Serialize;
use thiserror::Error;
use tracing::{info, warn};

pub use backend::{
    ArmDescription, BackendError, BackendState, ControllerBackend, PortBackend, PortBackendConfig,
    StreamOutcome,
};
pub use fault::{FaultConfig, FaultState};
pub use session::SessionEnd;
pub use sidecar::{
    sidecar_channel, RemoteImager, RemoteJudge, Sidecar, SidecarError, SidecarHandle, SidecarJobs,
};
pub use tap::{Tap, TapRecord, TapState, TappedBackend};

use crate::realman::codec::{frame_line, DEFAULT_MAX_LINE_BYTES};
use crate::realman::message::{ErrorReply, RealtimePush, Reply, SoftwareInfo};
use session::Session;

/// [`ServerConfig::idle_timeout_s`]'s default, seconds.
pub const DEFAULT_IDLE_TIMEOUT_S: f64 = 60.0;

/// Where and how to serve.
#[derive(Clone, Debug, PartialEq)]
pub struct ServerConfig {
    /// Loopback by default; anything else is the caller's explicit choice.
    pub addr: SocketAddr,
    /// Longest wait without input before the backend is advanced again.
    pub tick_s: f64,
    /// Backend seconds per wall second (1 = real time).
    pub time_scale: f64,
    pub max_line_bytes: usize,
    /// Bound on replies queued for a client that does not read them; past it the session ends.
    pub max_outbox_bytes: usize,
    /// A session without any input for this long is closed, so a client that crashed or went
    /// quiet with its connection open does not hold the single slot for ever. Default 60 s (a
    /// driving client polls many times a second; an interactive SDK session gets a minute of
    /// thought). `None`: no bound.
    pub idle_timeout_s: Option<f64>,
    pub software: SoftwareInfo,
    /// What `get_realtime_push` reports. The UDP push itself is not sent (the vendor SDK and our
    /// client use the TCP state queries); `enable` is false.
    pub realtime_push: RealtimePush,
    pub faults: FaultConfig,
}

impl Default for ServerConfig {
    fn default() -> Self {
        Self {
            addr: SocketAddr::from(([127, 0, 0, 1], 8080)),
            tick_s: 0.001,
            time_scale: 1.0,
            max_line_bytes: DEFAULT_MAX_LINE_BYTES,
            max_outbox_bytes: 1 << 20,
            idle_timeout_s: Some(DEFAULT_IDLE_TIMEOUT_S),
            software: SoftwareInfo::sonotwin_rm65b(),
            realtime_push: RealtimePush {
                cycle_ms: 5,
                enable: false,
                ip: "127.0.0.1".into(),
                port: 8089,
            },
            faults: FaultConfig::default(),
        }
    }
}

impl ServerConfig {
    pub fn validate(&self) -> Result<(), ServerError> {
        let bad = |d: String| Err(ServerError::Config(d));
        if !(self.tick_s.is_finite() && (1e-4..=0.05).contains(&self.tick_s)) {
            return bad(format!(
                "tick_s = {}: expected 0.0001..=0.05 s",
                self.tick_s
            ));
        }
        if !(self.time_scale.is_finite() && self.time_scale > 0.0 && self.time_scale <= 1000.0) {
            return bad(format!(
                "time_scale = {}: expected 0 < scale <= 1000",
                self.time_scale
            ));
        }
        if self.max_line_bytes < 1024 {
            return bad(format!(
                "max_line_bytes = {}: expected >= 1024",
                self.max_line_bytes
            ));
        }
        if self.max_outbox_bytes < 4096 {
            return bad(format!(
                "max_outbox_bytes = {}: expected >= 4096",
                self.max_outbox_bytes
            ));
        }
        if let Some(t) = self.idle_timeout_s {
            if !(t.is_finite() && t > 0.0) {
                return bad(format!("idle_timeout_s = {t}: expected > 0"));
            }
        }
        self.faults.validate().map_err(ServerError::Config)
    }
}

/// Counters of a running server.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct ServerStats {
    pub sessions: u64,
    /// Connections refused because a client was already connected (each told `busy`).
    pub refused_busy: u64,
    pub lines: u64,
    pub commands: u64,
    pub bad_lines: u64,
    pub oversized_lines: u64,
    pub replies_sent: u64,
    pub replies_dropped: u64,
    pub pushes: u64,
    pub frames_applied: u64,
    /// Pass-through frames refused (limits, streaming rules, unreachable pose, during a planned
    /// move); each answered with an error reply.
    pub frames_ignored: u64,
    pub injected_disconnects: u64,
    /// Replies that carried an injected fault: an arm state with the injected error code, a
    /// repeated (frozen) force reading; counted when made (before latency or drops). Tests count
    /// in these how many faulted messages a client took to notice.
    pub fault_replies: u64,
    pub backend_errors: u64,
    /// Simulated seconds advanced, and wall seconds spent advancing them.
    pub backend_time_s: f64,
    pub backend_busy_s: f64,
    /// Largest amount by which the backend fell behind wall-clock time.
    pub max_lag_s: f64,
    /// How the sessions ended, most recent last (bounded).
    pub session_ends: Vec<String>,
}

impl ServerStats {
    /// Simulated seconds per wall second spent in the backend (the twin's real-time factor).
    pub fn realtime_factor(&self) -> f64 {
        if self.backend_busy_s > 0.0 {
            self.backend_time_s / self.backend_busy_s
        } else {
            f64::INFINITY
        }
    }
}

#[derive(Debug, Error)]
pub enum ServerError {
    #[error("invalid server configuration: {0}")]
    Config(String),
    #[error("cannot listen on {addr}: {detail}")]
    Bind { addr: SocketAddr, detail: String },
    #[error("backend could not be built: {0}")]
    Backend(String),
    #[error("server thread failed: {0}")]
    Thread(String),
}

/// A server running on its own thread.
pub struct ServerHandle {
    addr: SocketAddr,
    shutdown: Arc<AtomicBool>,
    stats: Arc<Mutex<ServerStats>>,
    join: Option<JoinHandle<()>>,
}

impl ServerHandle {
    /// The bound address (useful with port 0).
    pub fn addr(&self) -> SocketAddr {
        self.addr
    }

    pub fn stats(&self) -> ServerStats {
        self.stats.lock().map(|s| s.clone()).unwrap_or_default()
    }

    /// Whether the server thread is still running.
    pub fn is_running(&self) -> bool {
        self.join.as_ref().is_some_and(|j| !j.is_finished())
    }

    /// Stops the server and returns its final counters.
    pub fn shutdown(mut self) -> ServerStats {
        self.stop();
        self.stats()
    }

    /// Waits for the server to end on its own (it runs until `shutdown`).
    pub fn join(mut self) -> ServerStats {
        if let Some(j) = self.join.take() {
            let _ = j.join();
        }
        self.stats()
    }

    fn stop(&mut self) {
        self.shutdown.store(true, Ordering::SeqCst);
        if let Some(j) = self.join.take() {
            let _ = j.join();
        }
    }
}

impl Drop for ServerHandle {
    fn drop(&mut self) {
        self.stop();
    }
}

/// Binds `config.addr` and serves on a new thread. `make_backend` runs on that thread (so the
/// backend need not be `Send`); its error is returned here.
pub fn spawn<B, F>(config: ServerConfig, make_backend: F) -> Result<ServerHandle, ServerError>
where
    B: ControllerBackend + 'static,
    F: FnOnce() -> Result<B, String> + Send + 'static,
{
    config.validate()?;
    let listener = bind(config.addr)?;
    let addr = listener.local_addr().map_err(|e| ServerError::Bind {
        addr: config.addr,
        detail: e.to_string(),
    })?;
    let shutdown = Arc::new(AtomicBool::new(false));
    let stats = Arc::new(Mutex::new(ServerStats::default()));
    let (ready_tx, ready_rx) = mpsc::channel::<Result<(), String>>();
    let thread_shutdown = Arc::clone(&shutdown);
    let thread_stats = Arc::clone(&stats);
    let join = std::thread::Builder::new()
        .name("rm65-server".into())
        .spawn(move || {
            let mut backend = match make_backend() {
                Ok(b) => {
                    let _ = ready_tx.send(Ok(()));
                    b
                }
                Err(e) => {
                    let _ = ready_tx.send(Err(e));
                    return;
                }
            };
            serve(
                listener,
                &config,
                &mut backend,
                &thread_shutdown,
                &thread_stats,
            );
        })
        .map_err(|e| ServerError::Thread(e.to_string()))?;
    match ready_rx.recv() {
        Ok(Ok(())) => {}
        Ok(Err(e)) => {
            let _ = join.join();
            return Err(ServerError::Backend(e));
        }
        Err(_) => {
            let _ = join.join();
            return Err(ServerError::Thread(
                "server thread ended before the backend was ready".into(),
            ));
        }
    }
    info!(%addr, "RM65 protocol server listening");
    Ok(ServerHandle {
        addr,
        shutdown,
        stats,
        join: Some(join),
    })
}

/// A non-blocking listener on `addr`, with a warning when it is not loopback.
pub fn bind(addr: SocketAddr) -> Result<TcpListener, ServerError> {
    if !addr.ip().is_loopback() {
        warn!(%addr, "serving beyond loopback: anything on the network can drive this arm");
    }
    let listener = TcpListener::bind(addr).map_err(|e| ServerError::Bind {
        addr,
        detail: e.to_string(),
    })?;
    listener
        .set_nonblocking(true)
        .map_err(|e| ServerError::Bind {
            addr,
            detail: e.to_string(),
        })?;
    Ok(listener)
}

const MAX_SESSION_END_RECORDS: usize = 64;

/// Refused connections kept open at once while they read their busy reply; past it the oldest
/// is closed (a client opening connections in a loop must not pile up sockets).
const MAX_REFUSED_LINGERING: usize = 16;

/// How long a refused connection is kept open for its busy reply to be read.
const REFUSED_LINGER: Duration = Duration::from_millis(500);

/// A second client, told that the slot is taken, kept open briefly so that it reads why.
///
/// The reply is one error line in the style of every other refusal
/// (`{"command":"connect","error":"busy: ..."}`), then the server's half of the connection is
/// closed. What the client still sends is read and dropped until it closes or
/// [`REFUSED_LINGER`] passes: closing with unread input would reset the connection, and a reset
/// can discard the busy line before the client reads it.
struct Refused {
    stream: std::net::TcpStream,
    until: Instant,
}

impl Refused {
    fn tell_busy(mut stream: std::net::TcpStream, config: &ServerConfig) -> Option<Refused> {
        use std::io::Write;
        let idle = match config.idle_timeout_s {
            Some(t) => format!("; a client silent for {t} s is dropped"),
            None => String::new(),
        };
        let reply = Reply::Error(ErrorReply {
            command: "connect".into(),
            message: format!(
                "busy: another client holds the arm (one connection at a time); try again \
                 after it disconnects{idle}"
            ),
            code: None,
        });
        // A fresh socket's send buffer takes the short line at once; never wait on it.
        stream.set_nonblocking(true).ok()?;
        if let Ok(text) = reply.encode() {
            let _ = stream.write_all(&frame_line(&text));
        }
        let _ = stream.shutdown(std::net::Shutdown::Write);
        Some(Refused {
            stream,
            until: Instant::now() + REFUSED_LINGER,
        })
    }

    /// Reads and drops what has arrived; false once the client closed or the linger is over.
    fn still_open(&mut self) -> bool {
        use std::io::Read;
        if Instant::now() >= self.until {
            return false;
        }
        let mut buf = [0u8; 1024];
        loop {
            match self.stream.read(&mut buf) {
                Ok(0) => return false,
                Ok(_) => {}
                Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => return true,
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
                Err(_) => return false,
            }
        }
    }
}

/// Serves on the calling thread until `shutdown` is set. The flag is checked on every pass of
/// the loop, and no pass waits longer than 50 ms (the listener never blocks; a session waits for
/// input at most that long), so a signal handler that sets it is obeyed within about that.
pub fn serve<B: ControllerBackend>(
    listener: TcpListener,
    config: &ServerConfig,
    backend: &mut B,
    shutdown: &AtomicBool,
    shared_stats: &Mutex<ServerStats>,
) {
    let mut stats = ServerStats::default();
    let wall0 = Instant::now();
    let sim0 = backend.now_s();
    let tick = Duration::from_secs_f64(config.tick_s);
    let mut session: Option<Session> = None;
    let mut refused: Vec<Refused> = Vec::new();
    let mut session_count = 0u64;
    let mut last_publish = Instant::now();
    let scale = config.time_scale;

    let mut advance = move |backend: &mut B, stats: &mut ServerStats| {
        let target = sim0 + wall0.elapsed().as_secs_f64() * scale;
        let before = backend.now_s();
        if target > before {
            let t = Instant::now();
            if let Err(e) = backend.advance_to(target) {
                stats.backend_errors += 1;
                warn!(error = %e, "backend failed to advance");
            }
            stats.backend_busy_s += t.elapsed().as_secs_f64();
            stats.backend_time_s += backend.now_s() - before;
            let lag = sim0 + wall0.elapsed().as_secs_f64() * scale - backend.now_s();
            stats.max_lag_s = stats.max_lag_s.max(lag);
        }
    };

    while !shutdown.load(Ordering::SeqCst) {
        // Accept: one client at a time, like the controller.
        loop {
            match listener.accept() {
                Ok((stream, peer)) => {
                    if session.is_some() {
                        stats.refused_busy += 1;
                        warn!(%peer, "refusing a second client: one at a time (told it is busy)");
                        if refused.len() == MAX_REFUSED_LINGERING {
                            refused.remove(0);
                        }
                        if let Some(r) = Refused::tell_busy(stream, config) {
                            refused.push(r);
                        }
                        continue;
                    }
                    match Session::new(stream, peer, config, session_count) {
                        Ok(s) => {
                            session_count += 1;
                            stats.sessions += 1;
                            info!(%peer, "client connected");
                            session = Some(s);
                        }
                        Err(e) => warn!(%peer, error = %e, "cannot set up the connection"),
                    }
                }
                Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => break,
                Err(e) => {
                    warn!(error = %e, "accept failed");
                    break;
                }
            }
        }
        refused.retain_mut(Refused::still_open);
        advance(backend, &mut stats);
        backend.on_tick();
        match session.as_mut() {
            Some(s) => {
                let wait = match s.next_due() {
                    Some(due) => due.saturating_duration_since(Instant::now()).min(tick),
                    None => tick,
                };
                if let Err(end) = s.poll(backend, config, &mut stats, wait, &mut advance) {
                    info!(peer = %s.peer(), ?end, "session ended");
                    s.close();
                    if stats.session_ends.len() == MAX_SESSION_END_RECORDS {
                        stats.session_ends.remove(0);
                    }
                    stats.session_ends.push(format!("{:?}", end));
                    session = None;
                }
            }
            None => std::thread::sleep(tick),
        }
        if last_publish.elapsed() > Duration::from_millis(20) {
            last_publish = Instant::now();
            if let Ok(mut g) = shared_stats.lock() {
                *g = stats.clone();
            }
        }
    }
    if let Some(mut s) = session {
        info!(peer = %s.peer(), "server stopping: closing the client's connection");
        s.close_for_shutdown(&mut stats);
        if stats.session_ends.len() == MAX_SESSION_END_RECORDS {
            stats.session_ends.remove(0);
        }
        stats
            .session_ends
            .push(format!("{:?}", SessionEnd::Shutdown));
    }
    if let Ok(mut g) = shared_stats.lock() {
        *g = stats;
    }
}
