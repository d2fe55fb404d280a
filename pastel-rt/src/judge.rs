//! The one judge: from a spec and an executed trajectory, whether it satisfies the spec, by
//! how much, and how each of the spec's invariants fared, whatever its syntax (a named box, an
//! inline one, `!(O1 | O2)`, a half-plane, `!F[0,30] O1`, a condition on the actions), plus
//! what no spec says but every user asks: the state bounds left, the actuator box left, how
//! smooth the actions were. Every tool reports through it (the rollout example's columns and
//! JSON fields), so that no two of them count an obstacle hit differently.
//!
//! The signal is [`signal`](crate::signal)'s: states `s_0 ..= s_T`, actions `a_0 .. a_{T-1}`,
//! the action channels zero at `s_T`. The caller owns the scratch ([`scratch_len`]); nothing
//! is allocated.
//!
//! ```
//! use pastel_rt::dynamics::DoubleIntegrator;
//! use pastel_rt::judge::{judge, scratch_len};
//! use pastel_rt::spec::Spec;
//!
//! let robot = DoubleIntegrator::double_integrator([0.0, 10.0, 0.0, 10.0], 1.0, 0.5).unwrap();
//! let spec: Spec<32> = Spec::parse("F[0,2] x >= 2 & !(F[0,2] (x >= 1.2 & x <= 1.8))", 2).unwrap();
//! // Through the forbidden strip at t = 1, then past x = 2.
//! let states = [[1.0, 0.0, 0.5, 0.0], [1.5, 0.0, 0.5, 0.0], [2.0, 0.0, 0.5, 0.0]];
//! let actions = [[0.0, 0.0], [0.0, 0.0]];
//! let mut scratch = vec![0.0; scratch_len(&spec)];
//! let verdict = judge(&spec, &robot, &states, &actions, &mut scratch).unwrap();
//! assert!(!verdict.satisfied);
//! let strip = verdict.invariants[0];
//! assert_eq!((strip.violated, strip.first), (1, Some(1)));
//! assert!((verdict.robustness - strip.robustness).abs() < 1e-12);
//! ```

use heapless::Vec;
use pastel_stl::{EvalError, Trace, robustness};

use crate::dynamics::DoubleIntegrator;
use crate::signal::{ACTION_DIM, CHANNELS, STATE_DIM, sample, write};
use crate::spec::{Conjunct, MAX_CONJUNCTS, Spec, timeless_values};

/// How one candidate invariant of the spec fared.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct InvariantVerdict {
    /// The conjunct (its node in the spec's formula).
    pub conjunct: Conjunct,
    /// A mission obligation from this trajectory's start ([`Spec::is_obligation`]: a
    /// reach-and-stay from elsewhere), not a safety invariant: its failures are the
    /// mission's, not counted by [`Verdict::invariant_violated`].
    pub obligation: bool,
    /// Its robustness at t = 0: the least of its condition's over its window.
    pub robustness: f64,
    /// Samples of its window at which the condition did not hold (robustness ≤ 0).
    pub violated: usize,
    /// The first of them.
    pub first: Option<usize>,
}

/// What the judge says of one executed trajectory.
#[derive(Clone, Debug, PartialEq)]
pub struct Verdict {
    /// ρ(φ, 0).
    pub robustness: f64,
    /// ρ(φ, 0) > 0.
    pub satisfied: bool,
    /// Each of the spec's candidate invariants
    /// ([`Split::invariants`](crate::spec::Split::invariants)), in the order written.
    pub invariants: Vec<InvariantVerdict, MAX_CONJUNCTS>,
    /// Samples whose state leaves the dynamics' state bounds (the workspace, the speed limit).
    pub outside_bounds: usize,
    /// Executed actions outside the actuator box.
    pub outside_actuators: usize,
    /// Mean ‖a_{t+1} − a_t‖₂ over the executed actions (0 for fewer than two).
    pub smoothness: f64,
}

impl Verdict {
    /// Whether a safety invariant (not a mission obligation) failed at some sample.
    pub fn invariant_violated(&self) -> bool {
        self.invariants
            .iter()
            .any(|i| i.violated > 0 && !i.obligation)
    }
}

/// Why a trajectory could not be judged.
#[derive(Clone, Copy, Debug, PartialEq)]
#[non_exhaustive]
pub enum JudgeError {
    /// The trajectory is not the spec's episode: `steps + 1` states and `steps` actions.
    Length {
        /// `states.len()`.
        states: usize,
        /// `actions.len()`.
        actions: usize,
        /// The spec's steps.
        steps: usize,
    },
    /// `scratch` is shorter than [`scratch_len`].
    Scratch {
        /// [`scratch_len`].
        needed: usize,
        /// Its length.
        got: usize,
    },
    /// The robustness could not be computed (a non-finite state or action).
    Eval(EvalError),
}

