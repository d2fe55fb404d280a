//! One closed-loop rollout through `pastel-rt`'s one loop, observed tick by tick (the
//! policy's time, the shield's report: [`episode::drive`]), and what the runtime's judge says
//! of it.

use pastel::episode::{self, Episode};
use pastel_export::data::scenario::{FORMULA_CAPACITY, ScenarioSpec};
use pastel_rt::dynamics::DoubleIntegrator;
use pastel_rt::guidance::Guided;
use pastel_rt::judge::{self, Verdict};
use pastel_rt::policy::{Backend, CopyFrom, Planner, Policy};
use pastel_rt::repair::{DEFAULT_SCRATCH, Receding, Repaired, Warm};
use pastel_rt::shield::{Shield, Tick};
use pastel_rt::spec::Spec;
use pastel_stl::monitor::DEFAULT_BUFFER;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

/// The two models of the paper.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Model {
    /// The PACT baseline: no spec anywhere.
    Pact,
    /// PASTEL: the spec token and the spec cross-attention.
    Pastel,
    /// No model: the MILP expert's open-loop plan (the exact reference), or repair from
    /// zero actions.
    #[serde(rename = "none")]
    Blind,
}

impl Model {
    pub fn name(self) -> &'static str {
        match self {
            Model::Pact => "pact",
            Model::Pastel => "pastel",
            Model::Blind => "none",
        }
    }

    pub fn title(self) -> &'static str {
        match self {
            Model::Pact => "PACT",
            Model::Pastel => "PASTEL",
            Model::Blind => "no model",
        }
    }
}

/// What wraps the model.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Mode {
    /// The model alone (its actions clamped to the actuators).
    Off,
    /// The safety shield: the spec's invariants that braking can keep, and the state bounds.
    Safety,
    /// Mission guidance by imagined completions, inside the safety shield.
    Guided,
    /// Receding-horizon repair (gradient ascent on the spec's robustness over the remaining
    /// actions, warm-started by the model), inside the safety shield.
    Repair,
    /// Repair from zero actions, no model asked: what the optimiser reaches on its own.
    #[serde(rename = "repair-zero")]
    #[value(name = "repair-zero")]
    RepairZero,
    /// The MILP expert's plan from the start, executed open loop: the exact reference of what
    /// is satisfiable (no model, no shield, no noise).
    Expert,
}

/// Guidance's settings: candidates per tick, their spread, the seed.
#[derive(Clone, Copy, Debug)]
pub struct Guidance {
    pub candidates: usize,
    pub sigma: f64,
    pub seed: u64,
    /// The imagined robustness that ends a tick's search.
    pub enough: f64,
}

/// One invariant of the spec that a rollout broke (the judge's count).
#[derive(Clone, Debug, Serialize)]
pub struct Violation {
    /// Where the invariant is written in the spec's text: `line L, column C`.
    pub invariant: String,
    /// The first sample at which its condition failed.
    pub first: usize,
    /// Samples of its window at which its condition failed.
    pub samples: usize,
    /// A mission obligation (a reach-and-stay from elsewhere), not a safety invariant: its
    /// failure is the mission's, and not counted in `invariant_violated`.
    pub obligation: bool,
}

/// One executed rollout and its measures: a record of the `--json` file.
#[derive(Clone, Debug, Serialize)]
pub struct Record {
    pub model: Model,
    pub shield: bool,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub shield_mode: Option<Mode>,
    /// Index of the spec in the evaluated list (φ1, φ2, φ3 for the paper).
    pub spec: usize,
    pub spec_name: String,
    /// The initial state `[x, y, vx, vy]` (also `states[0]`).
    pub start: [f64; 4],
    /// Which of the seeded initial states it is (the i of `evaluate`'s draws for `--seed`).
    pub start_index: usize,
    /// `states[k]`, k = 0..=H.
    pub states: Vec<[f64; 4]>,
    /// `actions[k]`: executed between `states[k]` and `states[k + 1]` (at `states[H]` no action
    /// is taken: the spec reads its action channels as zero).
    pub actions: Vec<[f64; 2]>,
    /// ρ(φ, 0) on the executed trajectory, by the runtime's judge.
    pub robustness: f64,
    pub satisfied: bool,
    /// Whether an invariant of the spec (a forbidden box however written, a speed or actuator
    /// limit it states) failed at a sample of its window.
    pub invariant_violated: bool,
    /// The invariants broken, where.
    pub violations: Vec<Violation>,
    /// Samples whose state left the workspace or the speed limit.
    pub outside_bounds: usize,
    /// Ticks at which the model proposed an action outside the actuator box.
    pub proposals_outside_box: usize,
    /// Mean ‖u(k+1) − u(k)‖₂ of the executed actions.
    pub smoothness: f64,
    /// Ticks at which the shield changed the (clamped) proposal.
    pub shield_changed: usize,
    /// Mean wall time of one tick (the policy, the shield and guidance), µs.
    pub latency_us: f64,
    /// Wall time of the first tick's `act`, µs (repair's first tick climbs from every warm
    /// start with its larger budget; the expert's whole solve).
    pub first_tick_us: f64,
    /// Repair's rows: the best exact ρ any tick's plan reached (the executed past and the
    /// planned rest); at most 0 means no plan it found satisfied the spec: it was lost.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub planned_rho: Option<f64>,
    /// The MILP expert's answer (its rows only).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub expert: Option<crate::expert::Answer>,
    /// The suite's case (its scenario file's name), in `--suite` runs.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub case: Option<String>,
    /// The shield's reports (for the bounds plot; not written to JSON).
    #[serde(skip)]
    pub ticks: Vec<Tick>,
}

