//! `import pastel`: PASTEL-rs from Python, the extension module `pastel._pastel` that the
//! package `pastel` re-exports (`python/pastel/__init__.py`, typed in `_pastel.pyi`).
//!
//! Everything here is a thin layer over the workspace's crates: the STL core of `pastel-stl`
//! (parse, robustness, the online monitor), the spec tokens of `pastel-export tokens`, and the
//! planner of `pastel-rt` assembled as the rollout example assembles it. It adds only what
//! Python needs: NumPy arrays in and out without copies where the layout allows, the GIL
//! released around long calls, and every error as a Python exception (`errors`), never a
//! crash of the interpreter.

use pyo3::prelude::*;

mod arrays;
mod errors;
mod formula;
mod monitor;
mod planner;
mod policy;
mod rollout;
mod scenario;
mod stack;
mod tokens;
mod weights;

/// PASTEL-rs from Python: the STL core, the spec tokens and the planner.
#[pymodule]
fn _pastel(m: &Bound<'_, PyModule>) -> PyResult<()> {
    let py = m.py();
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    let spec_error = py.get_type::<errors::SpecError>();
    // Class-level defaults: a SpecError made by Python code (`raise SpecError("...")`) has
    // the attributes the stubs promise too, None (a problem of the whole spec).
    for name in ["offset", "line", "column"] {
        spec_error.setattr(name, py.None())?;
    }
    m.add("SpecError", spec_error)?;
    m.add("WeightsError", py.get_type::<errors::WeightsError>())?;
    m.add("ScenarioError", py.get_type::<errors::ScenarioError>())?;
    m.add_function(wrap_pyfunction!(formula::parse, m)?)?;
    m.add_class::<formula::Formula>()?;
    m.add_class::<monitor::Monitor>()?;
    m.add_class::<monitor::Verdict>()?;
    m.add_class::<scenario::Scenario>()?;
    m.add_function(wrap_pyfunction!(tokens::spec_tokens, m)?)?;
    m.add_class::<planner::Planner>()?;
    m.add_function(wrap_pyfunction!(rollout::rollout, m)?)?;
    Ok(())
}
