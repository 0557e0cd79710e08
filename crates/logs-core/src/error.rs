//! The error type for everything a caller can get wrong (bad shapes, values, files).
//! Internal invariants use `assert!`; user-caused problems are always an `Error`, never a panic.

use std::fmt;

#[derive(Debug)]
pub enum Error {
    /// An argument has the wrong size or an impossible value.
    Input(String),
    /// A file could not be read or written.
    Io { path: String, source: std::io::Error },
    /// A file was read but its content is malformed.
    Format { path: String, message: String },
}

pub type Result<T> = std::result::Result<T, Error>;

impl fmt::Display for Error {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Error::Input(message) => write!(f, "{message}"),
            Error::Io { path, source } => write!(f, "{path}: {source}"),
            Error::Format { path, message } => write!(f, "{path}: {message}"),
        }
    }
}

impl std::error::Error for Error {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            Error::Io { source, .. } => Some(source),
            _ => None,
        }
    }
}

/// Shorthand for an `Error::Input` with a formatted message.
#[macro_export]
macro_rules! input_error {
    ($($arg:tt)*) => { $crate::error::Error::Input(format!($($arg)*)) };
}
