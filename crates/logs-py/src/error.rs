//! Core errors → the Python classes of `logs.errors` (one mapping, used everywhere in the bindings).

use pyo3::exceptions::{PyFileNotFoundError, PyOSError};
use pyo3::prelude::*;

/// An instance of `logs.errors.<class_name>` with `message`.
pub fn logs_error(py: Python<'_>, class_name: &str, message: String) -> PyErr {
    match py.import("logs.errors").and_then(|m| m.getattr(class_name)) {
        Ok(class) => match class.call1((message.clone(),)) {
            Ok(instance) => PyErr::from_value(instance),
            Err(err) => err,
        },
        // The package is always importable when the extension is; keep the message if it is not.
        Err(_) => pyo3::exceptions::PyValueError::new_err(message),
    }
}

pub fn input_error(py: Python<'_>, message: String) -> PyErr {
    logs_error(py, "InputError", message)
}

/// Map a core error: bad input → `InputError`, malformed file → `MapFormatError`, missing file →
/// `FileNotFoundError`, other I/O → `OSError`.
pub fn to_py(py: Python<'_>, err: logs_core::Error) -> PyErr {
    match err {
        logs_core::Error::Input(message) => input_error(py, message),
        logs_core::Error::Format { .. } => logs_error(py, "MapFormatError", err.to_string()),
        logs_core::Error::Io { ref source, .. } if source.kind() == std::io::ErrorKind::NotFound => {
            PyFileNotFoundError::new_err(err.to_string())
        }
        logs_core::Error::Io { .. } => PyOSError::new_err(err.to_string()),
    }
}

/// `Result<T, logs_core::Error>` → `PyResult<T>`.
pub trait IntoPyResult<T> {
    fn py_err(self, py: Python<'_>) -> PyResult<T>;
}

impl<T> IntoPyResult<T> for logs_core::Result<T> {
    fn py_err(self, py: Python<'_>) -> PyResult<T> {
        self.map_err(|e| to_py(py, e))
    }
}