/// Why a rollout failed: the policy refused a tick (a message; the policies' errors differ).
#[derive(Debug)]
pub struct RunError(pub String);

impl std::fmt::Display for RunError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

/// The spec a rollout runs, with what places its positions in the user's text.
pub struct Task<'a> {
    pub index: usize,
    pub name: &'a str,
    /// The spec as the runtime reads it (its formula parsed with the regions defined first).
    pub spec: &'a ScenarioSpec,
    /// The user's text, without the region definitions.
    pub text: &'a str,
    /// Bytes of the region definitions put before `text`.
    pub prefix: usize,
    /// The disturbance on every executed action.
    pub noise: Noise,
}

/// Seeded Gaussian noise of standard deviation `sigma` added to each component of every
/// executed action (then clamped into the actuator box by the loop): the same draws for
/// every row, one sequence per start.
#[derive(Clone, Copy, Debug)]
pub struct Noise {
    pub sigma: f64,
    pub seed: u64,
    /// The bound the shield is told each executed action component may deviate by.
    pub bound: f64,
}

/// A policy whose actions are executed with [`Noise`] added: it learns what was executed
/// through `executed`, and the rest from the states that follow, as a robot would.
struct Disturbed<P> {
    inner: P,
    sigma: f64,
    rng: ChaCha8Rng,
}

impl<P> Disturbed<P> {
    fn new(inner: P, noise: Noise, start: usize) -> Self {
        let seed = noise.seed ^ (start as u64).wrapping_mul(0xD1B5_4A32_D192_ED03);
        Disturbed {
            inner,
            sigma: noise.sigma,
            rng: ChaCha8Rng::seed_from_u64(seed),
        }
    }

    /// One standard normal draw (Box–Muller).
    fn normal(&mut self) -> f64 {
        let u: f64 = 1.0 - self.rng.random::<f64>();
        let v: f64 = self.rng.random::<f64>();
        (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()
    }
}

impl<P: Policy> Policy for Disturbed<P> {
    type Error = P::Error;

    fn reset<const N: usize>(&mut self, spec: &Spec<N>) -> Result<(), Self::Error> {
        self.inner.reset(spec)
    }

    fn act(&mut self, state: [f32; 4]) -> Result<[f32; 2], Self::Error> {
        let action = self.inner.act(state)?;
        if self.sigma == 0.0 {
            return Ok(action);
        }
        let noise = [self.normal(), self.normal()];
        Ok([0, 1].map(|c| (f64::from(action[c]) + self.sigma * noise[c]) as f32))
    }

    fn executed(&mut self, action: [f32; 2]) -> Result<(), Self::Error> {
        self.inner.executed(action)
    }
}

impl Task<'_> {
    /// `line L, column C` of the spec's byte `offset` (of the text with the definitions).
    pub fn position(&self, offset: usize) -> String {
        let offset = offset.saturating_sub(self.prefix).min(self.text.len());
        let before = &self.text[..self.text.floor_char_boundary(offset)];
        let line = before.matches('\n').count() + 1;
        let column = before.rsplit('\n').next().map_or(0, |l| l.chars().count()) + 1;
        format!("line {line}, column {column}")
    }
}

/// What a rollout's observer reads of the policy after each `act`: the shield's report, and
/// the ρ of the plan a planner follows (repair's).
type Report<P> = fn(&P) -> (Option<Tick>, Option<f64>);

