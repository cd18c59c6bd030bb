//! tether's errors as Python exceptions: bad input is a `ValueError` (a missing key a
//! `KeyError`), a solve or smoother update that fails is a `tether.SolveError`, an unreadable
//! file a `tether.LoadError` (an `OSError` when the file cannot be opened).

use pyo3::create_exception;
use pyo3::exceptions::{PyException, PyKeyError, PyOSError, PyValueError};
use pyo3::prelude::*;
use tether::graph::{GraphError, Key};

create_exception!(
    tether,
    SolveError,
    PyException,
    "A solve, marginal or smoother update that failed; nothing was changed."
);
create_exception!(
    tether,
    LoadError,
    PyValueError,
    "A file that is not a valid graph file (the message names the file, line and column)."
);

/// `KeyError("x17: …")`.
pub fn key_error(key: u64, what: &str) -> PyErr {
    PyKeyError::new_err(format!("{} {what}", Key(key)))
}

/// A graph edit refused: an unknown variable is a `KeyError`, the rest `ValueError`s.
pub fn graph_error(e: GraphError) -> PyErr {
    match e {
        GraphError::UnknownVariable(k) => key_error(k.0, "has no value"),
        GraphError::UnknownFactor(_) => PyKeyError::new_err(e.to_string()),
        GraphError::InvalidInformation { .. } => PyValueError::new_err(e.to_string()),
    }
}

/// A failed solve or update.
pub fn solve_error(e: impl std::fmt::Display) -> PyErr {
    SolveError::new_err(e.to_string())
}

/// A failed load: the file cannot be opened (`OSError`) or is not valid (`LoadError`).
pub fn load_error(e: tether::io::LoadError) -> PyErr {
    match e {
        tether::io::LoadError::Io { .. } => PyOSError::new_err(e.to_string()),
        _ => LoadError::new_err(e.to_string()),
    }
}
