//! One client connection of the protocol server: framing, command execution, fault injection
//! on the way out, and the bounded queues between them.

use std::collections::VecDeque;
use std::io::{ErrorKind, Read, Write};
use std::net::{Shutdown, SocketAddr, TcpStream};
use std::time::{Duration, Instant};

use nalgebra::{Isometry3, Vector3};
use tracing::{debug, info, warn};

use controllers::StopKind;

use super::backend::{BackendError, ControllerBackend, StreamOutcome};
use super::fault::{Delivery, FaultState};
use super::{ServerConfig, ServerStats};
use crate::realman::codec::{frame_line, LineCodec, LineEvent};
use crate::realman::error::excerpt;
use crate::realman::message::{
    rm65b_dh, AckKind, ArmStateReport, Command, ErrorReply, ForceData, NamedFrame, PlannedKind,
    Reply, TrajectoryState,
};

/// Why a session ended.
#[derive(Debug, Clone, PartialEq)]
pub enum SessionEnd {
    ClientClosed,
    Io(String),
    InjectedDisconnect,
    /// The client does not read its replies; the queue hit its bound.
    Overflow,
    Idle,
    Shutdown,
}

/// How long a stopping server tries to hand a client what is due before closing.
const SHUTDOWN_FLUSH: Duration = Duration::from_millis(100);

pub(crate) struct Session {
    stream: TcpStream,
    peer: SocketAddr,
    started: Instant,
    last_input: Instant,
    codec: LineCodec,
    /// Encoded messages waiting for their (fault-delayed) send time, in order.
    scheduled: VecDeque<(Instant, Vec<u8>)>,
    scheduled_bytes: usize,
    /// Bytes handed to the socket but not yet accepted by it.
    out: Vec<u8>,
    last_due: Instant,
    faults: FaultState,
    frozen_force: Option<ForceData>,
    frame_warnings: FrameWarnings,
}

impl Session {
    pub fn new(
        stream: TcpStream,
        peer: SocketAddr,
        config: &ServerConfig,
        index: u64,
    ) -> std::io::Result<Self> {
        stream.set_nonblocking(false)?;
        stream.set_nodelay(true)?;
        stream.set_write_timeout(Some(Duration::from_millis(2)))?;
        let now = Instant::now();
        Ok(Self {
            stream,
            peer,
            started: now,
            last_input: now,
            codec: LineCodec::new(config.max_line_bytes),
            scheduled: VecDeque::new(),
            scheduled_bytes: 0,
            out: Vec::new(),
            last_due: now,
            faults: FaultState::new(&config.faults, index),
            frozen_force: None,
            frame_warnings: FrameWarnings::default(),
        })
    }

    pub fn peer(&self) -> SocketAddr {
        self.peer
    }

    fn age_s(&self) -> f64 {
        self.started.elapsed().as_secs_f64()
    }

    /// When the next scheduled message is due, if any.
    pub fn next_due(&self) -> Option<Instant> {
        self.scheduled.front().map(|(t, _)| *t)
    }

    pub fn close(&mut self) {
        let _ = self.stream.shutdown(Shutdown::Both);
    }

    /// Ends the session because the server stops: sends the replies already due, then one error
    /// line saying why the connection closes (so a client reports "the server stopped", not a
    /// bare lost link), then closes. Best effort: a client that does not read loses them.
    pub fn close_for_shutdown(&mut self, stats: &mut ServerStats) {
        let _ = self.flush(stats);
        let notice = Reply::Error(ErrorReply {
            command: "shutdown".into(),
            message: "the server is stopping; the connection closes".into(),
            code: None,
        });
        if let Ok(text) = notice.encode() {
            self.out.extend_from_slice(&frame_line(&text));
            stats.replies_sent += 1;
        }
        let deadline = Instant::now() + SHUTDOWN_FLUSH;
        while !self.out.is_empty() && Instant::now() < deadline {
            if self.flush(stats).is_err() {
                break;
            }
        }
        let _ = self.stream.shutdown(Shutdown::Write);
        // Read what the client still sends until it closes too (or briefly): closing with unread
        // input makes the kernel reset the connection, which can discard the notice unread.
        drain_until_closed(&mut self.stream, deadline + SHUTDOWN_FLUSH);
        self.close();
    }