/// Runs `policy` on the task from start `x0` (the `start`-th) through the runtime's one loop
/// ([`episode::drive`]), its actions disturbed by the task's noise; `report` reads the policy
/// after each `act`. The policy comes back.
fn drive<P: Policy>(
    policy: P,
    robot: &DoubleIntegrator,
    task: &Task<'_>,
    (start, x0): (usize, [f64; 4]),
    report: Report<P>,
) -> Result<(Episode, P), RunError>
where
    P::Error: std::fmt::Display,
{
    let disturbed = Disturbed::new(policy, task.noise, start);
    let (run, disturbed) = episode::drive(disturbed, robot, task.spec, x0, |d| report(&d.inner))
        .map_err(|e| RunError(e.error.to_string()))?;
    Ok((run, disturbed.inner))
}

/// The judge's verdict on an executed rollout of `task`.
pub fn judged(
    task: &Task<'_>,
    robot: &DoubleIntegrator,
    states: &[[f64; 4]],
    actions: &[[f64; 2]],
) -> Result<Verdict, RunError> {
    let mut scratch = vec![0.0; judge::scratch_len(task.spec)];
    judge::judge(task.spec, robot, states, actions, &mut scratch)
        .map_err(|e| RunError(e.to_string()))
}

/// Measures an executed rollout into its record.
fn record(
    model: Model,
    mode: Mode,
    task: &Task<'_>,
    robot: &DoubleIntegrator,
    start: usize,
    run: Episode,
) -> Result<Record, RunError> {
    let Episode {
        states,
        actions,
        outside,
        ticks,
        planned,
        tick_ns,
        first_act_ns,
    } = run;
    let verdict = judged(task, robot, &states, &actions)?;
    let violations = verdict
        .invariants
        .iter()
        .filter_map(|v| {
            Some(Violation {
                invariant: task.position(task.spec.formula().offset(v.conjunct.node())),
                first: v.first?,
                samples: v.violated,
                obligation: v.obligation,
            })
        })
        .collect();
    let shield_changed = ticks.iter().filter(|t| t.intervention.is_some()).count();
    Ok(Record {
        model,
        shield: !matches!(mode, Mode::Off | Mode::Expert),
        shield_mode: (mode != Mode::Off).then_some(mode),
        spec: task.index,
        spec_name: task.name.to_owned(),
        start: states.first().copied().unwrap_or([f64::NAN; 4]),
        start_index: start,
        states,
        actions,
        robustness: verdict.robustness,
        satisfied: verdict.satisfied,
        invariant_violated: verdict.invariant_violated(),
        violations,
        outside_bounds: verdict.outside_bounds,
        proposals_outside_box: outside,
        smoothness: verdict.smoothness,
        shield_changed,
        latency_us: tick_ns / 1e3,
        first_tick_us: first_act_ns / 1e3,
        planned_rho: planned,
        expert: None,
        case: None,
        ticks,
    })
}

/// The record of the expert's plan executed as it is: judged, nothing shielded, no tick timed
/// (the caller fills in the cost).
pub fn planned(
    model: Model,
    task: &Task<'_>,
    robot: &DoubleIntegrator,
    start: usize,
    (states, actions): (Vec<[f64; 4]>, Vec<[f64; 2]>),
) -> Result<Record, RunError> {
    let run = Episode {
        states,
        actions,
        outside: 0,
        ticks: vec![],
        planned: None,
        tick_ns: 0.0,
        first_act_ns: 0.0,
    };
    record(model, Mode::Expert, task, robot, start, run)
}

/// The expert's record of a start without a plan: its first state alone, not satisfied.
pub fn unplanned(model: Model, task: &Task<'_>, start: usize, x0: [f64; 4]) -> Record {
    Record {
        model,
        shield: false,
        shield_mode: Some(Mode::Expert),
        spec: task.index,
        spec_name: task.name.to_owned(),
        start: x0,
        start_index: start,
        states: vec![x0],
        actions: vec![],
        robustness: f64::NEG_INFINITY,
        satisfied: false,
        invariant_violated: false,
        violations: vec![],
        outside_bounds: 0,
        proposals_outside_box: 0,
        smoothness: 0.0,
        shield_changed: 0,
        latency_us: 0.0,
        first_tick_us: 0.0,
        planned_rho: None,
        expert: None,
        case: None,
        ticks: vec![],
    }
}

/// The shield the example runs, with room for every spec a scenario holds.
type ExampleShield<P> = Shield<P, FORMULA_CAPACITY, DEFAULT_BUFFER>;

