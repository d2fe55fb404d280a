//! The runtime safety shield, read off the spec itself: [`Split`] says what of a spec can be
//! guaranteed, [`Shield`] guarantees it around any [`Policy`].
//!
//! A spec's top-level conjunction splits into **invariants**, `G[a,b] ψ` with `ψ` free of
//! temporal operators (`G[0,30] !O1`: never in the obstacle), which a shield can enforce at
//! every step by looking one step and a braking manoeuvre ahead, and the **mission**, the rest
//! (`F[20,30] R3`), which it can only report on. Nothing is hand-written per scenario: a spec
//! with two obstacles, or with moved regions, splits the same way. Nested conjunctions are
//! flattened; an invariant hidden under another operator (`!F !ψ`) stays in the mission.
//!
//! ```
//! use pastel_rt::policy::CHANNEL_NAMES;
//! use pastel_rt::shield::Split;
//!
//! let spec = "let O1 = x >= 4 & x <= 6 & y >= 4 & y <= 6;
//!             F[0,15] (x <= 3 & y >= 7) & G[0,30] !O1 & G vx <= 0.8";
//! let phi: pastel_stl::Formula = pastel_stl::Formula::parse(spec, &CHANNEL_NAMES).unwrap();
//! let split = Split::of(&phi).unwrap();
//! assert_eq!(split.invariants().count(), 2);  // the obstacle and the speed limit
//! assert_eq!(split.mission().count(), 1);     // reaching the region
//! ```

use heapless::Vec;
use pastel_stl::monitor::DEFAULT_BUFFER;
use pastel_stl::{Bounds, Formula, Interval, Monitor, Node, NodeId};

use crate::dynamics::DoubleIntegrator;
use crate::policy::{Policy, STATE_DIM, SpecTokens};

#[cfg(feature = "qp")]
mod qp;

/// Most top-level conjuncts a spec may have.
pub const MAX_CONJUNCTS: usize = 32;

/// One conjunct of the spec's top-level conjunction.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Conjunct {
    /// `G[a,b] ψ`, `ψ` without temporal operators: must hold at every step of `[a, b]`.
    Invariant {
        /// The `G` node.
        node: NodeId,
        /// `[a, b]` (`b` may be `inf`).
        interval: Interval,
        /// `ψ`.
        body: NodeId,
        /// Whether `ψ` reads an action channel (`ux`, `uy`), so that it constrains the action
        /// taken at a step rather than the state reached.
        reads_actions: bool,
    },
    /// Anything else: the shield reports on it and cannot guarantee it.
    Mission {
        /// The conjunct's node.
        node: NodeId,
    },
}

/// Why a spec could not be split.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[non_exhaustive]
pub enum SplitError {
    /// More than [`MAX_CONJUNCTS`] top-level conjuncts.
    TooManyConjuncts,
    /// The formula has no nodes.
    Empty,
}

impl core::fmt::Display for SplitError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            SplitError::TooManyConjuncts => write!(
                f,
                "the spec has more than {MAX_CONJUNCTS} top-level conjuncts"
            ),
            SplitError::Empty => f.write_str("the spec is empty"),
        }
    }
}

impl core::error::Error for SplitError {}

/// A spec's top-level conjuncts, classified, in the order they are written.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Split {
    conjuncts: Vec<Conjunct, MAX_CONJUNCTS>,
}

