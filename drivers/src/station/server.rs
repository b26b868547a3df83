//! The station's server: one thread, one client at a time, every buffer and wait bounded.
//!
//! The thread never blocks for long on the network: the listener is non-blocking, a session
//! waits for input at most `POLL` (10 ms), and a reply that the client does not read is written
//! in `POLL`-long attempts up to `WRITE_DEADLINE` (5 s). So [`StationServer::shutdown`] is obeyed
//! within about one poll (plus whatever service call is running). Service calls run on this
//! thread between reads, so the client's requests are answered strictly in order.

use std::io::{self, Read, Write};
use std::net::{Shutdown, SocketAddr, TcpListener, TcpStream};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use tracing::{debug, info, warn};

use super::protocol::{
    encode_error, encode_ok, FrameHeader, HelloReply, Request, TruthReply, TruthWire, VerdictReply,
};
use crate::realman::codec::{LineCodec, LineEvent};

/// [`StationConfig::max_line_bytes`]'s default: every request is well under 100 bytes.
pub const DEFAULT_MAX_LINE_BYTES: usize = 1024;

/// [`StationConfig::idle_timeout_s`]'s default, seconds: a loop asks for a frame many times a
/// second, so half a minute of silence means the client is gone.
pub const DEFAULT_IDLE_TIMEOUT_S: f64 = 30.0;

/// [`StationConfig::max_goal_index`]'s default: scan protocols have a handful of goal planes.
pub const DEFAULT_MAX_GOAL_INDEX: usize = 16;

/// Longest single wait of the server thread (for input, or for one write attempt).
const POLL: Duration = Duration::from_millis(10);

/// How long a reply may take to leave when the client does not read it; past it the client is
/// dropped.
const WRITE_DEADLINE: Duration = Duration::from_secs(5);

/// How long a closed connection (busy, over-long line) is kept draining so that its last reply
/// is read: closing with unread input resets the connection, and a reset can discard the reply.
const LINGER: Duration = Duration::from_millis(500);

/// Closed connections drained at once; past it the oldest is dropped (a client opening
/// connections in a loop must not pile up sockets).
const MAX_LINGERING: usize = 16;

/// Smallest accepted [`StationConfig::max_line_bytes`]: the longest valid request fits.
const MIN_LINE_BYTES: usize = 64;

/// What the station serves. Implemented by the application over the twin (it is Send; the
/// application's implementation forwards to the server thread of the twin).
pub trait StationService: Send + 'static {
    fn frame(&mut self) -> Result<controllers::Frame, controllers::PortError>;
    fn judge(
        &mut self,
        goal_index: usize,
    ) -> Result<controllers::GoalVerdict, controllers::PortError>;
    fn truth(&mut self, goal_index: usize) -> Option<controllers::GroundTruth>;
}

/// The station's bounds.
#[derive(Clone, Debug, PartialEq)]
pub struct StationConfig {
    /// Longest request line; a longer one is answered with an error and the client is closed.
    pub max_line_bytes: usize,
    /// A client silent this long is dropped, so a crashed one does not hold the single slot.
    /// `None`: no bound.
    pub idle_timeout_s: Option<f64>,
    /// Largest goal index `judge` and `truth` accept (the service never sees a larger one).
    pub max_goal_index: usize,
}

impl Default for StationConfig {
    fn default() -> Self {
        Self {
            max_line_bytes: DEFAULT_MAX_LINE_BYTES,
            idle_timeout_s: Some(DEFAULT_IDLE_TIMEOUT_S),
            max_goal_index: DEFAULT_MAX_GOAL_INDEX,
        }
    }
}

impl StationConfig {
    pub fn validate(&self) -> Result<(), String> {
        if self.max_line_bytes < MIN_LINE_BYTES {
            return Err(format!(
                "max_line_bytes = {}: expected >= {MIN_LINE_BYTES}",
                self.max_line_bytes
            ));
        }
        if let Some(t) = self.idle_timeout_s {
            if !(t.is_finite() && t > 0.0) {
                return Err(format!("idle_timeout_s = {t}: expected > 0"));
            }
        }
        Ok(())
    }

