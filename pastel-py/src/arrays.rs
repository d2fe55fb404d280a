//! Arrays in from Python. A C-contiguous, aligned `float64` NumPy array is read where it lies
//! (no copy) when no other Python thread runs; anything else NumPy can turn into `float64`
//! without losing what it means (`float32`, integers, booleans, lists, strided, transposed or
//! misaligned views, the other byte order) is copied once by NumPy; the rest (complex, strings,
//! objects) is a `TypeError`, a masked array with masked values, a wrong number of dimensions
//! or of values a `ValueError`. Nothing here can panic.
//!
//! **Who may write to the samples meanwhile.** rust-numpy's borrow tracking (`try_readonly`)
//! only keeps *Rust* borrows apart: Python code, and NumPy's own loops, write to an array
//! whatever Rust has borrowed. So a computation never reads the caller's memory without the
//! GIL: [`matrix`] reads an array in place only when no other Python thread exists (the
//! computation then keeps the GIL, [`Matrix::compute`]; there is no thread to give it to, and
//! none can start meanwhile), and otherwise has NumPy copy it first, under the GIL, so that the
//! computation that runs with the GIL released reads memory no Python code can reach.

use numpy::{
    PyArray1, PyArray2, PyArrayMethods, PyReadonlyArray2, PyUntypedArray, PyUntypedArrayMethods,
};
use pyo3::exceptions::{PyMemoryError, PyTypeError, PyValueError};
use pyo3::prelude::*;
use pyo3::sync::PyOnceLock;
use pyo3::types::{PyDict, PyList, PyTuple};

/// Samples `[n, m]` as float64, and whether they are the caller's own memory.
pub struct Matrix<'py> {
    view: PyReadonlyArray2<'py, f64>,
    /// Read in place: the caller's array (only when no other Python thread runs).
    in_place: bool,
}

impl Matrix<'_> {
    /// `[n, m]`.
    pub fn shape(&self) -> [usize; 2] {
        let shape = self.view.shape();
        [shape[0], shape[1]]
    }

    /// The values, row-major.
    ///
    /// # Errors
    /// None expected: the array is C-contiguous and aligned (as `matrix` made it).
    pub fn values(&self) -> PyResult<&[f64]> {
        Ok(self.view.as_slice()?)
    }

    /// `f` over the values: with the GIL released when they are a private copy, with the GIL
    /// held when they are the caller's own memory (then no other Python thread exists to run).
    ///
    /// # Errors
    /// As [`Matrix::values`].
    pub fn compute<T: Send>(
        &self,
        py: Python<'_>,
        f: impl Send + FnOnce(&[f64]) -> T,
    ) -> PyResult<T> {
        let values = self.values()?;
        Ok(if self.in_place {
            f(values)
        } else {
            py.detach(|| f(values))
        })
    }
}

/// Whether a Python thread other than the main one runs (`_thread._count()`; true when it
/// cannot be known, the choice that is always sound: a copy).
fn other_threads(py: Python<'_>) -> bool {
    static COUNT: PyOnceLock<Py<PyAny>> = PyOnceLock::new();
    COUNT
        .import(py, "_thread", "_count")
        .and_then(|count| count.call0())
        .and_then(|n| n.extract::<usize>())
        .map_or(true, |n| n > 0)
}

/// A `ValueError` for a NumPy masked array with masked values (NumPy's conversion would read
/// the values under the mask as if they were samples). Plain arrays pass at once.
fn unmasked(obj: &Bound<'_, PyAny>, what: &str) -> PyResult<()> {
    static MASKED: PyOnceLock<Py<PyAny>> = PyOnceLock::new();
    static IS_MASKED: PyOnceLock<Py<PyAny>> = PyOnceLock::new();
    let py = obj.py();
    // A plain ndarray, list or tuple is not masked: no import, no call.
    if obj.get_type().is(py.get_type::<PyUntypedArray>())
        || obj.cast::<PyList>().is_ok()
        || obj.cast::<PyTuple>().is_ok()
        || !obj.hasattr("mask")?
    {
        return Ok(());
    }
    let masked = MASKED.import(py, "numpy.ma", "MaskedArray")?;
    let is_masked = IS_MASKED.import(py, "numpy.ma", "is_masked")?;
    if obj.is_instance(masked)? && is_masked.call1((obj,))?.is_truthy()? {
        return Err(PyValueError::new_err(format!(
            "{what} is a masked array with masked values: fill them (`.filled(...)`) or drop \
             their rows; the values under a mask are not samples"
        )));
    }
    Ok(())
}

