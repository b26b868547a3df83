//! Errors of the RealMan driver: malformed messages, the controller's own error codes, and link
//! failures, each a typed value that maps onto the loop's [`PortError`].

use controllers::PortError;
use thiserror::Error;

use super::rules::RuleViolation;
use super::units::UnitError;

/// A line from the peer that is not a valid message of the protocol.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum ProtocolError {
    #[error("not JSON ({detail}): {excerpt}")]
    NotJson { detail: String, excerpt: String },
    #[error("not a JSON object: {excerpt}")]
    NotObject { excerpt: String },
    #[error("message has neither a \"command\" nor a \"state\" string: {excerpt}")]
    NoKind { excerpt: String },
    #[error("{message}: missing field \"{field}\"")]
    MissingField {
        message: String,
        field: &'static str,
    },
    #[error("{message}: field \"{field}\" should be {expected}, found {found}")]
    WrongType {
        message: String,
        field: &'static str,
        expected: &'static str,
        found: String,
    },
    #[error("{message}: field \"{field}\" has {found} elements, expected {expected}")]
    WrongLength {
        message: String,
        field: &'static str,
        expected: usize,
        found: usize,
    },
    #[error("{message}: field \"{field}\" = {value} is out of range ({expected})")]
    OutOfRange {
        message: String,
        field: &'static str,
        value: String,
        expected: &'static str,
    },
    #[error("unknown message \"{kind}\"")]
    UnknownMessage { kind: String },
    #[error("line is {bytes} bytes, over the {limit}-byte limit; skipped")]
    Oversized { bytes: usize, limit: usize },
    #[error(transparent)]
    Unit(#[from] UnitError),
}

/// Cuts peer-controlled text down to something safe to log or echo.
pub fn excerpt(bytes: &[u8]) -> String {
    const MAX: usize = 80;
    let s = String::from_utf8_lossy(&bytes[..bytes.len().min(MAX)]);
    let mut s: String = s
        .chars()
        .map(|c| if c.is_control() { '?' } else { c })
        .collect();
    if bytes.len() > MAX {
        s.push_str("...");
    }
    s
}

/// How bad a controller error is, per the vendor's error table.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Severity {
    /// Clearable; the arm can continue after `clear_system_err`.
    General,
    /// Hardware or firmware fault; the arm must not be used further.
    Severe,
    /// A code not in the vendor's table.
    Unknown,
}

/// A system error code as the controller reports it in `arm_state.err` / `arm_err`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct ControllerErrorCode(pub u16);

impl ControllerErrorCode {
    /// The vendor's description and severity (JSON protocol appendix, system error codes).
    pub fn describe(&self) -> (&'static str, Severity) {
        use Severity::*;
        match self.0 {
            0x0000 => ("no error", General),
            0x1001 => ("abnormal joint communication", Severe),
            0x1002 => ("target angle out of limit", General),
            0x1003 => ("point unreachable (singularity)", General),
            0x1004 => ("real-time kernel communication error", Severe),
            0x1005 => ("joint communication bus error", Severe),
            0x1006 => ("planning layer kernel error", Severe),
            0x1007 => ("joint overspeed", General),
            0x1008 => ("end interface board disconnected", Severe),
            0x1009 => ("speed out of limit", General),
            0x100A => ("acceleration out of limit", General),
            0x100B => ("joint brake release failed", General),
            0x100C => ("overspeed during drag teaching", General),
            0x100D => ("robotic arm collision", General),
            0x100E => ("null work frame", General),
            0x100F => ("null tool frame", General),
            0x1010 => ("joint disabling error", General),
            0x1011 => ("arc planning error", General),
            0x1012 => ("self-collision error", General),
            0x1013 => ("electronic fence collision error", General),
            0x1014 => ("joint out of soft limit", General),
            0x2001 => ("abnormal gripper", General),
            0x2002 => ("abnormal dexterous hand", General),
            0x2003 => ("abnormal 6-DoF force module", Severe),
            0x2004 => ("abnormal 1-DoF force module", Severe),
            0x2005 => ("abnormal output current", Severe),
            0x5003 => ("controller over-temperature", Severe),
            0x5005 => ("controller overcurrent", Severe),
            0x5006 => ("controller undercurrent", Severe),
            0x5007 => ("controller overvoltage", Severe),
            0x5008 => ("controller undervoltage", Severe),
            0x5009 => ("real-time layer communication error", Severe),
            _ => ("code not in the vendor's table", Unknown),
        }
    }

