//! The station's wire protocol, version 1.
//!
//! A TCP stream of newline-delimited JSON requests from the client; the station answers each
//! request with exactly one reply, in order. A request line ends with `\n` (a preceding `\r` is
//! accepted and ignored; empty lines are skipped) and may be at most the server's
//! `max_line_bytes` long (1024 by default): a longer one is answered with an error reply and the
//! connection is closed. Replies end with `\n`.
//!
//! | request                       | reply on success                                            |
//! |-------------------------------|-------------------------------------------------------------|
//! | `{"op":"hello"}`              | `{"ok":true,"station":"sonotwin","version":1}`              |
//! | `{"op":"frame"}`              | `{"ok":true,"time_s":t,"width":w,"height":h,"bytes":n}` then `n` raw bytes |
//! | `{"op":"judge","goal":k}`     | `{"ok":true,"reached":bool,"distance":d}`                   |
//! | `{"op":"truth","goal":k}`     | `{"ok":true,"truth":null}` or `{"ok":true,"truth":{..}}`    |
//!
//! - **frame**: the header line is followed by exactly `bytes` raw bytes, not JSON and not
//!   newline-terminated: 8-bit grey, row-major (`width` columns along probe +x, `height` rows
//!   along depth), `bytes == width * height`. `time_s` is the station's capture time (seconds on
//!   the twin's clock); a client that stamps frames on its own clock ignores it.
//! - **judge**: the verdict on goal plane `k` (`0 <= k <= max_goal_index`, 16 by default):
//!   `distance` is dimensionless, `<= 1` within tolerance.
//! - **truth**: the twin's ground truth for goal `k`, `null` where there is none:
//!   `{"goal_distance":d,"goal_reached":bool,"true_tcp_pose":[x,y,z,qw,qx,qy,qz],
//!   "goal_tcp_pose":[x,y,z,qw,qx,qy,qz]}`: poses of the probe TCP in the arm's `base` frame,
//!   translation in metres, rotation a unit quaternion (scalar first).
//! - **failure** of any request: `{"ok":false,"error":"..."}` (bad JSON, unknown op, bad fields,
//!   a goal index out of range, or the service's own error text, cut to [`MAX_ERROR_CHARS`]).
//!   The connection stays usable; only an over-long line closes it.
//!
//! JSON has no NaN or infinity: a non-finite number (a distance the judge could not compute) is
//! written as `null` and read back as NaN, so an infinite distance arrives as NaN. Poses must be
//! finite. Requests are strict (unknown fields are refused, so a typo does not silently mean
//! something else); replies may gain fields in later versions, which version-1 clients ignore.
//!
//! A second client while one is connected gets one error line, `{"ok":false,"error":"busy: .."}`,
//! and is closed. A client silent for the server's idle timeout (30 s by default) is dropped.

use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion};
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize, Serializer};
use serde_json::Value;
use thiserror::Error;

use crate::realman::error::excerpt;

/// What `hello` names the station.
pub const STATION_NAME: &str = "sonotwin";

/// The protocol version this module speaks.
pub const PROTOCOL_VERSION: u32 = 1;

/// Longest error text a reply carries: the service's error texts are its own, and the client's
/// line bound must hold any reply.
pub const MAX_ERROR_CHARS: usize = 512;

/// The ops of version 1, for the "unknown op" message.
const OPS: [&str; 4] = ["hello", "frame", "judge", "truth"];

/// Allowed distance of a pose quaternion's norm from 1: a wire pose is rounded at most in its
/// last digits, so anything further off is not a rotation.
const QUATERNION_NORM_TOLERANCE: f64 = 1e-6;

/// One request from the client.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(tag = "op", rename_all = "snake_case", deny_unknown_fields)]
pub enum Request {
    // Empty struct variants, not unit ones: serde ignores extra fields of an internally tagged
    // unit variant even under `deny_unknown_fields`.
    Hello {},
    Frame {},
    Judge { goal: usize },
    Truth { goal: usize },
}

