//! `pastel.Monitor`: the online monitor of `pastel-stl`, one sample at a time in fixed memory,
//! each push answered with a `pastel.Verdict` (the value of ρ newly determined, with its time,
//! and sound bounds on ρ(φ, 0)).

use numpy::IntoPyArray;
use pastel::ONLINE_BUFFER;
use pastel::TOOL_CAPACITY;
use pastel_stl::{Caret, MonitorError};
use pyo3::exceptions::{PyMemoryError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::PyDict;

use crate::arrays;
use crate::errors::{Place, spec_error};
use crate::formula::Formula;
use crate::stack::{big_stack, has_room};

/// The command-line tools' online monitor (`pastel::online_robustness`): their formulas,
/// windows up to about 30,000 samples wide.
type Online = pastel_stl::Monitor<f64, TOOL_CAPACITY, ONLINE_BUFFER>;

/// What one push learned.
#[pyclass(module = "pastel", frozen, get_all)]
#[derive(Clone, Copy, Debug)]
pub struct Verdict {
    /// Index of the sample just pushed (0 for the first).
    step: usize,
    /// The time t whose ρ(φ, t) this sample determined (step − horizon), or None before
    /// `horizon` samples have been pushed.
    time: Option<usize>,
    /// ρ(φ, time), equal to the offline value; None with `time`.
    robustness: Option<f64>,
    /// A lower bound on ρ(φ, 0) given the samples so far (−inf while unknown).
    lower: f64,
    /// An upper bound on ρ(φ, 0) (+inf while unknown); lower == upper once step >= horizon.
    upper: f64,
}

#[pymethods]
impl Verdict {
    /// Satisfied whatever comes next: lower > 0.
    #[getter]
    fn secured(&self) -> bool {
        self.lower > 0.0
    }

    /// Violated whatever comes next: upper <= 0 (robustness 0 does not satisfy).
    #[getter]
    fn lost(&self) -> bool {
        self.upper <= 0.0
    }

    fn __repr__(&self) -> String {
        let opt = |v: Option<String>| v.unwrap_or_else(|| "None".into());
        format!(
            "Verdict(step={}, time={}, robustness={}, lower={}, upper={})",
            self.step,
            opt(self.time.map(|t| t.to_string())),
            opt(self.robustness.map(float)),
            float(self.lower),
            float(self.upper)
        )
    }
}

/// A float as Python writes it (`inf`, `-inf`, `1.0`).
fn float(v: f64) -> String {
    if v.is_infinite() {
        (if v > 0.0 { "inf" } else { "-inf" }).into()
    } else {
        format!("{v:?}")
    }
}

/// The online monitor of a formula: push one sample per tick; memory fixed at construction.
#[pyclass(module = "pastel")]
pub struct Monitor {
    /// About 1.8 MiB: on the heap.
    monitor: Box<Online>,
    channels: Vec<String>,
    /// The sample being pushed (reused: no allocation per push).
    sample: Vec<f64>,
}

impl Monitor {
    /// A monitor error as a Python exception: the sample's own problems name it.
    fn push_error(&self, error: MonitorError) -> PyErr {
        match error {
            MonitorError::NonFinite { sample, channel } => PyValueError::new_err(format!(
                "sample {sample}, channel `{}` is NaN or infinite: every value must be finite \
                 (the monitor is unchanged)",
                self.channels.get(channel).map_or("?", String::as_str)
            )),
            e => PyValueError::new_err(format!("{e} (the monitor is unchanged)")),
        }
    }

    fn verdict(v: pastel_stl::Verdict<f64>) -> Verdict {
        Verdict {
            step: v.step,
            time: v.robustness.map(|(t, _)| t),
            robustness: v.robustness.map(|(_, r)| r),
            lower: v.bounds.lo,
            upper: v.bounds.hi,
        }
    }
}

#[pymethods]
impl Monitor {
    /// A monitor for `formula` (a pastel.Formula).
    ///
    /// Raises SpecError (located) for an operator with an unbounded interval, whose value is
    /// never determined online; ValueError for windows longer than the monitor's buffer.
    #[new]
    fn new(py: Python<'_>, formula: &Bound<'_, Formula>) -> PyResult<Self> {
        let formula = formula.get();
        // On a stack of its own off the main thread: building the monitor overflowed a
        // thread of 128 KiB, musl's default (see `stack`).
        let monitor = big_stack(has_room(py), || {
            let mut monitor = Box::new(Online::empty());
            monitor.load(&formula.formula).map(|()| monitor)
        })?
        .map_err(|e| match e {
            MonitorError::Unbounded { offset, .. } => {
                let text = &formula.text;
                spec_error(
                    py,
                    format!("{e} {}", Caret::new(text, offset, 1)),
                    Some(Place::of(text, offset)),
                )
            }
            e => PyValueError::new_err(format!(
                "{e}: windows this long are for offline robustness (Formula.robustness)"
            )),
        })?;
        Ok(Monitor {
            monitor,
            channels: formula.channels.clone(),
            sample: Vec::with_capacity(formula.channels.len()),
        })
    }

    /// Takes the next sample, one value per channel in the formula's order (a list, a tuple
    /// or a 1-D array), and returns the Verdict.
    ///
    /// Raises ValueError for another count or a NaN or infinite value; the monitor is then
    /// unchanged.
    fn push(&mut self, sample: &Bound<'_, PyAny>) -> PyResult<Verdict> {
        arrays::vector_into(sample, "sample", &mut self.sample)?;
        if self.sample.len() != self.channels.len() {
            return Err(PyValueError::new_err(format!(
                "sample has {} values, the formula {} channels ({})",
                self.sample.len(),
                self.channels.len(),
                self.channels.join(", ")
            )));
        }
        match self.monitor.push(&self.sample) {
            Ok(v) => Ok(Self::verdict(v)),
            Err(e) => Err(self.push_error(e)),
        }
    }

    /// Pushes every row of `samples` (`[n, channels]`, as for Formula.robustness; the GIL
    /// released as there), and returns a dict of arrays: `time` and `robustness`, the values newly
    /// determined (int64 and float64, one per row past the horizon), and `lower` and
    /// `upper`, the bounds on ρ(φ, 0) after each row.
    ///
    /// A NaN or infinite value anywhere is a ValueError before any row is pushed. A
    /// predicate whose arithmetic overflows into NaN stops the run at its row with a
    /// ValueError; the rows before it stay pushed.
    fn push_many<'py>(
        &mut self,
        py: Python<'py>,
        samples: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyDict>> {
        let matrix = arrays::matrix(samples, "samples")?;
        let [n, width] = matrix.shape();
        if width != self.channels.len() {
            return Err(PyValueError::new_err(format!(
                "samples has {width} channels, the formula {} ({})",
                self.channels.len(),
                self.channels.join(", ")
            )));
        }
        if let Some(i) = matrix.values()?.iter().position(|v| !v.is_finite()) {
            return Err(PyValueError::new_err(format!(
                "samples[{}, {}] (channel `{}`) is NaN or infinite: every value must be finite \
                 (no row was pushed)",
                i / width,
                i % width,
                self.channels[i % width]
            )));
        }
        let monitor = &mut self.monitor;
        let run = matrix.compute(py, |values| {
            // The outputs first, so that a trace too long for them is a MemoryError before
            // any row is pushed (not an abort of the interpreter).
            let (mut time, mut rho) = (Vec::<i64>::new(), Vec::<f64>::new());
            let (mut lower, mut upper) = (Vec::<f64>::new(), Vec::<f64>::new());
            time.try_reserve_exact(n)
                .and_then(|()| rho.try_reserve_exact(n))
                .and_then(|()| lower.try_reserve_exact(n))
                .and_then(|()| upper.try_reserve_exact(n))
                .map_err(|_| None)?;
            for (row, sample) in values.chunks_exact(width.max(1)).enumerate() {
                let v = monitor.push(sample).map_err(|e| Some((row, e)))?;
                if let Some((t, r)) = v.robustness {
                    time.push(t as i64);
                    rho.push(r);
                }
                lower.push(v.bounds.lo);
                upper.push(v.bounds.hi);
            }
            Ok((time, rho, lower, upper))
        })?;
        let (time, rho, lower, upper) = run.map_err(|failed| match failed {
            None => PyMemoryError::new_err(format!("cannot allocate the outputs of {n} samples")),
            Some((row, e)) => PyValueError::new_err(format!(
                "samples row {row}: {e} (the {row} rows before it were pushed)"
            )),
        })?;
        let out = PyDict::new(py);
        out.set_item("time", time.into_pyarray(py))?;
        out.set_item("robustness", rho.into_pyarray(py))?;
        out.set_item("lower", lower.into_pyarray(py))?;
        out.set_item("upper", upper.into_pyarray(py))?;
        Ok(out)
    }

    /// Forgets every sample: the monitor is as just built.
    fn reset(&mut self) {
        self.monitor.reset();
    }

    /// Samples pushed since construction or the last reset.
    #[getter]
    fn steps(&self) -> usize {
        self.monitor.steps()
    }

    /// hor(φ): the value at t is determined by the push of sample t + horizon.
    #[getter]
    fn horizon(&self) -> u32 {
        self.monitor
            .root()
            .map_or(0, |root| self.monitor.horizon(root))
    }

    /// The bounds (lower, upper) on ρ(φ, 0) given the samples so far.
    #[getter]
    fn bounds(&self) -> (f64, f64) {
        match self.monitor.root() {
            Some(root) => {
                let b = self.monitor.bounds_at_zero(root);
                (b.lo, b.hi)
            }
            None => (f64::NEG_INFINITY, f64::INFINITY),
        }
    }

    /// The channel names, in the order each sample's values must have.
    #[getter]
    fn channels(&self) -> Vec<String> {
        self.channels.clone()
    }
}
