//! Repair: improve the actions still to come so that the whole episode satisfies the spec, by
//! gradient ascent on its robustness through the dynamics.
//!
//! The spec and the robot are known exactly on board, so a plan (the model's imagined
//! completion, the last tick's plan, zero actions) can be improved by climbing ρ itself. The
//! objective is the spec's robustness on the executed past followed by the plan rolled out
//! through `x' = A·x + B·u`, in conjunction with the state box (the workspace, the speed
//! limit) at every planned state:
//!
//! `J(plan) = min(ρ(φ, 0), min over planned t, channels of the margin to the state box)`.
//!
//! Each iteration computes the smooth robustness of [`pastel_stl::gradient`] and its
//! gradient with respect to every sample, carries it back to the actions through the
//! dynamics (the chain rule through `A` and `B`: `∂J/∂a_t = ∂J/∂u_t + Bᵀ λ_{t+1}`,
//! `λ_t = ∂J/∂x_t + Aᵀ λ_{t+1}`), takes one Adam step and projects the actions onto the
//! actuator box. The temperature falls geometrically from hot to cold over the budget, so
//! early iterations see every branch of the spec and late ones its exact shape. A plan is
//! kept by its **exact** J, never by the smooth value: the plan returned is the best iterate
//! ever seen, so repair never makes a plan worse.
//!
//! Everything is bounded: at most [`MAX_SAMPLES`] samples, a scratch of `S` values, a fixed
//! number of iterations; no heap. Its limits are those of local search: a plan can stall in a
//! local optimum, and a disjunction is climbed along the branch the plan starts near (the
//! temperature softens that, several warm starts fix it).
//!
//! ```
//! use pastel_rt::{dynamics::LinearDynamics, repair::{Budget, Repair}, spec::Spec};
//!
//! let robot = LinearDynamics::double_integrator([0.0, 10.0, 0.0, 10.0], 1.0, 0.5).unwrap();
//! // Reach x >= 7 within 10 steps from the origin at rest.
//! let spec: Spec = Spec::parse("F[0,10] x >= 7", 10).unwrap();
//! let mut repair: Box<Repair> = Box::new(Repair::new(&robot));
//! repair.load(&spec).unwrap();
//! let past: (&[[f64; 4]], &[[f64; 2]]) = (&[[1.0, 5.0, 0.0, 0.0]], &[]);
//! let mut plan = [[0.0, 0.0]; 10]; // zero actions: ρ = 1 − 7 = −6
//! let outcome = repair.improve(past, &mut plan, &Budget::default()).unwrap();
//! assert!(outcome.rho > 0.0, "{outcome:?}");
//! ```

use core::ops::ControlFlow;

use heapless::Vec;
use pastel_stl::{
    DEFAULT_CAPACITY, EvalError, Formula, Node, NodeId, ParseError, Real, Trace, gradient,
};

use crate::dynamics::{Bound, DoubleIntegrator};
use crate::guidance::Continued;
use crate::policy::{CopyFrom, Planner, Policy, PolicyError};
use crate::rollout::drive;
use crate::signal::{ACTION_DIM, CHANNELS, LAST_ACTION, STATE_DIM};
use crate::spec::Spec;

/// Most samples of an episode repair plans over (the horizon plus one).
pub const MAX_SAMPLES: usize = 64;
/// The default scratch, in values: [`gradient::scratch_len`] of a 60-node spec over 64
/// samples.
pub const DEFAULT_SCRATCH: usize = 8_448;

/// Most regions (boxes in `x`, `y`) repair reads off a spec to seed plans toward.
pub const MAX_TARGETS: usize = 8;

/// How much work one call to [`Repair::improve`] may do, and how.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Budget {
    /// Gradient steps (each one smooth and one exact evaluation of the spec).
    pub iterations: usize,
    /// Adam's step, in the actions' units.
    pub step: f64,
    /// The smooth robustness's temperature at the first and at the last iteration (falling
    /// geometrically in between).
    pub temperature: (f64, f64),
    /// Stop once the exact objective reaches this (`+∞`: spend the whole budget).
    pub enough: f64,
}

impl Default for Budget {
    /// 200 steps of 0.01 from temperature 0.3 down to 0.02, the whole budget spent.
    fn default() -> Self {
        Budget {
            iterations: 200,
            step: 0.01,
            temperature: (0.3, 0.02),
            enough: f64::INFINITY,
        }
    }
}

/// What one call to [`Repair::improve`] reached.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Outcome {
    /// The exact objective of the returned plan: ρ(φ, 0) with the state box, `> 0` when it
    /// satisfies the spec.
    pub rho: f64,
    /// The exact objective of the plan it was given.
    pub start: f64,
    /// Gradient steps taken.
    pub iterations: usize,
}

/// Why repair refused a call.
#[derive(Clone, Copy, Debug, PartialEq)]
#[non_exhaustive]
pub enum RepairError {
    /// The spec's episode has more than [`MAX_SAMPLES`] samples.
    Capacity {
        /// Samples the spec's episode has.
        samples: usize,
    },
    /// The spec needs more scratch than the `S` values repair holds.
    Scratch {
        /// Values it needs.
        needed: usize,
        /// Values there are.
        capacity: usize,
    },
    /// The spec has more nodes than repair's capacity `N`.
    Spec(ParseError),
    /// `improve` before `load`.
    NoSpec,
    /// The past and the plan do not make an episode of the spec's length: `states` must be
    /// one longer than `actions`, and `actions + plan` the spec's steps.
    Shape {
        /// States, actions and plan given.
        given: (usize, usize, usize),
        /// The spec's steps.
        steps: usize,
    },
    /// A past state or action, or a planned action, is NaN or infinite.
    NonFinite,
    /// The spec could not be evaluated (a value overflowed).
    Eval(EvalError),
}

