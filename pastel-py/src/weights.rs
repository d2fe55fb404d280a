//! A native weight file (`models/pastel.pstw`) from a path or from bytes, checked by
//! `pastel-rt`'s reader before anything borrows it.

use std::path::PathBuf;

use pastel_rt::weights::{AlignedBytes, ModelKind, Weights};
use pyo3::exceptions::PyTypeError;
use pyo3::prelude::*;
use pyo3::types::PyBytes;

use crate::errors::{WeightsError, read_limited};

/// Largest weight file read: the committed PASTEL is 5.3 MB; this stops a path to a device
/// or a stray huge file before it fills the memory.
const MAX_WEIGHT_BYTES: usize = 1 << 30;

/// A checked weight file, 8-byte aligned as the reader borrows it in place.
pub struct File {
    pub bytes: AlignedBytes,
    pub kind: ModelKind,
}

/// `obj`: the path of a weight file (str or os.PathLike), or its bytes.
///
/// # Errors
/// OSError for a file that cannot be read, WeightsError for one that is not a weight file
/// (the reader's reason: bad magic, unknown version, truncated, checksum, ...), TypeError for
/// anything else.
pub fn read(obj: &Bound<'_, PyAny>) -> PyResult<File> {
    let (bytes, name) = if let Ok(bytes) = obj.cast::<PyBytes>() {
        (
            AlignedBytes::new(bytes.as_bytes()),
            "the weight bytes".to_owned(),
        )
    } else if let Ok(path) = obj.extract::<PathBuf>() {
        let bytes = read_limited(&path, MAX_WEIGHT_BYTES, "a weight file")?;
        (AlignedBytes::new(&bytes), path.display().to_string())
    } else {
        return Err(PyTypeError::new_err(
            "weights must be the path of a .pstw file (str or os.PathLike) or its bytes",
        ));
    };
    let kind = Weights::parse(bytes.as_bytes())
        .map_err(|e| WeightsError::new_err(format!("{name}: {e}")))?
        .header()
        .kind;
    Ok(File { bytes, kind })
}

/// The model's name as the rollout example's records write it.
pub fn model_name(kind: ModelKind) -> &'static str {
    match kind {
        ModelKind::Pastel => "pastel",
        ModelKind::Pact => "pact",
    }
}
