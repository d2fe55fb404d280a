//! `pastel.rollout`: one closed-loop episode through the runtime's one loop, observed as the
//! rollout example observes it (`pastel::episode::drive`, which both call) and judged by the
//! runtime's judge, returned as a dict of the example's JSON record's fields.

use numpy::{IntoPyArray, PyArrayMethods};
use pastel::episode::{Episode, drive};
use pastel_export::data::scenario::ScenarioSpec;
use pastel_rt::dynamics::DoubleIntegrator;
use pastel_rt::judge::{self, Verdict};
use pastel_rt::rollout::RolloutError;
use pyo3::exceptions::{PyRuntimeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList};

use crate::arrays;
use crate::errors::Place;
use crate::policy::{Refusal, Settings, build};
use crate::scenario::Scenario;
use crate::stack::{big_stack, has_room};
use crate::weights;

/// Why an episode could not be run or judged.
enum Failed {
    Start,
    /// The policy's `reset` refused the spec (an episode longer than the model plans, a
    /// number the spec encoder cannot take): a ValueError, as at Planner.reset.
    Reset(String),
    Refused(String),
}

impl From<Refusal> for Failed {
    fn from(e: Refusal) -> Self {
        Failed::Refused(e.0)
    }
}

/// The episode of `spec` from `x0` under `settings`' assembly over `file`, and its verdict.
fn run(
    file: &[u8],
    settings: &Settings,
    robot: &DoubleIntegrator,
    spec: &ScenarioSpec,
    x0: [f64; 4],
) -> Result<(Episode, Verdict), Failed> {
    let steps = spec.steps();
    let (mut main, mut imagine) = (Vec::new(), Vec::new());
    let policy = build(
        file,
        (&mut main, &mut imagine),
        robot,
        steps as u32,
        settings,
    )?;
    let (driven, _) = drive(policy, robot, spec, x0, |p| {
        (p.last_tick(), p.planned_rho())
    })
    .map_err(|e| match e.error {
        RolloutError::BadInitial => Failed::Start,
        RolloutError::Policy { error, .. } if e.at_reset => Failed::Reset(error.0),
        error => Failed::Refused(error.to_string()),
    })?;
    let mut scratch = vec![0.0; judge::scratch_len(spec)];
    let verdict = judge::judge(spec, robot, &driven.states, &driven.actions, &mut scratch)
        .map_err(|e| Failed::Refused(e.to_string()))?;
    Ok((driven, verdict))
}

/// One episode of the model of `weights` on `spec` (text that may name the scenario's
/// regions) from `start` = [x, y, vx, vy], wrapped as `shield` says (the settings as for
/// Planner), through the runtime's closed loop: every proposal clamped into the actuator box
/// and reported back as executed; a NaN proposal holds the actuators from then on.
///
/// Returns a dict of the rollout example's JSON record: `model`, `shield`, `shield_mode`,
/// `start`, `states` (float64 [horizon + 1, 4]), `actions` (float64 [horizon, 2]),
/// `robustness` (ρ(φ, 0) by the runtime's judge), `satisfied`, `invariant_violated`,
/// `violations`, `outside_bounds`, `proposals_outside_box`, `smoothness`, `shield_changed`,
/// `latency_us`, `first_tick_us`, `planned_rho` (repair's; else None), and `spec`.
///
/// Raises as Planner and Planner.reset (ValueError for a spec the model cannot plan), and
/// ValueError for a start that is not finite or leaves the state bounds; RuntimeError if the
/// policy refuses a tick.
#[pyfunction]
#[pyo3(signature = (weights, *, scenario, spec, start, shield = "off", candidates = 2,
                    sigma = 0.2, enough = 0.25, seed = 0, repair_first = 200, repair_tick = 20,
                    repair_margin = 0.25, reimagine = false, disturbance = 0.0))]
#[allow(clippy::too_many_arguments)]
pub fn rollout<'py>(
    py: Python<'py>,
    weights: &Bound<'py, PyAny>,
    scenario: &Bound<'py, PyAny>,
    spec: String,
    start: &Bound<'py, PyAny>,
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
) -> PyResult<Bound<'py, PyDict>> {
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
    let scenario = scenario.get();
    let parsed = scenario.spec(py, &spec)?;
    let prefix = scenario.prefix_len();
    settings.check(py, &parsed, &spec, prefix)?;
    let x0 = arrays::fixed::<4>(start, "start", "[x, y, vx, vy]")?;
    let file = weights::read(weights)?;
    let robot = scenario.robot;
    // On a stack of its own, as Planner builds its policy (see `stack`).
    let room = has_room(py);
    let (driven, verdict) = py
        .detach(|| {
            big_stack(room, || {
                run(file.bytes.as_bytes(), &settings, &robot, &parsed, x0)
            })
        })?
        .map_err(|e| match e {
            Failed::Start => PyValueError::new_err(format!(
                "start {x0:?} is not finite or leaves the state bounds {:?}",
                robot.state_bounds()
            )),
            Failed::Reset(message) => PyValueError::new_err(message),
            Failed::Refused(message) => PyRuntimeError::new_err(message),
        })?;

    let out = PyDict::new(py);
    out.set_item("model", weights::model_name(file.kind))?;
    out.set_item("shield", settings.mode != crate::policy::Mode::Off)?;
    out.set_item(
        "shield_mode",
        (settings.mode != crate::policy::Mode::Off).then(|| settings.mode.name()),
    )?;
    out.set_item("spec", &spec)?;
    out.set_item("start", x0.to_vec())?;
    let steps = driven.actions.len();
    let states: Vec<f64> = driven.states.iter().flatten().copied().collect();
    let actions: Vec<f64> = driven.actions.iter().flatten().copied().collect();
    out.set_item("states", states.into_pyarray(py).reshape([steps + 1, 4])?)?;
    out.set_item("actions", actions.into_pyarray(py).reshape([steps, 2])?)?;
    out.set_item("robustness", verdict.robustness)?;
    out.set_item("satisfied", verdict.satisfied)?;
    out.set_item("invariant_violated", verdict.invariant_violated())?;
    let violations = PyList::empty(py);
    for v in &verdict.invariants {
        let Some(first) = v.first else { continue };
        // Where the invariant is written in the user's text (the example's `Task::position`).
        let offset = parsed.formula().offset(v.conjunct.node());
        let place = Place::of(&spec, offset.saturating_sub(prefix));
        let record = PyDict::new(py);
        record.set_item(
            "invariant",
            format!("line {}, column {}", place.line, place.column),
        )?;
        record.set_item("first", first)?;
        record.set_item("samples", v.violated)?;
        record.set_item("obligation", v.obligation)?;
        violations.append(record)?;
    }
    out.set_item("violations", violations)?;
    out.set_item("outside_bounds", verdict.outside_bounds)?;
    out.set_item("proposals_outside_box", driven.outside)?;
    out.set_item("smoothness", verdict.smoothness)?;
    let changed = driven
        .ticks
        .iter()
        .filter(|t| t.intervention.is_some())
        .count();
    out.set_item("shield_changed", changed)?;
    out.set_item("latency_us", driven.tick_ns / 1e3)?;
    out.set_item("first_tick_us", driven.first_act_ns / 1e3)?;
    out.set_item("planned_rho", driven.planned)?;
    Ok(out)
}