    fn idle_timeout(&self) -> Option<Duration> {
        self.idle_timeout_s.map(Duration::from_secs_f64)
    }
}

/// A station serving on its own thread; stopped by [`shutdown`](Self::shutdown) or on drop.
pub struct StationServer {
    addr: SocketAddr,
    shutdown: Arc<AtomicBool>,
    join: Option<JoinHandle<()>>,
}

impl StationServer {
    /// Serves `service` on `listener` in a background thread, one client at a time (a second
    /// client gets `{"ok":false,"error":"busy: ..."}` and is closed).
    pub fn spawn(
        listener: TcpListener,
        service: Box<dyn StationService>,
        config: StationConfig,
    ) -> io::Result<Self> {
        config
            .validate()
            .map_err(|e| io::Error::new(io::ErrorKind::InvalidInput, e))?;
        listener.set_nonblocking(true)?;
        let addr = listener.local_addr()?;
        let shutdown = Arc::new(AtomicBool::new(false));
        let flag = Arc::clone(&shutdown);
        let station = Station {
            listener,
            service,
            config,
            session: None,
            lingering: Vec::new(),
        };
        let join = std::thread::Builder::new()
            .name("station".into())
            .spawn(move || station.run(&flag))?;
        info!(%addr, "station listening");
        Ok(Self {
            addr,
            shutdown,
            join: Some(join),
        })
    }

    /// The bound address (useful with port 0).
    pub fn addr(&self) -> SocketAddr {
        self.addr
    }

    /// Stops accepting, closes the client and joins the thread.
    pub fn shutdown(mut self) {
        self.stop();
    }

    fn stop(&mut self) {
        self.shutdown.store(true, Ordering::SeqCst);
        if let Some(j) = self.join.take() {
            if j.join().is_err() {
                warn!("station thread panicked");
            }
        }
    }
}

impl Drop for StationServer {
    fn drop(&mut self) {
        self.stop();
    }
}

/// A listener on `addr` (plain bind; port 0 picks a free port). Warns when it is not loopback:
/// the station hands out the twin's ground truth.
pub fn bind(addr: SocketAddr) -> io::Result<TcpListener> {
    if !addr.ip().is_loopback() {
        warn!(%addr, "station serving beyond loopback");
    }
    TcpListener::bind(addr)
}

/// The server thread's state.
struct Station {
    listener: TcpListener,
    service: Box<dyn StationService>,
    config: StationConfig,
    session: Option<Session>,
    lingering: Vec<Lingering>,
}

impl Station {
    fn run(mut self, shutdown: &AtomicBool) {
        while !shutdown.load(Ordering::SeqCst) {
            self.accept_pending();
            self.lingering.retain_mut(Lingering::still_open);
            match self.session.take() {
                Some(mut s) => match s.poll(self.service.as_mut(), &self.config, shutdown) {
                    Ok(()) => self.session = Some(s),
                    Err(end) => self.end_session(s, end),
                },
                None => std::thread::sleep(POLL),
            }
        }
        if let Some(s) = self.session.take() {
            info!(peer = %s.peer, "station stopping: closing the client's connection");
            let _ = s.stream.shutdown(Shutdown::Both);
        }
    }

    /// Takes every waiting connection: the first becomes the session if none is open, the rest
    /// are told that the station is busy.
    fn accept_pending(&mut self) {
        loop {
            match self.listener.accept() {
                Ok((stream, peer)) if self.session.is_none() => {
                    match Session::new(stream, peer, &self.config) {
                        Ok(s) => {
                            info!(%peer, "station client connected");
                            self.session = Some(s);
                        }
                        Err(e) => warn!(%peer, error = %e, "cannot set up the station connection"),
                    }
                }
                Ok((stream, peer)) => {
                    warn!(%peer, "refusing a second station client (told it is busy)");
                    let reply = encode_error(&busy_text(&self.config));
                    self.linger(Lingering::start(stream, &reply));
                }
                Err(e) if e.kind() == io::ErrorKind::WouldBlock => return,
                Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
                Err(e) => {
                    warn!(error = %e, "station accept failed");
                    return;
                }
            }
        }
    }