impl core::fmt::Display for RepairError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            RepairError::Capacity { samples } => write!(
                f,
                "repair: the spec's episode has {samples} samples, at most {MAX_SAMPLES}"
            ),
            RepairError::Scratch { needed, capacity } => write!(
                f,
                "repair: the spec needs {needed} scratch values, repair holds {capacity}"
            ),
            RepairError::Spec(e) => write!(f, "repair: the spec does not fit: {e}"),
            RepairError::NoSpec => f.write_str("repair: no spec (load one first)"),
            RepairError::Shape {
                given: (s, a, p),
                steps,
            } => write!(
                f,
                "repair: {s} states, {a} actions and a plan of {p} do not make an episode of \
                 {steps} steps (states = actions + 1, actions + plan = steps)"
            ),
            RepairError::NonFinite => f.write_str("repair: a non-finite state or action"),
            RepairError::Eval(e) => write!(f, "repair: {e}"),
        }
    }
}

impl core::error::Error for RepairError {
    fn source(&self) -> Option<&(dyn core::error::Error + 'static)> {
        match self {
            RepairError::Spec(e) => Some(e),
            RepairError::Eval(e) => Some(e),
            _ => None,
        }
    }
}

/// Adam's decay rates and its guard against a zero second moment.
const BETA1: f64 = 0.9;
const BETA2: f64 = 0.999;
const EPSILON: f64 = 1e-8;

/// Gradient ascent on a spec's robustness over the remaining actions of an episode.
///
/// `N` is the capacity of its copy of the spec (formula nodes), `S` its scratch in values
/// (see [`DEFAULT_SCRATCH`]), `R` the scalar it computes in (`f32` on a microcontroller).
/// About `(2 · CHANNELS + 5 · ACTION_DIM) · MAX_SAMPLES + S` scalars: 72 KB in `f64` with the
/// defaults, so keep it in a `static` or a `Box`.
pub struct Repair<const N: usize = DEFAULT_CAPACITY, const S: usize = DEFAULT_SCRATCH, R = f64> {
    formula: Formula<N>,
    a: [[R; STATE_DIM]; STATE_DIM],
    b: [[R; ACTION_DIM]; STATE_DIM],
    state: [(R, R); STATE_DIM],
    action: [(R, R); ACTION_DIM],
    samples: usize,
    /// The episode as the spec's signal, row-major.
    values: [R; MAX_SAMPLES * CHANNELS],
    /// ∂J/∂ each value of `values`.
    grad: [R; MAX_SAMPLES * CHANNELS],
    scratch: [R; S],
    /// The plan being climbed, Adam's two moments of each action, and the best plan seen.
    plan: [[R; ACTION_DIM]; MAX_SAMPLES],
    first: [[R; ACTION_DIM]; MAX_SAMPLES],
    second: [[R; ACTION_DIM]; MAX_SAMPLES],
    best: [[R; ACTION_DIM]; MAX_SAMPLES],
    /// The centres of the boxes the spec names ([`Repair::targets`]).
    targets: Vec<[f64; 2], MAX_TARGETS>,
    /// The state box, for the seeds.
    state_bounds: [Bound; STATE_DIM],
    /// The actuator box, for the seeds.
    action_bounds: [Bound; ACTION_DIM],
}

impl<const N: usize, const S: usize, R: Real> Repair<N, S, R> {
    /// Repair for `dynamics`, without a spec yet ([`Repair::load`] gives it one).
    pub fn new(dynamics: &DoubleIntegrator) -> Self {
        let r = R::from_f64;
        let (a, b) = (dynamics.a(), dynamics.b());
        Repair {
            formula: Formula::empty(),
            a: core::array::from_fn(|i| core::array::from_fn(|j| r(a[(i, j)]))),
            b: core::array::from_fn(|i| core::array::from_fn(|k| r(b[(i, k)]))),
            state: dynamics.state_bounds().map(|(lo, hi)| (r(lo), r(hi))),
            action: dynamics.action_bounds().map(|(lo, hi)| (r(lo), r(hi))),
            samples: 0,
            values: [R::ZERO; MAX_SAMPLES * CHANNELS],
            grad: [R::ZERO; MAX_SAMPLES * CHANNELS],
            scratch: [R::ZERO; S],
            plan: [[R::ZERO; ACTION_DIM]; MAX_SAMPLES],
            first: [[R::ZERO; ACTION_DIM]; MAX_SAMPLES],
            second: [[R::ZERO; ACTION_DIM]; MAX_SAMPLES],
            best: [[R::ZERO; ACTION_DIM]; MAX_SAMPLES],
            targets: Vec::new(),
            state_bounds: *dynamics.state_bounds(),
            action_bounds: *dynamics.action_bounds(),
        }
    }

    /// The centres of the boxes the spec names, at most [`MAX_TARGETS`], in the order they
    /// are written: every conjunction of bounds on `x` and on `y` (a region, written inline
    /// or by name) that bounds both from both sides. Seeds toward them give a plan a branch
    /// of a disjunction, or an order of visits, that gradient steps from one start miss.
    pub fn targets(&self) -> &[[f64; 2]] {
        &self.targets
    }

    /// A plan toward `target` from `state` for `plan.len()` steps: a critically damped
    /// approach (`u = 0.16·(p − x) − 0.8·v`, both poles at 0.6), within the actuator box and
    /// the speed limit, then held there.
    pub fn seed_toward(
        &self,
        state: [f64; STATE_DIM],
        target: [f64; 2],
        plan: &mut [[f64; ACTION_DIM]],
    ) {
        let (states, actions) = (self.state_bounds, self.action_bounds);
        let mut x = state;
        for u in plan.iter_mut() {
            *u = core::array::from_fn(|c| {
                let want = 0.16 * (target[c] - x[c]) - 0.8 * x[2 + c];
                let (lo, hi) = actions[c];
                let (vlo, vhi) = states[2 + c];
                // Within the actuators, and not past the speed limit at the next step.
                let v = x[2 + c];
                want.clamp(lo.max(vlo - v).min(hi), hi.min(vhi - v).max(lo))
            });
            x = core::array::from_fn(|i| {
                let ax = (0..STATE_DIM).fold(0.0, |s, j| s + self.a[i][j].to_f64() * x[j]);
                (0..ACTION_DIM).fold(ax, |s, c| s + self.b[i][c].to_f64() * u[c])
            });
        }
    }