impl Split {
    /// Splits `formula`'s top-level conjunction.
    ///
    /// # Errors
    /// [`SplitError`] for an empty formula or too many conjuncts.
    pub fn of<const N: usize>(formula: &Formula<N>) -> Result<Self, SplitError> {
        if formula.is_empty() {
            return Err(SplitError::Empty);
        }
        // The arena is in post-order (children first): one pass says, for every node, whether
        // its subtree is free of temporal operators and whether it reads an action channel.
        let mut timeless = [false; N];
        let mut actions = [false; N];
        for (id, node) in formula.nodes() {
            let i = id.index();
            let (own_timeless, own_actions) = match node {
                Node::Always(..) | Node::Eventually(..) | Node::Until(..) => (false, false),
                Node::Predicate(p) => (
                    true,
                    formula
                        .terms(p)
                        .iter()
                        .any(|t| usize::from(t.channel) >= STATE_DIM),
                ),
                _ => (true, false),
            };
            timeless[i] = own_timeless && node.children().all(|c| timeless[c.index()]);
            actions[i] = own_actions || node.children().any(|c| actions[c.index()]);
        }
        // Depth-first over the And nodes from the root, left operand first.
        let mut conjuncts = Vec::new();
        let mut stack: Vec<NodeId, MAX_CONJUNCTS> = Vec::new();
        stack
            .push(formula.root())
            .map_err(|_| SplitError::TooManyConjuncts)?;
        while let Some(id) = stack.pop() {
            let conjunct = match *formula.node(id) {
                Node::And(l, r) => {
                    stack.push(r).map_err(|_| SplitError::TooManyConjuncts)?;
                    stack.push(l).map_err(|_| SplitError::TooManyConjuncts)?;
                    continue;
                }
                Node::Always(interval, body) if timeless[body.index()] => Conjunct::Invariant {
                    node: id,
                    interval,
                    body,
                    reads_actions: actions[body.index()],
                },
                _ => Conjunct::Mission { node: id },
            };
            conjuncts
                .push(conjunct)
                .map_err(|_| SplitError::TooManyConjuncts)?;
        }
        Ok(Split { conjuncts })
    }

    /// Every conjunct, in the order written.
    pub fn conjuncts(&self) -> &[Conjunct] {
        &self.conjuncts
    }

    /// The invariants.
    pub fn invariants(&self) -> impl Iterator<Item = &Conjunct> + '_ {
        self.conjuncts
            .iter()
            .filter(|c| matches!(c, Conjunct::Invariant { .. }))
    }

    /// The mission conjuncts.
    pub fn mission(&self) -> impl Iterator<Item = &Conjunct> + '_ {
        self.conjuncts
            .iter()
            .filter(|c| matches!(c, Conjunct::Mission { .. }))
    }
}

/// Robustness of every timeless node at one sample `(x, y, vx, vy, ux, uy)`, in post-order
/// (temporal nodes, and nodes above them, are left at NaN and never read by an invariant).
fn timeless_values<const N: usize>(formula: &Formula<N>, sample: &[f64; 6], out: &mut [f64; N]) {
    for (id, node) in formula.nodes() {
        let v = |c: NodeId| out[c.index()];
        out[id.index()] = match *node {
            Node::True => f64::INFINITY,
            Node::False => f64::NEG_INFINITY,
            Node::Predicate(ref p) => {
                let sum: f64 = formula
                    .terms(p)
                    .iter()
                    .map(|t| {
                        t.coefficient
                            * sample
                                .get(usize::from(t.channel))
                                .copied()
                                .unwrap_or(f64::NAN)
                    })
                    .sum();
                sum - p.constant
            }
            Node::Not(c) => -v(c),
            Node::And(l, r) => v(l).min(v(r)),
            Node::Or(l, r) => v(l).max(v(r)),
            Node::Implies(l, r) => (-v(l)).max(v(r)),
            Node::Always(..) | Node::Eventually(..) | Node::Until(..) => f64::NAN,
        };
    }
}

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
    /// The proposal (clamped to the actuators) would break an invariant at the next step, or
    /// lead to a state from which braking cannot keep them.
    Unsafe,
    /// No candidate passes: the state was not recoverable (it breaks an invariant already, or
    /// every action does). The shield brakes, and guarantees nothing from here.
    Unrecoverable,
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
    /// Sound bounds on the robustness at time 0 of the invariants' conjunction, given the
    /// executed samples up to this one (its state and the executed action); `None` without
    /// invariants or without a monitor (a spec with an unbounded operator).
    pub safety: Option<Bounds<f64>>,
    /// The same for the mission's conjunction: what cannot be guaranteed, reported.
    /// `lo > 0`: secured whatever comes next; `hi <= 0`: already lost.
    pub mission: Option<Bounds<f64>>,
}

