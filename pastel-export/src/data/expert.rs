//! Expert trajectories: solve the MICP, re-simulate, verify with `pastel-stl`.

use std::time::{Duration, Instant};

use microlp::{SolveOptions, SolveOutcome, TerminationReason};
use pastel_stl::{Trace, robustness};

use crate::Error;
use crate::data::micp::{self, Encoding};
use crate::data::qp;
use crate::data::scenario::{CHANNELS, MAX_TIME_LIMIT_S, MIN_TIME_LIMIT_S, Scenario, SpecFormula};

/// A trajectory of `horizon + 1` samples.
#[derive(Clone, Debug, PartialEq)]
pub struct Trajectory {
    /// (x, y, vx, vy) per sample.
    pub states: Vec<[f64; 4]>,
    /// (ux, uy) per sample (the last one moves nothing).
    pub actions: Vec<[f64; 2]>,
    /// ρ(φ, 0) of the re-simulated trajectory, checked by `pastel-stl`.
    pub robustness: f64,
    /// Whether the QP stage produced it (else it is the MILP's solution).
    pub smoothed: bool,
}

impl Trajectory {
    /// Row-major samples in [`CHANNELS`] order, by the runtime's one rule
    /// ([`pastel_rt::signal`]): the last sample takes no action, its action channels read
    /// zero (whatever the solver left in the stored last action, which moves nothing).
    pub fn signal(&self) -> Vec<f64> {
        let steps = self.states.len().saturating_sub(1);
        let actions = &self.actions[..steps.min(self.actions.len())];
        let mut out = vec![0.0; self.states.len() * CHANNELS.len()];
        match pastel_rt::signal::write(&self.states, actions, &mut out) {
            Some(_) => out,
            // Not a trajectory (states and actions of other lengths): nothing to judge.
            None => Vec::new(),
        }
    }
}

/// Why no trajectory came back.
#[derive(Clone, Debug, PartialEq)]
pub enum Failure {
    /// The solver proved that no trajectory from this state (or prefix) satisfies the spec with
    /// the margin.
    Infeasible,
    /// The node cap (`expert.node_limit`) passed before any feasible point was found. The cap
    /// counts branch-and-bound nodes, so this is the same on every machine.
    Capped,
    /// A solution came back but failed verification (counted, never written).
    Rejected {
        /// Its re-simulated robustness.
        robustness: f64,
    },
}

/// The machine-independent work of one or more solves: what the README's throughput table
/// reports beside wall-clock times (which vary about 2× between machines of one kind).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Cost {
    /// Branch-and-bound nodes whose LP was solved (feasibility stage and L1 stage).
    pub nodes: u64,
    /// Simplex pivots, root LPs included.
    pub lp_iterations: u64,
    /// Solves that returned their incumbent at the node cap, short of the MIP gap.
    pub node_capped: u64,
}

impl std::ops::AddAssign for Cost {
    fn add_assign(&mut self, other: Cost) {
        self.nodes += other.nodes;
        self.lp_iterations += other.lp_iterations;
        self.node_capped += other.node_capped;
    }
}

impl Cost {
    fn add_stats(&mut self, stats: microlp::Stats) {
        self.nodes += stats.nodes_solved;
        self.lp_iterations += stats.lp_iterations;
    }
}

/// A solver of the compiled program: the seam where another MILP solver would plug in.
///
/// Its answer must depend on the program alone, never on the clock or the machine's load: a
/// work limit (nodes, iterations) decides when to stop, and a time limit may only abort with
/// [`Error::TimeLimit`].
pub trait Solver {
    /// The value of every variable (by `Variable::idx`) of an optimal or near-optimal solution;
    /// the work done is added to `cost` (whatever the outcome, as far as the solver reports it).
    ///
    /// # Errors
    /// [`Failure::Infeasible`] or [`Failure::Capped`]; [`Error::TimeLimit`] when the safety
    /// net fires; [`Error`] for solver faults.
    fn solve(
        &self,
        encoding: &Encoding,
        cost: &mut Cost,
    ) -> Result<Result<Vec<f64>, Failure>, Error>;
}

/// `microlp`'s branch and bound, to a relative gap, with a node cap that decides and a time
/// cap that is only a safety net.
#[derive(Clone, Copy, Debug)]
pub struct Microlp {
    /// Relative MIP gap at which to stop.
    pub mip_gap: f64,
    /// Branch-and-bound node cap per stage (deterministic): the feasibility stage gives up at
    /// it ([`Failure::Capped`]), the L1 stage returns its incumbent.
    pub node_limit: Option<u64>,
    /// Wall-clock safety net per stage: when it passes, the solve fails with
    /// [`Error::TimeLimit`] (never a redraw, never an early incumbent), so the clock can stop
    /// a run but cannot change what it writes.
    pub time_limit: Duration,
}

