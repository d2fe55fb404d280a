//! `pastel.Scenario`: a scenario file (`scenarios/paper.toml`): the robot's dynamics and
//! bounds, the named regions a spec may use, the scenario's own specs. The planner, the
//! rollout and the spec tokens read specs through it, as the Rust tools do.

use std::collections::BTreeMap;
use std::path::PathBuf;

use numpy::{IntoPyArray, PyArray1};
use pastel_export::data::scenario::{
    self, CHANNELS, MAX_SCENARIO_BYTES, ScenarioSpec, SpecFormula, region_lets,
};
use pastel_rt::dynamics::DoubleIntegrator;
use pastel_stl::{Formula, ParseError};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;

use crate::arrays;
use crate::errors::{ScenarioError, parse_error, read_limited, spec_error};

/// The scenario file's contents, checked, and its robot.
#[pyclass(module = "pastel", frozen)]
pub struct Scenario {
    pub(crate) scenario: scenario::Scenario,
    pub(crate) robot: DoubleIntegrator,
    path: PathBuf,
}

impl Scenario {
    /// Episodes' ticks: `dynamics.horizon`.
    pub(crate) fn steps(&self) -> usize {
        self.scenario.dynamics.horizon as usize
    }

    /// Bytes of the region definitions put before a spec's text.
    pub(crate) fn prefix_len(&self) -> usize {
        region_lets(&self.scenario.regions).len()
    }

    /// `text`, a spec that may name the scenario's regions, as the runtime reads it (the
    /// regions defined before it, for episodes of `dynamics.horizon` steps).
    ///
    /// This is `Scenario::spec_of` of `pastel-export` in its two steps, so that a parse error
    /// is a SpecError located in `text` itself (its byte, line and column), not a message.
    ///
    /// # Errors
    /// SpecError: a parse error, or a spec the runtime refuses (looking past the episode,
    /// more tokens than the model reads).
    pub(crate) fn spec(&self, py: Python<'_>, text: &str) -> PyResult<Box<ScenarioSpec>> {
        let lets = region_lets(&self.scenario.regions);
        let full = format!("{lets}{text}");
        let mut formula: Box<SpecFormula> = Box::new(Formula::empty());
        formula.load(&full, &CHANNELS).map_err(|error| {
            match error.offset.checked_sub(lets.len()) {
                Some(offset) => parse_error(py, text, ParseError { offset, ..error }),
                // In the definitions themselves (a region the scenario validated).
                None => spec_error(py, error.with_source(&full).to_string(), None),
            }
        })?;
        ScenarioSpec::from_formula(*formula, self.steps())
            .map(Box::new)
            .map_err(|e| spec_error(py, e.to_string(), None))
    }

    /// `obj` as a scenario: a `pastel.Scenario`, or the path of a scenario file to load.
    pub(crate) fn from_arg<'py>(obj: &Bound<'py, PyAny>) -> PyResult<Bound<'py, Scenario>> {
        if let Ok(scenario) = obj.cast::<Scenario>() {
            return Ok(scenario.clone());
        }
        let path: PathBuf = obj.extract().map_err(|_| {
            pyo3::exceptions::PyTypeError::new_err(format!(
                "scenario must be a pastel.Scenario or the path of a scenario file (str or \
                 os.PathLike), not {}",
                obj.get_type()
                    .name()
                    .map_or_else(|_| "?".into(), |n| n.to_string())
            ))
        })?;
        Bound::new(obj.py(), Scenario::load(path)?)
    }

    fn load(path: PathBuf) -> PyResult<Scenario> {
        let bytes = read_limited(&path, MAX_SCENARIO_BYTES, "a scenario file")?;
        let failed = |e: String| ScenarioError::new_err(format!("{}: {e}", path.display()));
        let text = String::from_utf8(bytes).map_err(|e| failed(format!("not UTF-8 text: {e}")))?;
        let scenario = scenario::Scenario::from_toml(&text).map_err(|e| failed(e.to_string()))?;
        let robot = scenario
            .dynamics
            .system()
            .map_err(|e| failed(e.to_string()))?;
        Ok(Scenario {
            scenario,
            robot,
            path,
        })
    }
}