/// Why the shield refused a call.
#[derive(Clone, Debug, PartialEq)]
#[non_exhaustive]
pub enum ShieldError<E> {
    /// The spec cannot be split.
    Split(SplitError),
    /// `act` before `reset`.
    NoEpisode,
    /// The wrapped policy refused.
    Policy(E),
}

impl<E: core::fmt::Display> core::fmt::Display for ShieldError<E> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            ShieldError::Split(e) => write!(f, "shield: {e}"),
            ShieldError::NoEpisode => f.write_str("shield: no episode, call reset first"),
            ShieldError::Policy(e) => e.fmt(f),
        }
    }
}

impl<E: core::fmt::Debug + core::fmt::Display> core::error::Error for ShieldError<E> {}

/// Candidates per axis of the grid over the actuator box.
pub const GRID: usize = 9;
/// Robustness an invariant must keep, and distance to the state bounds, at every checked
/// step: more than the f32 rounding of the states and actions a policy exchanges (the
/// dynamics run in f64, the shield reasons on the f32 state it is given).
pub const MARGIN: f64 = 1e-5;
/// Longest braking manoeuvre the shield rolls out (steps).
const MAX_BRAKE: usize = 64;

/// A safety filter around `policy` for the double integrator: every executed state keeps the
/// spec's invariants and the dynamics' state bounds, from every state from which braking does.
///
/// Each tick the policy's proposal is clamped to the actuators and accepted if (a) the next
/// state keeps every invariant whose window contains the next step, and the state bounds, and
/// (b) from there the backup, braking at full deceleration to rest and then holding, keeps
/// them for its whole duration (rolled through the dynamics step by step, then the resting
/// state checked against every window still open). Otherwise the shield executes the closest
/// action (in ‖·‖₂ to the clamped proposal) that passes both, from a grid of [`GRID`]² actions
/// over the box and the backup's own action (`Closest::Qp` with the feature `qp`: a convex
/// QP first, the grid's pick as its fallback).
///
/// For an invariant `G[a,b] ψ` with `ψ` timeless, what a copy of the spec's online monitor
/// stepped one sample ahead would say about it is whether `ψ` holds at that sample (inside the
/// window); the check evaluates `ψ` there directly, so a look-ahead copies no monitor at all,
/// whatever the number of candidates and braking steps. The monitor itself runs on the
/// executed samples, for the report.
///
/// **Why it holds.** If the action executed at tick t passed (b), the state at t + 1 lies on a
/// braking trajectory verified to the end. The backup's action there leads to the next state of
/// that same trajectory (the dynamics are exact and the backup is a feedback law of the state),
/// from which the rest of the verified trajectory is again the backup's: so the backup's own
/// action passes (a) and (b) at t + 1, a passing candidate always exists, and by induction
/// every executed state keeps the invariants. The base case is an initial state from which the
/// backup is safe (a robot at rest outside every forbidden set, for instance). Assumptions:
/// the dynamics are exact (no disturbance), the invariants are the spec's top-level `G[a,b] ψ`
/// with `ψ` timeless (see [`Split`]), and a predicate must hold with robustness > 0 (a state on
/// a box's face counts as inside it; every check asks for [`MARGIN`] more, for the f32 rounding
/// of what a policy exchanges). The mission is not guaranteed. The workspace and speed limits
/// are the dynamics' state bounds, always part of the safe set: nothing in φ1–φ3 forbids
/// leaving the workspace, and a planner that is pushed may try.
///
/// **What it reports.** [`Shield::last_tick`] says per tick whether and why it intervened,
/// and the online monitor's sound bounds on the robustness of the invariants and of the
/// mission ([`Tick`]); [`Shield::interventions`] counts the episode's interventions. `N` and
/// `M` are the monitor's capacities (formula nodes, buffered scalars); a spec the monitor
/// cannot run (an unbounded `G !O1`) is shielded all the same, without the bounds.
#[derive(Debug)]
pub struct Shield<
    'f,
    P,
    const N: usize = { pastel_stl::DEFAULT_CAPACITY },
    const M: usize = DEFAULT_BUFFER,
