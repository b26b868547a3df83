//! Errors of the dataset reader and writer. Each names the file, the field or line, and what was
//! expected, so a user converting real recordings can fix the file without reading this code.

use std::path::PathBuf;

#[derive(Debug, thiserror::Error)]
pub enum DataError {
    /// The file could not be read or written at all.
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// TOML syntax, an unknown key, a missing key or a wrong type (the parser's message names the
    /// line, column and key).
    #[error("{}: {message}", path.display())]
    Toml { path: PathBuf, message: String },
    /// A field parsed but holds a value outside what the format allows.
    #[error("{}: field `{field}`: {message}", path.display())]
    Field {
        path: PathBuf,
        field: String,
        message: String,
    },
    /// A line of a CSV file is wrong (1-based line number, the header is line 1).
    #[error("{}: line {line}: {message}", path.display())]
    Line {
        path: PathBuf,
        line: usize,
        message: String,
    },
    /// The frame array file is not the numpy array the format asks for.
    #[error("{}: {message}", path.display())]
    Npy { path: PathBuf, message: String },
    /// Files of one trajectory disagree with each other or with the dataset manifest.
    #[error("{}: {message}", path.display())]
    Mismatch { path: PathBuf, message: String },
    /// A request to the sampler that the data cannot satisfy.
    #[error("sampler: {0}")]
    Sampler(String),
}

impl DataError {
    pub(crate) fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        DataError::Io {
            path: path.into(),
            source,
        }
    }

    pub(crate) fn field(
        path: impl Into<PathBuf>,
        field: impl Into<String>,
        message: impl Into<String>,
    ) -> Self {
        DataError::Field {
            path: path.into(),
            field: field.into(),
            message: message.into(),
        }
    }
}
