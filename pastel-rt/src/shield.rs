//! The runtime safety shield: [`Shield`] keeps, around any [`Policy`], the spec's invariants
//! that its backup can keep, and the dynamics' state bounds.
//!
//! **What it enforces.** The spec's [`Split`] names the candidates: each top-level
//! invariant `G[a,b] ψ` (or `!F[a,b] ψ`) with `ψ` a condition on one sample. At the first tick
//! each is classified by the state the robot starts in:
//! - a **safety invariant** has its window open at once (`a = 0`) or holds at the first state
//!   (`G[0,30] !O1`, `G[0,30] vx <= 0.8`, `G[5,30] !O2` from outside `O2`). The shield enforces
//!   it from the first tick at which its backup, braking to rest and holding, keeps it from the
//!   state the robot is in (normally the first), to the end of the episode;
//! - a **mission obligation** asks the robot to be somewhere later: its window opens later and
//!   it fails at the first state (`G[25,30] R3`, reach-and-stay, from outside `R3`). Braking
//!   where the robot stands would break it, so it is not enforced: it is reported, and aimed at
//!   by guidance. Once its window is open and the robot is there and can stay, it is enforced
//!   for the rest of the window;
//! - a safety invariant that does not hold at a sample of its window (a start inside a
//!   forbidden box) is **broken**: the conjunct is lost, and the shield's best effort is to
//!   steer toward it, by the action that maximises its condition's robustness two steps ahead
//!   (the action held; for a condition on the action, at this sample) among the actions that
//!   keep the enforced ones, until the backup can keep it; from then on it is enforced. A
//!   robot that starts inside an obstacle leaves it by the nearest face, and does not re-enter.
//!
//! Everything else in the spec (`F[20,30] R3`, a top-level `|`) is the mission: reported,
//! never enforced.
//!
//! **The last sample.** The episode's last sample `s_T` takes no action: its action channels
//! read zero ([`signal`](crate::signal)). The shield checks it so: at the last tick the next
//! state is checked with the action channels zero, and no braking is verified past `T`. Every
//! enforced invariant holds at every sample of the episode, the last one included.
//!
//! ```
//! use pastel_rt::dynamics::DoubleIntegrator;
//! use pastel_rt::policy::Policy;
//! use pastel_rt::rollout::rollout;
//! use pastel_rt::shield::Shield;
//! use pastel_rt::spec::Spec;
//!
//! /// Full throttle to the right, whatever the spec says.
//! struct Reckless;
//! impl Policy for Reckless {
//!     type Error = core::convert::Infallible;
//!     fn reset<const N: usize>(&mut self, _: &Spec<N>) -> Result<(), Self::Error> { Ok(()) }
//!     fn act(&mut self, _: [f32; 4]) -> Result<[f32; 2], Self::Error> { Ok([0.5, 0.0]) }
//! }
//!
//! let robot = DoubleIntegrator::double_integrator([0.0, 10.0, 0.0, 10.0], 1.0, 0.5).unwrap();
//! let spec: Spec = Spec::parse("let O1 = x >= 4 & x <= 6 & y >= 4 & y <= 6;
//!                               G[0,30] !O1 & F[0,30] x >= 8", 30).unwrap();
//! let mut shield = Shield::new(Reckless, robot);
//! let (mut states, mut actions) = ([[0.0; 4]; 31], [[0.0; 2]; 30]);
//! rollout(&mut shield, &robot, &spec, [1.0, 5.0, 0.0, 0.0], &mut states, &mut actions).unwrap();
//! // The obstacle is never entered: the robot stops in front of it.
//! assert!(states.iter().all(|s| !(s[0] >= 4.0 && s[0] <= 6.0)));
//! assert!(shield.interventions() > 0);
//! ```
//!
//! **Scalars.** The shield computes in `R` ([`Real`]: `f64` by default, `f32` on a
//! microcontroller without a double-precision FPU), its copy of the dynamics and its monitors
//! included; its reports are `f64`.

use pastel_stl::monitor::DEFAULT_BUFFER;
use pastel_stl::{Bounds, DEFAULT_CAPACITY, Formula, Monitor, NodeId, ParseError, Real};

use crate::dynamics::DoubleIntegrator;
use crate::policy::Policy;
use crate::signal::{ACTION_DIM, CHANNELS, STATE_DIM};
use crate::spec::{
    Conjunct, MAX_CONJUNCTS, Spec, Split, above, condition, is_obligation, timeless_bounds,
    timeless_values,
};

#[cfg(feature = "qp")]
mod qp;

/// A set of the split's conjuncts: bit `i` for `split.conjuncts()[i]`.
pub type Mask = u32;
const _: () = assert!(MAX_CONJUNCTS <= Mask::BITS as usize);

/// How the shield finds the closest passing action when the proposal fails.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
#[non_exhaustive]
pub enum Closest {
    /// The closest of the [`GRID`]² candidates over the actuator box and the backup's action.
    #[default]
    Grid,
    /// A `clarabel` QP over the invariants linearised along the next step and its braking
    /// manoeuvre, checked like any candidate, the grid's pick as the fallback (feature `qp`,
    /// std: the solver allocates, so a tick that intervenes is not allocation-free).
    #[cfg(feature = "qp")]
    Qp,
}

/// Why the shield changed the policy's action at a tick.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Intervention {
    /// The proposal was NaN or infinite.
    NonFinite,
    /// The proposal (clamped to the actuators) would break an enforced invariant at the next
    /// step, or lead to a state from which braking cannot keep them.
    Unsafe,
    /// A broken safety invariant is steered toward (the shield's best effort; see the module
    /// docs).
    Recovering,
    /// No candidate keeps the enforced invariants: the state is not the one the shield
    /// planned for (the robot was pushed, or started outside the state bounds). The shield
    /// brakes, and guarantees nothing from here.
    Unrecoverable,
}

/// Where one of the spec's candidate invariants stands in this episode.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Standing {
    /// A mission obligation (its window opens later and it failed at the first state: the
    /// robot must get there), rather than a safety invariant.
    pub obligation: bool,
    /// The tick from which the shield enforces it (its backup could keep it from that
    /// state), if it does.
    pub enforced_since: Option<usize>,
    /// The first sample of its window at which it did not hold: the conjunct is lost.
    pub broken_at: Option<usize>,
}

