//! The station's client, and the loop's ports over it.
//!
//! A [`StationClient`] is one TCP connection. Every reply is awaited with a deadline and read
//! with bounds (reply line, frame size checked before allocating), so a dead or lying station
//! costs the loop a timeout or an error, never a hang or an allocation it chose. Replies are
//! matched to requests by order only: after a timeout, a torn frame or a malformed line the
//! stream is no longer in step, so the client refuses further requests (as
//! [`StationError::Closed`]) rather than read a late reply as the answer to a new question. An
//! error reply (`"ok":false`) is a complete answer and leaves the connection usable.
//!
//! The station serves one client at a time, so the imager and the judge share one connection:
//! [`StationClient::split`] gives both ports over a [`SharedStationClient`].

use std::cell::RefCell;
use std::io::{self, BufRead, BufReader, Read, Write};
use std::net::{SocketAddr, TcpStream, ToSocketAddrs};
use std::rc::Rc;
use std::time::{Duration, Instant};

use serde::de::DeserializeOwned;
use thiserror::Error;
use tracing::{debug, warn};

use controllers::PortError;

use super::protocol::{
    decode_reply, Answer, FrameHeader, HelloReply, Request, TruthReply, VerdictReply,
    PROTOCOL_VERSION, STATION_NAME,
};

/// Longest reply line accepted: the longest valid reply (ground truth) is ~400 bytes, an error
/// at most ~600.
pub const MAX_REPLY_LINE_BYTES: usize = 8 * 1024;

/// Port name of [`ServedImager`]'s errors.
pub const IMAGER_PORT: &str = "station imager";

/// Port name of [`ServedJudge`]'s errors.
pub const JUDGE_PORT: &str = "station judge";

/// How to reach the station.
#[derive(Clone, Debug, PartialEq)]
pub struct StationClientConfig {
    /// For the TCP connect, and again for the `hello` reply.
    pub connect_timeout_s: f64,
    /// For each reply after `hello`, a frame's pixels included.
    pub reply_timeout_s: f64,
    /// Largest frame accepted, bytes (a header announcing more is a protocol error).
    pub max_frame_bytes: usize,
}

impl Default for StationClientConfig {
    fn default() -> Self {
        Self {
            connect_timeout_s: 2.0,
            reply_timeout_s: 2.0,
            max_frame_bytes: 16 * 1024 * 1024,
        }
    }
}

impl StationClientConfig {
    pub fn validate(&self) -> Result<(), String> {
        for (name, t) in [
            ("connect_timeout_s", self.connect_timeout_s),
            ("reply_timeout_s", self.reply_timeout_s),
        ] {
            // An upper bound keeps `Duration::from_secs_f64` from panicking on huge values.
            if !(t.is_finite() && t > 0.0 && t <= 3600.0) {
                return Err(format!("{name} = {t}: expected 0 < t <= 3600 s"));
            }
        }
        if self.max_frame_bytes == 0 {
            return Err("max_frame_bytes = 0: expected > 0".into());
        }
        Ok(())
    }
}