    /// Waits up to `wait` for input, executes every complete command, then sends what is due.
    pub fn poll<B: ControllerBackend>(
        &mut self,
        backend: &mut B,
        config: &ServerConfig,
        stats: &mut ServerStats,
        wait: Duration,
        advance: &mut dyn FnMut(&mut B, &mut ServerStats),
    ) -> Result<(), SessionEnd> {
        if self.faults.should_disconnect(self.age_s()) {
            stats.injected_disconnects += 1;
            return Err(SessionEnd::InjectedDisconnect);
        }
        let wait = wait.clamp(Duration::from_micros(100), Duration::from_millis(50));
        self.stream
            .set_read_timeout(Some(wait))
            .map_err(|e| SessionEnd::Io(e.to_string()))?;
        let mut buf = [0u8; 8192];
        let mut events = Vec::new();
        match self.stream.read(&mut buf) {
            Ok(0) => return Err(SessionEnd::ClientClosed),
            Ok(n) => {
                self.last_input = Instant::now();
                if !self.faults.silenced(self.age_s()) {
                    self.codec.feed_into(&buf[..n], &mut events);
                }
            }
            Err(e) if matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::TimedOut) => {}
            Err(e) if e.kind() == ErrorKind::Interrupted => {}
            Err(e) => return Err(SessionEnd::Io(e.to_string())),
        }
        if !events.is_empty() {
            // Answer about the arm as it is now, not as of the last tick.
            advance(backend, stats);
        }
        for ev in events {
            match ev {
                LineEvent::Line(line) => {
                    stats.lines += 1;
                    if let Some(reply) = self.handle_line(&line, backend, config, stats) {
                        self.enqueue(&reply, config, stats)?;
                    }
                }
                LineEvent::Oversized { bytes_so_far } => {
                    stats.oversized_lines += 1;
                    warn!(peer = %self.peer, bytes_so_far, "oversized line skipped");
                    let reply = Reply::Error(ErrorReply {
                        command: "unknown".into(),
                        message: format!("line over {} bytes skipped", self.codec.max_line_bytes()),
                        code: None,
                    });
                    self.enqueue(&reply, config, stats)?;
                }
            }
        }
        if let Some(reached) = backend.take_arrival() {
            if !self.faults.silenced(self.age_s()) {
                stats.pushes += 1;
                let push = Reply::TrajectoryState(TrajectoryState {
                    reached,
                    device: 0,
                    trajectory_connect: false,
                });
                self.enqueue(&push, config, stats)?;
            }
        }
        self.flush(stats)?;
        if let Some(idle) = config.idle_timeout_s {
            let silent_s = self.last_input.elapsed().as_secs_f64();
            if silent_s > idle {
                // The single slot is the only way to drive the arm: a client that crashed with
                // its connection open, or forgot it, must not keep everyone else out.
                warn!(
                    peer = %self.peer,
                    idle_timeout_s = idle,
                    silent_s,
                    "client dropped: no input within the idle timeout; the slot is free"
                );
                return Err(SessionEnd::Idle);
            }
        }
        Ok(())
    }

    fn enqueue(
        &mut self,
        reply: &Reply,
        config: &ServerConfig,
        stats: &mut ServerStats,
    ) -> Result<(), SessionEnd> {
        let text = match reply.encode() {
            Ok(t) => t,
            Err(e) => Reply::Error(ErrorReply {
                command: reply.answers().unwrap_or("unknown").to_string(),
                message: format!("cannot encode the reply: {e}"),
                code: None,
            })
            .encode()
            .unwrap_or_else(|_| "{\"command\":\"unknown\",\"error\":\"encode\"}".into()),
        };
        match self.faults.delivery() {
            Delivery::Drop => {
                stats.replies_dropped += 1;
                debug!(answers = ?reply.answers(), "fault: reply dropped");
            }
            Delivery::After(delay_s) => {
                let due = (Instant::now() + Duration::from_secs_f64(delay_s)).max(self.last_due);
                self.last_due = due;
                let line = frame_line(&text);
                self.scheduled_bytes += line.len();
                self.scheduled.push_back((due, line));
            }
        }
        if self.scheduled_bytes + self.out.len() > config.max_outbox_bytes {
            return Err(SessionEnd::Overflow);
        }
        Ok(())
    }

    fn flush(&mut self, stats: &mut ServerStats) -> Result<(), SessionEnd> {
        let now = Instant::now();
        while let Some((due, _)) = self.scheduled.front() {
            if *due > now {
                break;
            }
            if let Some((_, line)) = self.scheduled.pop_front() {
                self.scheduled_bytes -= line.len();
                self.out.extend_from_slice(&line);
                stats.replies_sent += 1;
            }
        }
        while !self.out.is_empty() {
            match self.stream.write(&self.out) {
                Ok(0) => return Err(SessionEnd::Io("socket accepts no more data".into())),
                Ok(n) => {
                    self.out.drain(..n);
                }
                Err(e) if matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::TimedOut) => break,
                Err(e) if e.kind() == ErrorKind::Interrupted => {}
                Err(e) => return Err(SessionEnd::Io(e.to_string())),
            }
        }
        let _ = self.stream.flush();
        Ok(())
    }

    fn handle_line<B: ControllerBackend>(
        &mut self,
        line: &[u8],
        backend: &mut B,
        config: &ServerConfig,
        stats: &mut ServerStats,
    ) -> Option<Reply> {
        match Command::decode(line) {
            Ok(cmd) => {
                stats.commands += 1;
                self.execute(cmd, backend, config, stats)
            }
            Err(e) => {
                stats.bad_lines += 1;
                warn!(peer = %self.peer, error = %e, "bad command");
                Some(Reply::Error(ErrorReply {
                    command: command_name(line),
                    message: e.to_string(),
                    code: None,
                }))
            }
        }
    }

    fn execute<B: ControllerBackend>(
        &mut self,
        cmd: Command,
        backend: &mut B,
        config: &ServerConfig,
        stats: &mut ServerStats,
    ) -> Option<Reply> {
        let name = cmd.name();
        let age = self.age_s();
        let fail = |e: &dyn std::fmt::Display| {
            Some(Reply::Error(ErrorReply {
                command: name.to_string(),
                message: e.to_string(),
                code: None,
            }))
        };
        let desc = backend.description();
        match cmd {
            Command::GetArmSoftwareInfo => Some(Reply::SoftwareInfo(config.software.clone())),
            Command::GetCurrentArmState => match backend.state() {
                Ok(s) => {
                    let mut errors = backend.errors();
                    if let Some(c) = self.faults.injected_error(age) {
                        stats.fault_replies += 1;
                        if !errors.contains(&c) {
                            errors.push(c);
                        }
                    }
                    Some(Reply::ArmState(ArmStateReport {
                        joint_rad: s.joint_rad,
                        pose: s.tcp_pose,
                        errors,
                    }))
                }
                Err(e) => fail(&e),
            },
            Command::GetJointDegree => match backend.state() {
                Ok(s) => Some(Reply::JointDegree {
                    joint_rad: s.joint_rad,
                }),
                Err(e) => fail(&e),
            },
            Command::GetForceData => {
                if self.faults.force_frozen(age) {
                    if let Some(f) = self.frozen_force {
                        stats.fault_replies += 1;
                        return Some(Reply::ForceData(f));
                    }
                }
                match backend.force() {
                    Ok(f) => {
                        self.frozen_force = Some(f);
                        Some(Reply::ForceData(f))
                    }
                    Err(e) => fail(&e),
                }
            }
            Command::ClearForceData => Some(Reply::Ack {
                kind: AckKind::ClearForceData,
                ok: backend.zero_force().is_ok(),
            }),
            Command::MoveJ(m) => {
                let refusal = if m.trajectory_connect {
                    Some(
                        "trajectory_connect = 1 (blending with the next move) is not supported"
                            .to_string(),
                    )
                } else {
                    backend
                        .start_movej(&m.joint_rad, m.speed_percent as f64 / 100.0)
                        .err()
                        .map(|e| e.to_string())
                };
                match refusal {
                    None => Some(Reply::ReceiveState {
                        kind: PlannedKind::MoveJ,
                        accepted: true,
                    }),
                    Some(why) => {
                        info!(reason = %why, "movej refused");
                        // receive_state false, with the reason (the SDK reads only the flag).
                        Some(Reply::Error(ErrorReply {
                            command: "movej".into(),
                            message: why,
                            code: None,
                        }))
                    }
                }
            }
            Command::MoveL(m) => {
                let refusal = if m.trajectory_connect {
                    Some(
                        "trajectory_connect = 1 (blending with the next move) is not supported"
                            .to_string(),
                    )
                } else {
                    backend
                        .start_movel(&m.pose, m.speed_percent as f64 / 100.0)
                        .err()
                        .map(|e| e.to_string())
                };
                match refusal {
                    None => Some(Reply::ReceiveState {
                        kind: PlannedKind::MoveL,
                        accepted: true,
                    }),
                    Some(why) => {
                        info!(reason = %why, "movel refused");
                        // receive_state false, with the reason (the SDK reads only the flag).
                        Some(Reply::Error(ErrorReply {
                            command: "movel".into(),
                            message: why,
                            code: None,
                        }))
                    }
                }
            }
            Command::MoveJCanfd(m) => {
                let outcome = backend.stream_joints(&m.joint_rad);
                self.frame_outcome(name, outcome, stats)
            }
            Command::MovePCanfd(m) => {
                let outcome = backend.stream_pose(&m.pose);
                self.frame_outcome(name, outcome, stats)
            }
            Command::SetArmStop => Some(Reply::Ack {
                kind: AckKind::SetArmStop,
                ok: backend.stop(StopKind::Emergency).is_ok(),
            }),
            Command::SetArmSlowStop => Some(Reply::Ack {
                kind: AckKind::SetArmSlowStop,
                ok: backend.stop(StopKind::Slow).is_ok(),
            }),
            Command::ClearSystemErr => {
                backend.clear_errors();
                self.faults.clear_error(age);
                Some(Reply::Ack {
                    kind: AckKind::ClearSystemErr,
                    ok: true,
                })
            }
            Command::GetArmCurrentTrajectory => match backend.current_trajectory() {
                Ok(c) => Some(Reply::CurrentTrajectory(c)),
                Err(e) => fail(&e),
            },
            Command::GetRealtimePush => Some(Reply::RealtimePush(config.realtime_push.clone())),
            Command::GetCurrentWorkFrame => Some(Reply::WorkFrame(NamedFrame {
                name: "World".into(),
                pose: Isometry3::identity(),
            })),
            Command::GetCurrentToolFrame => Some(Reply::ToolFrame {
                frame: NamedFrame {
                    name: desc.tool_name.clone(),
                    pose: desc.flange_from_tool,
                },
                payload_kg: desc.payload_kg,
                com_m: Vector3::zeros(),
            }),
            Command::GetInstallPose => Some(Reply::InstallPose {
                angles_rad: [0.0; 3],
            }),
            Command::GetJointMinPos => Some(Reply::JointMinPos {
                joint_rad: desc.joint_min_rad,
            }),
            Command::GetJointMaxPos => Some(Reply::JointMaxPos {
                joint_rad: desc.joint_max_rad,
            }),
            Command::GetJointMaxSpeed => Some(Reply::JointMaxSpeed {
                rad_s: desc.max_speed_rad_s,
            }),
            Command::GetJointMaxAcc => Some(Reply::JointMaxAcc {
                rad_s2: desc.max_accel_rad_s2,
            }),
            Command::GetDhData => Some(Reply::DhData(rm65b_dh())),
        }
    }
}