/// What the shield did at the last tick, and what the spec's online monitor knows after it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Tick {
    /// The tick (the time of the state it acted at).
    pub t: usize,
    /// The policy's proposal.
    pub proposed: [f32; 2],
    /// What the shield let through (inside the actuator box, finite).
    pub executed: [f32; 2],
    /// Why it differs, if it does beyond clamping.
    pub intervention: Option<Intervention>,
    /// ‖executed − proposal‖₂, the proposal clamped to the actuators (for a non-finite one,
    /// the distance to the braking action): 0 when the shield let it through.
    pub correction: f64,
    /// The same for the grid's closest passing candidate: what the correction would be
    /// without the QP (feature `qp`), else equal to `correction`.
    pub grid_correction: f64,
    /// The invariants enforced at this tick (bit `i`: `split.conjuncts()[i]`).
    pub enforced: Mask,
    /// The broken invariants steered toward at this tick.
    pub recovering: Mask,
    /// Whether the executed action passed the check for every action the robot may execute
    /// within the disturbance bound ([`Shield::set_disturbance`]; always without one).
    /// `false`: none did, and the shield executed the closest one that keeps the enforced
    /// invariants undisturbed (or braked, [`Intervention::Unrecoverable`]).
    pub disturbance_kept: bool,
    /// Sound bounds on the robustness at time 0 of the safety invariants' conjunction, given
    /// the executed samples up to this one (its state and the executed action); `None`
    /// without invariants or without a monitor (a spec with an unbounded operator).
    pub safety: Option<Bounds<f64>>,
    /// The same for the mission's conjunction (its obligations included): what cannot be
    /// guaranteed, reported.
    /// `lo > 0`: secured whatever comes next; `hi <= 0`: already lost.
    pub mission: Option<Bounds<f64>>,
}

/// Why the shield refused a call.
#[derive(Clone, Debug, PartialEq)]
#[non_exhaustive]
pub enum ShieldError<E> {
    /// The spec has more nodes than the shield's capacity `N`.
    Capacity(ParseError),
    /// `act` before `reset`, or after the episode's last tick.
    NoEpisode,
    /// A disturbance bound that is negative, NaN or infinite.
    Disturbance(f64),
    /// The wrapped policy refused.
    Policy(E),
}

impl<E: core::fmt::Display> core::fmt::Display for ShieldError<E> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            ShieldError::Capacity(e) => write!(f, "shield: the spec does not fit: {e}"),
            ShieldError::NoEpisode => {
                f.write_str("shield: no episode (reset first, and act once per tick)")
            }
            ShieldError::Disturbance(d) => write!(
                f,
                "shield: a disturbance bound of {d}: it must be finite and at least 0"
            ),
            ShieldError::Policy(e) => e.fmt(f),
        }
    }
}

impl<E: core::error::Error + 'static> core::error::Error for ShieldError<E> {
    fn source(&self) -> Option<&(dyn core::error::Error + 'static)> {
        match self {
            ShieldError::Capacity(e) => Some(e),
            ShieldError::Policy(e) => Some(e),
            ShieldError::NoEpisode | ShieldError::Disturbance(_) => None,
        }
    }
}

/// Candidates per axis of the grid over the actuator box.
pub const GRID: usize = 9;
/// Robustness an invariant must keep, and distance to the state bounds, at every checked
/// step: more than the rounding of the states and actions a policy exchanges (`f32`) and of
/// the shield's own arithmetic in `f32`.
pub const MARGIN: f64 = 1e-5;
/// Longest braking manoeuvre the shield rolls out (steps).
const MAX_BRAKE: usize = 64;

/// Decelerations the backup tries, each `1/√2` of the one before: full, down to 1/64 of it.
const BRAKE_SCALES: usize = 13;

/// The robot as the shield computes it, in `R`: the dynamics' matrices, boxes and the grid,
/// converted once.
#[derive(Clone, Copy, Debug)]
struct Plant<R> {
    a: [[R; STATE_DIM]; STATE_DIM],
    b: [[R; ACTION_DIM]; STATE_DIM],
    /// The state box, shrunk by [`MARGIN`] on each side.
    state: [(R, R); STATE_DIM],
    action: [(R, R); ACTION_DIM],
    /// The actuator box as the robot's `f64` dynamics have it.
    action64: [(f64, f64); ACTION_DIM],
    /// The grid's values along each actuator axis.
    grid: [[R; GRID]; ACTION_DIM],
    margin: R,
}

impl<R: Real> Plant<R> {
    fn new(dynamics: &DoubleIntegrator) -> Self {
        let r = R::from_f64;
        let (a, b) = (dynamics.a(), dynamics.b());
        let action = dynamics.action_bounds().map(|(lo, hi)| (r(lo), r(hi)));
        Plant {
            a: core::array::from_fn(|i| core::array::from_fn(|j| r(a[(i, j)]))),
            b: core::array::from_fn(|i| core::array::from_fn(|k| r(b[(i, k)]))),
            state: dynamics
                .state_bounds()
                .map(|(lo, hi)| (r(lo + MARGIN), r(hi - MARGIN))),
            action,
            action64: *dynamics.action_bounds(),
            grid: dynamics.action_bounds().map(|(lo, hi)| {
                core::array::from_fn(|k| r(lo + (hi - lo) * k as f64 / (GRID - 1) as f64))
            }),
            margin: r(MARGIN),
        }
    }

    /// `A·x + B·u`.
    fn step(&self, x: &[R; STATE_DIM], u: &[R; ACTION_DIM]) -> [R; STATE_DIM] {
        core::array::from_fn(|i| {
            let ax = (0..STATE_DIM).fold(R::ZERO, |s, j| s + self.a[i][j] * x[j]);
            (0..ACTION_DIM).fold(ax, |s, k| s + self.b[i][k] * u[k])
        })
    }

    /// `u` clamped into the actuator box; `None` if a component is not finite.
    fn clamp(&self, u: &[R; ACTION_DIM]) -> Option<[R; ACTION_DIM]> {
        if !u.iter().all(|v| v.is_finite()) {
            return None;
        }
        Some(core::array::from_fn(|k| {
            let (lo, hi) = self.action[k];
            u[k].max2(lo).min2(hi)
        }))
    }

