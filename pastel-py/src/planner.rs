//! `pastel.Planner`: a trained model as a closed-loop controller for a simulator or robot of
//! the caller's own: `reset(spec)`, then per tick `act(state)` and `executed(action)`, bare or
//! inside the shield, guided or repaired (see `policy`).

use numpy::{IntoPyArray, PyArray1};
use ouroboros::self_referencing;
use pastel_rt::policy::Policy;
use pastel_rt::shield::Intervention;
use pastel_rt::weights::{AlignedBytes, ModelKind};
use pyo3::exceptions::{PyRuntimeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::PyDict;

use crate::arrays;
use crate::policy::{Settings, Wrapped, build};
use crate::scenario::Scenario;
use crate::stack::{big_stack, has_room};
use crate::weights;

/// The weight file and the caches a policy borrows, owned beside it: a Python object cannot
/// carry a lifetime, so the borrows live inside one value.
#[self_referencing]
struct Loaded {
    file: AlignedBytes,
    main: Vec<f32>,
    imagine: Vec<f32>,
    #[borrows(file, mut main, mut imagine)]
    #[not_covariant]
    policy: Wrapped<'this>,
}

/// `values` as the model reads them (f32), refused when one is NaN or infinite, or becomes
/// so in f32.
pub(crate) fn finite_f32<const N: usize>(values: [f64; N], what: &str) -> PyResult<[f32; N]> {
    let narrow = values.map(|v| v as f32);
    if narrow.iter().all(|v| v.is_finite()) {
        Ok(narrow)
    } else {
        Err(PyValueError::new_err(format!(
            "{what} {values:?} is not finite (as f32): every value must be"
        )))
    }
}

/// The name of an intervention, for Python.
pub(crate) fn intervention_name(i: Intervention) -> &'static str {
    match i {
        Intervention::NonFinite => "non_finite",
        Intervention::Unsafe => "unsafe",
        Intervention::Recovering => "recovering",
        Intervention::Unrecoverable => "unrecoverable",
    }
}

/// A trained PASTEL or PACT model as a closed-loop controller.
#[pyclass(module = "pastel")]
pub struct Planner {
    loaded: Loaded,
    scenario: Py<Scenario>,
    settings: Settings,
    kind: ModelKind,
    /// The episode's spec text, from `reset` on.
    spec: Option<String>,
    /// Ticks acted this episode, and how many it has: every wrapping refuses the tick after
    /// the last alike (the bare model's cache would take one more).
    t: usize,
    steps: usize,
}

