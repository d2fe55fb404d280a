//! The facade's error type: everything a command-line run can report.

use std::fmt;
use std::path::PathBuf;

use pastel_stl::{EvalError, ParseError};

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
}

impl Error {
    pub(crate) fn signal(line: Option<u64>, message: impl Into<String>) -> Self {
        Error::Signal {
            line,
            message: message.into(),
        }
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
        }
    }
}

impl std::error::Error for Error {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            Error::Io { source, .. } => Some(source),
            Error::Spec { error, .. } => Some(error),
            Error::Eval(e) => Some(e),
            Error::Signal { .. } => None,
        }
    }
}

impl From<EvalError> for Error {
    fn from(e: EvalError) -> Self {
        Error::Eval(e)
    }
}
