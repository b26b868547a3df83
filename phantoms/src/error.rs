//! Errors of the phantom crate. Every variant names the file (or source) and, where it applies,
//! the field, so that a person fixing a subject file knows where to look.

use std::path::PathBuf;
use thiserror::Error;

#[derive(Debug, Error)]
pub enum PhantomError {
    /// A subject file could not be read.
    #[error("{path}: cannot read: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// TOML syntax error, unknown key, missing key or wrong type.
    #[error("{file}: {message}")]
    Parse { file: String, message: String },
    /// A value parsed but is outside what the model accepts.
    #[error("{file}: field `{field}`: {message}")]
    Invalid {
        file: String,
        field: String,
        message: String,
    },
    /// `subjects::load` got neither a shipped subject name nor an existing file.
    #[error(
        "unknown subject `{name}`: not a shipped subject (available: {available}) and no such file"
    )]
    UnknownSubject { name: String, available: String },
    /// A goal index outside the task's goal list.
    #[error("task {task} has {count} goals (indices 0..{count}); got goal index {index}")]
    BadGoal {
        task: String,
        index: usize,
        count: usize,
    },
    /// A user-facing goal number (1-based, `carotid:2`) outside the task's goals.
    #[error("goal {number} of {task}: expected 1..={count}")]
    BadGoalNumber {
        task: String,
        number: u64,
        count: usize,
    },
    /// A renderer or contact configuration value is unusable.
    #[error("{what}: {message}")]
    Config { what: String, message: String },
}