    /// `u` as the `f32` values the robot will execute (the shield checks those), rounded toward
    /// the inside of the actuator box so that the actuators execute them as they are.
    fn executable(&self, u: [R; ACTION_DIM]) -> [R; ACTION_DIM] {
        core::array::from_fn(|k| {
            let (lo, hi) = self.action64[k];
            let mut v = u[k].to_f64() as f32;
            if f64::from(v) > hi {
                v = v.next_down();
            } else if f64::from(v) < lo {
                v = v.next_up();
            }
            R::from_f64(f64::from(v))
        })
    }

    /// Whether `x` is inside the state box by the margin.
    fn inside(&self, x: &[R; STATE_DIM]) -> bool {
        x.iter()
            .zip(&self.state)
            .all(|(v, &(lo, hi))| lo <= *v && *v <= hi)
    }

    /// The backup's action at `x`: full deceleration toward rest on each axis.
    fn brake(&self, x: &[R; STATE_DIM]) -> [R; ACTION_DIM] {
        self.clamp(&[-x[2], -x[3]]).unwrap_or([R::ZERO; ACTION_DIM])
    }
}

/// The box two samples span, channel by channel: `(smaller, larger)`.
fn span<R: Real>(a: &[R; CHANNELS], b: &[R; CHANNELS]) -> ([R; CHANNELS], [R; CHANNELS]) {
    (
        core::array::from_fn(|c| a[c].min2(b[c])),
        core::array::from_fn(|c| a[c].max2(b[c])),
    )
}

/// Sample `(s, a)` as the spec's channels, in `R`.
fn join<R: Real>(state: &[R; STATE_DIM], action: &[R; ACTION_DIM]) -> [R; CHANNELS] {
    [state[0], state[1], state[2], state[3], action[0], action[1]]
}

/// ‖a − b‖₂², in `R`.
fn distance2<R: Real>(a: &[R; 2], b: &[R; 2]) -> R {
    let (dx, dy) = (a[0] - b[0], a[1] - b[1]);
    dx * dx + dy * dy
}

/// ‖·‖₂ of a squared distance, for the reports.
fn norm<R: Real>(d2: R) -> f64 {
    libm::sqrt(d2.to_f64())
}

/// A safety filter around `policy` for the double integrator (see the [module docs](self)
/// for what it enforces).
///
/// Each tick the policy's proposal is clamped to the actuators and accepted if (a) the next
/// state keeps every enforced invariant whose window contains the next step, and the state
/// bounds, and (b) from there the backup, braking at full deceleration to rest and then
/// holding, keeps them to the end of the episode (rolled through the dynamics step by step,
/// then the resting state checked against every window still open). Otherwise the shield
/// executes the closest action (in ‖·‖₂ to the clamped proposal) that passes both, from a
/// grid of [`GRID`]² actions over the box and the backup's own action (`Closest::Qp` with the
/// feature `qp`: a convex QP first, the grid's pick as its fallback).
///
/// **Why it holds.** An invariant is enforced from a tick at which the backup from the
/// current state keeps it. If the action executed at tick t passed (b), the state at t + 1
/// lies on a braking trajectory verified to the end. The backup's action there leads to the
/// next state of that same trajectory (the dynamics are exact and the backup is a feedback law
/// of the state), from which the rest of the verified trajectory is again the backup's: so the
/// backup's own action passes (a) and (b) at t + 1, a passing candidate always exists, and by
/// induction every later state keeps the enforced invariants. Assumptions: the dynamics are
/// exact (no disturbance), and a predicate must hold with robustness > 0 (a state on a box's
/// face counts as inside it; every check asks for [`MARGIN`] more, for the rounding of what a
/// policy exchanges and of the shield's arithmetic). The mission is not guaranteed. The
/// workspace and speed limits are the dynamics' state bounds, always part of the safe set.
///
/// **What it reports.** [`Shield::last_tick`] says per tick whether and why it intervened,
/// which invariants it enforced and steered toward, and the online monitor's sound bounds on
/// the robustness of the invariants and of the mission ([`Tick`]); [`Shield::standing`] says
/// where each invariant stands; [`Shield::interventions`] counts the episode's interventions.
/// `N` and `M` are the capacities of its copy of the spec and of its monitors (formula nodes,
/// buffered scalars), `R` its scalar; a spec the monitor cannot run (an unbounded `G !O1`) is
/// shielded all the same, without the bounds.
#[derive(Debug)]
pub struct Shield<
    P,
    const N: usize = DEFAULT_CAPACITY,
    const M: usize = DEFAULT_BUFFER,
    R: Real = f64,
> {
    policy: P,
    /// The spec of this episode, copied at `reset`.
    formula: Formula<N>,
    split: Split,
    /// Where each conjunct stands (meaningful for the invariants).
    standing: [Standing; MAX_CONJUNCTS],
    /// Ticks of the episode: `s_steps` is its last sample.
    steps: usize,
    /// The dynamics (for the QP, in `f64`) and the shield's own copy in `R`.
    #[cfg_attr(not(feature = "qp"), allow(dead_code))]
    dynamics: DoubleIntegrator,
    plant: Plant<R>,
    /// The spec's monitor over the executed samples but the last (empty if it cannot run).
    live: Monitor<R, N, M>,
    /// `live` plus the last tick's sample: what [`Tick`] reports.
    ahead: Monitor<R, N, M>,
    /// The last tick's sample: the robot may still report another action, so it joins
    /// `live` at the next tick.
    pending: Option<[R; CHANNELS]>,
    /// Whether this episode's run is monitored (a spec the monitor runs, finite samples).
    monitoring: bool,
    closest: Closest,
    /// The bound on each executed action component's deviation from the shield's choice.
    disturbance: R,
    /// Ticks since reset: the time of the state `act` receives.
    t: usize,
    episode: bool,
    last: Option<Tick>,
    interventions: usize,
}

impl<P: Policy> Shield<P> {
    /// The shield around `policy` for a robot with `dynamics`, with the default capacities,
    /// in `f64`; it reads its spec at every [`Policy::reset`].
    pub fn new(policy: P, dynamics: DoubleIntegrator) -> Self {
        Self::with_capacity(policy, dynamics)
    }
}

