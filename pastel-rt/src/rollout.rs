//! The closed loop: a [`Policy`] plans, the true dynamics execute, and the executed state,
//! never the model's own prediction of it, is what the policy sees next.
//!
//! Each step the policy's action is clamped into the actuator box (counted in
//! [`Outcome::clamped`]); the clamped action is executed and reported back with
//! [`Policy::executed`]. An action that is NaN or infinite cannot be executed: the robot
//! holds the actuators at the point of the box nearest zero for the rest of the episode, and
//! [`Outcome::non_finite_at`] says when that began (the rule of the training's closed-loop
//! evaluation). The caller owns the trajectory buffers; nothing is allocated.
//!
//! ```
//! use pastel_rt::dynamics::DoubleIntegrator;
//! use pastel_rt::policy::{CHANNEL_NAMES, Policy, SpecTokens};
//! use pastel_rt::rollout::rollout;
//!
//! /// Brakes toward (5, 5): a policy needs no model.
//! struct Home;
//! impl Policy for Home {
//!     type Error = core::convert::Infallible;
//!     fn reset(&mut self, _: &SpecTokens) -> Result<(), Self::Error> { Ok(()) }
//!     fn act(&mut self, s: [f32; 4]) -> Result<[f32; 2], Self::Error> {
//!         Ok([0.2 * (5.0 - s[0]) - s[2], 0.2 * (5.0 - s[1]) - s[3]])
//!     }
//! }
//!
//! let robot = DoubleIntegrator::double_integrator([0.0, 10.0, 0.0, 10.0], 1.0, 0.5).unwrap();
//! let phi: pastel_stl::Formula = pastel_stl::Formula::parse("F[0,5] x >= 4", &CHANNEL_NAMES).unwrap();
//! let spec = SpecTokens::encode(&phi).unwrap();
//! let (mut states, mut actions) = ([[0.0; 4]; 31], [[0.0; 2]; 30]);
//! let outcome = rollout(&mut Home, &robot, &spec, [1.0, 1.0, 0.0, 0.0], &mut states, &mut actions).unwrap();
//! assert_eq!(outcome.non_finite_at, None);
//! assert!(states[30][0] > 4.0 && robot.action_within(&actions[0]));
//! ```

use crate::dynamics::DoubleIntegrator;
use crate::policy::{ACTION_DIM, Policy, STATE_DIM, SpecTokens};

/// How an episode went, besides its trajectory.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Outcome {
    /// Steps whose planned action left the actuator box and was clamped.
    pub clamped: usize,
    /// The first step whose planned action was NaN or infinite (the actuators held from
    /// there on), if any.
    pub non_finite_at: Option<usize>,
}

/// Why a rollout stopped.
#[derive(Clone, Debug, PartialEq)]
#[non_exhaustive]
pub enum RolloutError<E> {
    /// `states` must be one longer than `actions`, and `actions` not empty.
    Length {
        /// `states.len()`.
        states: usize,
        /// `actions.len()`.
        actions: usize,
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
            RolloutError::Length { states, actions } => write!(
                f,
                "a rollout of {actions} actions needs {} states, not {states} (and at least \
                 one action)",
                actions + 1
            ),
            RolloutError::BadInitial => {
                f.write_str("the initial state is not finite or leaves the state bounds")
            }
            RolloutError::Policy { step, error } => write!(f, "step {step}: {error}"),
        }
    }
}

impl<E: core::fmt::Debug + core::fmt::Display> core::error::Error for RolloutError<E> {}

/// Runs `policy` on `spec` from `initial` through `dynamics` for `actions.len()` steps:
/// `states[0] = initial`, `states[t + 1] = step(states[t], actions[t])`, every action the
/// executed (clamped) one.
///
/// # Errors
/// [`RolloutError`]: buffers of the wrong lengths, a bad initial state, or a refusal of the
/// policy (the buffers hold the trajectory up to that step).
pub fn rollout<P: Policy + ?Sized>(
    policy: &mut P,
    dynamics: &DoubleIntegrator,
    spec: &SpecTokens,
    initial: [f64; STATE_DIM],
    states: &mut [[f64; STATE_DIM]],
    actions: &mut [[f64; ACTION_DIM]],
) -> Result<Outcome, RolloutError<P::Error>> {
    if actions.is_empty() || states.len() != actions.len() + 1 {
        return Err(RolloutError::Length {
            states: states.len(),
            actions: actions.len(),
        });
    }
    if !dynamics.state_within(&initial) {
        return Err(RolloutError::BadInitial);
    }
    let refused = |step| move |error| RolloutError::Policy { step, error };
    policy.reset(spec).map_err(refused(0))?;
    let hold = dynamics
        .action_bounds()
        .map(|(lo, hi)| 0.0_f64.clamp(lo, hi));
    let mut outcome = Outcome {
        clamped: 0,
        non_finite_at: None,
    };
    states[0] = initial;
    for t in 0..actions.len() {
        let executed = if outcome.non_finite_at.is_some() {
            hold
        } else {
            let planned = policy
                .act(states[t].map(|v| v as f32))
                .map_err(refused(t))?;
            let planned = planned.map(f64::from);
            match dynamics.clamp_action(&planned) {
                Some(action) => {
                    outcome.clamped += usize::from(action != planned);
                    policy
                        .executed(action.map(|v| v as f32))
                        .map_err(refused(t))?;
                    action
                }
                None => {
                    outcome.non_finite_at = Some(t);
                    hold
                }
            }
        };
        actions[t] = executed;
        states[t + 1] = dynamics.step(&states[t], &executed);
    }
    Ok(outcome)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::policy::CHANNEL_NAMES;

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
        fn reset(&mut self, _: &SpecTokens) -> Result<(), Self::Error> {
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

    fn spec() -> SpecTokens {
        let phi: pastel_stl::Formula =
            pastel_stl::Formula::parse("F[0,3] x >= 2", &CHANNEL_NAMES).unwrap();
        SpecTokens::encode(&phi).unwrap()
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
            &spec(),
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
            &spec(),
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
    fn bad_buffers_initial_states_and_refusals_are_errors() {
        let plan = [[0.0, 0.0]];
        let mut p = Script::new(&plan);
        let (r, x) = (robot(), spec());
        let (mut s, mut a) = ([[0.0; 4]; 3], [[0.0; 2]; 3]);
        let e = rollout(&mut p, &r, &x, [1.0; 4], &mut s, &mut a).unwrap_err();
        assert_eq!(
            e,
            RolloutError::Length {
                states: 3,
                actions: 3
            }
        );
        assert!(e.to_string().contains("needs 4 states"));
        let (mut s, mut a) = ([[0.0; 4]; 3], [[0.0; 2]; 2]);
        for bad in [
            [f64::NAN, 1.0, 0.0, 0.0],
            [11.0, 1.0, 0.0, 0.0],
            [1.0, 1.0, 2.0, 0.0],
        ] {
            let e = rollout(&mut p, &r, &x, bad, &mut s, &mut a).unwrap_err();
            assert_eq!(e, RolloutError::BadInitial);
        }
        // The script runs out at step 1: the trajectory up to it is written.
        let e = rollout(&mut p, &r, &x, [1.0, 1.0, 0.0, 0.0], &mut s, &mut a).unwrap_err();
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