/// Why a request line was refused.
#[derive(Clone, Debug, Error, PartialEq, Eq)]
pub enum RequestError {
    #[error("not JSON ({detail}): {excerpt}")]
    NotJson { detail: String, excerpt: String },
    #[error("request has no \"op\" string: {excerpt}")]
    NoOp { excerpt: String },
    #[error("unknown op \"{op}\" (expected one of hello, frame, judge, truth)")]
    UnknownOp { op: String },
    #[error("bad \"{op}\" request: {detail}")]
    Invalid { op: &'static str, detail: String },
}

impl Request {
    /// The op's name on the wire.
    pub fn op(&self) -> &'static str {
        match self {
            Request::Hello {} => "hello",
            Request::Frame {} => "frame",
            Request::Judge { .. } => "judge",
            Request::Truth { .. } => "truth",
        }
    }

    /// The request as one line, terminator included.
    pub fn encode(&self) -> Vec<u8> {
        let mut line = serde_json::to_vec(self).unwrap_or_else(|_| {
            // Unreachable for these variants; a hello keeps the stream well-formed regardless.
            br#"{"op":"hello"}"#.to_vec()
        });
        line.push(b'\n');
        line
    }

    /// Parses one request line (without its terminator), telling bad JSON, a missing or unknown
    /// op and bad fields apart so that the error reply says which.
    pub fn decode(line: &[u8]) -> Result<Request, RequestError> {
        let value: Value = serde_json::from_slice(line).map_err(|e| RequestError::NotJson {
            detail: e.to_string(),
            excerpt: excerpt(line),
        })?;
        let op = value
            .get("op")
            .and_then(Value::as_str)
            .ok_or_else(|| RequestError::NoOp {
                excerpt: excerpt(line),
            })?;
        let Some(op) = OPS.iter().copied().find(|k| *k == op) else {
            return Err(RequestError::UnknownOp {
                op: excerpt(op.as_bytes()),
            });
        };
        serde_json::from_value(value).map_err(|e| RequestError::Invalid {
            op,
            detail: e.to_string(),
        })
    }
}

/// Writes a non-finite `f64` as `null` (JSON has no NaN); read back with
/// [`controllers::nan_as_null::deserialize`].
fn finite_or_null<S: Serializer>(value: &f64, s: S) -> Result<S::Ok, S::Error> {
    if value.is_finite() {
        s.serialize_f64(*value)
    } else {
        s.serialize_none()
    }
}

/// The body of a `hello` reply.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct HelloReply {
    pub station: String,
    pub version: u32,
}

impl HelloReply {
    /// What this station says.
    pub fn sonotwin() -> Self {
        Self {
            station: STATION_NAME.into(),
            version: PROTOCOL_VERSION,
        }
    }
}

/// The header line of a `frame` reply; `bytes` raw pixel bytes follow it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FrameHeader {
    #[serde(
        serialize_with = "finite_or_null",
        deserialize_with = "controllers::nan_as_null::deserialize"
    )]
    pub time_s: f64,
    pub width: u32,
    pub height: u32,
    pub bytes: u32,
}

impl FrameHeader {
    /// The header for `frame`, or why it cannot be sent (a size that does not fit the wire, or
    /// pixels that do not match the size).
    pub fn for_frame(frame: &controllers::Frame) -> Result<Self, String> {
        let to_u32 = |n: usize, what: &str| {
            u32::try_from(n).map_err(|_| format!("frame {what} {n} does not fit the protocol"))
        };
        let expected = frame.width.checked_mul(frame.height);
        if expected != Some(frame.pixels.len()) {
            return Err(format!(
                "frame of {}x{} has {} pixel bytes",
                frame.width,
                frame.height,
                frame.pixels.len()
            ));
        }
        Ok(Self {
            time_s: frame.time_s,
            width: to_u32(frame.width, "width")?,
            height: to_u32(frame.height, "height")?,
            bytes: to_u32(frame.pixels.len(), "size")?,
        })
    }

