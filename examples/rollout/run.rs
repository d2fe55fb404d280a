//! One closed-loop rollout through `pastel-rt`, stepped tick by tick so that every tick's
//! timing and the shield's report are seen, and what is measured on it.

use std::time::Instant;

use pastel_export::scenario::{Region, SpecFormula};
use pastel_rt::dynamics::DoubleIntegrator;
use pastel_rt::guidance::{GuidanceError, Guided};
use pastel_rt::policy::{Backend, CopyFrom, Planner, Policy, SpecTokens};
use pastel_rt::shield::{Shield, ShieldError, Tick};
use pastel_stl::{Trace, robustness};
use serde::Serialize;

/// The two models of the paper.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Model {
    /// The PACT baseline: no spec anywhere.
    Pact,
    /// PASTEL: the spec token and the spec cross-attention.
    Pastel,
}

impl Model {
    pub fn name(self) -> &'static str {
        match self {
            Model::Pact => "pact",
            Model::Pastel => "pastel",
        }
    }

    pub fn title(self) -> &'static str {
        match self {
            Model::Pact => "PACT",
            Model::Pastel => "PASTEL",
        }
    }
}

/// What wraps the model.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Mode {
    /// The model alone (its actions clamped to the actuators).
    Off,
    /// The safety shield: the spec's invariants and the state bounds kept.
    Safety,
    /// Mission guidance by imagined completions, inside the safety shield.
    Guided,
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
    /// Which of the seeded initial states (the i of `evaluate`'s draws).
    pub start: usize,
    /// `states[k]`, k = 0..=H.
    pub states: Vec<[f64; 4]>,
    /// `actions[k]`: executed between `states[k]` and `states[k + 1]`.
    pub actions: Vec<[f64; 2]>,
    /// ρ(φ, 0) on the executed trajectory (the last sample's action zero), by `pastel-stl`.
    pub robustness: f64,
    pub satisfied: bool,
    /// Whether a state lies in a region the spec negates (`!O1`).
    pub obstacle_hit: bool,
    /// Ticks at which the model proposed an action outside the actuator box.
    pub proposals_outside_box: usize,
    /// Mean ‖u(k+1) − u(k)‖₂ of the executed actions.
    pub smoothness: f64,
    /// Ticks at which the shield changed the (clamped) proposal.
    pub shield_changed: usize,
    /// Mean wall time of one tick (the policy, the shield and guidance), µs.
    pub latency_us: f64,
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

/// What a rollout reads about the spec.
pub struct Spec<'a> {
    pub index: usize,
    pub name: &'a str,
    pub formula: &'a SpecFormula,
    pub tokens: &'a SpecTokens,
    /// The boxes the spec negates: entering one is an obstacle hit.
    pub obstacles: &'a [Region],
    /// Ticks per rollout (the scenario's horizon).
    pub horizon: usize,
}

/// What [`drive`] saw of one rollout.
struct Driven {
    states: Vec<[f64; 4]>,
    actions: Vec<[f64; 2]>,
    /// Ticks whose proposal was outside the actuator box.
    outside: usize,
    ticks: Vec<Tick>,
    /// Mean tick time, ns.
    latency: f64,
}

/// Steps `policy` from `x0` over `horizon` ticks through `robot`; `report` reads the shield's
/// tick after each `act`.
fn drive<P: Policy>(
    policy: &mut P,
    robot: &DoubleIntegrator,
    spec: &SpecTokens,
    x0: [f64; 4],
    horizon: usize,
    report: impl Fn(&P) -> Option<Tick>,
) -> Result<Driven, RunError>
where
    P::Error: std::fmt::Display,
{
    let fail = |e: P::Error| RunError(e.to_string());
    policy.reset(spec).map_err(fail)?;
    let (mut states, mut actions, mut ticks) = (vec![x0], vec![], vec![]);
    let (mut outside, mut nanos) = (0, 0.0);
    let mut x = x0;
    for _ in 0..horizon {
        let t0 = Instant::now();
        let proposed = policy.act(x.map(|v| v as f32)).map_err(fail)?;
        let tick = report(policy);
        // Without a shield the actuators clamp (and the model hears what was executed).
        let wanted = proposed.map(f64::from);
        let executed = robot.clamp_action(&wanted).unwrap_or([0.0; 2]);
        if executed != wanted {
            policy.executed(executed.map(|v| v as f32)).map_err(fail)?;
        }
        nanos += t0.elapsed().as_nanos() as f64;
        let proposal = tick.map_or(wanted, |t| t.proposed.map(f64::from));
        outside += usize::from(!robot.action_within(&proposal));
        ticks.extend(tick);
        x = robot.step(&x, &executed);
        states.push(x);
        actions.push(executed);
    }
    Ok(Driven {
        states,
        actions,
        outside,
        ticks,
        latency: nanos / horizon.max(1) as f64,
    })
}