    fn end_session(&mut self, s: Session, end: SessionEnd) {
        info!(peer = %s.peer, reason = %end.describe(), "station client dropped");
        match end {
            SessionEnd::Oversized { reply, .. } => self.linger(Lingering::start(s.stream, &reply)),
            _ => {
                let _ = s.stream.shutdown(Shutdown::Both);
            }
        }
    }

    fn linger(&mut self, l: Option<Lingering>) {
        if let Some(l) = l {
            if self.lingering.len() >= MAX_LINGERING {
                self.lingering.remove(0);
            }
            self.lingering.push(l);
        }
    }
}

fn busy_text(config: &StationConfig) -> String {
    let idle = match config.idle_timeout_s {
        Some(t) => format!("; a client silent for {t} s is dropped"),
        None => String::new(),
    };
    format!(
        "busy: another client holds the station (one connection at a time); try again after \
         it disconnects{idle}"
    )
}

/// Why a session ended.
enum SessionEnd {
    ClientClosed,
    Idle {
        silent_s: f64,
    },
    /// An over-long line: `reply` says so and is sent before the connection closes.
    Oversized {
        bytes: usize,
        reply: Vec<u8>,
    },
    Io(String),
    Shutdown,
}

impl SessionEnd {
    fn describe(&self) -> String {
        match self {
            SessionEnd::ClientClosed => "client closed the connection".into(),
            SessionEnd::Idle { silent_s } => format!("silent for {silent_s:.3} s"),
            SessionEnd::Oversized { bytes, .. } => {
                format!("request line over limit ({bytes} bytes)")
            }
            SessionEnd::Io(e) => format!("i/o error: {e}"),
            SessionEnd::Shutdown => "station stopping".into(),
        }
    }
}

/// The connected client.
struct Session {
    stream: TcpStream,
    peer: SocketAddr,
    codec: LineCodec,
    /// Last input, or the end of the last reply (a slow service call is not the client's
    /// silence).
    last_activity: Instant,
}

/// One reply: a JSON line and, for a frame, the raw pixels that follow it.
struct Outgoing {
    line: Vec<u8>,
    payload: Option<Vec<u8>>,
}

impl Outgoing {
    fn line(line: Vec<u8>) -> Self {
        Self {
            line,
            payload: None,
        }
    }

    fn error(text: &str) -> Self {
        Self::line(encode_error(text))
    }
}

impl Session {
    fn new(stream: TcpStream, peer: SocketAddr, config: &StationConfig) -> io::Result<Self> {
        stream.set_nonblocking(false)?;
        stream.set_nodelay(true)?;
        stream.set_read_timeout(Some(POLL))?;
        stream.set_write_timeout(Some(POLL))?;
        Ok(Self {
            stream,
            peer,
            codec: LineCodec::new(config.max_line_bytes),
            last_activity: Instant::now(),
        })
    }

    /// Waits up to [`POLL`] for input and answers every complete request in it; `Err` ends the
    /// session.
    fn poll(
        &mut self,
        service: &mut dyn StationService,
        config: &StationConfig,
        shutdown: &AtomicBool,
    ) -> Result<(), SessionEnd> {
        let mut buf = [0u8; 4096];
        match self.stream.read(&mut buf) {
            Ok(0) => Err(SessionEnd::ClientClosed),
            Ok(n) => {
                self.last_activity = Instant::now();
                let events = self.codec.feed(&buf[..n]);
                self.answer_all(events, service, config, shutdown)
            }
            Err(e)
                if matches!(
                    e.kind(),
                    io::ErrorKind::WouldBlock | io::ErrorKind::TimedOut
                ) =>
            {
                self.check_idle(config)
            }
            Err(e) if e.kind() == io::ErrorKind::Interrupted => Ok(()),
            Err(e) => Err(SessionEnd::Io(e.to_string())),
        }
    }

    fn check_idle(&self, config: &StationConfig) -> Result<(), SessionEnd> {
        let silent = self.last_activity.elapsed();
        match config.idle_timeout() {
            Some(limit) if silent > limit => Err(SessionEnd::Idle {
                silent_s: silent.as_secs_f64(),
            }),
            _ => Ok(()),
        }
    }

