//! One closed-loop episode, observed as the tools report it: the runtime's one loop
//! (`pastel_rt::rollout::rollout_with`) with every call timed, the shield's tick reports, how
//! often the model's own proposal left the actuator box, and the best ρ a plan reached. The
//! rollout example and the Python package's `pastel.rollout` both run their episodes here, so
//! their records agree bit for bit.

use std::ops::ControlFlow;

use pastel_rt::dynamics::DoubleIntegrator;
use pastel_rt::policy::Policy;
use pastel_rt::rollout::{RolloutError, rollout_with};
use pastel_rt::shield::Tick;
use pastel_rt::spec::Spec;

use crate::timed::Timed;

/// What [`drive`] saw of one episode.
#[derive(Clone, Debug)]
pub struct Episode {
    /// The executed states, `steps + 1` of them.
    pub states: Vec<[f64; 4]>,
    /// The executed actions (clamped into the actuator box by the loop).
    pub actions: Vec<[f64; 2]>,
    /// Ticks whose proposal (the model's own, before a shield) was outside the actuator box.
    pub outside: usize,
    /// The shield's report of every tick (none without a shield).
    pub ticks: Vec<Tick>,
    /// The best ρ a planner's plan reached at any tick (repair's; `None` for the others).
    pub planned: Option<f64>,
    /// Mean time of a tick (the policy's `act` and `executed`), ns.
    pub tick_ns: f64,
    /// The first tick's `act`, ns (where a planner loads its spec and plans from scratch).
    pub first_act_ns: f64,
}

/// Why [`drive`] stopped: the loop's error, and whether the policy refused the spec at
/// `reset`, before its first `act` (the loop calls both step 0).
#[derive(Debug)]
pub struct Stopped<E> {
    /// The runtime loop's error.
    pub error: RolloutError<E>,
    /// The policy refused the spec itself (an episode longer than the model plans, a spec
    /// its encoder cannot take), not a tick.
    pub at_reset: bool,
}

/// Runs `policy` on `spec` from `x0` through the runtime's loop and returns what it saw, and
/// the policy. After each `act`, `report` reads the policy's shield report and the ρ of the
/// plan it follows (`|_| (None, None)` for a bare planner).
///
/// ```
/// use pastel::episode::drive;
/// use pastel_rt::dynamics::DoubleIntegrator;
/// use pastel_rt::policy::Policy;
/// use pastel_rt::spec::Spec;
///
/// /// Pushes right, whatever it sees.
/// struct Right;
/// impl Policy for Right {
///     type Error = core::convert::Infallible;
///     fn reset<const N: usize>(&mut self, _: &Spec<N>) -> Result<(), Self::Error> { Ok(()) }
///     fn act(&mut self, _: [f32; 4]) -> Result<[f32; 2], Self::Error> { Ok([2.0, 0.0]) }
/// }
///
/// let robot = DoubleIntegrator::double_integrator([0.0, 10.0, 0.0, 10.0], 1.0, 0.5).unwrap();
/// let spec: Spec = Spec::parse("F[0,10] x >= 3", 10).unwrap();
/// let (episode, _) = drive(Right, &robot, &spec, [1.0, 5.0, 0.0, 0.0], |_| (None, None)).unwrap();
/// assert_eq!((episode.states.len(), episode.actions.len()), (11, 10));
/// assert_eq!(episode.outside, 10, "every proposal (2.0) is outside the box (0.5)");
/// assert_eq!(episode.actions[0], [0.5, 0.0], "the loop executes it clamped");
/// ```
///
/// # Errors
/// [`Stopped`] with the loop's error: a start that is not finite or leaves the state bounds,
/// or a call the policy refused.
pub fn drive<P: Policy, const N: usize>(
    policy: P,
    robot: &DoubleIntegrator,
    spec: &Spec<N>,
    x0: [f64; 4],
    mut report: impl FnMut(&P) -> (Option<Tick>, Option<f64>),
) -> Result<(Episode, P), Stopped<P::Error>> {
    let steps = spec.steps();
    let mut timed = Timed::new(policy);
    let (mut states, mut actions) = (vec![[0.0; 4]; steps + 1], vec![[0.0; 2]; steps]);
    let (mut outside, mut ticks, mut planned) = (0, vec![], None::<f64>);
    let looped = rollout_with(
        &mut timed,
        robot,
        spec,
        x0,
        (&mut states, &mut actions),
        |step, timed| {
            if let Some(proposed) = step.proposed {
                let (tick, rho) = report(&timed.inner);
                planned = rho.map(|r| planned.map_or(r, |p| p.max(r)));
                // The model's own proposal: what the shield was given, if there is one.
                let proposal = tick.map_or(proposed, |t| t.proposed);
                outside += usize::from(!robot.action_within(&proposal.map(f64::from)));
                ticks.extend(tick);
            }
            ControlFlow::Continue(())
        },
    );
    if let Err(error) = looped {
        let at_reset =
            matches!(error, RolloutError::Policy { step: 0, .. }) && timed.acts.is_empty();
        return Err(Stopped { error, at_reset });
    }
    let tick_ns = (timed.acting() + timed.executed).as_nanos() as f64 / steps.max(1) as f64;
    let first_act_ns = timed.acts.first().map_or(0.0, |d| d.as_nanos() as f64);
    let episode = Episode {
        states,
        actions,
        outside,
        ticks,
        planned,
        tick_ns,
        first_act_ns,
    };
    Ok((episode, timed.inner))
}
