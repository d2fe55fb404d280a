//! The closed loop, written once: a [`Policy`] plans, the true dynamics execute, and the
//! executed state, never the model's own prediction of it, is what the policy sees next.
//! Every tool that closes the loop calls [`drive`] (guidance's imagination, from the middle of
//! an episode) or [`rollout`] (an episode from its start, into the caller's buffers): the
//! runtime's tests and benches, the rollout example, the MCU check.
//!
//! **The actuators' rule**, one for all of them ([`Actuators`]): each tick the policy's
//! action is clamped into the actuator box (counted in [`Outcome::clamped`]), executed, and
//! reported back with [`Policy::executed`]. An action that is NaN or infinite cannot be
//! executed: from that tick on the robot holds the actuators at the point of the box nearest
//! zero and the policy is not asked again ([`Outcome::non_finite_at`] says when). The last
//! sample `s_T` takes no action: its action channels read zero
//! ([`signal`](crate::signal)'s rule), and the observer sees it so.
//!
//! ```
//! use pastel_rt::dynamics::DoubleIntegrator;
//! use pastel_rt::policy::Policy;
//! use pastel_rt::rollout::rollout;
//! use pastel_rt::spec::Spec;
//!
//! /// Brakes toward (5, 5): a policy needs no model.
//! struct Home;
//! impl Policy for Home {
//!     type Error = core::convert::Infallible;
//!     fn reset<const N: usize>(&mut self, _: &Spec<N>) -> Result<(), Self::Error> { Ok(()) }
//!     fn act(&mut self, s: [f32; 4]) -> Result<[f32; 2], Self::Error> {
//!         Ok([0.2 * (5.0 - s[0]) - s[2], 0.2 * (5.0 - s[1]) - s[3]])
//!     }
//! }
//!
//! let robot = DoubleIntegrator::double_integrator([0.0, 10.0, 0.0, 10.0], 1.0, 0.5).unwrap();
//! let spec: Spec<8> = Spec::parse("F[0,5] x >= 4", 30).unwrap();
//! let (mut states, mut actions) = ([[0.0; 4]; 31], [[0.0; 2]; 30]);
//! let outcome = rollout(&mut Home, &robot, &spec, [1.0, 1.0, 0.0, 0.0], &mut states, &mut actions).unwrap();
//! assert_eq!(outcome.non_finite_at, None);
//! assert!(states[30][0] > 4.0 && robot.action_within(&actions[0]));
//! ```

use core::ops::ControlFlow;

use crate::dynamics::DoubleIntegrator;
use crate::policy::Policy;
use crate::signal::{ACTION_DIM, LAST_ACTION, STATE_DIM};
use crate::spec::Spec;

/// How an episode went, besides its trajectory.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Outcome {
    /// Ticks whose planned action left the actuator box and was clamped.
    pub clamped: usize,
    /// The first tick whose planned action was NaN or infinite (the actuators held from
    /// there on), if any.
    pub non_finite_at: Option<usize>,
    /// The tick after which the observer stopped the loop, if it did.
    pub stopped_at: Option<usize>,
}

/// One sample of the loop, as its observer sees it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Step {
    /// The tick: the time of `state`.
    pub t: usize,
    /// `s_t`.
    pub state: [f64; STATE_DIM],
    /// What the policy proposed at `s_t` (`None` while the actuators hold after a non-finite
    /// action, and at the last sample).
    pub proposed: Option<[f32; ACTION_DIM]>,
    /// `a_t`, executed: inside the actuator box and finite; [`LAST_ACTION`] at the last
    /// sample.
    pub action: [f64; ACTION_DIM],
}

/// Why a rollout stopped.
#[derive(Clone, Debug, PartialEq)]
#[non_exhaustive]
pub enum RolloutError<E> {
    /// `states` must be one longer than `actions`, and `actions` as long as the spec's
    /// episode.
    Length {
        /// `states.len()`.
        states: usize,
        /// `actions.len()`.
        actions: usize,
        /// The spec's steps.
        steps: usize,
    },
    /// The initial state is NaN, infinite or outside the dynamics' state bounds.
    BadInitial,
    /// The policy refused a call at this step (the trajectory is written up to it).
    Policy {
        /// The step.
        step: usize,
        /// The policy's reason.
        error: E,
    },
}