impl Microlp {
    /// The scenario's expert settings.
    ///
    /// # Errors
    /// [`Error::Scenario`] if they break the rules of [`Scenario::validate`] (the fields are
    /// public, so they may have changed since loading).
    pub fn from_scenario(scenario: &Scenario) -> Result<Self, Error> {
        let e = &scenario.expert;
        let seconds = e.time_limit_s;
        let time_limit = Duration::try_from_secs_f64(seconds)
            .ok()
            .filter(|_| (MIN_TIME_LIMIT_S..=MAX_TIME_LIMIT_S).contains(&seconds))
            .ok_or_else(|| {
                Error::scenario_value(
                    "expert.time_limit_s",
                    format!("{seconds:?}"),
                    format!("must be in [{MIN_TIME_LIMIT_S}, {MAX_TIME_LIMIT_S}] seconds"),
                )
            })?;
        let solver = Microlp {
            mip_gap: e.mip_gap,
            node_limit: e.node_limit,
            time_limit,
        };
        solver.check()?;
        Ok(solver)
    }

    /// The settings `microlp` would refuse or panic on, as errors.
    fn check(&self) -> Result<(), Error> {
        if !(self.mip_gap.is_finite() && (0.0..=1.0).contains(&self.mip_gap)) {
            return Err(Error::scenario_value(
                "expert.mip_gap",
                format!("{:?}", self.mip_gap),
                "must be a relative gap in [0, 1]",
            ));
        }
        if self.node_limit == Some(0) {
            return Err(Error::scenario_value(
                "expert.node_limit",
                0,
                "must be at least 1",
            ));
        }
        // The solver adds the limit to `Instant::now()`, which panics on overflow.
        if Instant::now().checked_add(self.time_limit).is_none() {
            return Err(Error::scenario_value(
                "expert.time_limit_s",
                format!("{:?}", self.time_limit),
                "past what the clock can represent",
            ));
        }
        Ok(())
    }

    fn time_limit_error(&self, stage: &str) -> Error {
        Error::TimeLimit {
            stage: stage.into(),
            limit: self.time_limit,
        }
    }
}

impl Solver for Microlp {
    fn solve(
        &self,
        encoding: &Encoding,
        cost: &mut Cost,
    ) -> Result<Result<Vec<f64>, Failure>, Error> {
        self.check()?;
        let options = |warm_start| {
            let mut o = SolveOptions::default();
            o.time_limit = Some(self.time_limit);
            o.mip_gap = self.mip_gap;
            o.node_limit = self.node_limit;
            o.warm_start = warm_start;
            o
        };
        // First any feasible point (much cheaper to find), then the L1 optimum from there:
        // the branch and bound starts with an incumbent instead of searching for one.
        let outcome = match encoding.feasibility.solve_with(options(None)) {
            Ok(outcome) => outcome,
            Err(microlp::Error::Infeasible) => return Ok(Err(Failure::Infeasible)),
            Err(e) => return Err(Error::Solver { source: e.into() }),
        };
        cost.add_stats(outcome.stats());
        if outcome.termination_reason() == TerminationReason::TimeLimit {
            return Err(self.time_limit_error("feasibility"));
        }
        let warm = match outcome {
            SolveOutcome::Solution(feasible) => feasible.iter().collect(),
            SolveOutcome::Interrupted(_) => return Ok(Err(Failure::Capped)),
        };
        let outcome = match encoding.problem.solve_with(options(Some(warm))) {
            Ok(outcome) => outcome,
            Err(microlp::Error::Infeasible) => return Ok(Err(Failure::Infeasible)),
            Err(e) => return Err(Error::Solver { source: e.into() }),
        };
        cost.add_stats(outcome.stats());
        match (outcome.termination_reason(), outcome) {
            (TerminationReason::TimeLimit, _) => Err(self.time_limit_error("L1")),
            (_, SolveOutcome::Interrupted(_)) => Ok(Err(Failure::Capped)),
            (reason, SolveOutcome::Solution(solution)) => {
                if reason == TerminationReason::NodeLimit {
                    cost.node_capped += 1;
                }
                Ok(Ok(solution.iter().map(|(_, v)| v).collect()))
            }
        }
    }
}

/// Re-simulates `actions` from `initial` through the scenario's dynamics.
pub fn simulate(scenario: &Scenario, initial: [f64; 4], actions: &[[f64; 2]]) -> Vec<[f64; 4]> {
    let mut states = Vec::with_capacity(actions.len());
    let mut state = initial;
    for (t, &action) in actions.iter().enumerate() {
        states.push(state);
        if t + 1 < actions.len() {
            state = scenario.dynamics.step(state, action);
        }
    }
    states
}