    /// How many pixel bytes follow, checked against the size and the reader's bound (checked
    /// before anything is allocated, so a lying header cannot exhaust memory).
    pub fn payload_bytes(&self, max_frame_bytes: usize) -> Result<usize, String> {
        let bytes = self.bytes as usize;
        if bytes > max_frame_bytes {
            return Err(format!(
                "frame of {bytes} bytes exceeds the {max_frame_bytes}-byte limit"
            ));
        }
        if u64::from(self.width) * u64::from(self.height) != u64::from(self.bytes) {
            return Err(format!(
                "frame header says {}x{} but {} bytes",
                self.width, self.height, self.bytes
            ));
        }
        Ok(bytes)
    }
}

/// The body of a `judge` reply.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct VerdictReply {
    pub reached: bool,
    #[serde(
        serialize_with = "finite_or_null",
        deserialize_with = "controllers::nan_as_null::deserialize"
    )]
    pub distance: f64,
}

impl From<controllers::GoalVerdict> for VerdictReply {
    fn from(v: controllers::GoalVerdict) -> Self {
        Self {
            reached: v.reached,
            distance: v.distance,
        }
    }
}

impl From<VerdictReply> for controllers::GoalVerdict {
    fn from(v: VerdictReply) -> Self {
        Self {
            reached: v.reached,
            distance: v.distance,
        }
    }
}

/// The body of a `truth` reply.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TruthReply {
    pub truth: Option<TruthWire>,
}

/// [`controllers::GroundTruth`] on the wire.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TruthWire {
    #[serde(
        serialize_with = "finite_or_null",
        deserialize_with = "controllers::nan_as_null::deserialize"
    )]
    pub goal_distance: f64,
    pub goal_reached: bool,
    /// `[x, y, z, qw, qx, qy, qz]`, metres.
    pub true_tcp_pose: [f64; 7],
    pub goal_tcp_pose: [f64; 7],
}

impl TruthWire {
    /// The wire form, or why not (a non-finite pose cannot be written as JSON numbers).
    pub fn from_truth(t: &controllers::GroundTruth) -> Result<Self, String> {
        Ok(Self {
            goal_distance: t.goal_distance,
            goal_reached: t.goal_reached,
            true_tcp_pose: pose_to_wire(&t.true_tcp_pose, "true_tcp_pose")?,
            goal_tcp_pose: pose_to_wire(&t.goal_tcp_pose, "goal_tcp_pose")?,
        })
    }

    /// Back to the loop's type, checking that both poses are rigid transforms.
    pub fn into_truth(self) -> Result<controllers::GroundTruth, String> {
        Ok(controllers::GroundTruth {
            goal_distance: self.goal_distance,
            goal_reached: self.goal_reached,
            true_tcp_pose: pose_from_wire(&self.true_tcp_pose, "true_tcp_pose")?,
            goal_tcp_pose: pose_from_wire(&self.goal_tcp_pose, "goal_tcp_pose")?,
        })
    }
}

/// `[x, y, z, qw, qx, qy, qz]` of a finite pose.
pub fn pose_to_wire(pose: &Isometry3<f64>, name: &str) -> Result<[f64; 7], String> {
    let t = pose.translation.vector;
    let q = pose.rotation.quaternion();
    let wire = [t.x, t.y, t.z, q.w, q.i, q.j, q.k];
    if wire.iter().all(|v| v.is_finite()) {
        Ok(wire)
    } else {
        Err(format!("{name} is not finite: {wire:?}"))
    }
}

/// The pose `[x, y, z, qw, qx, qy, qz]` names; refuses non-finite values and a quaternion that
/// is not of unit norm (rather than normalising garbage into some rotation).
pub fn pose_from_wire(wire: &[f64; 7], name: &str) -> Result<Isometry3<f64>, String> {
    if !wire.iter().all(|v| v.is_finite()) {
        return Err(format!("{name} is not finite: {wire:?}"));
    }
    let q = Quaternion::new(wire[3], wire[4], wire[5], wire[6]);
    if (q.norm() - 1.0).abs() > QUATERNION_NORM_TOLERANCE {
        return Err(format!("{name}: quaternion norm {} is not 1", q.norm()));
    }
    Ok(Isometry3::from_parts(
        Translation3::new(wire[0], wire[1], wire[2]),
        UnitQuaternion::new_normalize(q),
    ))
}