    fn answer_all(
        &mut self,
        events: Vec<LineEvent>,
        service: &mut dyn StationService,
        config: &StationConfig,
        shutdown: &AtomicBool,
    ) -> Result<(), SessionEnd> {
        for event in events {
            match event {
                LineEvent::Line(line) => {
                    let out = answer(&line, service, config);
                    self.send(&out, shutdown)?;
                    self.last_activity = Instant::now();
                }
                LineEvent::Oversized { bytes_so_far } => {
                    warn!(peer = %self.peer, bytes_so_far, "station request line over limit");
                    let reply = encode_error(&format!(
                        "request line of {bytes_so_far}+ bytes exceeds the {}-byte limit; \
                         closing the connection",
                        config.max_line_bytes
                    ));
                    return Err(SessionEnd::Oversized {
                        bytes: bytes_so_far,
                        reply,
                    });
                }
            }
        }
        Ok(())
    }

    fn send(&mut self, out: &Outgoing, shutdown: &AtomicBool) -> Result<(), SessionEnd> {
        let deadline = Instant::now() + WRITE_DEADLINE;
        write_all_until(&mut self.stream, &out.line, deadline, shutdown)?;
        if let Some(payload) = &out.payload {
            write_all_until(&mut self.stream, payload, deadline, shutdown)?;
        }
        Ok(())
    }
}

/// Writes all of `bytes` in [`POLL`]-long attempts (the stream's write timeout), giving up at
/// `deadline` or when the station is stopping.
fn write_all_until(
    stream: &mut TcpStream,
    mut bytes: &[u8],
    deadline: Instant,
    shutdown: &AtomicBool,
) -> Result<(), SessionEnd> {
    while !bytes.is_empty() {
        match stream.write(bytes) {
            Ok(0) => return Err(SessionEnd::Io("connection accepts no more bytes".into())),
            Ok(n) => bytes = &bytes[n..],
            Err(e)
                if matches!(
                    e.kind(),
                    io::ErrorKind::WouldBlock | io::ErrorKind::TimedOut
                ) =>
            {
                if shutdown.load(Ordering::SeqCst) {
                    return Err(SessionEnd::Shutdown);
                }
                if Instant::now() >= deadline {
                    return Err(SessionEnd::Io(format!(
                        "client did not read its reply within {:.1} s",
                        WRITE_DEADLINE.as_secs_f64()
                    )));
                }
            }
            Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
            Err(e) => return Err(SessionEnd::Io(e.to_string())),
        }
    }
    Ok(())
}

/// The reply to one request line. Never panics on any input.
fn answer(line: &[u8], service: &mut dyn StationService, config: &StationConfig) -> Outgoing {
    let request = match Request::decode(line) {
        Ok(r) => r,
        Err(e) => {
            debug!(error = %e, "bad station request");
            return Outgoing::error(&e.to_string());
        }
    };
    debug!(op = request.op(), "station request");
    match request {
        Request::Hello {} => Outgoing::line(encode_ok(&HelloReply::sonotwin())),
        Request::Frame {} => answer_frame(service),
        Request::Judge { goal } => match check_goal(goal, config) {
            Ok(goal) => match service.judge(goal) {
                Ok(v) => Outgoing::line(encode_ok(&VerdictReply::from(v))),
                Err(e) => Outgoing::error(&e.to_string()),
            },
            Err(e) => Outgoing::error(&e),
        },
        Request::Truth { goal } => match check_goal(goal, config) {
            Ok(goal) => answer_truth(service.truth(goal)),
            Err(e) => Outgoing::error(&e),
        },
    }
}

fn check_goal(goal: usize, config: &StationConfig) -> Result<usize, String> {
    if goal > config.max_goal_index {
        Err(format!(
            "goal {goal} is beyond the station's largest goal index {}",
            config.max_goal_index
        ))
    } else {
        Ok(goal)
    }
}

fn answer_frame(service: &mut dyn StationService) -> Outgoing {
    let frame = match service.frame() {
        Ok(f) => f,
        Err(e) => return Outgoing::error(&e.to_string()),
    };
    match FrameHeader::for_frame(&frame) {
        Ok(header) => Outgoing {
            line: encode_ok(&header),
            payload: Some(frame.pixels),
        },
        Err(e) => {
            warn!(error = %e, "the station's service made a frame that cannot be sent");
            Outgoing::error(&e)
        }
    }
}