    pub fn is_error(&self) -> bool {
        self.0 != 0
    }
}

impl std::fmt::Display for ControllerErrorCode {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let (what, sev) = self.describe();
        write!(f, "0x{:04X} ({}, {:?}): {}", self.0, self.0, sev, what)
    }
}

/// Everything the RealMan client can report.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum RealmanError {
    #[error("cannot connect to {addr}: {detail}")]
    Connect { addr: String, detail: String },
    #[error("no reply to {command} within {timeout_s:.3} s")]
    Timeout {
        command: &'static str,
        timeout_s: f64,
    },
    #[error("link to the controller lost: {detail}")]
    Disconnected { detail: String },
    #[error("controller sent a malformed message: {0}")]
    Protocol(#[from] ProtocolError),
    #[error("controller refused {command}{}", detail.as_ref().map(|d| format!(": {d}")).unwrap_or_default())]
    Refused {
        command: &'static str,
        detail: Option<String>,
    },
    #[error("controller reports system error {}", codes.iter().map(|c| c.to_string()).collect::<Vec<_>>().join(", "))]
    Controller { codes: Vec<ControllerErrorCode> },
    #[error("not sent, it would break the controller's streaming rules: {0}")]
    Rule(#[from] RuleViolation),
    #[error("six-axis force data frozen: {samples} identical readings in a row")]
    ForceFrozen { samples: u32 },
    #[error("{0}")]
    Unit(#[from] UnitError),
    #[error("peer is not a RealMan controller we support: {detail}")]
    Unsupported { detail: String },
    #[error("invalid driver configuration: {detail}")]
    Config { detail: String },
    #[error("host watchdog: the loop set no new target for {silent_s:.3} s (bound {bound_s:.3} s); streaming ended and the arm was commanded to stop")]
    Watchdog { silent_s: f64, bound_s: f64 },
}

impl RealmanError {
    /// As the loop sees it, for the port named `port` ("realman arm", "realman force sensor").
    pub fn into_port_error(self, port: &'static str) -> PortError {
        match self {
            RealmanError::Timeout { timeout_s, .. } => PortError::Timeout { port, timeout_s },
            RealmanError::Disconnected { detail } => PortError::Disconnected { port, detail },
            e @ RealmanError::Connect { .. } => PortError::Disconnected {
                port,
                detail: e.to_string(),
            },
            e @ (RealmanError::Refused { .. } | RealmanError::Rule(_)) => PortError::Rejected {
                port,
                detail: e.to_string(),
            },
            e @ (RealmanError::Controller { .. }
            | RealmanError::ForceFrozen { .. }
            | RealmanError::Watchdog { .. }) => PortError::Fault {
                port,
                detail: e.to_string(),
            },
            e => PortError::Other {
                port,
                detail: e.to_string(),
            },
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn codes_describe_themselves() {
        let c = ControllerErrorCode(0x1002);
        assert_eq!(c.describe().1, Severity::General);
        assert!(c.to_string().contains("out of limit"));
        assert_eq!(ControllerErrorCode(0x5007).describe().1, Severity::Severe);
        assert_eq!(ControllerErrorCode(0x7777).describe().1, Severity::Unknown);
    }

    #[test]
    fn errors_map_to_port_errors() {
        let e = RealmanError::Controller {
            codes: vec![ControllerErrorCode(0x1007)],
        };
        match e.into_port_error("realman arm") {
            PortError::Fault { port, detail } => {
                assert_eq!(port, "realman arm");
                assert!(detail.contains("overspeed"), "{detail}");
            }
            other => panic!("{other:?}"),
        }
        assert!(matches!(
            RealmanError::Timeout {
                command: "get_force_data",
                timeout_s: 0.1
            }
            .into_port_error("ft"),
            PortError::Timeout { .. }
        ));
    }

    #[test]
    fn excerpt_is_bounded_and_printable() {
        let e = excerpt(&[b'\x07'; 500]);
        assert!(e.len() < 100);
        assert!(!e.chars().any(|c| c.is_control()));
    }
}