impl<E: core::fmt::Display> core::fmt::Display for RolloutError<E> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            RolloutError::Length {
                states,
                actions,
                steps,
            } => write!(
                f,
                "an episode of {steps} steps needs {steps} actions and {} states, not \
                 {actions} and {states}",
                steps + 1
            ),
            RolloutError::BadInitial => {
                f.write_str("the initial state is not finite or leaves the state bounds")
            }
            RolloutError::Policy { step, error } => write!(f, "step {step}: {error}"),
        }
    }
}

impl<E: core::error::Error + 'static> core::error::Error for RolloutError<E> {
    fn source(&self) -> Option<&(dyn core::error::Error + 'static)> {
        match self {
            RolloutError::Policy { error, .. } => Some(error),
            _ => None,
        }
    }
}

/// The actuators' rule (see the [module docs](self)): what is executed for a planned action.
#[derive(Clone, Copy, Debug)]
pub struct Actuators<'d> {
    dynamics: &'d DoubleIntegrator,
    /// The point of the box nearest zero.
    hold: [f64; ACTION_DIM],
    outcome: Outcome,
}

impl<'d> Actuators<'d> {
    /// The actuators of `dynamics`, at the start of an episode.
    pub fn new(dynamics: &'d DoubleIntegrator) -> Self {
        Actuators {
            dynamics,
            hold: dynamics
                .action_bounds()
                .map(|(lo, hi)| 0.0_f64.clamp(lo, hi)),
            outcome: Outcome {
                clamped: 0,
                non_finite_at: None,
                stopped_at: None,
            },
        }
    }

    /// Whether they hold (a non-finite action was planned): the policy is not asked again.
    pub fn holding(&self) -> bool {
        self.outcome.non_finite_at.is_some()
    }

    /// What is executed at tick `t` for `planned` (`None`: the actuators hold).
    pub fn execute(&mut self, t: usize, planned: Option<[f32; ACTION_DIM]>) -> [f64; ACTION_DIM] {
        let Some(planned) = planned.filter(|_| !self.holding()) else {
            return self.hold;
        };
        let planned = planned.map(f64::from);
        match self.dynamics.clamp_action(&planned) {
            Some(action) => {
                self.outcome.clamped += usize::from(action != planned);
                action
            }
            None => {
                self.outcome.non_finite_at = Some(t);
                self.hold
            }
        }
    }

    /// The counts so far.
    pub fn outcome(&self) -> Outcome {
        self.outcome
    }
}

/// Runs `policy`, already reset and in the middle of its episode or at its start, from
/// `state` at tick `t` to the last sample `s_end`, through `dynamics`; `observe` sees every
/// sample `t ..= end` with the policy after its tick, and may stop the loop. The policy is
/// not reset.
///
/// # Errors
/// [`RolloutError::Policy`] if the policy refuses a call.
pub fn drive<P: Policy + ?Sized>(
    policy: &mut P,
    dynamics: &DoubleIntegrator,
    (t, state): (usize, [f64; STATE_DIM]),
    end: usize,
    mut observe: impl FnMut(&Step, &P) -> ControlFlow<()>,
) -> Result<Outcome, RolloutError<P::Error>> {
    let mut actuators = Actuators::new(dynamics);
    let mut x = state;
    for t in t..=end {
        let last = t == end;
        let proposed = if last || actuators.holding() {
            None
        } else {
            let refused = |error| RolloutError::Policy { step: t, error };
            Some(policy.act(x.map(|v| v as f32)).map_err(refused)?)
        };
        let action = if last {
            LAST_ACTION
        } else {
            let action = actuators.execute(t, proposed);
            if !actuators.holding() {
                policy
                    .executed(action.map(|v| v as f32))
                    .map_err(|error| RolloutError::Policy { step: t, error })?;
            }
            action
        };
        let step = Step {
            t,
            state: x,
            proposed,
            action,
        };
        if observe(&step, policy).is_break() {
            let mut outcome = actuators.outcome();
            outcome.stopped_at = Some(t);
            return Ok(outcome);
        }
        if !last {
            x = dynamics.step(&x, &action);
        }
    }
    Ok(actuators.outcome())
}