    /// Repairs toward `spec` from now on, copied in place.
    ///
    /// # Errors
    /// [`RepairError::Capacity`], [`RepairError::Spec`] or [`RepairError::Scratch`] when the
    /// spec does not fit; repair then has no spec.
    pub fn load<const K: usize>(&mut self, spec: &Spec<K>) -> Result<(), RepairError> {
        self.samples = 0;
        if spec.samples() > MAX_SAMPLES {
            return Err(RepairError::Capacity {
                samples: spec.samples(),
            });
        }
        self.formula
            .copy_from(spec.formula())
            .map_err(RepairError::Spec)?;
        let needed = gradient::scratch_len(&self.formula, spec.samples());
        if needed > S {
            return Err(RepairError::Scratch {
                needed,
                capacity: S,
            });
        }
        self.samples = spec.samples();
        self.targets = boxes(&self.formula);
        Ok(())
    }

    /// The exact objective of `plan` after the executed `past` (states `s_0..=s_k`, actions
    /// `a_0..a_k`): ρ(φ, 0) with the state box at the planned states.
    ///
    /// # Errors
    /// As [`Repair::improve`].
    pub fn score(
        &mut self,
        past: (&[[f64; STATE_DIM]], &[[f64; ACTION_DIM]]),
        plan: &[[f64; ACTION_DIM]],
    ) -> Result<f64, RepairError> {
        let k = self.start(past, plan)?;
        Ok(self.exact(k)?.to_f64())
    }

    /// Improves `plan`, the actions `a_k .. a_{T−1}` after the executed `past` (states
    /// `s_0..=s_k`, actions `a_0..a_k`), for at most `budget.iterations` gradient steps; `plan`
    /// becomes the best iterate by the exact objective (the plan given, if none beat it),
    /// every action inside the actuator box.
    ///
    /// # Errors
    /// [`RepairError::NoSpec`], [`RepairError::Shape`] for buffers that do not make the spec's
    /// episode, [`RepairError::NonFinite`] for a non-finite input, [`RepairError::Eval`] if
    /// the spec cannot be evaluated. `plan` is unchanged then.
    pub fn improve(
        &mut self,
        past: (&[[f64; STATE_DIM]], &[[f64; ACTION_DIM]]),
        plan: &mut [[f64; ACTION_DIM]],
        budget: &Budget,
    ) -> Result<Outcome, RepairError> {
        let k = self.start(past, plan)?;
        let horizon = self.samples - 1 - k;
        let start = self.exact(k)?;
        let mut best = start;
        self.best[..horizon].copy_from_slice(&self.plan[..horizon]);
        self.first[..horizon].fill([R::ZERO; ACTION_DIM]);
        self.second[..horizon].fill([R::ZERO; ACTION_DIM]);
        let (hot, cold) = budget.temperature;
        let (hot, cold) = (positive(hot, 0.3), positive(cold, 0.02));
        let step = if budget.step.is_finite() {
            budget.step.abs()
        } else {
            0.0
        };
        let (mut decay1, mut decay2) = (1.0, 1.0);
        let mut iterations = 0;
        let mut gradient = [[R::ZERO; ACTION_DIM]; MAX_SAMPLES];
        while iterations < budget.iterations && best.to_f64() < budget.enough && horizon > 0 {
            let fraction = if budget.iterations > 1 {
                iterations as f64 / (budget.iterations - 1) as f64
            } else {
                1.0
            };
            let tau = hot * libm::exp(fraction * libm::log(cold / hot));
            if self.smooth(k, R::from_f64(tau))?.is_none() {
                break; // ρ̃ = ±∞: no slope to climb
            }
            self.backward(k, &mut gradient[..horizon]);
            iterations += 1;
            decay1 *= BETA1;
            decay2 *= BETA2;
            let r = R::from_f64;
            let (scale1, scale2) = (r(1.0 / (1.0 - decay1)), r(1.0 / (1.0 - decay2)));
            let moments = self.first.iter_mut().zip(self.second.iter_mut());
            for ((gradient, action), (first, second)) in gradient
                .iter()
                .zip(self.plan.iter_mut())
                .zip(moments)
                .take(horizon)
            {
                for c in 0..ACTION_DIM {
                    let g = gradient[c];
                    first[c] = r(BETA1) * first[c] + r(1.0 - BETA1) * g;
                    second[c] = r(BETA2) * second[c] + r(1.0 - BETA2) * g * g;
                    let update =
                        r(step) * (first[c] * scale1) / ((second[c] * scale2).sqrt() + r(EPSILON));
                    let (lo, hi) = self.action[c];
                    action[c] = (action[c] + update).max2(lo).min2(hi);
                }
            }
            self.roll(k);
            let score = self.exact(k)?;
            if score > best {
                best = score;
                self.best[..horizon].copy_from_slice(&self.plan[..horizon]);
            }
        }
        for (out, best) in plan.iter_mut().zip(&self.best[..horizon]) {
            *out = best.map(R::to_f64);
        }
        Ok(Outcome {
            rho: best.to_f64(),
            start: start.to_f64(),
            iterations,
        })
    }