impl core::fmt::Display for JudgeError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            JudgeError::Length {
                states,
                actions,
                steps,
            } => write!(
                f,
                "judge: {states} states and {actions} actions are not an episode of {steps} \
                 steps ({} states, {steps} actions)",
                steps + 1
            ),
            JudgeError::Scratch { needed, got } => {
                write!(f, "judge: scratch of {got} values, needs {needed}")
            }
            JudgeError::Eval(e) => write!(f, "judge: {e}"),
        }
    }
}

impl core::error::Error for JudgeError {
    fn source(&self) -> Option<&(dyn core::error::Error + 'static)> {
        match self {
            JudgeError::Eval(e) => Some(e),
            _ => None,
        }
    }
}

/// Scratch values [`judge`] needs for `spec`'s episodes.
pub fn scratch_len<const N: usize>(spec: &Spec<N>) -> usize {
    let n = spec.samples();
    n.saturating_mul(CHANNELS)
        .saturating_add(robustness::scratch_len(spec.formula(), n))
}

/// Judges the executed trajectory `states`, `actions` against `spec` for a robot with
/// `dynamics` (see the [module docs](self)).
///
/// # Errors
/// [`JudgeError`]: a trajectory that is not the spec's episode, too little scratch, or
/// non-finite values.
pub fn judge<const N: usize>(
    spec: &Spec<N>,
    dynamics: &DoubleIntegrator,
    states: &[[f64; STATE_DIM]],
    actions: &[[f64; ACTION_DIM]],
    scratch: &mut [f64],
) -> Result<Verdict, JudgeError> {
    let steps = spec.steps();
    if states.len() != steps + 1 || actions.len() != steps {
        return Err(JudgeError::Length {
            states: states.len(),
            actions: actions.len(),
            steps,
        });
    }
    let needed = scratch_len(spec);
    if scratch.len() < needed {
        return Err(JudgeError::Scratch {
            needed,
            got: scratch.len(),
        });
    }
    let (signal, rest) = scratch.split_at_mut(states.len() * CHANNELS);
    let signal = write(states, actions, signal).ok_or(JudgeError::Length {
        states: states.len(),
        actions: actions.len(),
        steps,
    })?;
    let trace = Trace::new(signal, CHANNELS).map_err(JudgeError::Eval)?;
    let rho = robustness::evaluate(spec.formula(), &trace, rest)
        .map_err(JudgeError::Eval)?
        .first()
        .copied()
        .ok_or(JudgeError::Eval(EvalError::Undefined {
            t: 0,
            horizon: spec.formula().horizon(spec.formula().root()),
            len: states.len(),
        }))?;

    // Each sample's timeless values once, read by every invariant whose window holds it.
    let first = states[0].map(|v| f64::from(v as f32));
    let mut invariants: Vec<InvariantVerdict, MAX_CONJUNCTS> = spec
        .split()
        .invariants()
        .map(|conjunct| InvariantVerdict {
            conjunct: *conjunct,
            // Classified on the first state as a policy is given it (f32), as the shield does.
            obligation: spec.is_obligation(conjunct, &first),
            robustness: f64::INFINITY,
            violated: 0,
            first: None,
        })
        .collect();
    let mut values = [0.0_f64; N];
    for t in 0..=steps {
        let Some(s) = sample(states, actions, t).filter(|_| !invariants.is_empty()) else {
            break;
        };
        timeless_values(spec.formula(), &s, &mut values);
        for verdict in &mut invariants {
            let Conjunct::Invariant { interval, .. } = verdict.conjunct else {
                continue;
            };
            let open = interval.lo as usize <= t && interval.hi.is_none_or(|hi| t <= hi as usize);
            let Some(v) = verdict.conjunct.condition_in(&values).filter(|_| open) else {
                continue;
            };
            verdict.robustness = verdict.robustness.min(v);
            if v.partial_cmp(&0.0) != Some(core::cmp::Ordering::Greater) {
                verdict.violated += 1;
                verdict.first.get_or_insert(t);
            }
        }
    }

    let outside_bounds = states.iter().filter(|s| !dynamics.state_within(s)).count();
    let outside_actuators = actions
        .iter()
        .filter(|a| !dynamics.action_within(a))
        .count();
    let smoothness = if actions.len() > 1 {
        actions
            .windows(2)
            .map(|w| libm::hypot(w[1][0] - w[0][0], w[1][1] - w[0][1]))
            .sum::<f64>()
            / (actions.len() - 1) as f64
    } else {
        0.0
    };
    Ok(Verdict {
        robustness: rho,
        satisfied: rho > 0.0,
        invariants,
        outside_bounds,
        outside_actuators,
        smoothness,
    })
}