fn answer_truth(truth: Option<controllers::GroundTruth>) -> Outgoing {
    match truth.as_ref().map(TruthWire::from_truth).transpose() {
        Ok(truth) => Outgoing::line(encode_ok(&TruthReply { truth })),
        Err(e) => {
            warn!(error = %e, "the station's service gave ground truth that cannot be sent");
            Outgoing::error(&e)
        }
    }
}

/// A closed connection kept open briefly so that its last reply is read.
///
/// The reply is written, the server's half is shut, and what the client still sends is read and
/// dropped until it closes or [`LINGER`] passes.
struct Lingering {
    stream: TcpStream,
    until: Instant,
}

impl Lingering {
    fn start(mut stream: TcpStream, reply: &[u8]) -> Option<Self> {
        // A short line fits any send buffer at once; never wait on it.
        stream.set_nonblocking(true).ok()?;
        let _ = stream.write_all(reply);
        let _ = stream.shutdown(Shutdown::Write);
        Some(Self {
            stream,
            until: Instant::now() + LINGER,
        })
    }

    /// Reads and drops what has arrived; false once the client closed or the linger is over.
    fn still_open(&mut self) -> bool {
        if Instant::now() >= self.until {
            return false;
        }
        let mut buf = [0u8; 4096];
        loop {
            match self.stream.read(&mut buf) {
                Ok(0) => return false,
                Ok(_) => {}
                Err(e) if e.kind() == io::ErrorKind::WouldBlock => return true,
                Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
                Err(_) => return false,
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use std::io::{BufRead, BufReader};

    use super::*;
    use crate::station::testing::{quick_client, station};
    use crate::station::{StationClient, StationError};

    /// A raw connection: the reading half (2 s timeout) and the writing half.
    fn raw(addr: SocketAddr) -> (BufReader<TcpStream>, TcpStream) {
        let s = TcpStream::connect(addr).unwrap();
        s.set_read_timeout(Some(Duration::from_secs(2))).unwrap();
        (BufReader::new(s.try_clone().unwrap()), s)
    }

    fn read_line(r: &mut BufReader<TcpStream>) -> String {
        let mut line = String::new();
        r.read_line(&mut line).unwrap();
        line
    }

    /// Reads until end of stream; the time it took.
    fn time_to_eof(r: &mut BufReader<TcpStream>) -> Duration {
        let t = Instant::now();
        let mut rest = Vec::new();
        r.read_to_end(&mut rest).unwrap();
        t.elapsed()
    }

    #[test]
    fn bad_json_and_unknown_ops_get_error_replies_and_the_connection_stays_usable() {
        let server = station(StationConfig::default());
        let (mut r, mut w) = raw(server.addr());
        w.write_all(b"{nope\n{\"op\":\"dance\"}\r\n\n{\"op\":\"judge\",\"goal\":\"x\"}\n")
            .unwrap();
        let bad_json = read_line(&mut r);
        assert!(
            bad_json.starts_with(r#"{"ok":false,"error":"not JSON"#),
            "{bad_json}"
        );
        let unknown = read_line(&mut r);
        assert!(unknown.contains(r#"unknown op \"dance\""#), "{unknown}");
        let bad_field = read_line(&mut r);
        assert!(
            bad_field.contains(r#"bad \"judge\" request"#),
            "{bad_field}"
        );
        w.write_all(b"{\"op\":\"hello\"}\n").unwrap();
        assert_eq!(
            read_line(&mut r),
            "{\"ok\":true,\"station\":\"sonotwin\",\"version\":1}\n"
        );
        server.shutdown();
    }

    #[test]
    fn goal_indices_beyond_the_limit_are_refused() {
        let server = station(StationConfig {
            max_goal_index: 2,
            ..StationConfig::default()
        });
        let (mut r, mut w) = raw(server.addr());
        w.write_all(b"{\"op\":\"judge\",\"goal\":3}\n{\"op\":\"truth\",\"goal\":18446744073709551615}\n{\"op\":\"judge\",\"goal\":2}\n")
            .unwrap();
        for _ in 0..2 {
            let line = read_line(&mut r);
            assert!(
                line.contains("beyond the station's largest goal index 2"),
                "{line}"
            );
        }
        let ok = read_line(&mut r);
        assert!(
            ok.starts_with(r#"{"ok":true,"reached":false,"distance":null"#),
            "{ok}"
        );
        server.shutdown();
    }

    #[test]
    fn an_over_long_line_gets_an_error_and_closes_the_connection() {
        let server = station(StationConfig::default());
        let (mut r, mut w) = raw(server.addr());
        let mut long = vec![b'x'; 3 * DEFAULT_MAX_LINE_BYTES];
        long.push(b'\n');
        w.write_all(&long).unwrap();
        let line = read_line(&mut r);
        assert!(line.starts_with(r#"{"ok":false"#), "{line}");
        assert!(line.contains("exceeds the 1024-byte limit"), "{line}");
        assert!(time_to_eof(&mut r) < Duration::from_secs(1));
        // The slot is free again.
        let mut c = StationClient::connect(&server.addr().to_string(), quick_client()).unwrap();
        assert!(c.judge(0).unwrap().reached);
        server.shutdown();
    }

    #[test]
    fn a_second_client_is_told_busy_and_the_first_keeps_working() {
        let server = station(StationConfig::default());
        let addr = server.addr().to_string();
        let mut first = StationClient::connect(&addr, quick_client()).unwrap();
        let (mut r, _w) = raw(server.addr());
        let line = read_line(&mut r);
        assert!(line.starts_with(r#"{"ok":false,"error":"busy: "#), "{line}");
        assert!(time_to_eof(&mut r) < Duration::from_secs(1));
        match StationClient::connect(&addr, quick_client()) {
            Err(StationError::Refused {
                op: "hello",
                detail,
            }) => {
                assert!(detail.starts_with("busy: "), "{detail}")
            }
            Err(e) => panic!("expected busy, got {e}"),
            Ok(_) => panic!("expected busy, got a connection"),
        }
        assert_eq!(first.judge(1).unwrap().distance, 3.5);
        server.shutdown();
    }

    #[test]
    fn a_silent_client_is_dropped_after_the_idle_timeout() {
        let idle = Duration::from_millis(200);
        let server = station(StationConfig {
            idle_timeout_s: Some(idle.as_secs_f64()),
            ..StationConfig::default()
        });
        let (mut r, mut w) = raw(server.addr());
        w.write_all(b"{\"op\":\"hello\"}\n").unwrap();
        assert!(read_line(&mut r).starts_with(r#"{"ok":true"#));
        let waited = time_to_eof(&mut r);
        assert!(
            waited >= idle - Duration::from_millis(20),
            "dropped after {waited:?}"
        );
        assert!(
            waited < Duration::from_millis(1500),
            "dropped after {waited:?}"
        );
        let mut c = StationClient::connect(&server.addr().to_string(), quick_client()).unwrap();
        assert!(c.judge(0).unwrap().reached);
        server.shutdown();
    }

    #[test]
    fn shutdown_returns_promptly_and_closes_the_client() {
        let server = station(StationConfig::default());
        let (mut r, mut w) = raw(server.addr());
        w.write_all(b"{\"op\":\"hello\"}\n").unwrap();
        assert!(read_line(&mut r).starts_with(r#"{"ok":true"#));
        let t = Instant::now();
        server.shutdown();
        let took = t.elapsed();
        assert!(took < Duration::from_millis(250), "shutdown took {took:?}");
        assert!(time_to_eof(&mut r) < Duration::from_secs(1));
    }

    #[test]
    fn invalid_configurations_are_refused() {
        let listener = bind(SocketAddr::from(([127, 0, 0, 1], 0))).unwrap();
        let bad = StationConfig {
            idle_timeout_s: Some(f64::NAN),
            ..StationConfig::default()
        };
        let err = StationServer::spawn(
            listener,
            Box::new(crate::station::testing::TestService),
            bad,
        )
        .err()
        .expect("refused");
        assert_eq!(err.kind(), io::ErrorKind::InvalidInput);
        assert!(StationConfig {
            max_line_bytes: 10,
            ..StationConfig::default()
        }
        .validate()
        .is_err());
    }
}