    /// Checks the buffers, writes the past and the plan (clamped into the box) into the
    /// signal, and returns `k`, the first planned step.
    fn start(
        &mut self,
        (states, actions): (&[[f64; STATE_DIM]], &[[f64; ACTION_DIM]]),
        plan: &[[f64; ACTION_DIM]],
    ) -> Result<usize, RepairError> {
        if self.samples == 0 {
            return Err(RepairError::NoSpec);
        }
        let steps = self.samples - 1;
        let k = actions.len();
        if states.len() != k + 1 || k + plan.len() != steps {
            return Err(RepairError::Shape {
                given: (states.len(), actions.len(), plan.len()),
                steps,
            });
        }
        let finite = |v: &f64| v.is_finite();
        if !(states.iter().flatten().all(finite)
            && actions.iter().flatten().all(finite)
            && plan.iter().flatten().all(finite))
        {
            return Err(RepairError::NonFinite);
        }
        for (t, state) in states.iter().enumerate() {
            let sample = &mut self.values[t * CHANNELS..(t + 1) * CHANNELS];
            for (v, &s) in sample[..STATE_DIM].iter_mut().zip(state) {
                *v = R::from_f64(s);
            }
            let action = actions.get(t).unwrap_or(&LAST_ACTION);
            for (v, &a) in sample[STATE_DIM..].iter_mut().zip(action) {
                *v = R::from_f64(a);
            }
        }
        for (mine, given) in self.plan.iter_mut().zip(plan) {
            for c in 0..ACTION_DIM {
                let (lo, hi) = self.action[c];
                mine[c] = R::from_f64(given[c]).max2(lo).min2(hi);
            }
        }
        self.roll(k);
        Ok(k)
    }

    /// The plan's actions and the states they lead to from `s_k`, into the signal; the last
    /// sample's action channels read [`LAST_ACTION`].
    fn roll(&mut self, k: usize) {
        let last = self.samples - 1;
        for t in k..last {
            let (now, next) = self.values[t * CHANNELS..(t + 2) * CHANNELS].split_at_mut(CHANNELS);
            now[STATE_DIM..].copy_from_slice(&self.plan[t - k]);
            for (i, n) in next[..STATE_DIM].iter_mut().enumerate() {
                let ax = (0..STATE_DIM).fold(R::ZERO, |s, j| s + self.a[i][j] * now[j]);
                *n = (0..ACTION_DIM).fold(ax, |s, c| s + self.b[i][c] * now[STATE_DIM + c]);
            }
        }
        let end = &mut self.values[last * CHANNELS + STATE_DIM..(last + 1) * CHANNELS];
        for (v, &a) in end.iter_mut().zip(&LAST_ACTION) {
            *v = R::from_f64(a);
        }
    }

    /// The signal of the episode so far, as a trace.
    fn trace(values: &[R], samples: usize) -> Result<Trace<'_, R>, RepairError> {
        Trace::new(&values[..samples * CHANNELS], CHANNELS).map_err(RepairError::Eval)
    }

    /// The exact objective: ρ(φ, 0) and the state box's margin at the planned states.
    fn exact(&mut self, k: usize) -> Result<R, RepairError> {
        let trace = Self::trace(&self.values, self.samples)?;
        let rho = pastel_stl::robustness::evaluate(&self.formula, &trace, &mut self.scratch)
            .map_err(RepairError::Eval)?
            .first()
            .copied()
            .unwrap_or(R::NEG_INFINITY);
        let mut margin = R::INFINITY;
        self.margins(k, |m| margin = margin.min2(m));
        Ok(rho.min2(margin))
    }

    /// Calls `each(margin)` for both faces of the state box at every planned state: `x − lo`
    /// and `hi − x`.
    fn margins(&self, k: usize, mut each: impl FnMut(R)) {
        for t in k + 1..self.samples {
            for c in 0..STATE_DIM {
                let x = self.values[t * CHANNELS + c];
                let (lo, hi) = self.state[c];
                each(x - lo);
                each(hi - x);
            }
        }
    }

    /// The smooth objective `smin_τ(ρ̃_τ, smin_τ(margins))` and its gradient with respect to
    /// the signal, in `grad`; `None` when it is ±∞ (no slope).
    fn smooth(&mut self, k: usize, tau: R) -> Result<Option<R>, RepairError> {
        let trace = Self::trace(&self.values, self.samples)?;
        let len = self.samples * CHANNELS;
        let rho = gradient::smooth(
            &self.formula,
            &trace,
            tau,
            &mut self.grad[..len],
            &mut self.scratch,
        )
        .map_err(RepairError::Eval)?;
        // smin_τ of the margins, stabilised by their minimum.
        let mut low = R::INFINITY;
        self.margins(k, |m| low = low.min2(m));
        let inverse = R::from_f64(1.0) / tau;
        let mut sum = R::ZERO;
        self.margins(k, |m| sum = sum + (-(m - low) * inverse).exp());
        let bounds = if low.is_finite() {
            low - tau * sum.ln()
        } else {
            R::INFINITY
        };
        // The pairwise smooth minimum and its two weights.
        let value = if rho.is_finite() && bounds.is_finite() {
            let lo = rho.min2(bounds);
            lo - tau * (-((rho - bounds).abs() * inverse)).exp().ln_1p()
        } else {
            rho.min2(bounds)
        };
        if !value.is_finite() {
            return Ok(None);
        }
        let weight = |x: R| {
            if x.is_finite() {
                ((value - x) * inverse).exp()
            } else {
                R::ZERO
            }
        };
        let (to_rho, to_bounds) = (weight(rho), weight(bounds));
        for g in &mut self.grad[..len] {
            *g = *g * to_rho;
        }
        if to_bounds != R::ZERO {
            let grad = &mut self.grad;
            let values = &self.values;
            let state = &self.state;
            for t in k + 1..self.samples {
                for c in 0..STATE_DIM {
                    let x = values[t * CHANNELS + c];
                    let (lo, hi) = state[c];
                    let below = ((bounds - (x - lo)) * inverse).exp();
                    let above = ((bounds - (hi - x)) * inverse).exp();
                    let g = &mut grad[t * CHANNELS + c];
                    *g = *g + to_bounds * (below - above);
                }
            }
        }
        Ok(Some(value))
    }

    /// `gradient[t − k] = ∂J/∂a_t` for the planned actions, from `grad` (∂J/∂ each sample) by
    /// the chain rule through the dynamics, last step first.
    fn backward(&self, k: usize, gradient: &mut [[R; ACTION_DIM]]) {
        let last = self.samples - 1;
        let at = |t: usize, c: usize| self.grad[t * CHANNELS + c];
        // λ_t = ∂J/∂x_t, including what x_t passes on to later samples.
        let mut lambda: [R; STATE_DIM] = core::array::from_fn(|c| at(last, c));
        for t in (k..last).rev() {
            gradient[t - k] = core::array::from_fn(|c| {
                (0..STATE_DIM).fold(at(t, STATE_DIM + c), |s, i| s + self.b[i][c] * lambda[i])
            });
            lambda = core::array::from_fn(|j| {
                (0..STATE_DIM).fold(at(t, j), |s, i| s + self.a[i][j] * lambda[i])
            });
        }
    }
}