impl<P: Policy, const N: usize, const M: usize, R: Real> Shield<P, N, M, R> {
    /// An empty monitor as a constant: copied into place rather than built on the stack
    /// first (a microcontroller's stack may not hold both).
    const NO_MONITOR: Monitor<R, N, M> = Monitor::empty();
    /// The same for the formula.
    const NO_FORMULA: Formula<N> = Formula::empty();

    /// [`Shield::new`] with room for specs of `N` nodes and monitors of `M` buffered scalars,
    /// computing in `R`.
    pub fn with_capacity(policy: P, dynamics: DoubleIntegrator) -> Self {
        Shield {
            policy,
            formula: Self::NO_FORMULA,
            split: Split::empty(),
            standing: [Standing::default(); MAX_CONJUNCTS],
            steps: 0,
            plant: Plant::new(&dynamics),
            dynamics,
            live: Self::NO_MONITOR,
            ahead: Self::NO_MONITOR,
            pending: None,
            monitoring: false,
            closest: Closest::Grid,
            disturbance: R::ZERO,
            t: 0,
            episode: false,
            last: None,
            interventions: 0,
        }
    }

    /// The wrapped policy.
    pub fn policy(&self) -> &P {
        &self.policy
    }

    /// The wrapped policy, back (the shield is gone).
    pub fn into_policy(self) -> P {
        self.policy
    }

    /// What happened at the last tick.
    pub fn last_tick(&self) -> Option<Tick> {
        self.last
    }

    /// Ticks of this episode at which the shield intervened.
    pub fn interventions(&self) -> usize {
        self.interventions
    }

    /// How the closest passing action is found (the grid by default).
    pub fn set_closest(&mut self, closest: Closest) {
        self.closest = closest;
    }

    /// Tells the shield that the robot executes each action component within `bound` of the
    /// one chosen (a disturbance, an actuator's error). Every check then covers the whole box
    /// of actions the robot may execute: it rolls braking from both extremes of the next
    /// states they lead to (per axis, braking's states are monotone in the speed it brakes
    /// from, so every state in between lies in the box the two span) and asks each invariant
    /// to hold over that box, by interval arithmetic through its predicates. 0 by default.
    ///
    /// One step deep: braking after the next state is verified undisturbed, so an error at
    /// every tick can still outrun the check where the disturbed states need more room to
    /// brake in than one step's error leaves (`docs/shield.md`).
    ///
    /// # Errors
    /// [`ShieldError::Disturbance`] for a negative, NaN or infinite `bound`; the bound is
    /// unchanged then.
    pub fn set_disturbance(&mut self, bound: f64) -> Result<(), ShieldError<P::Error>> {
        if !(bound.is_finite() && bound >= 0.0) {
            return Err(ShieldError::Disturbance(bound));
        }
        self.disturbance = R::from_f64(bound);
        Ok(())
    }

    /// The split of this episode's spec (empty before the first reset).
    pub fn split(&self) -> &Split {
        &self.split
    }