#[pymethods]
impl Scenario {
    /// Loads and checks the scenario file at `path` (str or os.PathLike).
    ///
    /// Raises OSError (FileNotFoundError, ...) for a file that cannot be read; ScenarioError
    /// (a ValueError) for one that is not a valid scenario, naming the field.
    #[new]
    fn new(path: PathBuf) -> PyResult<Self> {
        Scenario::load(path)
    }

    /// The file it was loaded from.
    #[getter]
    fn path(&self) -> PathBuf {
        self.path.clone()
    }

    /// Ticks of an episode: states s_0 .. s_horizon, actions a_0 .. a_{horizon − 1}.
    #[getter]
    fn horizon(&self) -> u32 {
        self.scenario.dynamics.horizon
    }

    /// The scenario's specs: name → text (which may name the regions).
    #[getter]
    fn specs(&self) -> BTreeMap<String, String> {
        self.scenario.specs.clone()
    }

    /// The regions a spec may name: name → (x0, x1, y0, y1).
    #[getter]
    fn regions(&self) -> BTreeMap<String, (f64, f64, f64, f64)> {
        self.scenario
            .regions
            .iter()
            .map(|(name, r)| (name.clone(), (r.x0, r.x1, r.y0, r.y1)))
            .collect()
    }

    /// The channels of a sample: x, y, vx, vy, ux, uy.
    #[getter]
    fn channels(&self) -> Vec<&'static str> {
        CHANNELS.to_vec()
    }

    /// (lo, hi) of each state component x, y, vx, vy: the workspace and the speed limit.
    #[getter]
    fn state_bounds(&self) -> Vec<(f64, f64)> {
        self.robot.state_bounds().to_vec()
    }

    /// (lo, hi) of each action component ux, uy: the actuators.
    #[getter]
    fn action_bounds(&self) -> Vec<(f64, f64)> {
        self.robot.action_bounds().to_vec()
    }

    /// The next state from `state` (x, y, vx, vy) under `action` (ux, uy): the runtime's
    /// dynamics, as the rollout steps them.
    ///
    /// Raises ValueError for a NaN or infinite state or action.
    fn step<'py>(
        &self,
        py: Python<'py>,
        state: &Bound<'py, PyAny>,
        action: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let x = arrays::fixed::<4>(state, "state", "[x, y, vx, vy]")?;
        let u = arrays::fixed::<2>(action, "action", "[ux, uy]")?;
        // As everywhere else: a NaN or infinite input is refused, not stepped into NaNs.
        for (what, values) in [("state", &x[..]), ("action", &u[..])] {
            if !values.iter().all(|v| v.is_finite()) {
                return Err(PyValueError::new_err(format!(
                    "{what} {values:?} is not finite: every value must be"
                )));
            }
        }
        Ok(self.robot.step(&x, &u).to_vec().into_pyarray(py))
    }

    /// `action` clamped into the actuator box: what the rollout executes for a proposal.
    ///
    /// Raises ValueError for a NaN or infinite action (the rollout then holds the actuators).
    fn clamp<'py>(
        &self,
        py: Python<'py>,
        action: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let u = arrays::fixed::<2>(action, "action", "[ux, uy]")?;
        let clamped = self.robot.clamp_action(&u).ok_or_else(|| {
            PyValueError::new_err(format!("action {u:?} is not finite: it cannot be clamped"))
        })?;
        Ok(clamped.to_vec().into_pyarray(py))
    }

    /// Rollout `i`'s initial state for `seed`: the draws of the rollout example and of
    /// `pastel-export evaluate` (positions uniform in the workspace outside every region, at
    /// the scenario's initial velocity).
    ///
    /// Raises ValueError for a scenario that draws a layout per rollout.
    #[pyo3(signature = (seed=0, i=0))]
    fn draw_start<'py>(
        &self,
        py: Python<'py>,
        seed: u64,
        i: usize,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        if self.scenario.random_layout() {
            return Err(PyValueError::new_err(format!(
                "{}: draws a layout per rollout; draw_start is for scenarios of one fixed layout",
                self.path.display()
            )));
        }
        let (_, start) = scenario::draw_start(&self.scenario, seed, i)
            .map_err(|e| ScenarioError::new_err(e.to_string()))?;
        Ok(start.to_vec().into_pyarray(py))
    }

    fn __repr__(&self) -> String {
        format!("pastel.Scenario({:?})", self.path.display().to_string())
    }
}