> {
    policy: P,
    formula: &'f Formula<N>,
    split: Split,
    dynamics: DoubleIntegrator,
    /// The spec's monitor over the executed samples but the last (empty if it cannot run).
    live: Monitor<f64, N, M>,
    /// `live` plus the last tick's sample: what [`Tick`] reports.
    ahead: Monitor<f64, N, M>,
    /// The last tick's sample: the robot may still report another action, so it joins
    /// `live` at the next tick.
    pending: Option<[f64; 6]>,
    /// Whether this episode's run is monitored (a spec the monitor runs, finite samples).
    monitoring: bool,
    closest: Closest,
    /// Ticks since reset: the time of the state `act` receives.
    t: usize,
    episode: bool,
    last: Option<Tick>,
    interventions: usize,
}

impl<'f, P: Policy, const N: usize> Shield<'f, P, N> {
    /// The shield of `formula`'s invariants around `policy`, for a robot with `dynamics`.
    /// `formula` is the spec the policy is reset with (the shield reads its invariants; the
    /// policy reads its tokens). Its monitor has the default buffer ([`Shield::with_buffer`]
    /// for another).
    ///
    /// # Errors
    /// [`ShieldError::Split`] if the spec cannot be split.
    pub fn new(
        policy: P,
        formula: &'f Formula<N>,
        dynamics: DoubleIntegrator,
    ) -> Result<Self, ShieldError<P::Error>> {
        Self::with_buffer(policy, formula, dynamics)
    }
}