/// ρ(φ, 0) of an executed trajectory: states with the executed actions, the last one zero.
pub fn robustness_of(formula: &SpecFormula, states: &[[f64; 4]], actions: &[[f64; 2]]) -> f64 {
    let mut flat = Vec::with_capacity(states.len() * 6);
    for (t, s) in states.iter().enumerate() {
        let u = actions.get(t).copied().unwrap_or([0.0; 2]);
        flat.extend_from_slice(&[s[0], s[1], s[2], s[3], u[0], u[1]]);
    }
    Trace::new(&flat, 6)
        .ok()
        .and_then(|trace| robustness::evaluate_vec(formula, &trace).ok())
        .and_then(|rho| rho.first().copied())
        .unwrap_or(f64::NAN)
}

/// Measures an executed rollout into its record.
fn record(model: Model, mode: Mode, spec: &Spec<'_>, start: usize, run: Driven) -> Record {
    let Driven {
        states,
        actions,
        outside,
        ticks,
        latency,
    } = run;
    let robustness = robustness_of(spec.formula, &states, &actions);
    let obstacle_hit = states
        .iter()
        .any(|s| spec.obstacles.iter().any(|o| o.contains(s[0], s[1])));
    let smoothness = if actions.len() > 1 {
        actions
            .windows(2)
            .map(|w| (w[1][0] - w[0][0]).hypot(w[1][1] - w[0][1]))
            .sum::<f64>()
            / (actions.len() - 1) as f64
    } else {
        0.0
    };
    let shield_changed = ticks.iter().filter(|t| t.intervention.is_some()).count();
    Record {
        model,
        shield: mode != Mode::Off,
        shield_mode: (mode != Mode::Off).then_some(mode),
        spec: spec.index,
        spec_name: spec.name.to_owned(),
        start,
        states,
        actions,
        robustness,
        satisfied: robustness > 0.0,
        obstacle_hit,
        proposals_outside_box: outside,
        smoothness,
        shield_changed,
        latency_us: latency / 1e3,
        ticks,
    }
}

/// One rollout of `model` under `mode` (`Off` or `Safety`) for `spec` from `x0`; the planner
/// comes back for the next rollout.
pub fn rollout<B: Backend>(
    planner: Planner<B>,
    model: Model,
    mode: Mode,
    robot: &DoubleIntegrator,
    spec: &Spec<'_>,
    (start, x0): (usize, [f64; 4]),
) -> Result<(Record, Planner<B>), RunError>
where
    B::Error: std::fmt::Display,
{
    let horizon = spec.horizon;
    let (run, planner) = match mode {
        Mode::Off => {
            let mut policy = planner;
            let run = drive(&mut policy, robot, spec.tokens, x0, horizon, |_| None)?;
            (run, policy)
        }
        Mode::Safety => {
            let mut shield = shield(planner, spec, robot)?;
            let run = drive(
                &mut shield,
                robot,
                spec.tokens,
                x0,
                horizon,
                Shield::last_tick,
            )?;
            (run, shield.into_policy())
        }
        Mode::Guided => {
            return Err(RunError(
                "guidance imagines on a copy of the KV cache: it needs --backend native".into(),
            ));
        }
    };
    Ok((record(model, mode, spec, start, run), planner))
}

/// One guided and shielded rollout: `main` acts, `imagine` (the same model over its own
/// cache) imagines the candidates' completions.
pub fn guided_rollout<B: CopyFrom>(
    (main, imagine): (Planner<B>, Planner<B>),
    model: Model,
    guidance: Guidance,
    robot: &DoubleIntegrator,
    spec: &Spec<'_>,
    (start, x0): (usize, [f64; 4]),
) -> Result<Record, RunError>
where
    B::Error: std::fmt::Display,
{
    // Each start its own perturbations, the same for every spec and run.
    let seed = guidance.seed ^ (start as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15);
    let mut guided = Guided::new(
        main,
        imagine,
        spec.formula,
        *robot,
        (guidance.candidates, guidance.sigma, seed),
    )
    .map_err(|e: GuidanceError<_>| RunError(e.to_string()))?;
    guided.set_enough(guidance.enough);
    let mut shield = shield(guided, spec, robot)?;
    let run = drive(
        &mut shield,
        robot,
        spec.tokens,
        x0,
        spec.horizon,
        Shield::last_tick,
    )?;
    Ok(record(model, Mode::Guided, spec, start, run))
}

fn shield<'f, P: Policy>(
    policy: P,
    spec: &Spec<'f>,
    robot: &DoubleIntegrator,
) -> Result<Shield<'f, P, { pastel_export::scenario::FORMULA_CAPACITY }>, RunError>
where
    P::Error: std::fmt::Display,
{
    Shield::new(policy, spec.formula, *robot)
        .map_err(|e: ShieldError<P::Error>| RunError(e.to_string()))
}
