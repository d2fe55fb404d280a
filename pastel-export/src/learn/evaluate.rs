//! Closed-loop evaluation: the model drives the scenario's true dynamics and `pastel-stl` judges
//! the executed trajectory.
//!
//! Rollout `i` draws its layout (with `--layout random`) and its initial state from its own
//! generator, seeded by `(seed, i)`, exactly as the dataset draws them
//! ([`Scenario::draw_layout`], [`Scenario::sample_initial_in`]: outside every region, at rest).
//! Every spec gets the same initial states, so specs, and models evaluated with the same seed,
//! are compared on paired draws.
//!
//! At step `t` the model reads the spec, `s_0..=s_t` and `a_0..a_t` (the prefix is recomputed
//! each step; a KV cache is the runtime's job) and its action at `s_t` is executed:
//!
//! - the runtime's actuators' rule ([`pastel_rt::rollout::Actuators`], the one every closed
//!   loop of the project uses): an action outside `±max_accel` is clipped to the bound and
//!   counted as an excursion; a non-finite action holds the actuators at zero for the rest of
//!   the rollout (it is counted, and the rollout never counts as satisfied);
//! - the state advances by [`Dynamics::step`](crate::data::scenario::Dynamics::step); a state past
//!   the workspace or `max_speed` is counted (the double integrator does not clip it);
//! - the last sample takes no action (its action channels read zero, [`pastel_rt::signal`]).
//!
//! The runtime's judge ([`pastel_rt::judge`]) reads the executed trajectory: a rollout
//! satisfies its spec iff ρ(φ, 0) > 0 (`docs/stl.md`), and it breaks an invariant if a sample
//! of an invariant's window fails its condition, whatever the syntax (`!O1`, an inline box,
//! `!(O1 | O2)`, a half-plane, `!F[0,30] O1`).

use std::fmt;

use burn::module::Module;
use burn::tensor::{Tensor, TensorData};
use pastel_rt::judge;
use pastel_rt::rollout::Actuators;

use crate::Error;
use crate::data::families::Family;
use crate::data::scenario::{
    Layout, Scenario, ScenarioSpec, SpecFormula, draw_family_start, parse_in,
};
use crate::learn::batch::{SpecTokens, spec_tensors, spec_tokens};
use crate::learn::model::{ACTION_DIM, Model, STATE_DIM};

/// Largest `n` per spec.
pub const MAX_ROLLOUTS: usize = 1_000_000;

/// Which boxes evaluation rollouts see.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Layouts {
    /// What the scenario says: its `[regions]`, or a layout per rollout if its `[layout]` table
    /// says `random = true` (what training's per-epoch evaluation uses).
    #[default]
    Scenario,
    /// The scenario's `[regions]` boxes, even for a randomised-layout scenario.
    Fixed,
    /// A layout drawn per rollout: the scenario's `[layout]`, or [`LayoutConfig::default`](crate::data::layout::LayoutConfig).
    Random,
}

/// How to evaluate.
#[derive(Clone, Debug, PartialEq)]
pub struct Options {
    /// Rollouts per spec (1..=[`MAX_ROLLOUTS`]).
    pub n: usize,
    /// Seed of the initial states (and layouts).
    pub seed: u64,
    /// Which boxes the rollouts see.
    pub layout: Layouts,
    /// Rollouts per forward pass (memory, not results).
    pub batch: usize,
}

impl Default for Options {
    fn default() -> Self {
        Options {
            n: 100,
            seed: 0,
            layout: Layouts::Scenario,
            batch: 256,
        }
    }
}

/// One spec's results.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct SpecReport {
    /// The spec's name.
    pub name: String,
    /// Rollouts.
    pub n: usize,
    /// Rollouts with ρ(φ, 0) > 0 (and finite actions throughout).
    pub satisfied: usize,
    /// Mean ρ(φ, 0) over the rollouts.
    pub mean_robustness: f64,
    /// Rollouts that broke one of the spec's invariants (the judge's count: an obstacle
    /// entered, a speed limit passed).
    pub invariant_violations: usize,
    /// Executed steps whose action left `±max_accel` before clipping.
    pub accel_excursions: usize,
    /// Samples outside the state bounds (the workspace, `max_speed`).
    pub outside_bounds: usize,
    /// Rollouts in which the model gave a non-finite action.
    pub non_finite: usize,
    /// Executed steps (for the rates).
    pub steps: usize,
    /// Samples (for the rates).
    pub samples: usize,
}