/// One expert trajectory for `formula` from `initial`: compile, solve the MILP, smooth it
/// with the QP stage (when the scenario asks), re-simulate, and verify that
/// ρ(φ, 0) ≥ `min_robustness − 1e-6`. A smoothed trajectory that fails verification falls back
/// to the MILP's own. [`continue_from`] with the initial state alone and the scenario's
/// margin.
///
/// # Errors
/// [`Error`] for compile or solver faults (an initial state outside the bounds included) and
/// the time cap ([`Error::TimeLimit`]); a [`Failure`] when there is no trajectory to keep.
pub fn trajectory(
    scenario: &Scenario,
    formula: &SpecFormula,
    initial: [f64; 4],
    solver: &impl Solver,
) -> Result<Result<Trajectory, Failure>, Error> {
    let margin = scenario.expert.min_robustness;
    continue_from(
        scenario,
        formula,
        &[initial],
        &[],
        margin,
        solver,
        &mut Cost::default(),
    )
}

/// The expert from the middle of a trajectory: the states at t = 0..=k (`states`) and the
/// actions at t = 0..k (`actions`) are fixed, and the rest is planned so that the *whole*
/// trajectory, past and future, satisfies `formula` with ρ(φ, 0) ≥ `min_robustness`.
///
/// The compiler encodes the whole horizon with the prefix fixed ([`micp::encode_from`]: its
/// predicates fold into constants, so it costs no binary, and with [`micp::Presolve::Reach`]
/// the states reachable from it decide more), the solver plans the rest, the QP
/// stage smooths it with the same prefix fixed ([`qp::smooth_from`]), and the trajectory is
/// re-simulated from `states[0]` and verified with `pastel-stl` as [`trajectory`] does. The
/// returned actions at t < k are `actions`, bit for bit, and its states are re-simulated:
/// states that came from [`simulate`] (or `Dynamics::step`) come back bit for bit too. This is
/// what a DAgger loop calls from the states a learner drifts into; its cost is added to
/// `cost`.
///
/// An impossible spec from that prefix is an answer, not an error: [`Failure::Infeasible`]
/// (decided at compile time when the prefix alone rules φ out).
///
/// # Errors
/// As [`trajectory`], and [`Error::Input`] for a prefix [`micp::encode_from`] refuses
/// (lengths, bounds, states that do not follow the dynamics).
pub fn continue_from(
    scenario: &Scenario,
    formula: &SpecFormula,
    states: &[[f64; 4]],
    actions: &[[f64; 2]],
    min_robustness: f64,
    solver: &impl Solver,
    cost: &mut Cost,
) -> Result<Result<Trajectory, Failure>, Error> {
    let reach = micp::Presolve::Reach;
    let encoding = micp::encode_from(
        formula,
        &scenario.dynamics,
        states,
        actions,
        min_robustness,
        reach,
    )?;
    // Checked by the compiler: at least one state.
    let initial = states[0];
    if encoding.constant == Some(false) {
        // The bounds (and the prefix) alone rule every trajectory out: nothing to solve.
        return Ok(Err(Failure::Infeasible));
    }
    let values = match solver.solve(&encoding, cost)? {
        Ok(values) => values,
        Err(failure) => return Ok(Err(failure)),
    };
    let value = |v: microlp::Variable| values.get(v.idx()).copied().unwrap_or(f64::NAN);
    let check = |actions, smoothed| {
        verified(
            scenario,
            formula,
            initial,
            actions,
            min_robustness,
            smoothed,
        )
    };
    if scenario.expert.smooth {
        let on: Vec<&micp::Leaf> = encoding
            .leaves
            .iter()
            .filter(|l| value(l.binary) > 0.5)
            .collect();
        if let Some(smooth) = qp::smooth_from(&scenario.dynamics, initial, actions, &on)
            && let Ok(t) = check(smooth, true)?
        {
            return Ok(Ok(t));
        }
    }
    // The prefix's actions exactly (the solver holds them to its tolerance only).
    let planned = encoding
        .actions
        .iter()
        .enumerate()
        .map(|(t, &[ux, uy])| actions.get(t).copied().unwrap_or([value(ux), value(uy)]))
        .collect();
    check(planned, false)
}

/// Re-simulates `actions` and keeps the trajectory if `pastel-stl` finds the margin.
fn verified(
    scenario: &Scenario,
    formula: &SpecFormula,
    initial: [f64; 4],
    actions: Vec<[f64; 2]>,
    margin: f64,
    smoothed: bool,
) -> Result<Result<Trajectory, Failure>, Error> {
    let states = simulate(scenario, initial, &actions);
    let mut trajectory = Trajectory {
        states,
        actions,
        robustness: f64::NAN,
        smoothed,
    };
    let signal = trajectory.signal();
    let trace = Trace::new(&signal, CHANNELS.len()).map_err(Error::Eval)?;
    let rho = robustness::evaluate_vec(formula, &trace).map_err(Error::Eval)?;
    let rho0 = rho.first().copied().unwrap_or(f64::NEG_INFINITY);
    // NaN cannot pass: `is_nan` is checked explicitly.
    if rho0.is_nan() || rho0 < margin - 1e-6 {
        return Ok(Err(Failure::Rejected { robustness: rho0 }));
    }
    trajectory.robustness = rho0;
    Ok(Ok(trajectory))
}