    /// Where each of this episode's candidate invariants stands, with its conjunct.
    pub fn standing(&self) -> impl Iterator<Item = (&Conjunct, Standing)> + '_ {
        self.split
            .conjuncts()
            .iter()
            .zip(self.standing)
            .filter(|(c, _)| matches!(c, Conjunct::Invariant { .. }))
    }

    /// The invariants enforced now.
    fn enforced(&self) -> Mask {
        let enforced = |(i, c): (usize, &Conjunct)| {
            matches!(c, Conjunct::Invariant { .. }) && self.standing[i].enforced_since.is_some()
        };
        self.split
            .conjuncts()
            .iter()
            .enumerate()
            .filter(|&ic| enforced(ic))
            .fold(0, |mask, (i, _)| mask | bit(i))
    }

    /// The monitor's bounds on the conjunction of the invariants (and of the mission)
    /// after `sample`, pushed on the look-ahead copy of the executed run.
    fn report(&mut self, sample: &[R; CHANNELS]) -> (Option<Bounds<f64>>, Option<Bounds<f64>>) {
        if let Some(past) = self.pending.take() {
            // A sample the monitor refuses (not finite) ends the monitoring of this episode.
            self.monitoring &= self.live.push(&past).is_ok();
        }
        self.pending = Some(*sample);
        self.monitoring &= self.ahead.copy_run_from(&self.live).is_ok();
        if !(self.monitoring && self.ahead.push(sample).is_ok()) {
            return (None, None);
        }
        // The safety invariants, and the mission with its obligations.
        let safety = |i: usize, c: &Conjunct| {
            matches!(c, Conjunct::Invariant { .. }) && !self.standing[i].obligation
        };
        let conjunction = |invariants: bool| {
            self.split
                .conjuncts()
                .iter()
                .enumerate()
                .filter(|&(i, c)| safety(i, c) == invariants)
                .map(|(_, c)| {
                    let b = self.ahead.bounds_at_zero(c.node());
                    let (lo, hi) = (b.lo.to_f64(), b.hi.to_f64());
                    if c.negated() {
                        Bounds { lo: -hi, hi: -lo }
                    } else {
                        Bounds { lo, hi }
                    }
                })
                .reduce(|a, b| Bounds {
                    lo: a.lo.min(b.lo),
                    hi: a.hi.min(b.hi),
                })
        };
        (conjunction(true), conjunction(false))
    }

    /// The bodies (with their polarity) of the invariants in `mask` that read the actions
    /// (`actions`) or only the state, whose window contains `t` (or any time from `t` on, with
    /// `onward`).
    fn open_invariants(
        &self,
        mask: Mask,
        actions: bool,
        t: usize,
        onward: bool,
    ) -> impl Iterator<Item = (NodeId, bool)> + '_ {
        let t = t as u64;
        self.split
            .conjuncts()
            .iter()
            .enumerate()
            .filter_map(move |(i, c)| match *c {
                Conjunct::Invariant {
                    interval,
                    body,
                    negated,
                    reads_actions,
                    ..
                } if mask & bit(i) != 0
                    && reads_actions == actions
                    && interval.hi.is_none_or(|hi| t <= u64::from(hi))
                    && (onward || t >= u64::from(interval.lo)) =>
                {
                    Some((body, negated))
                }
                _ => None,
            })
    }

    /// Whether `state` (at time `t`) keeps every state invariant of `mask` whose window
    /// contains `t` (all windows from `t` on, with `onward`) and the state bounds.
    fn state_ok(
        &self,
        mask: Mask,
        state: &[R; STATE_DIM],
        t: usize,
        onward: bool,
        values: &mut [R; N],
    ) -> bool {
        self.states_ok(mask, (state, state), t, onward, values)
    }

    /// [`Shield::state_ok`] for every state of the box `lo` and `hi` span.
    fn states_ok(
        &self,
        mask: Mask,
        (lo, hi): (&[R; STATE_DIM], &[R; STATE_DIM]),
        t: usize,
        onward: bool,
        values: &mut [R; N],
    ) -> bool {
        let rest = [R::ZERO; ACTION_DIM];
        let samples = (&join(lo, &rest), &join(hi, &rest));
        self.plant.inside(lo)
            && self.plant.inside(hi)
            && self.invariants_hold_over(mask, false, samples, t, onward, values)
    }

    /// Whether every action of the box `lo` and `hi` span, taken at `state` at time `t`,
    /// keeps every action invariant of `mask` whose window contains `t` (all windows from `t`
    /// on, with `onward`: the action held).
    fn actions_ok(
        &self,
        mask: Mask,
        state: &[R; STATE_DIM],
        (lo, hi): (&[R; ACTION_DIM], &[R; ACTION_DIM]),
        t: usize,
        onward: bool,
        values: &mut [R; N],
    ) -> bool {
        let samples = (&join(state, lo), &join(state, hi));
        self.invariants_hold_over(mask, true, samples, t, onward, values)
    }

    /// [`Shield::invariants_hold`] for every sample of the box two samples span: exact at a
    /// single sample, by interval arithmetic over a box.
    fn invariants_hold_over(
        &self,
        mask: Mask,
        actions: bool,
        (a, b): (&[R; CHANNELS], &[R; CHANNELS]),
        t: usize,
        onward: bool,
        values: &mut [R; N],
    ) -> bool {
        if a == b {
            return self.invariants_hold(mask, actions, a, t, onward, values);
        }
        let (lo, hi) = span(a, b);
        let mut upper = [R::ZERO; N];
        let mut computed = false;
        for (body, negated) in self.open_invariants(mask, actions, t, onward) {
            if !computed {
                timeless_bounds(&self.formula, (&lo, &hi), values, &mut upper);
                computed = true;
            }
            // The least the condition can be over the box.
            let rho = if negated {
                -upper[body.index()]
            } else {
                values[body.index()]
            };
            if !above(rho, self.plant.margin) {
                return false;
            }
        }
        true
    }

    /// Whether the invariants of `mask` that read the actions (`actions`) or only the state
    /// hold at `sample` at time `t`, by more than [`MARGIN`].
    fn invariants_hold(
        &self,
        mask: Mask,
        actions: bool,
        sample: &[R; CHANNELS],
        t: usize,
        onward: bool,
        values: &mut [R; N],
    ) -> bool {
        let mut computed = false;
        for (body, negated) in self.open_invariants(mask, actions, t, onward) {
            if !computed {
                timeless_values(&self.formula, sample, values);
                computed = true;
            }
            let rho = if negated {
                -values[body.index()]
            } else {
                values[body.index()]
            };
            if !above(rho, self.plant.margin) {
                return false;
            }
        }
        true
    }

    /// The two extremes of the actions the robot may execute for `action`: `action ∓ d`,
    /// within the actuator box (the same action twice for `d = 0`).
    fn disturbed(&self, action: &[R; ACTION_DIM], d: R) -> [[R; ACTION_DIM]; 2] {
        if d == R::ZERO {
            return [*action, *action];
        }
        let clamp = |v: R, k: usize| v.max2(self.plant.action[k].0).min2(self.plant.action[k].1);
        [
            core::array::from_fn(|k| clamp(action[k] - d, k)),
            core::array::from_fn(|k| clamp(action[k] + d, k)),
        ]
    }

    /// (a) and (b) for `action` at `state` at time `t`, for the invariants of `mask`: the
    /// action itself, the next state, and the braking manoeuvre from it to rest (then held)
    /// or to the episode's last sample, whichever comes first. With a disturbance bound
    /// `d > 0`, for every action the robot may execute instead (see
    /// [`Shield::set_disturbance`]): braking is rolled from both extreme next states, and each
    /// check covers the box they span.
    #[allow(clippy::too_many_arguments)]
    fn passes(
        &self,
        mask: Mask,
        state: &[R; STATE_DIM],
        action: &[R; ACTION_DIM],
        t: usize,
        d: R,
        values: &mut [R; N],
    ) -> bool {
        let rest = [R::ZERO; ACTION_DIM];
        let disturbed = d > R::ZERO;
        let [low, high] = self.disturbed(action, d);
        if !self.actions_ok(mask, state, (&low, &high), t, false, values) {
            return false;
        }
        let mut lo = self.plant.step(state, &low);
        let mut hi = if disturbed {
            self.plant.step(state, &high)
        } else {
            lo
        };
        let at_rest = |x: &[R; STATE_DIM]| x[2] == R::ZERO && x[3] == R::ZERO;
        for tau in t + 1..t + 1 + MAX_BRAKE {
            // The last sample (no action is taken there), or at rest and held to the end
            // (every window still open must accept it): the action channels read zero.
            let last = tau >= self.steps;
            let resting = at_rest(&lo) && at_rest(&hi);
            if last || resting {
                let onward = !last;
                let samples = (&join(&lo, &rest), &join(&hi, &rest));
                return self.states_ok(mask, (&lo, &hi), tau, onward, values)
                    && self.invariants_hold_over(mask, true, samples, tau, onward, values);
            }
            if !self.states_ok(mask, (&lo, &hi), tau, false, values) {
                return false;
            }
            let Some(u) = self.brake(mask, &lo, tau, d, values) else {
                return false;
            };
            lo = self.plant.step(&lo, &u);
            hi = if disturbed {
                let Some(u) = self.brake(mask, &hi, tau, d, values) else {
                    return false;
                };
                self.plant.step(&hi, &u)
            } else {
                lo
            };
        }
        false
    }

    /// Whether the backup keeps the invariants of `mask` from `state` at time `t`, this
    /// sample included, undisturbed: what decides an invariant's enforcement (a disturbance
    /// makes the shield prefer the actions that keep it whatever the robot executes, not
    /// give up an invariant it cannot keep that strictly).
    fn keeps(&self, mask: Mask, state: &[R; STATE_DIM], t: usize, values: &mut [R; N]) -> bool {
        let nominal = R::ZERO;
        self.state_ok(mask, state, t, false, values)
            && self
                .brake(mask, state, t, nominal, values)
                .is_some_and(|u| self.passes(mask, state, &u, t, nominal, values))
    }

    /// The backup's action at `x` at time `t`: full deceleration toward rest
    /// ([`Plant::brake`]), or, where the invariants of `mask` that read the actions refuse it
    /// (a spec may limit the actuators below their box), deceleration within the box scaled
    /// down by steps of `1/√2` until they accept it; `None` if none of [`BRAKE_SCALES`] does.
    fn brake(
        &self,
        mask: Mask,
        x: &[R; STATE_DIM],
        t: usize,
        d: R,
        values: &mut [R; N],
    ) -> Option<[R; ACTION_DIM]> {
        let step = R::from_f64(core::f64::consts::FRAC_1_SQRT_2);
        let mut scale = R::from_f64(1.0);
        for _ in 0..BRAKE_SCALES {
            // Toward rest within the scaled box: at rest exactly once the speed is within it.
            let u = self.plant.executable(core::array::from_fn(|c| {
                let (lo, hi) = self.plant.action[c];
                (-x[2 + c]).max2(lo * scale).min2(hi * scale)
            }));
            // Whatever the robot executes of it (see `Shield::set_disturbance`).
            let [low, high] = self.disturbed(&u, d);
            if self.actions_ok(mask, x, (&low, &high), t, false, values) {
                return Some(u);
            }
            scale = scale * step;
        }
        None
    }

    /// Brings each invariant's standing up to `state` at this tick: classified at the first
    /// tick; enforced once the backup keeps it (a mission obligation: once its window is
    /// open); no longer enforced, and broken, if it fails here after all (the robot was
    /// pushed, or started inside a forbidden box). Returns the broken safety invariants to
    /// steer toward.
    fn update_standing(&mut self, state: &[R; STATE_DIM], values: &mut [R; N]) -> Mask {
        let t = self.t;
        let rest = join(state, &[R::ZERO; ACTION_DIM]);
        let mut recovering = 0;
        for i in 0..self.split.conjuncts().len() {
            let conjunct = self.split.conjuncts()[i];
            let Conjunct::Invariant {
                interval,
                reads_actions,
                ..
            } = conjunct
            else {
                continue;
            };
            if t == 0 {
                self.standing[i].obligation =
                    is_obligation(&self.formula, &conjunct, &rest, values);
            }
            let open_now = u64::from(interval.lo) <= t as u64
                && interval.hi.is_none_or(|hi| t as u64 <= u64::from(hi));
            let value = condition(&self.formula, &conjunct, &rest, values);
            let fails_now = open_now && !reads_actions && value.is_some_and(|v| !above(v, R::ZERO));
            // Holding, but by less than the margin the checks ask for: not enforceable from
            // here, so steered toward like a broken one (it is not lost).
            let weak_now =
                open_now && !reads_actions && value.is_some_and(|v| !above(v, self.plant.margin));
            if fails_now {
                self.standing[i].enforced_since = None;
                self.standing[i].broken_at.get_or_insert(t);
            }
            let standing = self.standing[i];
            if standing.enforced_since.is_none()
                && (!standing.obligation || open_now)
                && self.keeps(bit(i), state, t, values)
            {
                self.standing[i].enforced_since = Some(t);
            }
            let standing = self.standing[i];
            let still_open = interval.hi.is_none_or(|hi| t as u64 <= u64::from(hi));
            if standing.enforced_since.is_none()
                && (standing.broken_at.is_some() || weak_now)
                && !standing.obligation
                && still_open
            {
                recovering |= bit(i);
            }
        }
        recovering
    }

    /// How well `action` at `state` moves toward the broken invariants of `mask`: the least
    /// robustness of their conditions two steps ahead with the action held (for a condition
    /// on the action, at this sample).
    fn recovery(
        &self,
        mask: Mask,
        state: &[R; STATE_DIM],
        action: &[R; ACTION_DIM],
        values: &mut [R; N],
    ) -> R {
        let ahead = self.plant.step(&self.plant.step(state, action), action);
        let mut worst = R::INFINITY;
        for (i, c) in self.split.conjuncts().iter().enumerate() {
            if let Conjunct::Invariant { reads_actions, .. } = *c
                && mask & bit(i) != 0
            {
                let sample = if reads_actions {
                    join(state, action)
                } else {
                    join(&ahead, &[R::ZERO; ACTION_DIM])
                };
                if let Some(v) = condition(&self.formula, c, &sample, values) {
                    worst = worst.min2(v);
                }
            }
        }
        worst
    }

    /// The action to execute at `state` for the `proposal`, why it differs, and how far it is
    /// from the (clamped) proposal, with the grid's distance beside it.
    fn filter(&self, state: &[R; STATE_DIM], proposal: [f32; 2], recovering: Mask) -> Choice<R> {
        let mut values = [R::ZERO; N];
        let t = self.t;
        let enforced = self.enforced();
        let wanted = proposal.map(|v| R::from_f64(f64::from(v)));
        let clamped = self.plant.clamp(&wanted).map(|u| self.plant.executable(u));
        let disturbance = self.disturbance;
        if recovering == 0
            && let Some(u) = clamped
            && self.passes(enforced, state, &u, t, disturbance, &mut values)
        {
            return Choice::unchanged(u);
        }
        let backup = self
            .brake(enforced, state, t, disturbance, &mut values)
            .or_else(|| self.brake(enforced, state, t, R::ZERO, &mut values))
            .unwrap_or_else(|| self.plant.executable(self.plant.brake(state)));
        let target = clamped.unwrap_or(backup);
        let grid = &self.plant.grid;
        // The closest passing candidate; while recovering, the one that moves furthest
        // toward the broken invariants (ties to the closest). Told a disturbance, first among
        // the actions that keep the invariants whatever the robot executes; where none does,
        // among those that keep them undisturbed (the proposal among them).
        let mut best: Option<([R; 2], R, R)> = None;
        let mut kept = true;
        let levels = [(disturbance, false), (R::ZERO, true)];
        for (level, fallback) in levels {
            if best.is_some() || (fallback && disturbance == R::ZERO) {
                break;
            }
            kept = !fallback;
            let candidates = (0..GRID * GRID)
                .map(|k| {
                    self.plant
                        .executable([grid[0][k / GRID], grid[1][k % GRID]])
                })
                .chain(core::iter::once(backup))
                .chain(clamped.filter(|_| recovering != 0 || fallback));
            for c in candidates {
                let d = distance2(&c, &target);
                let score = if recovering != 0 {
                    self.recovery(recovering, state, &c, &mut values)
                } else {
                    R::ZERO
                };
                let better = best.is_none_or(|(_, bd, bs)| score > bs || (score == bs && d < bd));
                if better && self.passes(enforced, state, &c, t, level, &mut values) {
                    best = Some((c, d, score));
                }
            }
        }
        let Some((pick, pick_d2, _)) = best else {
            let d = norm(distance2(&backup, &target));
            return Choice {
                action: backup,
                intervention: Some(Intervention::Unrecoverable),
                correction: d,
                grid_correction: d,
                disturbance_kept: false,
            };
        };
        if Some(pick) == clamped {
            // Recovering, or no action kept the disturbance, and the proposal was the best
            // way: nothing changed.
            return Choice {
                disturbance_kept: kept,
                ..Choice::unchanged(pick)
            };
        }
        let reason = if recovering != 0 {
            Intervention::Recovering
        } else if clamped.is_some() {
            Intervention::Unsafe
        } else {
            Intervention::NonFinite
        };
        #[allow(unused_mut)]
        let mut choice = Choice {
            action: pick,
            intervention: Some(reason),
            correction: norm(pick_d2),
            grid_correction: norm(pick_d2),
            disturbance_kept: kept,
        };
        #[cfg(feature = "qp")]
        if self.closest == Closest::Qp
            && reason == Intervention::Unsafe
            && pick_d2 > R::ZERO
            && let Some(u) = self.closest_by_qp(state, &target, &pick, &mut values)
        {
            let d = norm(distance2(&u, &target));
            if d < choice.grid_correction {
                choice.action = u;
                choice.correction = d;
                choice.disturbance_kept = true;
            }
        }
        choice
    }

    /// The states the shield's check rolls for `action` at `state` (in `f64`, for the QP):
    /// the next state, then the braking manoeuvre from it, `steps` of them (`None`: until
    /// rest, or [`MAX_BRAKE`]), ending at the episode's last sample.
    #[cfg(feature = "qp")]
    fn manoeuvre(
        &self,
        state: &[f64; 4],
        action: &[f64; 2],
        steps: Option<usize>,
    ) -> std::vec::Vec<[f64; 4]> {
        let brake = |x: &[f64; 4]| {
            self.dynamics
                .clamp_action(&[-x[2], -x[3]])
                .unwrap_or([0.0; 2])
        };
        let mut x = self.dynamics.step(state, action);
        let mut out = std::vec![x];
        // States t+1 ..= T: the episode's last sample ends the manoeuvre.
        let left = self.steps.saturating_sub(self.t).max(1);
        while out.len() < steps.unwrap_or(MAX_BRAKE).min(left) {
            if steps.is_none() && x[2] == 0.0 && x[3] == 0.0 {
                break;
            }
            x = self.dynamics.step(&x, &brake(&x));
            out.push(x);
        }
        out
    }

    /// The QP's closest action to `target` (see [`qp`]), linearised (in `f64`) around the
    /// passing `grid` pick and checked like any candidate; if it fails the check, the passing
    /// point closest to it on the segment back to `grid` (bisection, eight halvings).
    #[cfg(feature = "qp")]
    fn closest_by_qp(
        &self,
        state: &[R; 4],
        target: &[R; 2],
        grid: &[R; 2],
        values: &mut [R; N],
    ) -> Option<[R; 2]> {
        const EPS: f64 = 1e-4;
        let wide = |v: &[R]| -> std::vec::Vec<f64> { v.iter().map(|x| x.to_f64()).collect() };
        let (state64, target64, grid64) = (wide(state), wide(target), wide(grid));
        let state64: [f64; 4] = state64.try_into().ok()?;
        let target64: [f64; 2] = target64.try_into().ok()?;
        let grid64: [f64; 2] = grid64.try_into().ok()?;
        let t = self.t;
        let enforced = self.enforced();
        let reference = self.manoeuvre(&state64, &grid64, None);
        let len = Some(reference.len());
        let moved = [[EPS, 0.0], [0.0, EPS]]
            .map(|e| self.manoeuvre(&state64, &[grid64[0] + e[0], grid64[1] + e[1]], len));
        let mut rows = std::vec::Vec::new();
        let mut halves = std::vec::Vec::new();
        let mut values64 = [0.0_f64; N];
        // The action invariants at this tick read `u` itself.
        timeless_values(&self.formula, &join(&state64, &grid64), &mut values64);
        self.linearised(enforced, true, t, false, &values64, &mut halves)?;
        for h in &halves {
            let rest: f64 = (0..4).map(|k| h.a[k] * state64[k]).sum();
            rows.push(([-h.a[4], -h.a[5]], rest - h.b));
        }
        // Every state of the manoeuvre, affine in `u` around the reference.
        let bounds = self.dynamics.state_bounds();
        for (tau, x) in reference.iter().enumerate() {
            let jac = |k: usize| {
                [
                    (moved[0][tau][k] - x[k]) / EPS,
                    (moved[1][tau][k] - x[k]) / EPS,
                ]
            };
            // a · (x + J (u − g)) >= b  ⇔  −(a J) · u <= a · (x − J g) − b.
            let mut row = |a: &[f64; 4], b: f64| {
                let mut g = [0.0; 2];
                let mut rest = -b;
                for k in 0..4 {
                    let j = jac(k);
                    g[0] += a[k] * j[0];
                    g[1] += a[k] * j[1];
                    rest += a[k] * (x[k] - j[0] * grid64[0] - j[1] * grid64[1]);
                }
                rows.push((g.map(|v| -v), rest));
            };
            for (k, &(lo, hi)) in bounds.iter().enumerate() {
                let mut e = [0.0; 4];
                e[k] = 1.0;
                row(&e, lo + MARGIN);
                row(&e.map(|v| -v), -(hi - MARGIN));
            }
            timeless_values(&self.formula, &join(x, &[0.0; 2]), &mut values64);
            halves.clear();
            let last = tau + 1 == reference.len();
            self.linearised(enforced, false, t + 1 + tau, last, &values64, &mut halves)?;
            for h in &halves {
                row(&[h.a[0], h.a[1], h.a[2], h.a[3]], h.b);
            }
        }
        let u = qp::closest(&self.dynamics, &target64, &rows)?;
        let u = self.dynamics.clamp_action(&u)?.map(R::from_f64);
        let mut fail = self.plant.executable(u);
        if self.passes(enforced, state, &fail, t, self.disturbance, values) {
            return Some(fail);
        }
        let mut pass = *grid;
        let half = R::from_f64(0.5);
        for _ in 0..8 {
            let mid = self
                .plant
                .executable([(fail[0] + pass[0]) * half, (fail[1] + pass[1]) * half]);
            if self.passes(enforced, state, &mid, t, self.disturbance, values) {
                pass = mid;
            } else {
                fail = mid;
            }
        }
        Some(pass)
    }

    /// The half-spaces of the invariants [`Shield::open_invariants`] yields, linearised at
    /// `values`.
    #[cfg(feature = "qp")]
    fn linearised(
        &self,
        mask: Mask,
        actions: bool,
        t: usize,
        onward: bool,
        values: &[f64; N],
        out: &mut std::vec::Vec<qp::HalfSpace>,
    ) -> Option<()> {
        for (body, negated) in self.open_invariants(mask, actions, t, onward) {
            qp::linearise(&self.formula, body, !negated, values, MARGIN, out)?;
        }
        Some(())
    }
}