/// A success reply: `"ok":true` and the body's fields on one line, terminator included.
pub fn encode_ok<T: Serialize>(body: &T) -> Vec<u8> {
    #[derive(Serialize)]
    struct Success<'a, T> {
        ok: bool,
        #[serde(flatten)]
        body: &'a T,
    }
    match serde_json::to_vec(&Success { ok: true, body }) {
        Ok(mut line) => {
            line.push(b'\n');
            line
        }
        Err(e) => encode_error(&format!("station could not encode its reply: {e}")),
    }
}

/// An error reply on one line, terminator included; the text is cut to [`MAX_ERROR_CHARS`].
pub fn encode_error(error: &str) -> Vec<u8> {
    let mut text: String = error.chars().take(MAX_ERROR_CHARS).collect();
    if text.len() < error.len() {
        text.push_str("...");
    }
    #[derive(Serialize)]
    struct Failure<'a> {
        ok: bool,
        error: &'a str,
    }
    let mut line = serde_json::to_vec(&Failure {
        ok: false,
        error: &text,
    })
    .unwrap_or_else(|_| br#"{"ok":false,"error":"unencodable error"}"#.to_vec());
    line.push(b'\n');
    line
}

/// A reply as the client reads it.
#[derive(Clone, Debug, PartialEq)]
pub enum Answer<T> {
    /// `"ok":true` with its body.
    Ok(T),
    /// `"ok":false` with the station's error text.
    Refused(String),
}