/// Reads and discards input until the peer closes or `deadline` passes.
pub(crate) fn drain_until_closed(stream: &mut TcpStream, deadline: Instant) {
    let mut buf = [0u8; 4096];
    loop {
        let left = deadline.saturating_duration_since(Instant::now());
        if left.is_zero() || stream.set_read_timeout(Some(left)).is_err() {
            return;
        }
        match stream.read(&mut buf) {
            Ok(0) => return,
            Ok(_) => {}
            Err(e) if e.kind() == ErrorKind::Interrupted => {}
            Err(_) => return,
        }
    }
}

/// At most one warning per this long about refused pass-through frames; the rest are counted
/// and summed into the next one. A client streaming bad frames at 100 Hz must not bury the log.
const FRAME_WARN_INTERVAL: Duration = Duration::from_secs(1);

/// Rate limit of the refused-frame warning.
#[derive(Debug, Default)]
struct FrameWarnings {
    last: Option<Instant>,
    /// Refusals since the last warning that were not logged.
    suppressed: u64,
}

impl FrameWarnings {
    /// Whether to log this refusal now, and how many were held back before it.
    fn admit(&mut self, now: Instant) -> Option<u64> {
        match self.last {
            Some(t) if now.duration_since(t) < FRAME_WARN_INTERVAL => {
                self.suppressed += 1;
                None
            }
            _ => {
                self.last = Some(now);
                Some(std::mem::take(&mut self.suppressed))
            }
        }
    }
}

