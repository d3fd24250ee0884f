//! Errors of the file format: every problem carries the JSON path it was found at.

use std::fmt;
use std::path::PathBuf;

/// One problem found in a model file: where (a JSON path such as
/// `transitions[3].to[1].prob`, and for parse errors the line and column) and why.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Problem {
    /// JSON path of the offending value, e.g. `transitions[3].to[1].prob`; empty for the
    /// document as a whole.
    pub path: String,
    /// `(line, column)` in the source text, 1-based, when known (parse errors).
    pub location: Option<(usize, usize)>,
    /// What is wrong, in words a user can act on.
    pub message: String,
}

impl Problem {
    /// A problem at `path` without a source location.
    pub fn new(path: impl Into<String>, message: impl Into<String>) -> Self {
        Self {
            path: path.into(),
            location: None,
            message: message.into(),
        }
    }
}

impl fmt::Display for Problem {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let path = if self.path.is_empty() {
            "(document)"
        } else {
            &self.path
        };
        match self.location {
            Some((line, column)) => {
                write!(f, "{path} (line {line}, column {column}): {}", self.message)
            }
            None => write!(f, "{path}: {}", self.message),
        }
    }
}

/// Why a model file could not be read, parsed or validated.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum FormatError {
    /// The file could not be read.
    #[error("cannot read {}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The operating system's reason.
        source: std::io::Error,
    },
    /// The text is not JSON, or does not have the shape of a model file (a wrong type, an
    /// unknown or missing field). Serde stops at the first such problem.
    #[error("{0}")]
    Parse(Problem),
    /// The file parses but describes an invalid model; every problem found is listed.
    #[error("{}", list(.0))]
    Invalid(Vec<Problem>),
}

fn list(problems: &[Problem]) -> String {
    let mut out = format!(
        "{} problem{} found:",
        problems.len(),
        if problems.len() == 1 { "" } else { "s" }
    );
    for p in problems {
        out.push_str("\n  ");
        out.push_str(&p.to_string());
    }
    out
}

impl FormatError {
    /// Every problem this error stands for (empty for an I/O error).
    pub fn problems(&self) -> &[Problem] {
        match self {
            FormatError::Io { .. } => &[],
            FormatError::Parse(p) => std::slice::from_ref(p),
            FormatError::Invalid(ps) => ps,
        }
    }
}
