//! Expert trajectories: solve the MICP, re-simulate, verify with `pastel-stl`.

use std::time::{Duration, Instant};

use microlp::{SolveOptions, SolveOutcome};
use pastel_stl::{Trace, robustness};

use crate::Error;
use crate::micp::{self, Encoding};
use crate::qp;
use crate::scenario::{CHANNELS, MAX_TIME_LIMIT_S, MIN_TIME_LIMIT_S, Scenario, SpecFormula};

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
    /// Row-major samples in [`CHANNELS`] order.
    pub fn signal(&self) -> Vec<f64> {
        self.states
            .iter()
            .zip(&self.actions)
            .flat_map(|(s, a)| [s[0], s[1], s[2], s[3], a[0], a[1]])
            .collect()
    }
}

/// Why no trajectory came back.
#[derive(Clone, Debug, PartialEq)]
pub enum Failure {
    /// The solver proved that no trajectory from this state satisfies the spec with the margin.
    Infeasible,
    /// The time cap passed before a solution was found.
    TimedOut,
    /// A solution came back but failed verification (counted, never written).
    Rejected {
        /// Its re-simulated robustness.
        robustness: f64,
    },
}

/// A solver of the compiled program: the seam where another MILP solver would plug in.
pub trait Solver {
    /// The value of every variable (by `Variable::idx`) of an optimal or near-optimal solution.
    ///
    /// # Errors
    /// [`Failure::Infeasible`] or [`Failure::TimedOut`]; [`Error`] for solver faults.
    fn solve(&self, encoding: &Encoding) -> Result<Result<Vec<f64>, Failure>, Error>;
}

/// `microlp`'s branch and bound, to a relative gap, with a node cap and a time cap.
#[derive(Clone, Copy, Debug)]
pub struct Microlp {
    /// Relative MIP gap at which to stop.
    pub mip_gap: f64,
    /// Branch-and-bound node cap (deterministic).
    pub node_limit: Option<u64>,
    /// Wall-clock cap per solve.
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
                Error::Scenario(format!(
                    "expert.time_limit_s = {seconds:?}: must be in [{MIN_TIME_LIMIT_S}, \
                     {MAX_TIME_LIMIT_S}] seconds"
                ))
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
            return Err(Error::Scenario(format!(
                "expert.mip_gap = {:?}: must be a relative gap in [0, 1]",
                self.mip_gap
            )));
        }
        if self.node_limit == Some(0) {
            return Err(Error::Scenario(
                "expert.node_limit = 0: must be at least 1".into(),
            ));
        }
        // The solver adds the limit to `Instant::now()`, which panics on overflow.
        if Instant::now().checked_add(self.time_limit).is_none() {
            return Err(Error::Scenario(format!(
                "time limit {:?} is past what the clock can represent",
                self.time_limit
            )));
        }
        Ok(())
    }
}

impl Solver for Microlp {
    fn solve(&self, encoding: &Encoding) -> Result<Result<Vec<f64>, Failure>, Error> {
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
        let warm = match encoding.feasibility.solve_with(options(None)) {
            Ok(SolveOutcome::Solution(feasible)) => feasible.iter().collect(),
            Ok(SolveOutcome::Interrupted(_)) => return Ok(Err(Failure::TimedOut)),
            Err(microlp::Error::Infeasible) => return Ok(Err(Failure::Infeasible)),
            Err(e) => return Err(Error::Solver(e.to_string())),
        };
        match encoding.problem.solve_with(options(Some(warm))) {
            Ok(SolveOutcome::Solution(solution)) => {
                Ok(Ok(solution.iter().map(|(_, v)| v).collect()))
            }
            Ok(SolveOutcome::Interrupted(_)) => Ok(Err(Failure::TimedOut)),
            Err(microlp::Error::Infeasible) => Ok(Err(Failure::Infeasible)),
            Err(e) => Err(Error::Solver(e.to_string())),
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
/// to the MILP's own.
///
/// # Errors
/// [`Error`] for compile or solver faults (an initial state outside the bounds included); a
/// [`Failure`] when there is no trajectory to keep.
pub fn trajectory(
    scenario: &Scenario,
    formula: &SpecFormula,
    initial: [f64; 4],
    solver: &impl Solver,
) -> Result<Result<Trajectory, Failure>, Error> {
    let margin = scenario.expert.min_robustness;
    let encoding = micp::encode(formula, &scenario.dynamics, initial, margin)?;
    if encoding.constant == Some(false) {
        // The bounds alone rule every trajectory out: nothing to solve.
        return Ok(Err(Failure::Infeasible));
    }
    let values = match solver.solve(&encoding)? {
        Ok(values) => values,
        Err(failure) => return Ok(Err(failure)),
    };
    let value = |v: microlp::Variable| values.get(v.idx()).copied().unwrap_or(f64::NAN);
    if scenario.expert.smooth {
        let on: Vec<&micp::Leaf> = encoding
            .leaves
            .iter()
            .filter(|l| value(l.binary) > 0.5)
            .collect();
        if let Some(actions) = qp::smooth(&scenario.dynamics, initial, &on)
            && let Ok(t) = verified(scenario, formula, initial, actions, true)?
        {
            return Ok(Ok(t));
        }
    }
    let actions = encoding
        .actions
        .iter()
        .map(|&[ux, uy]| [value(ux), value(uy)])
        .collect();
    verified(scenario, formula, initial, actions, false)
}

/// Re-simulates `actions` and keeps the trajectory if `pastel-stl` finds the margin.
fn verified(
    scenario: &Scenario,
    formula: &SpecFormula,
    initial: [f64; 4],
    actions: Vec<[f64; 2]>,
    smoothed: bool,
) -> Result<Result<Trajectory, Failure>, Error> {
    let margin = scenario.expert.min_robustness;
    let states = simulate(scenario, initial, &actions);
    let mut trajectory = Trajectory {
        states,
        actions,
        robustness: f64::NAN,
        smoothed,
    };
    let signal = trajectory.signal();
    let trace = Trace::new(&signal, CHANNELS.len()).map_err(|e| Error::Solver(e.to_string()))?;
    let rho =
        robustness::evaluate_vec(formula, &trace).map_err(|e| Error::Solver(e.to_string()))?;
    let rho0 = rho.first().copied().unwrap_or(f64::NEG_INFINITY);
    // NaN cannot pass: `is_nan` is checked explicitly.
    if rho0.is_nan() || rho0 < margin - 1e-6 {
        return Ok(Err(Failure::Rejected { robustness: rho0 }));
    }
    trajectory.robustness = rho0;
    Ok(Ok(trajectory))
}