/// The centres of the formula's boxes: conjunctions (through `&` only) of one-channel bounds
/// that bound `x` (channel 0) and `y` (channel 1) from both sides.
fn boxes<const N: usize>(formula: &Formula<N>) -> Vec<[f64; 2], MAX_TARGETS> {
    let mut out = Vec::new();
    for (id, node) in formula.nodes() {
        if !matches!(node, Node::And(..)) {
            continue;
        }
        // [lo, hi] of x and y, narrowed by every bound under this conjunction.
        let mut range = [(f64::NEG_INFINITY, f64::INFINITY); 2];
        if !bounds_under(formula, id, &mut range, 0) {
            continue;
        }
        let [(x0, x1), (y0, y1)] = range;
        if [x0, x1, y0, y1].iter().all(|v| v.is_finite()) && x0 <= x1 && y0 <= y1 {
            let centre = [(x0 + x1) / 2.0, (y0 + y1) / 2.0];
            if !out.contains(&centre) && out.push(centre).is_err() {
                break;
            }
        }
    }
    out
}

/// Narrows `range` by the bounds at and under `id` through `&`; false if something else is
/// there (another operator, a predicate on another channel or on several).
fn bounds_under<const N: usize>(
    formula: &Formula<N>,
    id: NodeId,
    range: &mut [(f64, f64); 2],
    depth: usize,
) -> bool {
    if depth > 32 {
        return false;
    }
    match *formula.node(id) {
        Node::And(l, r) => {
            bounds_under(formula, l, range, depth + 1) && bounds_under(formula, r, range, depth + 1)
        }
        Node::Predicate(ref p) => match formula.terms(p) {
            [term] if term.channel < 2 && term.coefficient != 0.0 => {
                // a·s − c ≥ 0: s ≥ c/a for a > 0, s ≤ c/a for a < 0.
                let bound = p.constant / term.coefficient;
                let (lo, hi) = &mut range[term.channel as usize];
                if term.coefficient > 0.0 {
                    *lo = lo.max(bound);
                } else {
                    *hi = hi.min(bound);
                }
                true
            }
            _ => false,
        },
        _ => false,
    }
}

/// `v` if it is a positive, finite number, else `default`.
fn positive(v: f64, default: f64) -> f64 {
    if v > 0.0 && v.is_finite() { v } else { default }
}

/// Where a tick's plan was warm-started from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Seed {
    /// The model's own greedy completion, imagined from the measured state.
    Model,
    /// The last tick's plan, shifted by one.
    Shifted,
    /// Zero actions.
    Zero,
    /// A path toward one of the regions the spec names ([`Repair::targets`]).
    Region,
}

/// Which warm starts a [`Repaired`] planner uses besides its own last plan.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Warm {
    /// The model's imagined completion (at the first tick; with [`Receding::reimagine`],
    /// also whenever the shifted plan no longer satisfies the spec) and zero actions.
    Model,
    /// Zero actions only: the model is never asked (a spec-blind baseline of what the
    /// optimiser reaches on its own).
    Zero,
}

/// A [`Repaired`] planner's settings: the budget of its first tick (spent on each warm
/// start) and of every later tick, and its warm starts.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Receding {
    /// The first tick's budget, for each warm start.
    pub first: Budget,
    /// Every later tick's budget.
    pub tick: Budget,
    /// The warm starts.
    pub warm: Warm,
    /// With [`Warm::Model`], imagine the model's completion again at a tick whose shifted
    /// plan no longer satisfies the spec: up to the rest of the episode in decoder ticks, so
    /// off by default (a tick then costs one decoder tick and `tick.iterations` gradient
    /// steps at most).
    pub reimagine: bool,
}

impl Default for Receding {
    /// 200 iterations per warm start at the first tick, 20 per later tick, the model's
    /// completion as a warm start at the first tick; each tick stops once the plan satisfies
    /// the spec by 0.25 (a margin that disturbances eat into: 0.1 kept 4–12 points fewer
    /// rollouts on the suite's hardest cases under action noise of σ = 0.03).
    fn default() -> Self {
        let enough = 0.25;
        Receding {
            first: Budget {
                enough,
                ..Budget::default()
            },
            tick: Budget {
                iterations: 20,
                temperature: (0.05, 0.02),
                enough,
                ..Budget::default()
            },
            warm: Warm::Model,
            reimagine: false,
        }
    }
}

/// What a [`Repaired`] planner did at its last tick.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Replan {
    /// The warm start it climbed from.
    pub seed: Seed,
    /// The exact objective of the plan it executes the first action of (`> 0`: the plan
    /// satisfies the spec, if the robot follows it).
    pub rho: f64,
    /// Gradient steps this tick, over all warm starts.
    pub iterations: usize,
    /// Ticks the model was asked in imagination this tick.
    pub imagined_ticks: usize,
}

/// Why a [`Repaired`] planner refused a call.
#[derive(Clone, Debug, PartialEq)]
#[non_exhaustive]
pub enum RepairedError<E> {
    /// Repair refused the spec or a plan.
    Repair(RepairError),
    /// `act` before `reset`, or past the horizon.
    NoEpisode,
    /// The model refused.
    Policy(PolicyError<E>),
}

impl<E: core::fmt::Display> core::fmt::Display for RepairedError<E> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            RepairedError::Repair(e) => e.fmt(f),
            RepairedError::NoEpisode => f.write_str("repair: no episode (reset first)"),
            RepairedError::Policy(e) => e.fmt(f),
        }
    }
}