/// `obj` as a `[n, m]` float64 array, named `what` in errors: read in place (C-contiguous,
/// aligned float64, and no other Python thread) or copied once by NumPy (see the module).
///
/// # Errors
/// As the module says.
pub fn matrix<'py>(obj: &Bound<'py, PyAny>, what: &str) -> PyResult<Matrix<'py>> {
    unmasked(obj, what)?;
    let py = obj.py();
    if let Ok(array) = obj.cast::<PyArray2<f64>>()
        && array.is_c_contiguous()
        && array.is_aligned()
        && !other_threads(py)
        && let Ok(view) = array.try_readonly()
    {
        return Ok(Matrix {
            view,
            in_place: true,
        });
    }
    let array = converted(obj, what)?;
    if array.ndim() != 2 {
        return Err(PyValueError::new_err(format!(
            "{what} must be a 2-D array [samples, channels], got shape {:?}{}",
            array.shape(),
            if array.ndim() == 1 {
                " (one channel: reshape(-1, 1); one sample: reshape(1, -1))"
            } else {
                ""
            }
        )));
    }
    Ok(Matrix {
        view: array.cast_into::<PyArray2<f64>>()?.try_readonly()?,
        in_place: false,
    })
}

/// `obj`, a sequence of numbers, into `out` (cleared first), named `what` in errors. Lists and
/// tuples are read item by item and a 1-D float64 array as a slice, without NumPy's
/// conversion: this is the per-sample path of the monitor and the planner.
///
/// # Errors
/// As the module says.
pub fn vector_into(obj: &Bound<'_, PyAny>, what: &str, out: &mut Vec<f64>) -> PyResult<()> {
    out.clear();
    let item = |i: usize, v: Bound<'_, PyAny>| {
        v.extract::<f64>()
            .map_err(|e| named(v.py(), e, &format!("{what}[{i}] is not a real number")))
    };
    if let Ok(list) = obj.cast::<PyList>() {
        for (i, v) in list.iter().enumerate() {
            out.push(item(i, v)?);
        }
        return Ok(());
    }
    if let Ok(tuple) = obj.cast::<PyTuple>() {
        for (i, v) in tuple.iter().enumerate() {
            out.push(item(i, v)?);
        }
        return Ok(());
    }
    unmasked(obj, what)?;
    if let Ok(array) = obj.cast::<PyArray1<f64>>()
        && let Ok(view) = array.try_readonly()
        && let Ok(values) = view.as_slice()
    {
        out.extend_from_slice(values);
        return Ok(());
    }
    let array = converted(obj, what)?;
    if array.ndim() != 1 {
        return Err(PyValueError::new_err(format!(
            "{what} must be a 1-D sequence of numbers, got shape {:?}",
            array.shape()
        )));
    }
    let view = array.cast_into::<PyArray1<f64>>()?.try_readonly()?;
    out.extend_from_slice(view.as_slice()?);
    Ok(())
}

/// `obj`, `len` numbers exactly, named `what` (its layout `layout` in the error).
///
/// # Errors
/// As [`vector_into`], and a `ValueError` for another count.
pub fn fixed<const N: usize>(
    obj: &Bound<'_, PyAny>,
    what: &str,
    layout: &str,
) -> PyResult<[f64; N]> {
    let mut values = Vec::with_capacity(N);
    vector_into(obj, what, &mut values)?;
    <[f64; N]>::try_from(values.as_slice()).map_err(|_| {
        PyValueError::new_err(format!(
            "{what} must hold {N} numbers {layout}, got {}",
            values.len()
        ))
    })
}

/// NumPy's own conversion: `numpy.asarray(obj).astype(float64, order="C", casting="safe")`,
/// always a copy (`astype` copies; `asarray` gives a base-class array, so no subclass hook
/// sees the copy), C-contiguous and aligned, referenced by no one else; its errors keep their
/// type, prefixed with `what`.
fn converted<'py>(obj: &Bound<'py, PyAny>, what: &str) -> PyResult<Bound<'py, PyUntypedArray>> {
    let py = obj.py();
    let prefixed = |e: PyErr| named(py, e, what);
    let numpy = py.import("numpy")?;
    let array = numpy.call_method1("asarray", (obj,)).map_err(prefixed)?;
    let options = PyDict::new(py);
    options.set_item("order", "C")?;
    options.set_item("casting", "safe")?;
    let array = array
        .call_method("astype", ("float64",), Some(&options))
        .map_err(prefixed)?;
    Ok(array.cast_into::<PyUntypedArray>()?)
}

/// `error` with `what` before its message, as the same built-in exception (TypeError,
/// ValueError, MemoryError); any other exception as it is.
fn named(py: Python<'_>, error: PyErr, what: &str) -> PyErr {
    let message = format!("{what}: {}", error.value(py));
    if error.is_instance_of::<PyTypeError>(py) {
        PyTypeError::new_err(message)
    } else if error.is_instance_of::<PyMemoryError>(py) {
        PyMemoryError::new_err(message)
    } else if error.is_instance_of::<PyValueError>(py) {
        PyValueError::new_err(message)
    } else {
        error
    }
}