impl<'f, P: Policy, const N: usize, const M: usize> Shield<'f, P, N, M> {
    /// [`Shield::new`] with a monitor of `M` buffered scalars.
    ///
    /// # Errors
    /// [`ShieldError::Split`] if the spec cannot be split.
    pub fn with_buffer(
        policy: P,
        formula: &'f Formula<N>,
        dynamics: DoubleIntegrator,
    ) -> Result<Self, ShieldError<P::Error>> {
        let split = Split::of(formula).map_err(ShieldError::Split)?;
        let live = Monitor::new(formula).unwrap_or_default();
        Ok(Shield {
            policy,
            split,
            formula,
            dynamics,
            ahead: live.clone(),
            live,
            pending: None,
            monitoring: false,
            closest: Closest::Grid,
            t: 0,
            episode: false,
            last: None,
            interventions: 0,
        })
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

    /// The split of the spec the shield enforces and reports on.
    pub fn split(&self) -> &Split {
        &self.split
    }

    /// The monitor's bounds on the conjunction of the `invariants` (or the mission) conjuncts
    /// after `sample`, pushed on the look-ahead copy of the executed run.
    fn report(&mut self, sample: &[f64; 6]) -> (Option<Bounds<f64>>, Option<Bounds<f64>>) {
        if let Some(past) = self.pending.take() {
            // A sample the monitor refuses (not finite) ends the monitoring of this episode.
            self.monitoring &= self.live.push(&past).is_ok();
        }
        self.pending = Some(*sample);
        self.monitoring &= self.ahead.copy_run_from(&self.live).is_ok();
        if !(self.monitoring && self.ahead.push(sample).is_ok()) {
            return (None, None);
        }
        let conjunction = |invariants: bool| {
            self.split
                .conjuncts()
                .iter()
                .filter_map(|c| match *c {
                    Conjunct::Invariant { node, .. } if invariants => Some(node),
                    Conjunct::Mission { node } if !invariants => Some(node),
                    _ => None,
                })
                .map(|node| self.ahead.bounds_at_zero(node))
                .reduce(|a, b| Bounds {
                    lo: a.lo.min(b.lo),
                    hi: a.hi.min(b.hi),
                })
        };
        (conjunction(true), conjunction(false))
    }

    /// Whether `state` (at time `t`, the action channels zero) keeps every state invariant
    /// whose window contains `t` (all windows from `t` on, with `onward`) and the state bounds.
    fn state_ok(&self, state: &[f64; 4], t: usize, onward: bool, values: &mut [f64; N]) -> bool {
        let inside = state
            .iter()
            .zip(self.dynamics.state_bounds())
            .all(|(v, &(lo, hi))| lo + MARGIN <= *v && *v <= hi - MARGIN);
        inside && self.invariants_hold(false, state, &[0.0, 0.0], t, onward, values)
    }

    /// Whether `action` taken at `state` at time `t` keeps every action invariant whose window
    /// contains `t` (all windows from `t` on, with `onward`: the action held forever).
    fn action_ok(
        &self,
        state: &[f64; 4],
        action: &[f64; 2],
        t: usize,
        onward: bool,
        values: &mut [f64; N],
    ) -> bool {
        self.invariants_hold(true, state, action, t, onward, values)
    }

    /// Whether the invariants that read the actions (`actions`) or only the state hold at the
    /// sample `(state, action)` at time `t`, by more than [`MARGIN`].
    fn invariants_hold(
        &self,
        actions: bool,
        state: &[f64; 4],
        action: &[f64; 2],
        t: usize,
        onward: bool,
        values: &mut [f64; N],
    ) -> bool {
        let sample = [state[0], state[1], state[2], state[3], action[0], action[1]];
        let mut computed = false;
        for body in self.open_invariants(actions, t, onward) {
            if !computed {
                timeless_values(self.formula, &sample, values);
                computed = true;
            }
            let rho = values[body.index()];
            if rho.partial_cmp(&MARGIN) != Some(core::cmp::Ordering::Greater) {
                return false;
            }
        }
        true
    }

    /// The bodies of the invariants that read the actions (`actions`) or only the state, whose
    /// window contains `t` (or any time from `t` on, with `onward`).
    fn open_invariants(
        &self,
        actions: bool,
        t: usize,
        onward: bool,
    ) -> impl Iterator<Item = NodeId> + '_ {
        let t = t as u64;
        self.split.invariants().filter_map(move |c| match *c {
            Conjunct::Invariant {
                interval,
                body,
                reads_actions,
                ..
            } if reads_actions == actions
                && interval.hi.is_none_or(|hi| t <= u64::from(hi))
                && (onward || t >= u64::from(interval.lo)) =>
            {
                Some(body)
            }
            _ => None,
        })
    }

    /// The backup's action at `state`: full deceleration toward rest on each axis, then hold.
    fn brake(&self, state: &[f64; 4]) -> [f64; 2] {
        let bounds = self.dynamics.action_bounds();
        [
            (-state[2]).clamp(bounds[0].0, bounds[0].1),
            (-state[3]).clamp(bounds[1].0, bounds[1].1),
        ]
    }

    /// (a) and (b) for `action` at `state` at time `t`.
    fn passes(&self, state: &[f64; 4], action: &[f64; 2], t: usize, values: &mut [f64; N]) -> bool {
        if !self.action_ok(state, action, t, false, values) {
            return false;
        }
        let mut x = self.dynamics.step(state, action);
        for tau in t + 1..t + 1 + MAX_BRAKE {
            if !self.state_ok(&x, tau, false, values) {
                return false;
            }
            if x[2] == 0.0 && x[3] == 0.0 {
                // At rest, held forever: every window still open must accept it.
                return self.state_ok(&x, tau, true, values)
                    && self.action_ok(&x, &[0.0, 0.0], tau, true, values);
            }
            let u = self.brake(&x);
            if !self.action_ok(&x, &u, tau, false, values) {
                return false;
            }
            x = self.dynamics.step(&x, &u);
        }
        false
    }

