//! `pastel.parse` and `pastel.Formula`: a spec parsed against channel names, its horizon, its
//! canonical text, and its exact offline robustness over a NumPy array of samples.

use std::collections::HashSet;
use std::sync::Mutex;

use numpy::{IntoPyArray, PyArray1};
use pastel::ToolFormula;
use pastel_stl::{EvalError, Formula as StlFormula, Trace, robustness};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::{PyList, PyString};

use crate::arrays;
use crate::errors::{eval_error, parse_error};

/// A spec parsed against named channels (the dialect of docs/stl.md), at the command-line
/// tools' capacity (`pastel::TOOL_CAPACITY` nodes: a conjunction of thousands of predicates).
/// Immutable: one formula may be evaluated and monitored from any thread.
#[pyclass(module = "pastel", frozen)]
pub struct Formula {
    /// Boxed: the arena is about 450 KiB.
    pub(crate) formula: Box<ToolFormula>,
    pub(crate) channels: Vec<String>,
    /// The text as given, for errors located in it later (a monitor's unbounded operator).
    pub(crate) text: String,
    /// The evaluation's scratch (a row per node), kept between calls up to [`KEEP`] values: a
    /// fresh one is zero-filled (and faulted in) at every call. Keeping it made `robustness`
    /// on 100,000 samples 1.05–1.5× faster on bench/compare.py's specs (the paper's φ1: 23 ns
    /// a sample against 28; best of 40 calls, 2-core AMD EPYC VM).
    scratch: Mutex<Vec<f64>>,
}

/// What a formula pickles as: `parse` and its arguments.
type Reduced<'py> = (Bound<'py, PyAny>, (String, Vec<String>));

/// Most scratch values a formula keeps between evaluations (32 MiB).
const KEEP: usize = 1 << 22;

impl Formula {
    pub(crate) fn names(&self) -> Vec<&str> {
        self.channels.iter().map(String::as_str).collect()
    }

    /// The width check every evaluation and monitor makes: one column per channel, in the
    /// order of the list the spec was parsed against.
    pub(crate) fn check_width(&self, width: usize, what: &str) -> PyResult<()> {
        if width == self.channels.len() {
            return Ok(());
        }
        Err(PyValueError::new_err(format!(
            "{what} has {width} channels, the formula {} ({}): one column per channel, in \
             that order",
            self.channels.len(),
            self.channels.join(", ")
        )))
    }

    /// ρ(φ, t) for every defined t, computed with the GIL released when other Python threads
    /// run (on NumPy's copy of the samples: see `arrays`).
    fn evaluate(&self, py: Python<'_>, samples: &Bound<'_, PyAny>) -> PyResult<Vec<f64>> {
        let matrix = arrays::matrix(samples, "samples")?;
        let width = matrix.shape()[1];
        self.check_width(width, "samples")?;
        let (formula, kept) = (&*self.formula, &self.scratch);
        matrix
            .compute(py, |values| {
                let trace = Trace::new(values, width)?;
                let needed = robustness::scratch_len(formula, trace.len());
                // Another thread evaluating this formula has the kept buffer: a fresh one.
                let mut fresh = Vec::new();
                let mut guard = kept.try_lock();
                let scratch = match guard.as_deref_mut() {
                    Ok(kept) => kept,
                    Err(_) => &mut fresh,
                };
                if scratch.len() < needed {
                    scratch
                        .try_reserve_exact(needed - scratch.len())
                        .map_err(|_| EvalError::OutOfMemory { needed })?;
                    scratch.resize(needed, 0.0);
                }
                let rho = robustness::evaluate(formula, &trace, &mut scratch[..needed])?;
                let mut out = Vec::new();
                out.try_reserve_exact(rho.len())
                    .map_err(|_| EvalError::OutOfMemory { needed: rho.len() })?;
                out.extend_from_slice(rho);
                if scratch.len() > KEEP {
                    *scratch = Vec::new();
                }
                Ok(out)
            })?
            .map_err(|e| eval_error(e, &self.channels))
    }
}

