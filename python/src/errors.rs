//! Failures of the native calls and the Python exceptions they raise (the classes live in
//! `parasdm/errors.py`, one per [`ErrorCategory`], and `ModelError` for bad files).

use parasdm::format::FormatError;
use parasdm::{Error, ErrorCategory};
use pyo3::exceptions::{PyFileNotFoundError, PyOSError};
use pyo3::prelude::*;
use pyo3::types::PyDict;

/// Why a native call failed; turned into a Python exception once the GIL is held again.
#[derive(Debug)]
pub enum Failure {
    /// A model file could not be read, parsed or validated.
    Format(FormatError),
    /// The engine refused the model, the settings or the call, or the solve failed.
    Engine(Error),
    /// An argument the engine never sees is wrong (an unknown method name, a kind of file a
    /// call does not support).
    Usage(String),
}

impl From<FormatError> for Failure {
    fn from(e: FormatError) -> Self {
        Failure::Format(e)
    }
}

impl From<Error> for Failure {
    fn from(e: Error) -> Self {
        Failure::Engine(e)
    }
}

/// The class `parasdm.errors.<name>`.
fn class<'py>(py: Python<'py>, name: &str) -> PyResult<Bound<'py, PyAny>> {
    py.import("parasdm.errors")?.getattr(name)
}

/// A problem as the dict `{"path", "message", "line", "column"}` of `ModelError.problems`.
fn problem_dict<'py>(
    py: Python<'py>,
    path: &str,
    message: &str,
    location: Option<(usize, usize)>,
) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("path", path)?;
    d.set_item("message", message)?;
    d.set_item("line", location.map(|l| l.0))?;
    d.set_item("column", location.map(|l| l.1))?;
    Ok(d)
}

impl Failure {
    /// The Python exception of this failure.
    pub fn into_pyerr(self, py: Python<'_>) -> PyErr {
        self.raise(py).unwrap_or_else(|e| e)
    }

    fn raise(self, py: Python<'_>) -> PyResult<PyErr> {
        let (name, message, problems) = match self {
            Failure::Format(FormatError::Io { path, source }) => {
                let message = format!("cannot read {}: {source}", path.display());
                return Ok(if source.kind() == std::io::ErrorKind::NotFound {
                    PyFileNotFoundError::new_err(message)
                } else {
                    PyOSError::new_err(message)
                });
            }
            Failure::Format(e) => {
                let problems = e
                    .problems()
                    .iter()
                    .map(|p| problem_dict(py, &p.path, &p.message, p.location))
                    .collect::<PyResult<Vec<_>>>()?;
                ("ModelError", e.to_string(), Some(problems))
            }
            Failure::Engine(e) => {
                let message = e.to_string();
                match e.category() {
                    ErrorCategory::Model => {
                        let problem = problem_dict(py, "", &message, None)?;
                        ("ModelError", message, Some(vec![problem]))
                    }
                    ErrorCategory::Settings => ("SettingsError", message, None),
                    ErrorCategory::Usage => ("UsageError", message, None),
                    ErrorCategory::Divergence => ("DivergenceError", message, None),
                    ErrorCategory::NotConverged => ("NotConvergedError", message, None),
                    _ => ("ParasdmError", message, None),
                }
            }
            Failure::Usage(message) => ("UsageError", message, None),
        };
        let class = class(py, name)?;
        let instance = match problems {
            Some(problems) => class.call1((message, problems))?,
            None => class.call1((message,))?,
        };
        Ok(PyErr::from_value(instance))
    }
}

/// Runs `f` with the GIL released and raises its failure as a Python exception.
pub fn detached<T: Send>(
    py: Python<'_>,
    f: impl FnOnce() -> Result<T, Failure> + Send,
) -> PyResult<T> {
    py.detach(f).map_err(|e| e.into_pyerr(py))
}

/// A value of a serde enum of the engine (`"policy_iteration"`, `"fast"`) from its name.
pub fn parse_name<T: serde::de::DeserializeOwned>(what: &str, name: &str) -> Result<T, Failure> {
    serde_json::from_value(serde_json::Value::String(name.to_string()))
        .map_err(|e| Failure::Usage(format!("unknown {what} `{name}`: {e}")))
}