#[pymethods]
impl Planner {
    /// The model of `weights` (a .pstw path or its bytes) for the robot of `scenario` (a
    /// pastel.Scenario or a scenario file's path), wrapped as `shield` says: "off" (the model
    /// alone), "safety" (the safety shield), "guided" (guidance inside the shield: `candidates`
    /// per tick spread by `sigma`, from `seed`, a search ending at a score of `enough`),
    /// "repair" (repair inside the shield: `repair_first` gradient steps per warm start at
    /// the first tick, `repair_tick` at each later one, each tick ending at a margin of
    /// `repair_margin`; `reimagine` asks the model again when a plan is lost). `disturbance`
    /// is the shield's bound on each executed action component's deviation from its choice.
    /// The defaults are the rollout example's.
    ///
    /// Raises OSError, WeightsError, ScenarioError, ValueError (a setting out of range).
    #[new]
    #[pyo3(signature = (weights, *, scenario, shield = "off", candidates = 2, sigma = 0.2,
                        enough = 0.25, seed = 0, repair_first = 200, repair_tick = 20,
                        repair_margin = 0.25, reimagine = false, disturbance = 0.0))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        weights: &Bound<'_, PyAny>,
        scenario: &Bound<'_, PyAny>,
        shield: &str,
        candidates: usize,
        sigma: f64,
        enough: f64,
        seed: u64,
        repair_first: usize,
        repair_tick: usize,
        repair_margin: f64,
        reimagine: bool,
        disturbance: f64,
    ) -> PyResult<Self> {
        let settings = Settings::new(
            shield,
            candidates,
            sigma,
            enough,
            seed,
            (repair_first, repair_tick, repair_margin),
            reimagine,
            disturbance,
        )?;
        let scenario = Scenario::from_arg(scenario)?;
        let file = weights::read(weights)?;
        let (robot, steps) = {
            let s = scenario.get();
            (s.robot, s.steps() as u32)
        };
        // On a stack of its own: the planners and the shield are built by value, more than a
        // small Python thread's stack holds (see `stack`).
        let loaded = big_stack(has_room(weights.py()), || {
            Loaded::try_new(file.bytes, Vec::new(), Vec::new(), |file, main, imagine| {
                build(file.as_bytes(), (main, imagine), &robot, steps, &settings)
            })
        })?
        .map_err(|e| PyValueError::new_err(e.0))?;
        Ok(Planner {
            loaded,
            scenario: scenario.unbind(),
            settings,
            kind: file.kind,
            spec: None,
            t: 0,
            steps: steps as usize,
        })
    }

    /// Starts an episode of `spec` (text that may name the scenario's regions).
    ///
    /// Raises SpecError (located in `spec`) for a spec that does not parse or that the
    /// wrapping cannot take (an unbounded operator for guidance); ValueError when the model
    /// cannot plan it (an episode longer than the model plans, more spec tokens than it reads).
    fn reset(&mut self, py: Python<'_>, spec: String) -> PyResult<()> {
        self.spec = None;
        let scenario = self.scenario.get();
        let parsed = scenario.spec(py, &spec)?;
        self.settings
            .check(py, &parsed, &spec, scenario.prefix_len())?;
        let loaded = &mut self.loaded;
        py.detach(|| loaded.with_policy_mut(|p| p.reset(&*parsed)))
            .map_err(|e| PyValueError::new_err(e.0))?;
        self.spec = Some(spec);
        self.t = 0;
        Ok(())
    }

    /// The action (ux, uy) to take at the measured `state` (x, y, vx, vy), as float64.
    ///
    /// The bare model's action is its own, unclamped (it may leave the actuator box: clamp
    /// it, then report what was executed); the shield's is inside the box.
    ///
    /// Raises ValueError for a NaN or infinite state (nothing changes), RuntimeError before
    /// `reset` or past the episode's last tick.
    fn act<'py>(
        &mut self,
        py: Python<'py>,
        state: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let state = finite_f32(
            arrays::fixed::<4>(state, "state", "[x, y, vx, vy]")?,
            "state",
        )?;
        if self.spec.is_none() {
            return Err(PyRuntimeError::new_err(
                "no episode: call reset(spec) first",
            ));
        }
        if self.t >= self.steps {
            return Err(PyRuntimeError::new_err(format!(
                "the episode's {} ticks are done: reset(spec) for a new one",
                self.steps
            )));
        }
        let loaded = &mut self.loaded;
        let action = py
            .detach(|| loaded.with_policy_mut(|p| p.act(state)))
            .map_err(|e| PyRuntimeError::new_err(e.0))?;
        self.t += 1;
        Ok(action.map(f64::from).to_vec().into_pyarray(py))
    }

    /// Tells the planner the action (ux, uy) the actuators executed after the last `act`
    /// (clamped, or changed by anything between the planner and the robot): the model reads
    /// what was done, not what it proposed. Without the call it assumes its own action.
    ///
    /// Raises ValueError for a NaN or infinite action, RuntimeError without an `act` to answer.
    fn executed(&mut self, action: &Bound<'_, PyAny>) -> PyResult<()> {
        let action = finite_f32(arrays::fixed::<2>(action, "action", "[ux, uy]")?, "action")?;
        // After a refused reset the policy still holds the old episode's last act: there is
        // no episode to answer in.
        if self.spec.is_none() {
            return Err(PyRuntimeError::new_err(
                "no episode: call reset(spec) first",
            ));
        }
        self.loaded
            .with_policy_mut(|p| p.executed(action))
            .map_err(|e| PyRuntimeError::new_err(e.0))
    }

    /// What the shield did at the last tick, as a dict (`t`, `proposed`, `executed`,
    /// `intervention`: None or "unsafe", "recovering", "non_finite", "unrecoverable",
    /// `correction`); None for the bare model or before the first tick.
    #[getter]
    fn last_tick<'py>(&self, py: Python<'py>) -> PyResult<Option<Bound<'py, PyDict>>> {
        let Some(tick) = self.loaded.with_policy(|p| p.last_tick()) else {
            return Ok(None);
        };
        let out = PyDict::new(py);
        out.set_item("t", tick.t)?;
        out.set_item("proposed", tick.proposed.map(f64::from))?;
        out.set_item("executed", tick.executed.map(f64::from))?;
        out.set_item("intervention", tick.intervention.map(intervention_name))?;
        out.set_item("correction", tick.correction)?;
        Ok(Some(out))
    }

    /// "pastel" or "pact": the model in the weight file.
    #[getter]
    fn model(&self) -> &'static str {
        weights::model_name(self.kind)
    }

    /// The wrapping: "off", "safety", "guided" or "repair".
    #[getter]
    fn shield(&self) -> &'static str {
        self.settings.mode.name()
    }

    /// The episode's spec text (None before `reset`).
    #[getter]
    fn spec(&self) -> Option<String> {
        self.spec.clone()
    }

    /// The scenario the planner plans for.
    #[getter]
    fn scenario(&self, py: Python<'_>) -> Py<Scenario> {
        self.scenario.clone_ref(py)
    }
}