    /// The action to execute at `state` for the `proposal`, why it differs, and how far it is
    /// from the (clamped) proposal, with the grid's distance beside it.
    fn filter(&self, state: &[f64; 4], proposal: [f32; 2]) -> Choice {
        let mut values = [0.0_f64; N];
        let t = self.t;
        let wanted = proposal.map(f64::from);
        let clamped = self.dynamics.clamp_action(&wanted).map(executable);
        if let Some(u) = clamped
            && self.passes(state, &u, t, &mut values)
        {
            return Choice {
                action: u,
                intervention: None,
                correction: 0.0,
                grid_correction: 0.0,
            };
        }
        let backup = executable(self.brake(state));
        let target = clamped.unwrap_or(backup);
        let reason = if clamped.is_some() {
            Intervention::Unsafe
        } else {
            Intervention::NonFinite
        };
        let bounds = self.dynamics.action_bounds();
        let at = |axis: usize, k: usize| {
            let (lo, hi) = bounds[axis];
            lo + (hi - lo) * k as f64 / (GRID - 1) as f64
        };
        let mut best: Option<([f64; 2], f64)> = None;
        let candidates = (0..GRID * GRID)
            .map(|k| executable([at(0, k / GRID), at(1, k % GRID)]))
            .chain(core::iter::once(backup));
        for c in candidates {
            let d = distance(&c, &target);
            if best.is_none_or(|(_, bd)| d < bd) && self.passes(state, &c, t, &mut values) {
                best = Some((c, d));
            }
        }
        let Some((grid, grid_correction)) = best else {
            return Choice {
                action: backup,
                intervention: Some(Intervention::Unrecoverable),
                correction: distance(&backup, &target),
                grid_correction: distance(&backup, &target),
            };
        };
        #[allow(unused_mut)]
        let mut choice = Choice {
            action: grid,
            intervention: Some(reason),
            correction: grid_correction,
            grid_correction,
        };
        #[cfg(feature = "qp")]
        if self.closest == Closest::Qp
            && reason == Intervention::Unsafe
            && grid_correction > 0.0
            && let Some(u) = self.closest_by_qp(state, &target, &grid, &mut values)
        {
            let d = distance(&u, &target);
            if d < grid_correction {
                choice.action = u;
                choice.correction = d;
            }
        }
        choice
    }

    /// The states the shield's check rolls for `action` at `state`: the next state, then the
    /// braking manoeuvre from it, `steps` of them (`None`: until rest, or [`MAX_BRAKE`]).
    #[cfg(feature = "qp")]
    fn manoeuvre(
        &self,
        state: &[f64; 4],
        action: &[f64; 2],
        steps: Option<usize>,
    ) -> std::vec::Vec<[f64; 4]> {
        let mut x = self.dynamics.step(state, action);
        let mut out = std::vec![x];
        while out.len() < steps.unwrap_or(MAX_BRAKE) {
            if steps.is_none() && x[2] == 0.0 && x[3] == 0.0 {
                break;
            }
            x = self.dynamics.step(&x, &self.brake(&x));
            out.push(x);
        }
        out
    }

