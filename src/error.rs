//! The facade's error type: everything a command-line run can report.

use std::fmt;
use std::path::PathBuf;

use pastel_stl::{Caret, EvalError, MonitorError, ParseError};

/// An error from reading files, parsing a spec or evaluating it.
#[derive(Debug)]
#[non_exhaustive]
pub enum Error {
    /// A file could not be read.
    Io {
        /// The file.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// A malformed CSV signal.
    Signal {
        /// 1-based line of the CSV text, when known.
        line: Option<u64>,
        /// What is wrong.
        message: String,
    },
    /// A malformed spec; `rendered` quotes the line with a caret.
    Spec {
        /// The positioned parse error.
        error: ParseError,
        /// The error shown against its source text.
        rendered: String,
    },
    /// Evaluation failed.
    Eval(EvalError),
    /// The online monitor rejected the spec or a sample; `rendered` adds the spec line for
    /// positioned errors.
    Monitor {
        /// The monitor's error.
        error: MonitorError,
        /// The error, with a caret under the operator where it has a position.
        rendered: String,
    },
}

impl Error {
    pub(crate) fn signal(line: Option<u64>, message: impl Into<String>) -> Self {
        Error::Signal {
            line,
            message: message.into(),
        }
    }
}

impl Error {
    pub(crate) fn monitor(error: MonitorError, spec: &str) -> Self {
        let rendered = match error {
            MonitorError::Unbounded { offset, .. } => {
                format!("{error} {}", Caret::new(spec, offset, 1))
            }
            _ => error.to_string(),
        };
        Error::Monitor { error, rendered }
    }
}

impl fmt::Display for Error {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Error::Io { path, source } => write!(f, "cannot read {}: {source}", path.display()),
            Error::Signal {
                line: Some(line),
                message,
            } => write!(f, "signal, line {line}: {message}"),
            Error::Signal {
                line: None,
                message,
            } => write!(f, "signal: {message}"),
            Error::Spec { rendered, .. } => write!(f, "spec: {rendered}"),
            Error::Eval(e) => write!(f, "evaluation: {e}"),
            Error::Monitor { rendered, .. } => write!(f, "monitor: {rendered}"),
        }
    }
}

impl std::error::Error for Error {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            Error::Io { source, .. } => Some(source),
            Error::Spec { error, .. } => Some(error),
            Error::Eval(e) => Some(e),
            Error::Monitor { error, .. } => Some(error),
            Error::Signal { .. } => None,
        }
    }
}

impl From<EvalError> for Error {
    fn from(e: EvalError) -> Self {
        Error::Eval(e)
    }
}