/// Parses one reply line (without its terminator) whose body is a `T`; `Err` is a line that is
/// not a reply of this protocol.
pub fn decode_reply<T: DeserializeOwned>(line: &[u8]) -> Result<Answer<T>, String> {
    let value: Value = serde_json::from_slice(line)
        .map_err(|e| format!("reply is not JSON ({e}): {}", excerpt(line)))?;
    match value.get("ok").and_then(Value::as_bool) {
        Some(true) => serde_json::from_value(value)
            .map(Answer::Ok)
            .map_err(|e| format!("malformed reply ({e}): {}", excerpt(line))),
        Some(false) => match value.get("error").and_then(Value::as_str) {
            Some(error) => Ok(Answer::Refused(error.to_owned())),
            None => Err(format!(
                "error reply without an error text: {}",
                excerpt(line)
            )),
        },
        None => Err(format!("reply has no \"ok\" flag: {}", excerpt(line))),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;

    fn strip(line: &[u8]) -> &[u8] {
        line.strip_suffix(b"\n").expect("terminated")
    }

    #[test]
    fn requests_round_trip_in_the_documented_form() {
        let cases = [
            (Request::Hello {}, r#"{"op":"hello"}"#),
            (Request::Frame {}, r#"{"op":"frame"}"#),
            (Request::Judge { goal: 3 }, r#"{"op":"judge","goal":3}"#),
            (Request::Truth { goal: 0 }, r#"{"op":"truth","goal":0}"#),
        ];
        for (request, text) in cases {
            assert_eq!(strip(&request.encode()), text.as_bytes());
            assert_eq!(Request::decode(text.as_bytes()), Ok(request));
        }
    }

    #[test]
    fn bad_requests_say_what_is_wrong() {
        assert!(matches!(
            Request::decode(b"{nope"),
            Err(RequestError::NotJson { .. })
        ));
        assert!(matches!(
            Request::decode(br#"{"goal":1}"#),
            Err(RequestError::NoOp { .. })
        ));
        assert_eq!(
            Request::decode(br#"{"op":"dance"}"#),
            Err(RequestError::UnknownOp { op: "dance".into() })
        );
        for line in [
            &br#"{"op":"judge"}"#[..],
            br#"{"op":"judge","goal":-1}"#,
            br#"{"op":"judge","goal":1.5}"#,
            br#"{"op":"truth","goal":1,"extra":true}"#,
            br#"{"op":"frame","goal":1}"#,
        ] {
            assert!(
                matches!(Request::decode(line), Err(RequestError::Invalid { .. })),
                "{}",
                String::from_utf8_lossy(line)
            );
        }
    }

    #[test]
    fn replies_start_with_ok_and_carry_their_body() {
        let line = encode_ok(&HelloReply::sonotwin());
        assert_eq!(
            strip(&line),
            br#"{"ok":true,"station":"sonotwin","version":1}"#
        );
        assert_eq!(
            decode_reply::<HelloReply>(strip(&line)),
            Ok(Answer::Ok(HelloReply::sonotwin()))
        );
        let err = encode_error("frozen stream");
        assert_eq!(strip(&err), br#"{"ok":false,"error":"frozen stream"}"#);
        assert_eq!(
            decode_reply::<HelloReply>(strip(&err)),
            Ok(Answer::Refused("frozen stream".into()))
        );
        assert!(decode_reply::<HelloReply>(br#"{"station":"x"}"#).is_err());
        assert!(decode_reply::<HelloReply>(br#"{"ok":true,"station":"x"}"#).is_err());
    }

    #[test]
    fn a_nan_distance_is_written_as_null_and_read_back_as_nan() {
        let line = encode_ok(&VerdictReply {
            reached: false,
            distance: f64::NAN,
        });
        let text = String::from_utf8(line.clone()).unwrap();
        assert!(text.contains(r#""distance":null"#), "{text}");
        match decode_reply::<VerdictReply>(strip(&line)) {
            Ok(Answer::Ok(v)) => assert!(v.distance.is_nan() && !v.reached),
            other => panic!("{other:?}"),
        }
        let inf = encode_ok(&VerdictReply {
            reached: false,
            distance: f64::INFINITY,
        });
        assert!(String::from_utf8(inf).unwrap().contains("null"));
    }

    #[test]
    fn long_error_texts_are_cut() {
        let long = "e".repeat(10 * MAX_ERROR_CHARS);
        let line = encode_error(&long);
        assert!(line.len() < MAX_ERROR_CHARS + 64, "{} bytes", line.len());
    }

    #[test]
    fn frame_headers_must_match_their_pixels_and_bounds() {
        let frame = controllers::Frame {
            time_s: 1.0,
            width: 4,
            height: 3,
            pixels: vec![0; 12],
        };
        let h = FrameHeader::for_frame(&frame).unwrap();
        assert_eq!((h.width, h.height, h.bytes), (4, 3, 12));
        assert_eq!(h.payload_bytes(12), Ok(12));
        assert!(h.payload_bytes(11).is_err());
        let lying = FrameHeader { bytes: 13, ..h };
        assert!(lying.payload_bytes(1 << 20).is_err());
        let short = controllers::Frame {
            pixels: vec![0; 11],
            ..frame
        };
        assert!(FrameHeader::for_frame(&short).is_err());
    }

    #[test]
    fn poses_round_trip_and_garbage_is_refused() {
        let pose = Isometry3::new(Vector3::new(0.3, -0.1, 0.45), Vector3::new(0.2, -1.1, 0.7));
        let wire = pose_to_wire(&pose, "p").unwrap();
        let back = pose_from_wire(&wire, "p").unwrap();
        assert!((back.to_homogeneous() - pose.to_homogeneous()).abs().max() < 1e-12);
        let mut not_unit = wire;
        not_unit[3] *= 2.0;
        assert!(pose_from_wire(&not_unit, "p").is_err());
        let mut nan = wire;
        nan[0] = f64::NAN;
        assert!(pose_from_wire(&nan, "p").is_err());
        let bad = Isometry3::from_parts(
            Translation3::new(f64::NAN, 0.0, 0.0),
            UnitQuaternion::identity(),
        );
        assert!(pose_to_wire(&bad, "p").is_err());
    }
}