    /// The QP's closest action to `target` (see [`qp`]), linearised around the passing `grid`
    /// pick and checked like any candidate; if it fails the check, the passing point closest
    /// to it on the segment back to `grid` (bisection, eight halvings).
    #[cfg(feature = "qp")]
    fn closest_by_qp(
        &self,
        state: &[f64; 4],
        target: &[f64; 2],
        grid: &[f64; 2],
        values: &mut [f64; N],
    ) -> Option<[f64; 2]> {
        const EPS: f64 = 1e-4;
        let t = self.t;
        let reference = self.manoeuvre(state, grid, None);
        let len = Some(reference.len());
        let moved = [[EPS, 0.0], [0.0, EPS]]
            .map(|e| self.manoeuvre(state, &[grid[0] + e[0], grid[1] + e[1]], len));
        let mut rows = std::vec::Vec::new();
        let mut halves = std::vec::Vec::new();
        // The action invariants at this tick read `u` itself.
        timeless_values(
            self.formula,
            &[state[0], state[1], state[2], state[3], grid[0], grid[1]],
            values,
        );
        self.linearised(true, t, false, values, &mut halves)?;
        for h in &halves {
            let rest: f64 = (0..4).map(|k| h.a[k] * state[k]).sum();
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
                    rest += a[k] * (x[k] - j[0] * grid[0] - j[1] * grid[1]);
                }
                rows.push((g.map(|v| -v), rest));
            };
            for (k, &(lo, hi)) in bounds.iter().enumerate() {
                let mut e = [0.0; 4];
                e[k] = 1.0;
                row(&e, lo + MARGIN);
                row(&e.map(|v| -v), -(hi - MARGIN));
            }
            timeless_values(self.formula, &[x[0], x[1], x[2], x[3], 0.0, 0.0], values);
            halves.clear();
            let last = tau + 1 == reference.len();
            self.linearised(false, t + 1 + tau, last, values, &mut halves)?;
            for h in &halves {
                row(&[h.a[0], h.a[1], h.a[2], h.a[3]], h.b);
            }
        }
        let u = qp::closest(&self.dynamics, target, &rows)?;
        let mut fail = executable(self.dynamics.clamp_action(&u)?);
        if self.passes(state, &fail, t, values) {
            return Some(fail);
        }
        let mut pass = *grid;
        for _ in 0..8 {
            let mid = executable([(fail[0] + pass[0]) / 2.0, (fail[1] + pass[1]) / 2.0]);
            if self.passes(state, &mid, t, values) {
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
        actions: bool,
        t: usize,
        onward: bool,
        values: &[f64; N],
        out: &mut std::vec::Vec<qp::HalfSpace>,
    ) -> Option<()> {
        for body in self.open_invariants(actions, t, onward) {
            qp::linearise(self.formula, body, true, values, MARGIN, out)?;
        }
        Some(())
    }
}

/// What [`Shield::filter`] chose.
struct Choice {
    action: [f64; 2],
    intervention: Option<Intervention>,
    correction: f64,
    grid_correction: f64,
}

/// An action as the f32 values the robot will execute (the shield checks those).
fn executable(u: [f64; 2]) -> [f64; 2] {
    u.map(|v| f64::from(v as f32))
}

/// ‖a − b‖₂.
fn distance(a: &[f64; 2], b: &[f64; 2]) -> f64 {
    libm::hypot(a[0] - b[0], a[1] - b[1])
}

