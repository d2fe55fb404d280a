//! `pastel.spec_tokens`: a spec as PASTEL's spec encoder reads it, the inputs of the committed
//! `pastel-spec.onnx` by their input names: the numbers of `pastel-export tokens` (the
//! runtime's own `spec_encoder::encoder_input`, scaled by the scenario as in training), so a
//! Python caller of the ONNX graphs needs no tokenizer of its own.

use numpy::{IntoPyArray, PyArrayMethods};
use pastel_export::tokens::{FEATURE_NAMES, MAX_ROWS, SpecInput};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::PyDict;

use crate::scenario::Scenario;
use crate::stack::{big_stack, has_room};

/// The spec encoder's inputs for `text` (a spec that may name the scenario's regions), padded
/// to `rows` rows (the model's `max_spec_tokens`, 64 for the committed models):
/// `{"spec_tokens": float32 [1, rows, 23], "spec_padding": bool [1, rows],
/// "spec_adjacency": float32 [1, rows, rows]}`, a dict to feed to `pastel-spec.onnx` as it is.
///
/// Raises SpecError for a spec that does not parse or looks past the episode, ValueError for
/// rows outside 1..=4096, a spec with more tokens than rows, or a number that is not finite
/// once scaled (as the runtime's encoder refuses it).
#[pyfunction]
#[pyo3(signature = (text, *, scenario, rows = 64))]
pub fn spec_tokens<'py>(
    py: Python<'py>,
    text: String,
    scenario: &Bound<'py, PyAny>,
    rows: usize,
) -> PyResult<Bound<'py, PyDict>> {
    if !(1..=MAX_ROWS).contains(&rows) {
        return Err(PyValueError::new_err(format!(
            "rows {rows}: must be in 1..={MAX_ROWS}"
        )));
    }
    let scenario = Scenario::from_arg(scenario)?;
    let scenario = scenario.get();
    // A located SpecError first; `SpecInput` parses the same text again (microseconds).
    scenario.spec(py, &text)?;
    // On a stack of its own off the main thread: the spec is built by value (see `stack`).
    // `SpecInput` refuses a number past f32 once scaled (`x > 1e308`), as the runtime does.
    let input = big_stack(has_room(py), || {
        SpecInput::new(&scenario.scenario, "spec", &text, rows)
    })?
    .map_err(|e| PyValueError::new_err(e.to_string()))?;
    let per = FEATURE_NAMES.len();
    let out = PyDict::new(py);
    out.set_item(
        "spec_tokens",
        input.features.into_pyarray(py).reshape([1, rows, per])?,
    )?;
    out.set_item(
        "spec_padding",
        input.padding.into_pyarray(py).reshape([1, rows])?,
    )?;
    out.set_item(
        "spec_adjacency",
        input.adjacency.into_pyarray(py).reshape([1, rows, rows])?,
    )?;
    Ok(out)
}