/// The example's shield around `policy`, told the task's disturbance bound.
fn example_shield<P: Policy>(
    policy: P,
    robot: &DoubleIntegrator,
    task: &Task<'_>,
) -> Result<ExampleShield<P>, RunError>
where
    P::Error: std::fmt::Display,
{
    let mut shield: ExampleShield<P> = Shield::with_capacity(policy, *robot);
    shield
        .set_disturbance(task.noise.bound)
        .map_err(|e| RunError(e.to_string()))?;
    Ok(shield)
}

/// One rollout of `model` under `mode` (`Off` or `Safety`) for `task` from `x0`; the planner
/// comes back for the next rollout.
pub fn rollout<B: Backend>(
    planner: Planner<B>,
    model: Model,
    mode: Mode,
    robot: &DoubleIntegrator,
    task: &Task<'_>,
    (start, x0): (usize, [f64; 4]),
) -> Result<(Record, Planner<B>), RunError>
where
    B::Error: std::fmt::Display,
{
    let (run, planner) = match mode {
        Mode::Off => drive(planner, robot, task, (start, x0), |_| (None, None))?,
        Mode::Safety => {
            let shield = example_shield(planner, robot, task)?;
            let (run, shield) = drive(shield, robot, task, (start, x0), |s| (s.last_tick(), None))?;
            (run, shield.into_policy())
        }
        Mode::Guided | Mode::Repair | Mode::RepairZero | Mode::Expert => {
            return Err(RunError(
                "guidance and repair imagine on a copy of the KV cache: they need --backend \
                 native"
                    .into(),
            ));
        }
    };
    Ok((record(model, mode, task, robot, start, run)?, planner))
}

/// What wraps a model's two planners (one follows the episode, one imagines on its own
/// cache) inside the shield.
#[derive(Clone, Copy, Debug)]
pub enum LookAhead {
    /// Mission guidance by imagined candidates.
    Guided(Guidance),
    /// Receding-horizon repair, warm-started by the model's imagined completion.
    Repair(Receding),
}

/// One shielded rollout of a model's two planners under `wrapper`.
pub fn imagining_rollout<B: CopyFrom>(
    (main, imagine): (Planner<B>, Planner<B>),
    model: Model,
    wrapper: LookAhead,
    robot: &DoubleIntegrator,
    task: &Task<'_>,
    (start, x0): (usize, [f64; 4]),
) -> Result<Record, RunError>
where
    B::Error: std::fmt::Display,
{
    match wrapper {
        LookAhead::Guided(guidance) => {
            // Each start its own perturbations, the same for every spec and run.
            let seed = guidance.seed ^ (start as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15);
            let mut guided: Guided<B, FORMULA_CAPACITY> = Guided::with_capacity(
                main,
                imagine,
                *robot,
                (guidance.candidates, guidance.sigma, seed),
            )
            .map_err(|e| RunError(e.to_string()))?;
            guided.set_enough(guidance.enough);
            let report: Report<ExampleShield<_>> = |s| (s.last_tick(), None);
            shielded(
                guided,
                model,
                Mode::Guided,
                (robot, task),
                (start, x0),
                report,
            )
        }
        LookAhead::Repair(settings) => {
            let mode = match settings.warm {
                Warm::Model => Mode::Repair,
                Warm::Zero => Mode::RepairZero,
            };
            let mut repaired: Box<Repaired<B, FORMULA_CAPACITY, DEFAULT_SCRATCH>> =
                Box::new(Repaired::new(main, imagine, *robot, settings));
            let report: Report<ExampleShield<&mut Repaired<B, FORMULA_CAPACITY>>> =
                |s| (s.last_tick(), s.policy().last_replan().map(|r| r.rho));
            shielded(
                &mut *repaired,
                model,
                mode,
                (robot, task),
                (start, x0),
                report,
            )
        }
    }
}

/// One rollout of `policy` inside the shield, recorded under `mode`.
fn shielded<P: Policy>(
    policy: P,
    model: Model,
    mode: Mode,
    (robot, task): (&DoubleIntegrator, &Task<'_>),
    (start, x0): (usize, [f64; 4]),
    report: Report<ExampleShield<P>>,
) -> Result<Record, RunError>
where
    P::Error: std::fmt::Display,
{
    let shield = example_shield(policy, robot, task)?;
    let (run, _) = drive(shield, robot, task, (start, x0), report)?;
    record(model, mode, task, robot, start, run)
}