impl<P: Policy, const N: usize, const M: usize> Policy for Shield<'_, P, N, M> {
    type Error = ShieldError<P::Error>;

    fn reset(&mut self, spec: &SpecTokens) -> Result<(), Self::Error> {
        self.episode = false;
        self.policy.reset(spec).map_err(ShieldError::Policy)?;
        self.t = 0;
        self.last = None;
        self.interventions = 0;
        self.live.reset();
        self.pending = None;
        self.monitoring = !self.live.is_empty();
        self.episode = true;
        Ok(())
    }

    fn act(&mut self, state: [f32; 4]) -> Result<[f32; 2], Self::Error> {
        if !self.episode {
            return Err(ShieldError::NoEpisode);
        }
        let proposal = self.policy.act(state).map_err(ShieldError::Policy)?;
        let choice = self.filter(&state.map(f64::from), proposal);
        let (intervention, executed) = (choice.intervention, choice.action.map(|v| v as f32));
        // The policy sees what the robot does.
        self.policy
            .executed(executed)
            .map_err(ShieldError::Policy)?;
        self.interventions += usize::from(intervention.is_some());
        let sample = [
            state[0],
            state[1],
            state[2],
            state[3],
            executed[0],
            executed[1],
        ];
        let (safety, mission) = self.report(&sample.map(f64::from));
        self.last = Some(Tick {
            t: self.t,
            proposed: proposal,
            executed,
            intervention,
            correction: choice.correction,
            grid_correction: choice.grid_correction,
            safety,
            mission,
        });
        self.t += 1;
        Ok(executed)
    }

    fn executed(&mut self, action: [f32; 2]) -> Result<(), Self::Error> {
        self.policy.executed(action).map_err(ShieldError::Policy)?;
        if let Some(sample) = &mut self.pending {
            sample[4] = f64::from(action[0]);
            sample[5] = f64::from(action[1]);
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::policy::CHANNEL_NAMES;

    const REGIONS: &str = "let R1 = x >= 1 & x <= 3 & y >= 7 & y <= 9;
        let R2 = x >= 7 & x <= 9 & y >= 7 & y <= 9;
        let R3 = x >= 7 & x <= 9 & y >= 1 & y <= 3;
        let O1 = x >= 4 & x <= 6 & y >= 4 & y <= 6;
        let O2 = x >= 1 & x <= 2 & y >= 1 & y <= 2;";

    fn split(spec: &str) -> (Formula<256>, Split) {
        let text = std::format!("{REGIONS} {spec}");
        let phi = Formula::parse(&text, &CHANNEL_NAMES).unwrap();
        let split = Split::of(&phi).unwrap();
        (phi, split)
    }

    /// (invariant intervals, mission count).
    fn shape(spec: &str) -> (std::vec::Vec<(u32, Option<u32>, bool)>, usize) {
        let (_, s) = split(spec);
        let inv = s
            .invariants()
            .map(|c| match *c {
                Conjunct::Invariant {
                    interval,
                    reads_actions,
                    ..
                } => (interval.lo, interval.hi, reads_actions),
                Conjunct::Mission { .. } => unreachable!(),
            })
            .collect();
        (inv, s.mission().count())
    }

    #[test]
    fn the_papers_specs_split_into_the_obstacle_and_the_mission() {
        let phi1 = "(F[0,10] R1 | F[10,20] R2) & F[20,30] R3 & G[0,30] !O1";
        assert_eq!(shape(phi1), (std::vec![(0, Some(30), false)], 2));
        let phi2 = "F[0,15] G[0,10] R1 & G[0,30] !O1";
        assert_eq!(shape(phi2), (std::vec![(0, Some(30), false)], 1));
        let phi3 = "F[0,15] (R1 & F[0,15] R2)";
        assert_eq!(shape(phi3), (std::vec![], 1));
    }

    #[test]
    fn edited_specs_split_the_same_way_without_code_changes() {
        // A second obstacle, unbounded; nested conjunctions; an action limit.
        let spec = "(G !O1 & F[0,20] R2) & (G[5,30] !O2 & G[0,30] ux <= 0.3)";
        let (phi, s) = split(spec);
        assert_eq!(
            shape(spec),
            (
                std::vec![(0, None, false), (5, Some(30), false), (0, Some(30), true)],
                1
            )
        );
        // The mission conjunct is the F node, written second.
        let Conjunct::Mission { node } = s.conjuncts()[1] else {
            panic!("{:?}", s.conjuncts())
        };
        assert!(matches!(phi.node(node), Node::Eventually(..)));
        // Temporal operators inside G make it a mission conjunct; so does a top-level `|`.
        assert_eq!(shape("G (x >= 1 U[0,3] y >= 2)"), (std::vec![], 1));
        assert_eq!(shape("G !O1 | G !O2"), (std::vec![], 1));
        assert_eq!(
            shape("G[0,30] (!O1 & !O2)"),
            (std::vec![(0, Some(30), false)], 0)
        );
    }

    #[test]
    fn too_many_conjuncts_is_an_error() {
        let many: std::vec::Vec<std::string::String> =
            (0..40).map(|i| std::format!("G x >= {i}")).collect();
        let phi: Formula<512> = Formula::parse(&many.join(" & "), &CHANNEL_NAMES).unwrap();
        let e = Split::of(&phi).unwrap_err();
        assert_eq!(e, SplitError::TooManyConjuncts);
        assert!(e.to_string().contains("32"));
        let ok: Formula<512> = Formula::parse(&many[..32].join(" & "), &CHANNEL_NAMES).unwrap();
        assert_eq!(Split::of(&ok).unwrap().invariants().count(), 32);
    }
}