impl<E: core::error::Error + 'static> core::error::Error for RepairedError<E> {
    fn source(&self) -> Option<&(dyn core::error::Error + 'static)> {
        match self {
            RepairedError::Repair(e) => Some(e),
            RepairedError::Policy(e) => Some(e),
            RepairedError::NoEpisode => None,
        }
    }
}

/// A receding-horizon planner: at every tick it re-plans the rest of the episode from the
/// measured state by [`Repair`], warm-started from its last plan shifted by one tick and (see
/// [`Warm`]) the model's imagined completion, and executes the plan's first action. Wrap it
/// in a [`Shield`](crate::shield::Shield): repair aims at the whole spec, the shield keeps
/// its invariants.
///
/// `main` is the planner that follows the episode (so that the model's completion can be
/// imagined from any tick), `imagine` a second planner of the same model for the look-ahead.
/// Its size is about that of its [`Repair`] (keep it in a `Box` or a `static`).
pub struct Repaired<
    B,
    const N: usize = DEFAULT_CAPACITY,
    const S: usize = DEFAULT_SCRATCH,
    R: Real = f64,
> {
    main: Planner<B>,
    imagine: Planner<B>,
    synced: usize,
    dynamics: DoubleIntegrator,
    repair: Repair<N, S, R>,
    settings: Receding,
    states: [[f64; STATE_DIM]; MAX_SAMPLES],
    actions: [[f64; ACTION_DIM]; MAX_SAMPLES],
    /// The plan for ticks `t ..` (its first action is the one executed at `t − 1` until the
    /// tick shifts it), and a candidate warm start beside it.
    plan: [[f64; ACTION_DIM]; MAX_SAMPLES],
    candidate: [[f64; ACTION_DIM]; MAX_SAMPLES],
    samples: usize,
    t: usize,
    episode: bool,
    last: Option<Replan>,
}

impl<B: CopyFrom, const N: usize, const S: usize, R: Real> Repaired<B, N, S, R> {
    /// A receding-horizon planner over the model's `main` and `imagine` planners for
    /// `dynamics`; the spec comes with each [`Policy::reset`].
    pub fn new(
        main: Planner<B>,
        imagine: Planner<B>,
        dynamics: DoubleIntegrator,
        settings: Receding,
    ) -> Self {
        Repaired {
            main,
            imagine,
            synced: 0,
            repair: Repair::new(&dynamics),
            dynamics,
            settings,
            states: [[0.0; STATE_DIM]; MAX_SAMPLES],
            actions: [[0.0; ACTION_DIM]; MAX_SAMPLES],
            plan: [[0.0; ACTION_DIM]; MAX_SAMPLES],
            candidate: [[0.0; ACTION_DIM]; MAX_SAMPLES],
            samples: 0,
            t: 0,
            episode: false,
            last: None,
        }
    }

    /// What the last tick did.
    pub fn last_replan(&self) -> Option<Replan> {
        self.last
    }

    /// The model's greedy completion from `state` at tick `t`, its own first action
    /// `first` included, imagined through the dynamics into `self.candidate`; the ticks it
    /// asked the model, or `None` if the imagination failed.
    fn imagine(&mut self, state: [f64; STATE_DIM], first: [f32; ACTION_DIM]) -> Option<usize> {
        self.imagine
            .copy_episode_from(&self.main, self.synced)
            .ok()?;
        self.synced = self.main.backend().position();
        let mut continued = Continued {
            planner: &mut self.imagine,
            first: Some(first),
        };
        let (t, end) = (self.t, self.samples - 1);
        let (candidate, mut asked) = (&mut self.candidate, 0);
        drive(
            &mut continued,
            &self.dynamics,
            (t, state),
            end,
            |step, _| {
                asked += usize::from(step.proposed.is_some());
                if step.t < end {
                    candidate[step.t - t] = step.action;
                }
                ControlFlow::Continue(())
            },
        )
        .ok()?;
        Some(asked.saturating_sub(1))
    }

    /// Scores the candidate warm start; if it beats `best`, it becomes the plan.
    fn consider(&mut self, seed: Seed, best: &mut Option<(Seed, f64)>) -> Result<(), RepairError> {
        let (k, remaining) = (self.t, self.samples - 1 - self.t);
        let past = (&self.states[..=k], &self.actions[..k]);
        let score = self.repair.score(past, &self.candidate[..remaining])?;
        if best.is_none_or(|(_, b)| score > b) {
            *best = Some((seed, score));
            self.plan[..remaining].copy_from_slice(&self.candidate[..remaining]);
        }
        Ok(())
    }

    /// Improves the candidate warm start with `budget`; if it beats `best`, it becomes the
    /// plan. Returns the iterations spent.
    fn climb(
        &mut self,
        seed: Seed,
        budget: &Budget,
        best: &mut Option<(Seed, f64)>,
    ) -> Result<usize, RepairError> {
        let (k, remaining) = (self.t, self.samples - 1 - self.t);
        let past = (&self.states[..=k], &self.actions[..k]);
        let outcome = self
            .repair
            .improve(past, &mut self.candidate[..remaining], budget)?;
        if best.is_none_or(|(_, b)| outcome.rho > b) {
            *best = Some((seed, outcome.rho));
            self.plan[..remaining].copy_from_slice(&self.candidate[..remaining]);
        }
        Ok(outcome.iterations)
    }
}

impl<B: CopyFrom, const N: usize, const S: usize, R: Real> Policy for Repaired<B, N, S, R> {
    type Error = RepairedError<B::Error>;

    fn reset<const K: usize>(&mut self, spec: &Spec<K>) -> Result<(), Self::Error> {
        self.episode = false;
        if self.settings.warm == Warm::Model {
            self.main.reset(spec).map_err(RepairedError::Policy)?;
        }
        self.repair.load(spec).map_err(RepairedError::Repair)?;
        self.samples = spec.samples();
        self.synced = 0;
        self.t = 0;
        self.last = None;
        self.episode = true;
        Ok(())
    }