/// Parses `text` against the channel names `channels` (a sequence of str, one per column of
/// the samples, in order).
///
/// Raises SpecError (a ValueError) with the byte offset, line and column of the first
/// problem; ValueError for no channels or a name given twice.
#[pyfunction]
#[pyo3(signature = (text, channels))]
pub fn parse(py: Python<'_>, text: String, channels: Vec<String>) -> PyResult<Formula> {
    if channels.is_empty() {
        return Err(PyValueError::new_err(
            "channels: at least one name (one per column of the samples)",
        ));
    }
    // A set, not a scan of the names before each: a list of 100,000 names took 8 s.
    let mut seen = HashSet::with_capacity(channels.len());
    for name in &channels {
        if !seen.insert(name.as_str()) {
            return Err(PyValueError::new_err(format!(
                "channels: `{name}` appears twice"
            )));
        }
    }
    let names: Vec<&str> = channels.iter().map(String::as_str).collect();
    let mut formula = Box::new(StlFormula::empty());
    formula
        .load(&text, &names)
        .map_err(|e| parse_error(py, &text, e))?;
    Ok(Formula {
        formula,
        channels,
        text,
        scratch: Mutex::new(Vec::new()),
    })
}

#[pymethods]
impl Formula {
    /// hor(φ): how many samples after t the value ρ(φ, t) reads. A trace of n samples has
    /// ρ(φ, t) for t = 0 .. n − 1 − horizon.
    #[getter]
    fn horizon(&self) -> u32 {
        self.formula.horizon(self.formula.root())
    }

    /// The channel names, in the order the columns of the samples must have.
    #[getter]
    fn channels(&self) -> Vec<String> {
        self.channels.clone()
    }

    /// The spec's text as it was given.
    #[getter]
    fn text(&self) -> &str {
        &self.text
    }

    /// ρ(φ, t) for every t where it is defined, t = 0 .. n − 1 − horizon, from `samples`,
    /// an array `[n, channels]` (aligned C-contiguous float64: read in place, the GIL held,
    /// when no other Python thread runs; otherwise, and for anything else that converts safely
    /// to float64, copied once by NumPy and computed with the GIL released). Empty when
    /// n <= horizon.
    ///
    /// Raises ValueError for another shape, a NaN or infinite value (naming its sample and
    /// channel) or a masked array with masked values; TypeError for values that are not real
    /// numbers; MemoryError for a trace too long to evaluate.
    fn robustness<'py>(
        &self,
        py: Python<'py>,
        samples: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        Ok(self.evaluate(py, samples)?.into_pyarray(py))
    }

    /// Whether `samples` satisfy φ: ρ(φ, 0) > 0 (0 does not satisfy).
    ///
    /// Raises as `robustness`, and ValueError when ρ(φ, 0) is undefined (fewer than
    /// horizon + 1 samples).
    fn satisfied(&self, py: Python<'_>, samples: &Bound<'_, PyAny>) -> PyResult<bool> {
        match self.evaluate(py, samples)?.first() {
            Some(&rho) => Ok(rho > 0.0),
            None => Err(PyValueError::new_err(format!(
                "ρ(φ, 0) needs {} samples (the horizon plus one)",
                u64::from(self.horizon()) + 1
            ))),
        }
    }

    /// The canonical text: `parse(str(f), f.channels)` is the same formula.
    fn __str__(&self) -> String {
        self.formula.display(&self.names()).to_string()
    }

    /// Pickles as `parse(text, channels)`: the same formula in another process.
    fn __reduce__<'py>(&self, py: Python<'py>) -> PyResult<Reduced<'py>> {
        let parse = py.import("pastel._pastel")?.getattr("parse")?;
        Ok((parse, (self.text.clone(), self.channels.clone())))
    }

    /// Immutable: a copy is the formula itself.
    fn __copy__(slf: Py<Self>) -> Py<Self> {
        slf
    }

    #[pyo3(signature = (_memo, /))]
    fn __deepcopy__(slf: Py<Self>, _memo: &Bound<'_, PyAny>) -> Py<Self> {
        slf
    }

    fn __repr__(&self, py: Python<'_>) -> PyResult<String> {
        let text = PyString::new(py, &self.__str__()).repr()?;
        let channels = PyList::new(py, &self.channels)?.repr()?;
        Ok(format!("pastel.parse({text}, {channels})"))
    }
}