/// Bit `i` of a [`Mask`] (none past [`MAX_CONJUNCTS`]).
fn bit(i: usize) -> Mask {
    1_u32.checked_shl(i as u32).unwrap_or(0)
}

/// What [`Shield::filter`] chose.
struct Choice<R> {
    action: [R; 2],
    intervention: Option<Intervention>,
    correction: f64,
    grid_correction: f64,
    /// Whether it passed the check with the disturbance bound.
    disturbance_kept: bool,
}

impl<R> Choice<R> {
    /// The proposal, let through.
    fn unchanged(action: [R; 2]) -> Self {
        Choice {
            action,
            intervention: None,
            correction: 0.0,
            grid_correction: 0.0,
            disturbance_kept: true,
        }
    }
}

impl<P: Policy, const N: usize, const M: usize, R: Real> Policy for Shield<P, N, M, R> {
    type Error = ShieldError<P::Error>;

    fn reset<const K: usize>(&mut self, spec: &Spec<K>) -> Result<(), Self::Error> {
        self.episode = false;
        self.policy.reset(spec).map_err(ShieldError::Policy)?;
        // This episode's spec, re-derived in place: nothing of the last one survives.
        self.formula
            .copy_from(spec.formula())
            .map_err(ShieldError::Capacity)?;
        self.split.clone_from(spec.split());
        self.standing = [Standing::default(); MAX_CONJUNCTS];
        self.steps = spec.steps();
        self.t = 0;
        self.last = None;
        self.interventions = 0;
        self.pending = None;
        self.monitoring =
            self.live.load(&self.formula).is_ok() && self.ahead.load(&self.formula).is_ok();
        self.episode = true;
        Ok(())
    }