    fn act(&mut self, state: [f32; STATE_DIM]) -> Result<[f32; ACTION_DIM], Self::Error> {
        if !self.episode || self.t + 1 >= self.samples {
            return Err(RepairedError::NoEpisode);
        }
        if !state.iter().all(|v| v.is_finite()) {
            return Err(RepairedError::Repair(RepairError::NonFinite));
        }
        let model = self.settings.warm == Warm::Model;
        let proposal = if model {
            Some(self.main.act(state).map_err(RepairedError::Policy)?)
        } else {
            None
        };
        let x = state.map(f64::from);
        let (t, remaining) = (self.t, self.samples - 1 - self.t);
        self.states[t] = x;
        let mut best = None;
        let (mut iterations, mut imagined) = (0, 0);
        let repair = |e| RepairedError::Repair(e);
        let settings = self.settings;
        if t > 0 {
            self.candidate[..remaining].copy_from_slice(&self.plan[1..=remaining]);
            self.consider(Seed::Shifted, &mut best).map_err(repair)?;
        }
        // The model's completion where there is no plan yet (or, asked to, the plan is lost).
        let lost = best.is_none_or(|(_, rho)| rho <= 0.0);
        if let Some(own) = proposal.filter(|_| t == 0 || (settings.reimagine && lost)) {
            let own = self
                .dynamics
                .clamp_action(&own.map(f64::from))
                .unwrap_or([0.0; 2]);
            if let Some(asked) = self.imagine(x, own.map(|v| v as f32)) {
                imagined += asked;
                if t == 0 {
                    iterations += self
                        .climb(Seed::Model, &settings.first, &mut best)
                        .map_err(repair)?;
                } else {
                    self.consider(Seed::Model, &mut best).map_err(repair)?;
                }
            }
        }
        if t == 0 || !model {
            self.candidate[..remaining].fill([0.0; ACTION_DIM]);
            if t == 0 {
                iterations += self
                    .climb(Seed::Zero, &settings.first, &mut best)
                    .map_err(repair)?;
            } else if best.is_none() {
                self.consider(Seed::Zero, &mut best).map_err(repair)?;
            }
        }
        // Paths toward the spec's regions, climbed at the first tick while no warm start
        // satisfies the spec by the budget's margin. (Scoring them again at a later tick whose
        // plan a disturbance had lost made things worse: a path toward one region scores
        // better than the lost plan and leads away from the others.)
        let enough = settings.first.enough;
        for k in 0..self.repair.targets().len() {
            if t > 0 || best.is_some_and(|(_, rho)| rho >= enough) {
                break;
            }
            let target = self.repair.targets()[k];
            self.repair
                .seed_toward(x, target, &mut self.candidate[..remaining]);
            iterations += self
                .climb(Seed::Region, &settings.first, &mut best)
                .map_err(repair)?;
        }
        let Some((seed, mut rho)) = best else {
            return Err(RepairedError::NoEpisode);
        };
        if t > 0 {
            // Re-plan from the best warm start with this tick's budget.
            self.candidate[..remaining].copy_from_slice(&self.plan[..remaining]);
            let mut climbed = None;
            iterations += self
                .climb(seed, &settings.tick, &mut climbed)
                .map_err(repair)?;
            if let Some((_, r)) = climbed {
                rho = r;
            }
        }
        self.last = Some(Replan {
            seed,
            rho,
            iterations,
            imagined_ticks: imagined,
        });
        let chosen = self.plan[0];
        let executed = chosen.map(|v| v as f32);
        if model {
            self.main
                .executed(executed)
                .map_err(RepairedError::Policy)?;
        }
        self.actions[t] = executed.map(f64::from);
        self.t += 1;
        Ok(executed)
    }

