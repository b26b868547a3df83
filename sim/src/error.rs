//! Errors of the twin's construction and commands (the ports map them to `PortError`).

use thiserror::Error;

use crate::engine::PhysicsEngine;

#[derive(Debug, Error, Clone, PartialEq)]
pub enum SimError {
    #[error("config `{field}` is {value}; expected {expected}")]
    BadConfig {
        field: &'static str,
        value: String,
        expected: &'static str,
    },
    #[error(
        "joint {joint} target {value_rad} rad is outside its limits [{lower_rad}, {upper_rad}] rad"
    )]
    OutOfLimits {
        joint: usize,
        value_rad: f64,
        lower_rad: f64,
        upper_rad: f64,
    },
    #[error("joint {joint} value is {value}; expected a finite angle in rad")]
    NonFinite { joint: usize, value: f64 },
    #[error("the model has no `{what}`; {why}")]
    ModelLacks {
        what: &'static str,
        why: &'static str,
    },
    #[error("obstacle `{name}`: {detail}")]
    BadObstacle { name: String, detail: String },
    #[error("joint {joint} is still braking from a stop; resume once the arm is at rest")]
    StillStopping { joint: usize },
    #[error("cannot wait until {target_s} s: {detail}")]
    BadWait { target_s: f64, detail: String },
    #[error("{engine} physics: {detail}")]
    Physics {
        engine: PhysicsEngine,
        detail: String,
    },
}