/// What went wrong talking to the station.
#[derive(Clone, Debug, Error, PartialEq)]
pub enum StationError {
    #[error("cannot connect to the station at {addr}: {detail}")]
    Connect { addr: String, detail: String },
    #[error("station: no reply to \"{op}\" within {timeout_s:.3} s")]
    Timeout { op: &'static str, timeout_s: f64 },
    #[error("station connection lost: {detail}")]
    Closed { detail: String },
    #[error("station protocol error: {detail}")]
    Protocol { detail: String },
    #[error("station refused \"{op}\": {detail}")]
    Refused { op: &'static str, detail: String },
}

impl StationError {
    /// Whether the connection is out of step after this error (only a refusal leaves it usable).
    fn breaks_link(&self) -> bool {
        !matches!(self, StationError::Refused { .. })
    }

    /// The loop's kind of failure: a timeout stays a timeout, a lost or unusable connection is a
    /// disconnect, a refusal (the station answered no) is a rejection, and a station that breaks
    /// the protocol is a device fault.
    pub fn into_port_error(self, port: &'static str) -> PortError {
        match self {
            StationError::Timeout { timeout_s, .. } => PortError::Timeout { port, timeout_s },
            StationError::Connect { .. } | StationError::Closed { .. } => PortError::Disconnected {
                port,
                detail: self.to_string(),
            },
            StationError::Refused { .. } => PortError::Rejected {
                port,
                detail: self.to_string(),
            },
            StationError::Protocol { .. } => PortError::Fault {
                port,
                detail: self.to_string(),
            },
        }
    }
}

/// One connection to a station.
pub struct StationClient {
    config: StationClientConfig,
    peer: SocketAddr,
    reader: BufReader<TcpStream>,
    writer: TcpStream,
    /// Why the connection is no longer usable, once it is not.
    broken: Option<String>,
}

/// One client shared by the imager and the judge (the loop is single-threaded).
pub type SharedStationClient = Rc<RefCell<StationClient>>;

impl StationClient {
    /// Connects to `addr` (`host:port`), sends `hello` and checks that the peer is a version-1
    /// Sonotwin station. A busy station is [`StationError::Refused`] for op `hello`.
    pub fn connect(addr: &str, config: StationClientConfig) -> Result<Self, StationError> {
        let connect_err = |detail: String| StationError::Connect {
            addr: addr.to_owned(),
            detail,
        };
        config
            .validate()
            .map_err(|e| connect_err(format!("invalid configuration: {e}")))?;
        let stream =
            open(addr, Duration::from_secs_f64(config.connect_timeout_s)).map_err(connect_err)?;
        let setup = |s: &TcpStream| -> io::Result<(SocketAddr, TcpStream)> {
            s.set_nodelay(true)?;
            s.set_write_timeout(Some(Duration::from_secs_f64(config.reply_timeout_s)))?;
            Ok((s.peer_addr()?, s.try_clone()?))
        };
        let (peer, writer) = setup(&stream).map_err(|e| connect_err(e.to_string()))?;
        let mut client = Self {
            config,
            peer,
            reader: BufReader::new(stream),
            writer,
            broken: None,
        };
        let timeout_s = client.config.connect_timeout_s;
        let hello: HelloReply = client.guarded(|c| c.exchange(&Request::Hello {}, timeout_s))?;
        check_hello(&hello)?;
        debug!(%peer, "connected to the station");
        Ok(client)
    }

    /// The station's address.
    pub fn peer(&self) -> SocketAddr {
        self.peer
    }

    /// The newest frame, with `time_s` as the station sent it (the twin's capture time).
    pub fn frame(&mut self) -> Result<controllers::Frame, StationError> {
        self.guarded(Self::frame_inner)
    }

    /// The station's verdict on goal `goal`.
    pub fn judge(&mut self, goal: usize) -> Result<controllers::GoalVerdict, StationError> {
        let timeout_s = self.config.reply_timeout_s;
        self.guarded(|c| {
            c.exchange::<VerdictReply>(&Request::Judge { goal }, timeout_s)
                .map(Into::into)
        })
    }

    /// The twin's ground truth for goal `goal` (`None` where it has none).
    pub fn truth(&mut self, goal: usize) -> Result<Option<controllers::GroundTruth>, StationError> {
        let timeout_s = self.config.reply_timeout_s;
        self.guarded(|c| {
            let reply: TruthReply = c.exchange(&Request::Truth { goal }, timeout_s)?;
            reply
                .truth
                .map(|t| t.into_truth())
                .transpose()
                .map_err(|detail| StationError::Protocol { detail })
        })
    }

    /// The two ports over this connection; frames are stamped with `clock`.
    pub fn split<C: controllers::Clock>(self, clock: C) -> (ServedImager<C>, ServedJudge) {
        let shared = Rc::new(RefCell::new(self));
        (
            ServedImager::new(Rc::clone(&shared), clock),
            ServedJudge::new(shared),
        )
    }

    /// Runs `f` unless the connection is already unusable, and marks it unusable when `f`'s
    /// error leaves the stream out of step.
    fn guarded<R>(
        &mut self,
        f: impl FnOnce(&mut Self) -> Result<R, StationError>,
    ) -> Result<R, StationError> {
        if let Some(why) = &self.broken {
            return Err(StationError::Closed {
                detail: format!("unusable after an earlier error: {why}"),
            });
        }
        let result = f(self);
        if let Err(e) = &result {
            if e.breaks_link() {
                self.broken = Some(e.to_string());
            }
        }
        result
    }

    fn frame_inner(&mut self) -> Result<controllers::Frame, StationError> {
        let timeout_s = self.config.reply_timeout_s;
        let deadline = deadline_after(timeout_s);
        self.send(&Request::Frame {})?;
        let header: FrameHeader = self.read_answer("frame", deadline, timeout_s)?;
        let bytes = header
            .payload_bytes(self.config.max_frame_bytes)
            .map_err(|detail| StationError::Protocol { detail })?;
        let mut pixels = vec![0u8; bytes];
        self.read_exact_until(&mut pixels, deadline, "frame", timeout_s)?;
        Ok(controllers::Frame {
            time_s: header.time_s,
            width: header.width as usize,
            height: header.height as usize,
            pixels,
        })
    }

    /// Sends `request` and reads its reply, a `T`, within `timeout_s`.
    fn exchange<T: DeserializeOwned>(
        &mut self,
        request: &Request,
        timeout_s: f64,
    ) -> Result<T, StationError> {
        let deadline = deadline_after(timeout_s);
        self.send(request)?;
        self.read_answer(request.op(), deadline, timeout_s)
    }

    fn send(&mut self, request: &Request) -> Result<(), StationError> {
        self.writer
            .write_all(&request.encode())
            .map_err(|e| match e.kind() {
                io::ErrorKind::WouldBlock | io::ErrorKind::TimedOut => StationError::Timeout {
                    op: request.op(),
                    timeout_s: self.config.reply_timeout_s,
                },
                _ => StationError::Closed {
                    detail: format!("cannot send \"{}\": {e}", request.op()),
                },
            })
    }

    /// Reads one reply line and decodes it as a `T` (an error reply becomes `Refused`).
    fn read_answer<T: DeserializeOwned>(
        &mut self,
        op: &'static str,
        deadline: Instant,
        timeout_s: f64,
    ) -> Result<T, StationError> {
        let line = self.read_line_until(deadline, op, timeout_s)?;
        match decode_reply::<T>(&line).map_err(|detail| StationError::Protocol { detail })? {
            Answer::Ok(body) => Ok(body),
            Answer::Refused(detail) => Err(StationError::Refused { op, detail }),
        }
    }

    /// The next non-empty line (without its `\n` or `\r\n`), at most [`MAX_REPLY_LINE_BYTES`].
    /// Reads through the buffer, so raw bytes after the line stay for the next read.
    fn read_line_until(
        &mut self,
        deadline: Instant,
        op: &'static str,
        timeout_s: f64,
    ) -> Result<Vec<u8>, StationError> {
        let mut line = Vec::new();
        loop {
            self.arm_read_timeout(deadline, op, timeout_s)?;
            let (taken, complete) = match self.reader.fill_buf() {
                Ok([]) => return Err(closed_by_station()),
                Ok(chunk) => match chunk.iter().position(|b| *b == b'\n') {
                    Some(i) => {
                        line.extend_from_slice(&chunk[..i]);
                        (i + 1, true)
                    }
                    None => {
                        line.extend_from_slice(chunk);
                        (chunk.len(), false)
                    }
                },
                Err(e) => {
                    self.read_error(e, deadline, op, timeout_s)?;
                    continue;
                }
            };
            self.reader.consume(taken);
            if line.len() > MAX_REPLY_LINE_BYTES {
                return Err(StationError::Protocol {
                    detail: format!("reply line over {MAX_REPLY_LINE_BYTES} bytes (to \"{op}\")"),
                });
            }
            if complete {
                if line.last() == Some(&b'\r') {
                    line.pop();
                }
                if !line.iter().all(u8::is_ascii_whitespace) {
                    return Ok(line);
                }
                line.clear();
            }
        }
    }

    fn read_exact_until(
        &mut self,
        mut out: &mut [u8],
        deadline: Instant,
        op: &'static str,
        timeout_s: f64,
    ) -> Result<(), StationError> {
        while !out.is_empty() {
            self.arm_read_timeout(deadline, op, timeout_s)?;
            match self.reader.read(out) {
                Ok(0) => return Err(closed_by_station()),
                Ok(n) => out = &mut out[n..],
                Err(e) => self.read_error(e, deadline, op, timeout_s)?,
            }
        }
        Ok(())
    }

    /// Sets the socket's read timeout to what is left until `deadline` (`Timeout` when nothing
    /// is left).
    fn arm_read_timeout(
        &mut self,
        deadline: Instant,
        op: &'static str,
        timeout_s: f64,
    ) -> Result<(), StationError> {
        let left = deadline.saturating_duration_since(Instant::now());
        if left.is_zero() {
            return Err(StationError::Timeout { op, timeout_s });
        }
        // A zero timeout means "block for ever" to the OS; `left` is never zero here.
        self.reader
            .get_ref()
            .set_read_timeout(Some(left))
            .map_err(|e| StationError::Closed {
                detail: format!("socket unusable: {e}"),
            })
    }

    /// Classifies a read error: `Ok` to retry (interrupted, or an early OS timeout), otherwise
    /// the error to return.
    fn read_error(
        &self,
        e: io::Error,
        deadline: Instant,
        op: &'static str,
        timeout_s: f64,
    ) -> Result<(), StationError> {
        match e.kind() {
            io::ErrorKind::Interrupted => Ok(()),
            io::ErrorKind::WouldBlock | io::ErrorKind::TimedOut if Instant::now() < deadline => {
                Ok(())
            }
            io::ErrorKind::WouldBlock | io::ErrorKind::TimedOut => {
                Err(StationError::Timeout { op, timeout_s })
            }
            _ => Err(StationError::Closed {
                detail: format!("read failed: {e}"),
            }),
        }
    }
}

fn deadline_after(timeout_s: f64) -> Instant {
    Instant::now() + Duration::from_secs_f64(timeout_s)
}

fn closed_by_station() -> StationError {
    StationError::Closed {
        detail: "the station closed the connection".into(),
    }
}

/// Connects to the first address of `addr` that answers within `timeout`.
fn open(addr: &str, timeout: Duration) -> Result<TcpStream, String> {
    let addrs: Vec<SocketAddr> = addr
        .to_socket_addrs()
        .map_err(|e| format!("cannot resolve: {e}"))?
        .collect();
    let mut last_err = String::from("no address");
    for a in &addrs {
        match TcpStream::connect_timeout(a, timeout) {
            Ok(s) => return Ok(s),
            Err(e) => last_err = format!("{a}: {e}"),
        }
    }
    Err(last_err)
}

fn check_hello(hello: &HelloReply) -> Result<(), StationError> {
    if hello.station != STATION_NAME {
        return Err(StationError::Protocol {
            detail: format!(
                "peer is \"{}\", not a {STATION_NAME} station",
                crate::realman::error::excerpt(hello.station.as_bytes())
            ),
        });
    }
    if hello.version != PROTOCOL_VERSION {
        return Err(StationError::Protocol {
            detail: format!(
                "station speaks version {}, this client version {PROTOCOL_VERSION}",
                hello.version
            ),
        });
    }
    Ok(())
}

/// Runs `f` on the shared client; a re-entrant use (impossible in a sequential loop) is a port
/// error, not a panic.
fn with_client<R>(
    client: &SharedStationClient,
    port: &'static str,
    f: impl FnOnce(&mut StationClient) -> Result<R, StationError>,
) -> Result<R, PortError> {
    let mut c = client.try_borrow_mut().map_err(|_| PortError::Other {
        port,
        detail: "station client is already in use".into(),
    })?;
    f(&mut c).map_err(|e| e.into_port_error(port))
}

/// An Imager over the station: frames stamped with `clock.now_s()` (the loop's clock) on
/// arrival, not the server's time.
///
/// The twin's clock and the loop's are different time axes; the loop judges staleness on its own,
/// and a frame is as fresh as its arrival (the station renders it on request).
pub struct ServedImager<C> {
    client: SharedStationClient,
    clock: C,
}

impl<C> ServedImager<C> {
    pub fn new(client: SharedStationClient, clock: C) -> Self {
        Self { client, clock }
    }
}

impl<C: controllers::Clock> controllers::Imager for ServedImager<C> {
    fn capture(&mut self) -> Result<controllers::Frame, PortError> {
        let mut frame = with_client(&self.client, IMAGER_PORT, StationClient::frame)?;
        frame.time_s = self.clock.now_s();
        Ok(frame)
    }
}

/// A GoalJudge over the station (judge + ground_truth; a transport failure in ground_truth
/// logs a warning and returns None).
pub struct ServedJudge {
    client: SharedStationClient,
}

impl ServedJudge {
    pub fn new(client: SharedStationClient) -> Self {
        Self { client }
    }
}

impl controllers::GoalJudge for ServedJudge {
    fn judge(&mut self, goal_index: usize) -> Result<controllers::GoalVerdict, PortError> {
        with_client(&self.client, JUDGE_PORT, |c| c.judge(goal_index))
    }

    fn ground_truth(&mut self, goal_index: usize) -> Option<controllers::GroundTruth> {
        match with_client(&self.client, JUDGE_PORT, |c| c.truth(goal_index)) {
            Ok(truth) => truth,
            Err(e) => {
                warn!(goal_index, error = %e, "station ground truth unavailable");
                None
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use std::net::TcpListener;
    use std::thread::JoinHandle;

    use controllers::{GoalJudge, Imager};

    use super::*;
    use crate::station::testing::{
        goal_pose, gradient, quick_client, station, true_pose, FRAME_TIME_S, HEIGHT, WIDTH,
    };
    use crate::station::StationConfig;

    fn connect(server: &crate::station::StationServer) -> StationClient {
        StationClient::connect(&server.addr().to_string(), quick_client()).unwrap()
    }

    fn max_pose_error(a: &nalgebra::Isometry3<f64>, b: &nalgebra::Isometry3<f64>) -> f64 {
        (a.to_homogeneous() - b.to_homogeneous()).abs().max()
    }

    /// A hand-written peer on loopback: it answers `hello` (when `greet`), then runs `script`
    /// on the connection.
    fn fake_station(
        greet: bool,
        script: impl FnOnce(&mut BufReader<TcpStream>, &mut TcpStream) + Send + 'static,
    ) -> (String, JoinHandle<()>) {
        let listener = TcpListener::bind("127.0.0.1:0").unwrap();
        let addr = listener.local_addr().unwrap().to_string();
        let join = std::thread::spawn(move || {
            let (stream, _) = listener.accept().unwrap();
            let mut r = BufReader::new(stream.try_clone().unwrap());
            let mut w = stream;
            let mut hello = String::new();
            r.read_line(&mut hello).unwrap();
            if greet {
                w.write_all(b"{\"ok\":true,\"station\":\"sonotwin\",\"version\":1}\n")
                    .unwrap();
            }
            script(&mut r, &mut w);
            // Hold the connection until the client closes it.
            let mut rest = Vec::new();
            let _ = r.read_to_end(&mut rest);
        });
        (addr, join)
    }

    fn short_timeouts() -> StationClientConfig {
        StationClientConfig {
            connect_timeout_s: 0.2,
            reply_timeout_s: 0.2,
            ..StationClientConfig::default()
        }
    }

    #[test]
    fn frames_round_trip_with_their_pixels_size_and_time() {
        let server = station(StationConfig::default());
        let mut c = connect(&server);
        for _ in 0..3 {
            let f = c.frame().unwrap();
            assert_eq!((f.width, f.height), (WIDTH, HEIGHT));
            assert_eq!(f.pixels.len(), WIDTH * HEIGHT);
            assert_eq!(f.time_s, FRAME_TIME_S);
            assert_eq!(f.pixel(0, 0), gradient(0, 0));
            assert_eq!(f.pixel(WIDTH - 1, 7), gradient(WIDTH - 1, 7));
            assert!((0..HEIGHT)
                .all(|row| (0..WIDTH).all(|col| f.pixel(col, row) == gradient(col, row))));
        }
        // The raw bytes did not leak into the next reply.
        assert!(c.judge(0).unwrap().reached);
        server.shutdown();
    }

    #[test]
    fn verdicts_and_ground_truth_round_trip() {
        let server = station(StationConfig::default());
        let mut c = connect(&server);
        let v = c.judge(0).unwrap();
        assert!(v.reached);
        assert_eq!(v.distance, 0.25);
        let v = c.judge(1).unwrap();
        assert!(!v.reached);
        assert_eq!(v.distance, 3.5);
        let t = c.truth(0).unwrap().expect("goal 0 has truth");
        assert!(t.goal_reached);
        assert_eq!(t.goal_distance, 0.25);
        assert!(max_pose_error(&t.true_tcp_pose, &true_pose()) < 1e-12);
        assert!(max_pose_error(&t.goal_tcp_pose, &goal_pose()) < 1e-12);
        assert!(max_pose_error(&t.true_tcp_pose, &goal_pose()) > 0.1);
        assert_eq!(c.truth(1).unwrap(), None);
        server.shutdown();
    }

    #[test]
    fn a_nan_distance_round_trips_as_nan() {
        let server = station(StationConfig::default());
        let mut c = connect(&server);
        let v = c.judge(2).unwrap();
        assert!(v.distance.is_nan() && !v.reached);
        let t = c.truth(2).unwrap().expect("goal 2 has truth");
        assert!(t.goal_distance.is_nan());
        assert!(max_pose_error(&t.true_tcp_pose, &true_pose()) < 1e-12);
        server.shutdown();
    }

    #[test]
    fn refusals_keep_the_connection_usable() {
        let server = station(StationConfig::default());
        let mut c = connect(&server);
        match c.judge(3) {
            Err(StationError::Refused {
                op: "judge",
                detail,
            }) => {
                assert!(detail.contains("device fault: no goal 3"), "{detail}")
            }
            other => panic!("{other:?}"),
        }
        assert!(matches!(
            c.truth(17),
            Err(StationError::Refused { op: "truth", .. })
        ));
        assert_eq!(c.frame().unwrap().width, WIDTH);
        server.shutdown();
    }

    #[test]
    fn a_station_that_never_answers_times_out_and_the_client_stops_using_it() {
        let (addr, join) = fake_station(true, |_, _| {});
        let mut c = StationClient::connect(&addr, short_timeouts()).unwrap();
        let t = Instant::now();
        let err = c.judge(0).unwrap_err();
        let waited = t.elapsed();
        assert_eq!(
            err,
            StationError::Timeout {
                op: "judge",
                timeout_s: 0.2
            }
        );
        assert!(waited >= Duration::from_millis(190), "{waited:?}");
        assert!(waited < Duration::from_secs(1), "{waited:?}");
        // A late reply must not be read as the next answer.
        assert!(matches!(c.frame(), Err(StationError::Closed { .. })));
        drop(c);
        join.join().unwrap();
    }

    #[test]
    fn a_hello_that_never_comes_is_a_timeout() {
        let (addr, join) = fake_station(false, |_, _| {});
        match StationClient::connect(&addr, short_timeouts()) {
            Err(e) => assert_eq!(
                e,
                StationError::Timeout {
                    op: "hello",
                    timeout_s: 0.2
                }
            ),
            Ok(_) => panic!("connected to a mute peer"),
        }
        join.join().unwrap();
    }

    #[test]
    fn a_peer_that_is_not_a_station_is_refused() {
        let (addr, join) = fake_station(false, |_, w| {
            w.write_all(b"{\"ok\":true,\"station\":\"other\",\"version\":1}\n")
                .unwrap();
        });
        let err = StationClient::connect(&addr, short_timeouts())
            .err()
            .unwrap();
        assert!(matches!(err, StationError::Protocol { .. }), "{err}");
        join.join().unwrap();
    }

    #[test]
    fn frame_headers_that_lie_or_exceed_the_bound_are_protocol_errors() {
        for header in [
            "{\"ok\":true,\"time_s\":1.0,\"width\":4,\"height\":4,\"bytes\":15}\n",
            "{\"ok\":true,\"time_s\":1.0,\"width\":4096,\"height\":4096,\"bytes\":16777216}\n",
        ] {
            let (addr, join) = fake_station(true, move |r, w| {
                let mut req = String::new();
                r.read_line(&mut req).unwrap();
                w.write_all(header.as_bytes()).unwrap();
            });
            let config = StationClientConfig {
                max_frame_bytes: 1 << 20,
                ..short_timeouts()
            };
            let mut c = StationClient::connect(&addr, config).unwrap();
            let err = c.frame().unwrap_err();
            assert!(matches!(err, StationError::Protocol { .. }), "{err}");
            drop(c);
            join.join().unwrap();
        }
    }

    #[test]
    fn an_endless_reply_line_is_a_protocol_error() {
        let (addr, join) = fake_station(true, |r, w| {
            let mut req = String::new();
            r.read_line(&mut req).unwrap();
            let _ = w.write_all(&vec![b' '; 4 * MAX_REPLY_LINE_BYTES]);
        });
        let mut c = StationClient::connect(&addr, short_timeouts()).unwrap();
        let err = c.judge(0).unwrap_err();
        assert!(
            matches!(&err, StationError::Protocol { detail } if detail.contains("reply line over")),
            "{err}"
        );
        drop(c);
        join.join().unwrap();
    }

    #[test]
    fn connecting_to_nothing_is_a_connect_error() {
        let addr = TcpListener::bind("127.0.0.1:0")
            .unwrap()
            .local_addr()
            .unwrap()
            .to_string();
        let err = StationClient::connect(&addr, short_timeouts())
            .err()
            .unwrap();
        assert!(matches!(err, StationError::Connect { .. }), "{err}");
        assert!(matches!(
            err.into_port_error(IMAGER_PORT),
            PortError::Disconnected {
                port: "station imager",
                ..
            }
        ));
    }

    /// A clock far from the twin's frame time.
    struct FixedClock(f64);

    impl controllers::Clock for FixedClock {
        fn now_s(&self) -> f64 {
            self.0
        }
        fn wait_until(&mut self, _time_s: f64) -> Result<(), PortError> {
            Ok(())
        }
    }

    #[test]
    fn the_served_ports_stamp_frames_on_the_loop_clock_and_map_errors() {
        let server = station(StationConfig::default());
        let (mut imager, mut judge) = connect(&server).split(FixedClock(42.0));
        let f = imager.capture().unwrap();
        assert_eq!(f.time_s, 42.0);
        assert_eq!(f.pixel(5, 5), gradient(5, 5));
        assert!(judge.judge(0).unwrap().reached);
        let truth = judge.ground_truth(0).expect("truth of goal 0");
        assert!(max_pose_error(&truth.goal_tcp_pose, &goal_pose()) < 1e-12);
        assert!(matches!(
            judge.judge(3),
            Err(PortError::Rejected {
                port: "station judge",
                ..
            })
        ));
        server.shutdown();
        assert!(matches!(
            imager.capture(),
            Err(PortError::Disconnected {
                port: "station imager",
                ..
            })
        ));
        assert_eq!(judge.ground_truth(0), None);
    }

    #[test]
    fn station_errors_map_onto_port_errors() {
        let cases = [
            (
                StationError::Timeout {
                    op: "frame",
                    timeout_s: 0.5,
                },
                PortError::Timeout {
                    port: JUDGE_PORT,
                    timeout_s: 0.5,
                },
            ),
            (
                StationError::Protocol { detail: "x".into() },
                PortError::Fault {
                    port: JUDGE_PORT,
                    detail: "station protocol error: x".into(),
                },
            ),
            (
                StationError::Closed { detail: "y".into() },
                PortError::Disconnected {
                    port: JUDGE_PORT,
                    detail: "station connection lost: y".into(),
                },
            ),
        ];
        for (e, want) in cases {
            assert_eq!(e.into_port_error(JUDGE_PORT), want);
        }
    }
}