/// Runs `policy` on `spec` from `initial` through `dynamics` for the spec's episode:
/// `states[0] = initial`, `states[t + 1] = step(states[t], actions[t])`, every action the
/// executed one ([`Actuators`]).
///
/// # Errors
/// [`RolloutError`]: buffers of the wrong lengths, a bad initial state, or a refusal of the
/// policy (the buffers hold the trajectory up to that step).
pub fn rollout<P: Policy + ?Sized, const N: usize>(
    policy: &mut P,
    dynamics: &DoubleIntegrator,
    spec: &Spec<N>,
    initial: [f64; STATE_DIM],
    states: &mut [[f64; STATE_DIM]],
    actions: &mut [[f64; ACTION_DIM]],
) -> Result<Outcome, RolloutError<P::Error>> {
    rollout_with(
        policy,
        dynamics,
        spec,
        initial,
        (states, actions),
        |_, _| ControlFlow::Continue(()),
    )
}

/// [`rollout`] with an observer of every sample (see [`drive`]): a shield's per-tick report,
/// a timer, a monitor.
///
/// # Errors
/// As [`rollout`].
pub fn rollout_with<P: Policy + ?Sized, const N: usize>(
    policy: &mut P,
    dynamics: &DoubleIntegrator,
    spec: &Spec<N>,
    initial: [f64; STATE_DIM],
    (states, actions): (&mut [[f64; STATE_DIM]], &mut [[f64; ACTION_DIM]]),
    mut observe: impl FnMut(&Step, &P) -> ControlFlow<()>,
) -> Result<Outcome, RolloutError<P::Error>> {
    let steps = spec.steps();
    if actions.len() != steps || states.len() != steps + 1 {
        return Err(RolloutError::Length {
            states: states.len(),
            actions: actions.len(),
            steps,
        });
    }
    if !dynamics.state_within(&initial) {
        return Err(RolloutError::BadInitial);
    }
    policy
        .reset(spec)
        .map_err(|error| RolloutError::Policy { step: 0, error })?;
    // Each state is written as soon as it is known, so that a refusal leaves the trajectory
    // up to the refusing tick.
    states[0] = initial;
    drive(policy, dynamics, (0, initial), steps, |step, policy| {
        if let (Some(a), Some(next)) = (actions.get_mut(step.t), states.get_mut(step.t + 1)) {
            *a = step.action;
            *next = dynamics.step(&step.state, &step.action);
        }
        observe(step, policy)
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Replays `plan`, recording what it was told.
    struct Script<'a> {
        plan: &'a [[f32; 2]],
        t: usize,
        seen: [[f32; 4]; 8],
        executed: [[f32; 2]; 8],
    }

    impl<'a> Script<'a> {
        fn new(plan: &'a [[f32; 2]]) -> Self {
            Script {
                plan,
                t: 0,
                seen: [[0.0; 4]; 8],
                executed: [[0.0; 2]; 8],
            }
        }
    }

    impl Policy for Script<'_> {
        type Error = &'static str;
        fn reset<const N: usize>(&mut self, _: &Spec<N>) -> Result<(), Self::Error> {
            self.t = 0;
            Ok(())
        }
        fn act(&mut self, state: [f32; 4]) -> Result<[f32; 2], Self::Error> {
            self.seen[self.t] = state;
            let a = *self.plan.get(self.t).ok_or("out of plan")?;
            self.t += 1;
            Ok(a)
        }
        fn executed(&mut self, action: [f32; 2]) -> Result<(), Self::Error> {
            self.executed[self.t - 1] = action;
            Ok(())
        }
    }

    fn spec(steps: usize) -> Spec<16> {
        Spec::parse("F[0,2] x >= 2", steps).unwrap()
    }

    fn robot() -> DoubleIntegrator {
        DoubleIntegrator::double_integrator([0.0, 10.0, 0.0, 10.0], 1.0, 0.5).unwrap()
    }

    #[test]
    fn executed_states_and_clamped_actions_are_fed_back() {
        let plan = [[0.25, 0.0], [2.0, -0.1], [0.0, 0.0]];
        let mut p = Script::new(&plan);
        let (mut s, mut a) = ([[0.0; 4]; 4], [[0.0; 2]; 3]);
        let out = rollout(
            &mut p,
            &robot(),
            &spec(3),
            [1.0, 1.0, 0.0, 0.0],
            &mut s,
            &mut a,
        )
        .unwrap();
        assert_eq!(out.clamped, 1);
        assert_eq!(out.non_finite_at, None);
        assert_eq!(a[1], [0.5, -0.1_f32 as f64]);
        assert_eq!(p.executed[1], [0.5, -0.1]);
        assert_eq!(s[1], [1.0, 1.0, 0.25, 0.0]);
        assert_eq!(s[2], [1.25, 1.0, 0.75, -0.1_f32 as f64]);
        // What the policy saw at t = 2 is the executed state, in f32.
        assert_eq!(p.seen[2], s[2].map(|v| v as f32));
    }

    #[test]
    fn a_non_finite_action_holds_the_actuators_and_is_reported() {
        let plan = [[0.5, 0.5], [f32::NAN, 0.0]];
        let mut p = Script::new(&plan);
        let (mut s, mut a) = ([[0.0; 4]; 5], [[0.0; 2]; 4]);
        let out = rollout(
            &mut p,
            &robot(),
            &spec(4),
            [1.0, 1.0, 0.0, 0.0],
            &mut s,
            &mut a,
        )
        .unwrap();
        assert_eq!(out.non_finite_at, Some(1));
        assert_eq!(&a[1..], &[[0.0; 2]; 3]);
        // The policy is not asked again once it gave garbage.
        assert_eq!(p.t, 2);
        assert!(s.iter().flatten().all(|v| v.is_finite()));
    }

    #[test]
    fn the_observer_sees_every_sample_by_the_signal_rule_and_may_stop() {
        let plan = [[0.5, 0.0], [0.5, 0.1], [-0.2, 0.0]];
        let (mut s, mut a) = ([[0.0; 4]; 4], [[0.0; 2]; 3]);
        let mut seen = std::vec::Vec::new();
        rollout_with(
            &mut Script::new(&plan),
            &robot(),
            &spec(3),
            [1.0, 1.0, 0.0, 0.0],
            (&mut s, &mut a),
            |step, _| {
                seen.push(*step);
                ControlFlow::Continue(())
            },
        )
        .unwrap();
        assert_eq!(seen.len(), 4);
        for (t, step) in seen.iter().enumerate() {
            assert_eq!(step.t, t);
            assert_eq!(step.state, s[t]);
            let expected = crate::signal::sample(&s, &a, t).unwrap();
            assert_eq!(crate::signal::join(&step.state, &step.action), expected);
        }
        assert_eq!(seen[3].proposed, None);
        assert_eq!(seen[3].action, LAST_ACTION);
        // Stopping after tick 1 asks the policy twice.
        let mut p = Script::new(&plan);
        let out = rollout_with(
            &mut p,
            &robot(),
            &spec(3),
            [1.0, 1.0, 0.0, 0.0],
            (&mut s, &mut a),
            |step, _| {
                if step.t == 1 {
                    ControlFlow::Break(())
                } else {
                    ControlFlow::Continue(())
                }
            },
        )
        .unwrap();
        assert_eq!((out.stopped_at, p.t), (Some(1), 2));
    }

    #[test]
    fn bad_buffers_initial_states_and_refusals_are_errors() {
        let plan = [[0.0, 0.0]];
        let mut p = Script::new(&plan);
        let r = robot();
        let (mut s, mut a) = ([[0.0; 4]; 3], [[0.0; 2]; 3]);
        let e = rollout(&mut p, &r, &spec(3), [1.0; 4], &mut s, &mut a).unwrap_err();
        assert_eq!(
            e,
            RolloutError::Length {
                states: 3,
                actions: 3,
                steps: 3
            }
        );
        assert!(e.to_string().contains("4 states"), "{e}");
        // Buffers that fit each other but not the spec's episode.
        let (mut s, mut a) = ([[0.0; 4]; 3], [[0.0; 2]; 2]);
        assert!(matches!(
            rollout(&mut p, &r, &spec(3), [1.0; 4], &mut s, &mut a),
            Err(RolloutError::Length { steps: 3, .. })
        ));
        for bad in [
            [f64::NAN, 1.0, 0.0, 0.0],
            [11.0, 1.0, 0.0, 0.0],
            [1.0, 1.0, 2.0, 0.0],
        ] {
            let e = rollout(&mut p, &r, &spec(2), bad, &mut s, &mut a).unwrap_err();
            assert_eq!(e, RolloutError::BadInitial);
        }
        // The script runs out at step 1: the trajectory up to it is written.
        let e = rollout(&mut p, &r, &spec(2), [1.0, 1.0, 0.0, 0.0], &mut s, &mut a).unwrap_err();
        assert_eq!(
            e,
            RolloutError::Policy {
                step: 1,
                error: "out of plan"
            }
        );
        assert_eq!(s[1], [1.0, 1.0, 0.0, 0.0]);
    }
}