    fn act(&mut self, state: [f32; 4]) -> Result<[f32; 2], Self::Error> {
        if !self.episode || self.t >= self.steps {
            return Err(ShieldError::NoEpisode);
        }
        let proposal = self.policy.act(state).map_err(ShieldError::Policy)?;
        let x = state.map(|v| R::from_f64(f64::from(v)));
        let mut values = [R::ZERO; N];
        let recovering = self.update_standing(&x, &mut values);
        let choice = self.filter(&x, proposal, recovering);
        let executed = choice.action.map(|v| v.to_f64() as f32);
        // The policy sees what the robot does.
        self.policy
            .executed(executed)
            .map_err(ShieldError::Policy)?;
        self.interventions += usize::from(choice.intervention.is_some());
        // A safety condition on the action that the executed one breaks is lost.
        let sample = join(&x, &choice.action);
        for i in 0..self.split.conjuncts().len() {
            if let Conjunct::Invariant {
                reads_actions: true,
                ..
            } = self.split.conjuncts()[i]
                && !self.invariants_hold(bit(i), true, &sample, self.t, false, &mut values)
                && condition(
                    &self.formula,
                    &self.split.conjuncts()[i],
                    &sample,
                    &mut values,
                )
                .is_some_and(|v| !above(v, R::ZERO))
            {
                self.standing[i].broken_at.get_or_insert(self.t);
            }
        }
        let (safety, mission) = self.report(&sample);
        self.last = Some(Tick {
            t: self.t,
            proposed: proposal,
            executed,
            intervention: choice.intervention,
            correction: choice.correction,
            grid_correction: choice.grid_correction,
            enforced: self.enforced(),
            recovering,
            disturbance_kept: choice.disturbance_kept,
            safety,
            mission,
        });
        self.t += 1;
        Ok(executed)
    }

    fn executed(&mut self, action: [f32; 2]) -> Result<(), Self::Error> {
        // The wrapped policy heard the shield's action at `act`: it hears only a different one.
        if self.last.is_none_or(|tick| tick.executed != action) {
            self.policy.executed(action).map_err(ShieldError::Policy)?;
        }
        if let Some(sample) = &mut self.pending {
            sample[4] = R::from_f64(f64::from(action[0]));
            sample[5] = R::from_f64(f64::from(action[1]));
        }
        Ok(())
    }
}