impl SpecReport {
    /// Fraction satisfied, in [0, 1].
    pub fn satisfaction(&self) -> f64 {
        self.satisfied as f64 / self.n.max(1) as f64
    }
}

/// Every spec's results, in the order asked.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Report {
    /// Per spec.
    pub specs: Vec<SpecReport>,
}

impl Report {
    /// Mean satisfaction over the specs.
    pub fn mean_satisfaction(&self) -> f64 {
        let n = self.specs.len().max(1) as f64;
        self.specs.iter().map(SpecReport::satisfaction).sum::<f64>() / n
    }

    /// Mean of the specs' mean ρ(φ, 0).
    pub fn mean_robustness(&self) -> f64 {
        let n = self.specs.len().max(1) as f64;
        self.specs.iter().map(|s| s.mean_robustness).sum::<f64>() / n
    }

    /// The report of the first `n` specs only (those trained on, before the held-out ones).
    pub fn first(&self, n: usize) -> Report {
        Report {
            specs: self.specs.iter().take(n).cloned().collect(),
        }
    }
}

impl fmt::Display for Report {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let w = self
            .specs
            .iter()
            .map(|s| s.name.len())
            .max()
            .unwrap_or(0)
            .max(8);
        writeln!(
            f,
            "{:<w$} {:>6} {:>10} {:>9} {:>10} {:>12} {:>12} {:>10}",
            "spec",
            "n",
            "satisfied",
            "mean ρ",
            "inv.broken",
            "|u|>u_max",
            "out bounds",
            "non-finite"
        )?;
        let pct = |a: usize, b: usize| 100.0 * a as f64 / b.max(1) as f64;
        for s in &self.specs {
            writeln!(
                f,
                "{:<w$} {:>6} {:>9.1}% {:>9.3} {:>10} {:>11.2}% {:>11.2}% {:>10}",
                s.name,
                s.n,
                100.0 * s.satisfaction(),
                s.mean_robustness,
                s.invariant_violations,
                pct(s.accel_excursions, s.steps),
                pct(s.outside_bounds, s.samples),
                s.non_finite
            )?;
        }
        Ok(())
    }
}

pub use crate::data::scenario::draw_start;
pub(crate) use crate::data::scenario::splitmix;

/// One rollout to run: its number, spec, layout and initial state.
struct Job {
    index: usize,
    spec: usize,
    formula: SpecFormula,
    text: Option<String>,
    tokens: SpecTokens,
    layout: Layout,
    initial: [f64; 4],
}

/// One closed-loop rollout: what the model did from one initial state, through the true
/// dynamics (what [`evaluate`] judges and the DAgger rounds of [`train`](crate::learn::train) label).
#[derive(Clone, Debug)]
pub struct Rollout {
    /// Its number `i` in `0..options.n` (paired across specs and models).
    pub index: usize,
    /// Its spec, as an index into the names asked for.
    pub spec: usize,
    /// The spec's formula in this rollout's layout.
    pub formula: SpecFormula,
    /// A task family's rollout: the full text of its task (a `let` per box, then the spec).
    pub text: Option<String>,
    /// The region boxes.
    pub layout: Layout,
    /// `horizon + 1` executed states, the initial one first.
    pub states: Vec<[f64; STATE_DIM]>,
    /// `horizon + 1` executed actions (clipped to the actuator box; the last is zero).
    pub actions: Vec<[f64; ACTION_DIM]>,
    /// Whether the model gave a non-finite action (from then on the actions are zero).
    pub non_finite: bool,
    /// Executed steps whose action left `±max_accel` before clipping.
    pub accel_excursions: usize,
}

