//! The exact reference: the MILP expert of `pastel-export` (the one that made the training
//! data) planning the whole episode from each start, open loop. A start it finds a plan for is
//! satisfiable; one it proves infeasible is not; one where it stops at its node cap is unknown.

use std::time::Instant;

use pastel_export::data::expert::{self, Cost, Failure, Microlp};
use pastel_export::data::scenario::Scenario;
use pastel_rt::dynamics::DoubleIntegrator;
use serde::Serialize;

use crate::run::{self, Mode, Model, Record, RunError, Task};

/// The margin the expert must satisfy the spec by: just above zero, so that "found" means
/// "satisfiable".
pub const MARGIN: f64 = 1e-3;

/// What the expert answered from one start.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Answer {
    /// A verified plan: the start is satisfiable.
    Found,
    /// Proved infeasible: no trajectory from this start satisfies the spec.
    Infeasible,
    /// Stopped at the node cap (`expert.node_limit`) without a plan: unknown.
    Capped,
    /// A plan that failed verification: unknown.
    Rejected,
}

/// The expert's record from `x0`: its plan executed open loop (no noise), judged like every
/// other row; a start without a plan keeps its first state alone.
pub fn rollout(
    scenario: &Scenario,
    robot: &DoubleIntegrator,
    task: &Task<'_>,
    (start, x0): (usize, [f64; 4]),
) -> Result<Record, RunError> {
    let solver = Microlp::from_scenario(scenario).map_err(|e| RunError(e.to_string()))?;
    let steps = task.spec.steps();
    let clock = Instant::now();
    let answer = expert::continue_from(
        scenario,
        task.spec.formula(),
        &[x0],
        &[],
        MARGIN,
        &solver,
        &mut Cost::default(),
    )
    .map_err(|e| RunError(e.to_string()))?;
    let took = clock.elapsed().as_secs_f64() * 1e6;
    let (states, actions, answer) = match answer {
        Ok(plan) => {
            let actions = plan.actions[..steps.min(plan.actions.len())].to_vec();
            (plan.states, actions, Answer::Found)
        }
        Err(Failure::Infeasible) => (vec![x0], vec![], Answer::Infeasible),
        Err(Failure::Capped) => (vec![x0], vec![], Answer::Capped),
        Err(Failure::Rejected { .. }) => (vec![x0], vec![], Answer::Rejected),
    };
    let mut record = if answer == Answer::Found {
        run::planned(Model::Blind, task, robot, start, (states, actions))?
    } else {
        run::unplanned(Model::Blind, task, start, x0)
    };
    record.expert = Some(answer);
    record.first_tick_us = took;
    record.latency_us = took / steps.max(1) as f64;
    debug_assert_eq!(record.shield_mode, Some(Mode::Expert));
    Ok(record)
}