impl Session {
    /// What a pass-through frame gets back. An applied frame is not answered (a Gen 3 controller
    /// does not answer pass-through frames on TCP). A refused one — beyond a joint limit, a step
    /// or speed over the streaming rules, a pose out of reach, during a planned move — is
    /// answered with an error reply naming the rule, logged (rate-limited) and counted. The real
    /// controller drops such frames without a word, and the arm then silently stops following:
    /// the worst failure for a closed loop, and one a client of the twin should be told about.
    fn frame_outcome(
        &mut self,
        command: &'static str,
        outcome: Result<StreamOutcome, BackendError>,
        stats: &mut ServerStats,
    ) -> Option<Reply> {
        let message = match outcome {
            Ok(StreamOutcome::Applied) => {
                stats.frames_applied += 1;
                return None;
            }
            Ok(StreamOutcome::Ignored(why)) => {
                stats.frames_ignored += 1;
                why
            }
            Err(e) => {
                stats.backend_errors += 1;
                format!("the arm could not take the frame: {e}")
            }
        };
        if let Some(held_back) = self.frame_warnings.admit(Instant::now()) {
            warn!(
                peer = %self.peer,
                command,
                reason = %message,
                earlier_refusals_not_logged = held_back,
                total_refused = stats.frames_ignored,
                "pass-through frame refused; the arm holds its last accepted frame"
            );
        } else {
            debug!(command, reason = %message, "pass-through frame refused");
        }
        Some(Reply::Error(ErrorReply {
            command: command.into(),
            message: format!("frame refused: {message}"),
            code: None,
        }))
    }
}

/// The `command` of a line that did not decode, for the error reply ("unknown" without one).
fn command_name(line: &[u8]) -> String {
    serde_json::from_slice::<serde_json::Value>(line)
        .ok()
        .and_then(|v| {
            v.get("command")
                .and_then(|c| c.as_str())
                .map(str::to_string)
        })
        .map(|s| excerpt(s.as_bytes()))
        .unwrap_or_else(|| "unknown".into())
}