/// Rolls `model` out `options.n` times per spec of `spec_names` in `scenario` and hands each
/// rollout to `each`, in the order (i, spec); rollouts are computed `options.batch` at a time,
/// so memory does not grow with `n`.
///
/// # Errors
/// As [`evaluate`], and whatever `each` returns.
pub fn roll_out(
    model: &Model,
    scenario: &Scenario,
    spec_names: &[String],
    options: &Options,
    mut each: impl FnMut(Rollout) -> Result<(), Error>,
) -> Result<(), Error> {
    if !(1..=MAX_ROLLOUTS).contains(&options.n) {
        return Err(Error::setting_value(
            "evaluate.n",
            options.n,
            format!("must be in 1..={MAX_ROLLOUTS}"),
        ));
    }
    if options.batch == 0 {
        return Err(Error::setting_value(
            "evaluate.batch",
            0,
            "must be positive",
        ));
    }
    let mut scenario = scenario.clone();
    match options.layout {
        Layouts::Scenario => {}
        Layouts::Fixed => {
            if let Some(layout) = scenario.layout.as_mut() {
                layout.random = false;
            }
        }
        Layouts::Random => {
            let mut layout = scenario.layout.clone().unwrap_or_default();
            layout.random = true;
            scenario.layout = Some(layout);
            scenario.validate()?;
        }
    }
    let steps = scenario.dynamics.horizon as usize + 1;
    if steps > model.max_steps() {
        return Err(Error::scenario_value(
            "dynamics.horizon",
            scenario.dynamics.horizon,
            format!(
                "{steps} samples per episode, the model reads at most {} (its max_steps)",
                model.max_steps()
            ),
        ));
    }
    // Task families: each rollout draws its own task of the named family.
    if scenario.families.is_some() && options.layout != Layouts::Scenario {
        return Err(Error::setting(
            "evaluate.layout",
            "a task family draws its own boxes for every rollout: --layout does not apply",
        ));
    }
    let families = match &scenario.families {
        Some(_) => Some(
            spec_names
                .iter()
                .map(|name| name.parse::<Family>())
                .collect::<Result<Vec<_>, _>>()?,
        ),
        None => None,
    };
    let mut fixed = Vec::with_capacity(spec_names.len());
    for name in spec_names.iter().filter(|_| families.is_none()) {
        if !scenario.specs.contains_key(name) {
            return Err(Error::scenario(
                format!("specs.{name}"),
                "the scenario has no spec of this name, and the model was trained on it",
            ));
        }
        let formula = scenario.formula(name)?;
        let tokens = spec_tokens(&scenario, &formula)?;
        fixed.push((formula, tokens));
    }
    let model = model.valid();
    // Rollouts i = 0..n, each for every spec, in chunks of `batch`.
    let total = options.n * spec_names.len();
    let mut next = 0;
    while next < total {
        let chunk = (next..total.min(next + options.batch))
            .map(|job| {
                let (i, spec) = (job / spec_names.len(), job % spec_names.len());
                if let Some(families) = &families {
                    let (task, initial) =
                        draw_family_start(&scenario, options.seed, i, families[spec])?;
                    let formula = parse_in(&spec_names[spec], &task.spec, &task.layout)?;
                    let tokens = spec_tokens(&scenario, &formula)?;
                    let text = task.text();
                    return Ok(Job {
                        index: i,
                        spec,
                        formula,
                        text: Some(text),
                        tokens,
                        layout: task.layout,
                        initial,
                    });
                }
                let (layout, initial) = draw_start(&scenario, options.seed, i)?;
                let (formula, tokens) = if scenario.random_layout() {
                    let formula = scenario.formula_in(&spec_names[spec], &layout)?;
                    let tokens = spec_tokens(&scenario, &formula)?;
                    (formula, tokens)
                } else {
                    fixed[spec].clone()
                };
                Ok(Job {
                    index: i,
                    spec,
                    formula,
                    text: None,
                    tokens,
                    layout,
                    initial,
                })
            })
            .collect::<Result<Vec<Job>, Error>>()?;
        next += chunk.len();
        for rollout in drive(&model, &scenario, chunk)? {
            each(rollout)?;
        }
    }
    Ok(())
}

