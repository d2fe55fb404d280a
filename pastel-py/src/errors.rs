//! Every Rust error as a Python exception, never a crash of the interpreter: spec text that
//! does not parse → [`SpecError`] (a `ValueError`) with its byte offset, line and column; a file
//! that is not a weight file → [`WeightsError`]; a scenario file that breaks a rule →
//! [`ScenarioError`] (both `ValueError`s); a file that cannot be read → the `OSError` subclass
//! its errno names (`FileNotFoundError`, `PermissionError`, ...).

use std::path::Path;

use pastel_stl::ParseError;
use pyo3::create_exception;
use pyo3::exceptions::{PyMemoryError, PyOSError, PyValueError};
use pyo3::prelude::*;

create_exception!(
    pastel,
    SpecError,
    PyValueError,
    "A spec that does not parse, or that this use cannot take (an unbounded operator for a \
     monitor, a spec looking past the episode). `offset` is the byte of the spec's text where \
     the problem is, `line` and `column` (1-based, the column in characters) the same place; \
     all three are None for a problem of the whole spec."
);
create_exception!(
    pastel,
    WeightsError,
    PyValueError,
    "A file that is not a PASTEL weight file (.pstw): a bad magic, a format version this reader \
     does not know, a truncated file, a checksum that does not match, a malformed header."
);
create_exception!(
    pastel,
    ScenarioError,
    PyValueError,
    "A scenario file that is not TOML of the scenario's shape, or breaks one of its rules (the \
     message names the field)."
);

/// Where a spec error is in its text: the byte, and the line and column (1-based, the column
/// in characters) that `pastel_stl::Caret` shows for it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Place {
    pub offset: usize,
    pub line: usize,
    pub column: usize,
}

impl Place {
    /// Byte `offset` of `source` (clamped to the text and to a character boundary, as
    /// `Caret::new` clamps it).
    pub fn of(source: &str, offset: usize) -> Place {
        let mut offset = offset.min(source.len());
        while !source.is_char_boundary(offset) {
            offset -= 1;
        }
        let line_start = source[..offset].rfind('\n').map_or(0, |i| i + 1);
        Place {
            offset,
            line: source[..line_start].matches('\n').count() + 1,
            column: source[line_start..offset].chars().count() + 1,
        }
    }
}

/// A [`SpecError`] with `message`, at `place` when it has one.
pub fn spec_error(py: Python<'_>, message: String, place: Option<Place>) -> PyErr {
    let err = SpecError::new_err(message);
    let value = err.value(py);
    let set = |name: &str, v: Option<usize>| value.setattr(name, v);
    let attributes = set("offset", place.map(|p| p.offset))
        .and_then(|()| set("line", place.map(|p| p.line)))
        .and_then(|()| set("column", place.map(|p| p.column)));
    match attributes {
        Ok(()) => err,
        Err(e) => e,
    }
}

/// A parse error of `source`, shown against it with a caret (the CLI's rendering).
pub fn parse_error(py: Python<'_>, source: &str, error: ParseError) -> PyErr {
    let message = error.with_source(source).to_string();
    spec_error(py, message, Some(Place::of(source, error.offset)))
}

/// The `OSError` for a file that could not be read: `OSError(errno, strerror, filename)`, which
/// Python turns into the subclass of the errno (`FileNotFoundError` for ENOENT).
pub fn io_error(path: &Path, error: &std::io::Error) -> PyErr {
    let filename = path.display().to_string();
    let text = error.to_string();
    let strerror = text.split(" (os error").next().unwrap_or(&text).to_owned();
    match error.raw_os_error() {
        Some(errno) => PyOSError::new_err((errno, strerror, filename)),
        None => PyOSError::new_err(format!("{filename}: {text}")),
    }
}

/// A file's bytes, at most `limit` of them (`what` names the file in the error), through
/// `pastel_export::data::file::read_limited`: a path to a device that never ends, or to a file
/// far larger than any of its kind, is a ValueError before it fills the memory; a file that
/// cannot be read is the errno's OSError.
pub fn read_limited(path: &Path, limit: usize, what: &str) -> PyResult<Vec<u8>> {
    pastel_export::data::file::read_limited(path, limit, what).map_err(|e| match e {
        pastel_export::Error::Io { path, source } => io_error(&path, &source),
        other => PyValueError::new_err(other.to_string()),
    })
}

/// An evaluation error of `pastel-stl` on samples whose channels are `channels`.
pub fn eval_error(error: pastel_stl::EvalError, channels: &[String]) -> PyErr {
    use pastel_stl::EvalError;
    match error {
        EvalError::NonFinite { sample, channel } => PyValueError::new_err(format!(
            "samples[{sample}, {channel}] (channel `{}`) is NaN or infinite: every value must \
             be finite",
            channels.get(channel).map_or("?", String::as_str)
        )),
        EvalError::OutOfMemory { needed } => PyMemoryError::new_err(format!(
            "cannot allocate the {needed} values the evaluation needs"
        )),
        e => PyValueError::new_err(e.to_string()),
    }
}