    fn executed(&mut self, action: [f32; ACTION_DIM]) -> Result<(), Self::Error> {
        if self.t == 0 {
            return Err(RepairedError::NoEpisode);
        }
        if !action.iter().all(|v| v.is_finite()) {
            return Err(RepairedError::Repair(RepairError::NonFinite));
        }
        if self.settings.warm == Warm::Model {
            self.main.executed(action).map_err(RepairedError::Policy)?;
        }
        self.actions[self.t - 1] = action.map(f64::from);
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dynamics::LinearDynamics;

    const LETS: &str = "let R1 = x >= 1 & x <= 3 & y >= 7 & y <= 9;
                        let O1 = x >= 4 & x <= 6 & y >= 4 & y <= 6;\n";

    fn robot() -> DoubleIntegrator {
        LinearDynamics::double_integrator([0.0, 10.0, 0.0, 10.0], 1.0, 0.5).unwrap()
    }

    /// The smooth objective of `plan` after the past `(states, actions)`, and its gradient.
    fn objective(
        repair: &mut Repair,
        past: (&[[f64; 4]], &[[f64; 2]]),
        plan: &[[f64; 2]],
        tau: f64,
    ) -> (f64, std::vec::Vec<[f64; 2]>) {
        let k = repair.start(past, plan).unwrap();
        let value = repair.smooth(k, tau).unwrap().unwrap();
        let mut gradient = vec![[0.0; 2]; plan.len()];
        repair.backward(k, &mut gradient);
        (value, gradient)
    }

    #[test]
    fn the_chain_rule_through_the_dynamics_matches_finite_differences() {
        let spec: Spec =
            Spec::parse(&format!("{LETS}F[0,12] G[0,3] R1 & G[0,15] !O1"), 15).unwrap();
        let mut repair: Box<Repair> = Box::new(Repair::new(&robot()));
        repair.load(&spec).unwrap();
        // Two executed steps, then a plan of 13 with every component moving.
        let states = [
            [5.0, 2.0, 0.0, 0.0],
            [5.1, 2.0, 0.1, 0.0],
            [5.3, 2.1, 0.1, 0.1],
        ];
        let actions = [[0.1, 0.0], [0.0, 0.1]];
        let plan: std::vec::Vec<[f64; 2]> = (0..13)
            .map(|t| {
                [
                    0.3 * ((t as f64) * 0.7).sin(),
                    0.2 * ((t as f64) * 1.3).cos(),
                ]
            })
            .collect();
        for tau in [0.5, 0.1] {
            let (value, gradient) = objective(&mut repair, (&states, &actions), &plan, tau);
            assert!(value.is_finite());
            let h = 1e-6;
            for t in 0..plan.len() {
                for c in 0..2 {
                    let mut moved = plan.clone();
                    moved[t][c] += h;
                    let up = objective(&mut repair, (&states, &actions), &moved, tau).0;
                    moved[t][c] -= 2.0 * h;
                    let down = objective(&mut repair, (&states, &actions), &moved, tau).0;
                    let slope = (up - down) / (2.0 * h);
                    let g = gradient[t][c];
                    assert!(
                        (g - slope).abs() < 1e-5 * (1.0 + slope.abs()),
                        "τ = {tau}, ∂J/∂a[{t}][{c}]: {g} against {slope}"
                    );
                }
            }
        }
    }

    #[test]
    fn the_regions_a_spec_names_are_its_targets() {
        // Named boxes, an inline one written the other way round, a half-plane and a
        // conjunction over a speed (neither a region), and R1 used twice.
        let text = format!(
            "{LETS}F[0,10] R1 & G[0,20] !O1 & F[5,20] (y <= 3 & 7 <= x & x <= 9 & y >= 1) \
             & G[0,20] (x <= 9.5) & F[0,20] (x >= 1 & vx <= 0.5) & F[10,20] R1"
        );
        let spec: Spec = Spec::parse(&text, 20).unwrap();
        let mut repair: Box<Repair> = Box::new(Repair::new(&robot()));
        repair.load(&spec).unwrap();
        assert_eq!(repair.targets(), &[[2.0, 8.0], [5.0, 5.0], [8.0, 2.0]]);
        // A seed toward a target gets there and stays, inside both boxes.
        let mut plan = [[0.0; 2]; 20];
        repair.seed_toward([1.0, 1.0, 0.0, 0.0], [8.0, 2.0], &mut plan);
        let mut x = [1.0, 1.0, 0.0, 0.0];
        for u in &plan {
            assert!(u.iter().all(|v| v.abs() <= 0.5));
            x = robot().step(&x, u);
            assert!(x[2].abs() <= 1.0 && x[3].abs() <= 1.0, "{x:?}");
        }
        assert!(
            (x[0] - 8.0).abs() < 0.2 && (x[1] - 2.0).abs() < 0.2,
            "{x:?}"
        );
    }

    #[test]
    fn a_plan_is_never_made_worse_and_stays_in_the_box() {
        let spec: Spec = Spec::parse(&format!("{LETS}F[0,20] R1 & G[0,20] !O1"), 20).unwrap();
        let mut repair: Box<Repair> = Box::new(Repair::new(&robot()));
        repair.load(&spec).unwrap();
        let start = [[9.0, 1.0, 0.0, 0.0]];
        // A plan far outside the box: clamped first, then only ever improved.
        let mut plan = [[3.0, -3.0]; 20];
        for iterations in [0, 1, 5, 50] {
            let budget = Budget {
                iterations,
                ..Budget::default()
            };
            let before = repair.score((&start, &[]), &plan).unwrap();
            let outcome = repair.improve((&start, &[]), &mut plan, &budget).unwrap();
            assert_eq!(outcome.start, before);
            assert!(outcome.rho >= outcome.start, "{outcome:?}");
            assert_eq!(repair.score((&start, &[]), &plan).unwrap(), outcome.rho);
            assert!(plan.iter().flatten().all(|u| u.abs() <= 0.5));
            assert!(outcome.iterations <= iterations);
        }
    }

    #[test]
    fn bad_calls_are_errors_and_leave_the_plan() {
        let mut repair: Box<Repair> = Box::new(Repair::new(&robot()));
        let start = [[1.0, 1.0, 0.0, 0.0]];
        let mut plan = [[0.1, 0.2]; 10];
        let budget = Budget::default();
        assert_eq!(
            repair.improve((&start, &[]), &mut plan, &budget),
            Err(RepairError::NoSpec)
        );
        let spec: Spec = Spec::parse("F[0,10] x >= 5", 10).unwrap();
        repair.load(&spec).unwrap();
        assert!(matches!(
            repair.improve((&start, &[]), &mut plan[..9], &budget),
            Err(RepairError::Shape {
                given: (1, 0, 9),
                steps: 10
            })
        ));
        assert!(matches!(
            repair.improve((&start, &[[0.0, 0.0]]), &mut plan, &budget),
            Err(RepairError::Shape { .. })
        ));
        let nan = [[f64::NAN, 1.0, 0.0, 0.0]];
        assert_eq!(
            repair.improve((&nan, &[]), &mut plan, &budget),
            Err(RepairError::NonFinite)
        );
        plan[3][1] = f64::INFINITY;
        assert_eq!(
            repair.improve((&start, &[]), &mut plan, &budget),
            Err(RepairError::NonFinite)
        );
        assert_eq!(plan[0], [0.1, 0.2]);
        // An episode past the capacity, and a budget of NaN and infinities: clear or harmless.
        let long: Spec = Spec::parse("F[0,10] x >= 5", 100).unwrap();
        assert_eq!(
            repair.load(&long),
            Err(RepairError::Capacity { samples: 101 })
        );
        repair.load(&spec).unwrap();
        plan[3][1] = 0.0;
        let odd = Budget {
            iterations: 3,
            step: f64::NAN,
            temperature: (f64::INFINITY, -1.0),
            enough: f64::NAN,
        };
        let outcome = repair.improve((&start, &[]), &mut plan, &odd).unwrap();
        assert!(outcome.rho.is_finite() && outcome.rho >= outcome.start);
    }
}