/// Rolls `model` out `options.n` times per spec of `spec_names` in `scenario` and judges each
/// executed trajectory with `pastel-stl`.
///
/// # Errors
/// [`Error::Setting`] for options out of range, [`Error::Scenario`] for a spec the scenario
/// does not have, a horizon past the model's `max_steps`, or if no layout or initial state can
/// be drawn, [`Error::TensorRead`] if the model's output cannot be read, and the model's own
/// errors.
pub fn evaluate(
    model: &Model,
    scenario: &Scenario,
    spec_names: &[String],
    options: &Options,
) -> Result<Report, Error> {
    let robot = scenario.dynamics.system()?;
    let steps = scenario.dynamics.horizon as usize;
    let mut reports: Vec<SpecReport> = spec_names
        .iter()
        .map(|name| SpecReport {
            name: name.clone(),
            ..SpecReport::default()
        })
        .collect();
    let mut robustness_sum = vec![0.0_f64; spec_names.len()];
    let mut scratch = Vec::new();
    roll_out(model, scenario, spec_names, options, |rollout| {
        let name = &spec_names[rollout.spec];
        let spec = ScenarioSpec::from_formula(rollout.formula.clone(), steps).map_err(|e| {
            Error::Spec {
                name: name.clone(),
                rendered: e.to_string(),
            }
        })?;
        scratch.resize(judge::scratch_len(&spec), 0.0);
        let states = &rollout.states;
        let verdict = judge::judge(
            &spec,
            &robot,
            states,
            &rollout.actions[..steps],
            &mut scratch,
        )
        .map_err(|source| Error::Judge {
            name: name.clone(),
            source,
        })?;
        let r = &mut reports[rollout.spec];
        r.n += 1;
        r.satisfied += usize::from(verdict.satisfied && !rollout.non_finite);
        robustness_sum[rollout.spec] += verdict.robustness;
        r.invariant_violations += usize::from(verdict.invariant_violated());
        r.accel_excursions += rollout.accel_excursions;
        r.outside_bounds += verdict.outside_bounds;
        r.non_finite += usize::from(rollout.non_finite);
        r.steps += states.len() - 1;
        r.samples += states.len();
        Ok(())
    })?;
    for (r, sum) in reports.iter_mut().zip(robustness_sum) {
        r.mean_robustness = sum / r.n.max(1) as f64;
    }
    Ok(Report { specs: reports })
}

/// Drives a chunk of rollouts in one batch.
fn drive(model: &Model, scenario: &Scenario, jobs: Vec<Job>) -> Result<Vec<Rollout>, Error> {
    let device = model.device();
    let dynamics = &scenario.dynamics;
    let steps = dynamics.horizon as usize + 1;
    let b = jobs.len();
    let specs: Vec<&SpecTokens> = jobs.iter().map(|j| &j.tokens).collect();
    let embedding = model.encode_spec(&spec_tensors(&specs, &device)); // (b, d) for PASTEL
    let mut rollouts: Vec<Rollout> = jobs
        .into_iter()
        .map(|j| Rollout {
            index: j.index,
            spec: j.spec,
            formula: j.formula,
            text: j.text,
            layout: j.layout,
            states: vec![j.initial],
            actions: Vec::with_capacity(steps),
            non_finite: false,
            accel_excursions: 0,
        })
        .collect();
    // The runtime's actuators' rule, one per rollout.
    let robot = dynamics.system()?;
    let mut actuators = vec![Actuators::new(&robot); b];
    for t in 0..steps - 1 {
        // The prefix s_0..=s_t, a_0..a_t; a_t's slot holds zero and cannot reach s_t's output.
        let n = t + 1;
        let mut s = Vec::with_capacity(b * n * STATE_DIM);
        let mut a = Vec::with_capacity(b * n * ACTION_DIM);
        for r in &rollouts {
            s.extend(r.states.iter().flatten().map(|&v| v as f32));
            a.extend(r.actions.iter().flatten().map(|&v| v as f32));
            a.extend([0.0_f32; ACTION_DIM]);
        }
        let s = Tensor::<3>::from_data(TensorData::new(s, [b, n, STATE_DIM]), &device);
        let a = Tensor::<3>::from_data(TensorData::new(a, [b, n, ACTION_DIM]), &device);
        let out = model.decode(&s, &a, embedding.clone())?;
        let u = model
            .denormalize_actions(out.action.narrow(1, t, 1))
            .try_into_vec_as::<f32>()
            .map_err(|source| Error::TensorRead {
                what: "the actions".into(),
                source,
            })?;
        for ((i, r), actuators) in rollouts.iter_mut().enumerate().zip(&mut actuators) {
            let action = actuators.execute(t, Some([u[i * 2], u[i * 2 + 1]]));
            let outcome = actuators.outcome();
            r.non_finite = outcome.non_finite_at.is_some();
            r.accel_excursions = outcome.clamped;
            let next = dynamics.step(r.states[t], action);
            r.actions.push(action);
            r.states.push(next);
        }
    }
    for r in &mut rollouts {
        r.actions.push([0.0; ACTION_DIM]);
    }
    Ok(rollouts)
}
