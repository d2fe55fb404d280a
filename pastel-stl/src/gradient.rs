//! Robustness with its gradient: which way to move every sample of the signal to raise
//! ρ(φ, 0). This is what a planner that optimises a trajectory for a spec climbs.
//!
//! Two flavours, each on a buffer the caller owns (no heap, like [`crate::robustness`]):
//!
//! - [`exact`]: ρ(φ, 0) and a subgradient. Exact robustness is a tree of min and max over
//!   predicate values, so ρ(φ, 0) *is* one predicate μ at one sample t\*, possibly negated:
//!   the [`Critical`] predicate. Its gradient is ±μ's coefficients at sample t\* and zero
//!   everywhere else, found by walking the argmin/argmax path down from the root. Wherever ρ
//!   is differentiable (no tie on that path) this is its gradient; at a tie it is the
//!   gradient of one of the tied branches, chosen by a fixed rule: the left operand of `&`,
//!   `|` and `->`, the earliest sample of a window, and in an until the first of its three
//!   parts that attains the value (see below). The walk costs O(window) per node on the path.
//! - [`smooth`]: the smooth robustness ρ̃_τ(φ, 0), every min and max replaced by its
//!   log-sum-exp at temperature τ,
//!   `smin_τ(x₁..x_k) = −τ ln Σ e^(−xᵢ/τ)`, `smax_τ(x₁..x_k) = τ ln Σ e^(xᵢ/τ)`,
//!   and its gradient, by reverse accumulation in O(n) per operator whatever the window
//!   widths. Every sample of a window gets a share of the gradient (e^(−(xᵢ − min)/τ) of it),
//!   so an optimiser sees more than the one critical sample. Since
//!   `min x − τ ln k ≤ smin_τ x ≤ min x` and both are 1-Lipschitz, the distance to ρ is at most
//!   [`smooth_bound`], a sum of τ ln k along the formula's deepest path: it falls to 0 with τ.
//!
//! An until `φ U[a,b] ψ` is evaluated (exactly or smoothly) as the decomposition of
//! [`crate::robustness`]: `min(min φ[t, t+a−1], U∞(t+a), max ψ[t+a, t+b])` with
//! `U∞(s) = max(ψ(s), min(φ(s), U∞(s+1)))`; its ties go to the first of these three parts,
//! and inside `U∞` to `ψ`, then to `φ`.
//!
//! The gradient has the trace's shape: `grad[t · width + c]` is ∂ρ/∂(channel c of sample t).
//!
//! # Example
//! ```
//! use pastel_stl::{gradient, parse, Trace};
//! // Reach x ≥ 2 within three steps: ρ = max over t of (x_t − 2).
//! let phi = parse("F[0,3] x >= 2", &["x"]).unwrap();
//! let x = [0.0, 1.0, 1.5, 0.5];
//! let trace = Trace::new(&x, 1).unwrap();
//! let mut scratch = [0.0; 64];
//! let mut grad = [0.0; 4];
//!
//! let exact = gradient::exact(&phi, &trace, &mut grad, &mut scratch).unwrap();
//! assert_eq!(exact.rho, -0.5);
//! assert_eq!(grad, [0.0, 0.0, 1.0, 0.0]); // only the closest sample matters
//!
//! let tau = 0.1_f64;
//! let smooth = gradient::smooth(&phi, &trace, tau, &mut grad, &mut scratch).unwrap();
//! assert!((smooth - exact.rho).abs() <= gradient::smooth_bound(&phi, 4, tau));
//! assert!(grad[2] > 0.9 && grad[1] > 0.0); // the runner-up gets a share
//! ```

use crate::Real;
use crate::ast::{Formula, Node, NodeId};
use crate::error::EvalError;
use crate::robustness::{Algebra, Exact, check, defined_len, forward, row_starts};
use crate::trace::Trace;
use crate::window::sliding;

/// Rows of the trace's length that the backward pass needs besides the node rows: an
/// until's seven pieces and a window's five (the forward pass needs three of them).
const BACKWARD_ROWS: usize = 12;

/// The critical predicate of an exact robustness: ρ(φ, 0) is this predicate's value at
/// `sample`, negated if `negated`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Critical {
    /// The predicate node.
    pub predicate: NodeId,
    /// The sample it is read at.
    pub sample: usize,
    /// Whether ρ is minus the predicate's value (an odd number of negations on the path).
    pub negated: bool,
}

/// ρ(φ, 0) and where it comes from.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Subgradient<F> {
    /// Exact robustness ρ(φ, 0), as [`crate::robustness::evaluate`] computes it.
    pub rho: F,
    /// The predicate ρ equals; `None` when ρ is ±∞ (`true` or `false` decides the formula, and
    /// the gradient is zero).
    pub critical: Option<Critical>,
}

/// Length of the scratch buffer that [`exact`] and [`smooth`] need for `formula` on `n`
/// samples: two values per defined robustness value of every node (the value and its
/// adjoint) and twelve rows of `n`.
///
/// Saturates rather than wrapping, so an impossible size reads as too large.
pub fn scratch_len<const N: usize>(formula: &Formula<N>, n: usize) -> usize {
    rows_len(formula, n)
        .saturating_mul(2)
        .saturating_add(BACKWARD_ROWS.saturating_mul(n))
}

/// Values in all node rows together.
fn rows_len<const N: usize>(formula: &Formula<N>, n: usize) -> usize {
    formula
        .entries
        .iter()
        .map(|e| defined_len(e.horizon, n))
        .fold(0, usize::saturating_add)
}

/// ρ(φ, 0) and a subgradient with respect to every value of the trace, written into `grad`
/// (the trace's shape; every entry is overwritten).
///
/// # Errors
/// As [`crate::robustness::evaluate`]; [`EvalError::GradientShape`] when `grad` is not the
/// trace's length; [`EvalError::Undefined`] when the trace is shorter than hor(φ) + 1.
pub fn exact<F: Real, const N: usize>(
    formula: &Formula<N>,
    trace: &Trace<'_, F>,
    grad: &mut [F],
    scratch: &mut [F],
) -> Result<Subgradient<F>, EvalError> {
    let n = trace.len();
    prepare(formula, trace, grad, scratch.len())?;
    let (rows, temps) = scratch.split_at_mut(rows_len(formula, n));
    let mut starts = [0; N];
    row_starts(formula, n, &mut starts);
    forward(formula, trace, &starts, rows, temps, Exact)?;
    let row = |id: NodeId| {
        let start = starts[id.index()];
        &rows[start..start + defined_len(formula.horizon(id), n)]
    };
    let until = &mut temps[..n];
    let (mut node, mut t, mut negated) = (formula.root(), 0, false);
    let rho = row(node)[0];
    let critical = loop {
        match *formula.node(node) {
            Node::True | Node::False => break None,
            Node::Predicate(ref p) => {
                let sample = &mut grad[t * trace.width()..(t + 1) * trace.width()];
                for term in formula.terms(p) {
                    let a = F::from_f64(term.coefficient);
                    let g = &mut sample[term.channel as usize];
                    *g = *g + if negated { -a } else { a };
                }
                break Some(Critical {
                    predicate: node,
                    sample: t,
                    negated,
                });
            }
            Node::Not(c) => {
                negated = !negated;
                node = c;
            }
            Node::And(l, r) => node = if row(l)[t] <= row(r)[t] { l } else { r },
            Node::Or(l, r) => node = if row(l)[t] >= row(r)[t] { l } else { r },
            Node::Implies(l, r) => {
                if -row(l)[t] >= row(r)[t] {
                    negated = !negated;
                    node = l;
                } else {
                    node = r;
                }
            }
            Node::Always(i, c) | Node::Eventually(i, c) => {
                let child = row(c);
                let lo = t + i.lo as usize;
                let hi = i.width().map_or(child.len(), |w| lo + w);
                let max = matches!(formula.node(node), Node::Eventually(..));
                t = lo + best(&child[lo..hi], max);
                node = c;
            }
            Node::Until(i, l, r) => {
                let (phi, psi) = (row(l), row(r));
                let a = i.lo as usize;
                let m = phi.len().min(psi.len());
                let until = &mut until[..m];
                until[m - 1] = psi[m - 1];
                for s in (t + a..m - 1).rev() {
                    until[s] = psi[s].max2(phi[s].min2(until[s + 1]));
                }
                let first =
                    (a > 0).then(|| phi[t..t + a].iter().copied().fold(F::INFINITY, F::min2));
                let window = i.width().map(|w| &psi[t + a..t + a + w]);
                let last = window.map(|w| w.iter().copied().fold(F::NEG_INFINITY, F::max2));
                let rest = last.map_or(until[t + a], |w| until[t + a].min2(w));
                if first.is_some_and(|f| f <= rest) {
                    t += best(&phi[t..t + a], false);
                    node = l;
                } else if last.is_none_or(|w| until[t + a] <= w) {
                    // Down U∞'s chain to the sample that decides it (ties: ψ, then φ, as
                    // `max2` and `min2` break them in the forward pass).
                    let mut s = t + a;
                    node = loop {
                        if s + 1 == m || psi[s] >= phi[s].min2(until[s + 1]) {
                            break r;
                        }
                        if phi[s] <= until[s + 1] {
                            break l;
                        }
                        s += 1;
                    };
                    t = s;
                } else if let Some(w) = window {
                    t += a + best(w, true);
                    node = r;
                }
            }
        }
    };
    Ok(Subgradient { rho, critical })
}

/// Offset of the smallest (or, with `max`, largest) value; the earliest at a tie.
fn best<F: Real>(values: &[F], max: bool) -> usize {
    let mut at = 0;
    for (k, &v) in values.iter().enumerate().skip(1) {
        if (max && v > values[at]) || (!max && v < values[at]) {
            at = k;
        }
    }
    at
}

/// The smooth robustness ρ̃_τ(φ, 0) at temperature `temperature`, with its gradient with
/// respect to every value of the trace written into `grad`.
///
/// `|ρ̃_τ − ρ| ≤` [`smooth_bound`]`(formula, n, τ)`. A formula decided by `true` or `false`
/// has ρ̃ = ±∞ and a zero gradient.
///
/// # Errors
/// As [`exact`], and [`EvalError::Temperature`] when `temperature` is not positive and
/// finite, or so small against the signal's range that a scaled value overflows.
pub fn smooth<F: Real, const N: usize>(
    formula: &Formula<N>,
    trace: &Trace<'_, F>,
    temperature: F,
    grad: &mut [F],
    scratch: &mut [F],
) -> Result<F, EvalError> {
    if !(temperature > F::ZERO && temperature.is_finite()) {
        return Err(EvalError::Temperature);
    }
    let n = trace.len();
    prepare(formula, trace, grad, scratch.len())?;
    let soft = Soft::new(temperature);
    let rows_len = rows_len(formula, n);
    let (rows, rest) = scratch.split_at_mut(rows_len);
    let (adjoints, temps) = rest.split_at_mut(rows_len);
    let temps = &mut temps[..BACKWARD_ROWS * n];
    let mut starts = [0; N];
    row_starts(formula, n, &mut starts);
    forward(formula, trace, &starts, rows, temps, soft)?;
    let rows: &[F] = rows;
    let row = |id: NodeId| {
        let start = starts[id.index()];
        &rows[start..start + defined_len(formula.horizon(id), n)]
    };
    let root = formula.root();
    let value = row(root)[0];
    adjoints.fill(F::ZERO);
    adjoints[starts[root.index()]] = F::from_f64(1.0);
    // Parents come after their children in the arena, so walking it backwards finishes every
    // node's adjoint (the sum over all its parents) before it is passed on.
    for (i, entry) in formula.entries.iter().enumerate().rev() {
        let id = NodeId(i as u16);
        let (below, own) = adjoints.split_at_mut(starts[i]);
        let ybar = &own[..defined_len(entry.horizon, n)];
        if ybar.iter().all(|&v| v == F::ZERO) {
            continue;
        }
        let y = row(id);
        let at = |c: NodeId, t: usize| starts[c.index()] + t;
        match entry.node {
            Node::True | Node::False => {}
            Node::Predicate(ref p) => {
                for (t, &g) in ybar.iter().enumerate() {
                    let sample = &mut grad[t * trace.width()..(t + 1) * trace.width()];
                    for term in formula.terms(p) {
                        let s = &mut sample[term.channel as usize];
                        *s = *s + g * F::from_f64(term.coefficient);
                    }
                }
            }
            Node::Not(c) => {
                for (t, &g) in ybar.iter().enumerate() {
                    below[at(c, t)] = below[at(c, t)] - g;
                }
            }
            Node::And(l, r) | Node::Or(l, r) | Node::Implies(l, r) => {
                let max = !matches!(entry.node, Node::And(..));
                let flip = matches!(entry.node, Node::Implies(..));
                for (t, &g) in ybar.iter().enumerate() {
                    let left = if flip { -row(l)[t] } else { row(l)[t] };
                    let wl = soft.weight(max, y[t], left);
                    let wr = soft.weight(max, y[t], row(r)[t]);
                    let gl = if flip { -(g * wl) } else { g * wl };
                    below[at(l, t)] = below[at(l, t)] + gl;
                    below[at(r, t)] = below[at(r, t)] + g * wr;
                }
            }
            Node::Always(i, c) | Node::Eventually(i, c) => {
                let max = matches!(entry.node, Node::Eventually(..));
                let lo = i.lo as usize;
                let width = i.width();
                let x = &row(c)[lo..width.map_or(row(c).len(), |w| lo + y.len() + w - 1)];
                let xbar = &mut below[at(c, lo)..at(c, lo) + x.len()];
                soft.window_backward(max, x, y, ybar, width, xbar, temps);
            }
            Node::Until(i, l, r) => {
                soft.until_backward(
                    (i.lo as usize, i.width()),
                    (row(l), row(r)),
                    ybar,
                    below,
                    (starts[l.index()], starts[r.index()]),
                    temps,
                );
            }
        }
    }
    if !value.is_nan() && grad.iter().all(|g| g.is_finite()) {
        Ok(value)
    } else {
        Err(EvalError::Temperature)
    }
}

/// A bound on `|ρ̃_τ(φ, t) − ρ(φ, t)|` for every `t` of a trace of `n` samples: τ times the
/// largest sum of `ln k` over a path from the root to a predicate, where `k` is how many
/// values each smooth min or max on the path combines (2 for `&`, `|`, `->`; a window's
/// width; for an until, its parts and the length of its `U∞` chain).
pub fn smooth_bound<const N: usize>(formula: &Formula<N>, n: usize, temperature: f64) -> f64 {
    let ln = |k: usize| libm::log(k.max(1) as f64);
    let mut bound = [0.0_f64; N];
    for (i, entry) in formula.entries.iter().enumerate() {
        let of = |c: NodeId| bound[c.index()];
        let own = match entry.node {
            Node::True | Node::False | Node::Predicate(_) => 0.0,
            Node::Not(c) => of(c),
            Node::And(l, r) | Node::Or(l, r) | Node::Implies(l, r) => ln(2) + of(l).max(of(r)),
            Node::Always(i, c) | Node::Eventually(i, c) => ln(i.width().unwrap_or(n)) + of(c),
            Node::Until(i, l, r) => {
                // min(first, min(chain, window)): two pairwise smooth minima over the parts.
                let first = if i.lo > 0 {
                    ln(i.lo as usize) + of(l)
                } else {
                    0.0
                };
                // U∞(s) = smax(ψ, smin(φ, U∞(s + 1))), at most n levels deep.
                let chain = 2.0 * ln(2) * n.saturating_sub(1) as f64 + of(l).max(of(r));
                let window = i.width().map_or(0.0, |w| ln(w) + of(r));
                2.0 * ln(2) + first.max(chain).max(window)
            }
        };
        bound[i] = own;
    }
    temperature * bound[formula.root().index()]
}

/// The checks both flavours make (the trace is readable, `grad` has its shape, `scratch` is
/// long enough, ρ(φ, 0) is defined), then a zero gradient to add to.
fn prepare<F: Real, const N: usize>(
    formula: &Formula<N>,
    trace: &Trace<'_, F>,
    grad: &mut [F],
    scratch: usize,
) -> Result<(), EvalError> {
    let n = trace.len();
    check(formula, trace, scratch, scratch_len(formula, n))?;
    let values = n * trace.width();
    if grad.len() != values {
        return Err(EvalError::GradientShape {
            needed: values,
            got: grad.len(),
        });
    }
    let horizon = formula.horizon(formula.root());
    if defined_len(horizon, n) == 0 {
        return Err(EvalError::Undefined {
            t: 0,
            horizon,
            len: n,
        });
    }
    grad.fill(F::ZERO);
    Ok(())
}

/// `ln(eᵃ + eᵇ)`, with −∞ (an empty sum) as its identity.
fn log_add_exp<F: Real>(a: F, b: F) -> F {
    if a == F::NEG_INFINITY {
        b
    } else if b == F::NEG_INFINITY {
        a
    } else {
        a.max2(b) + (-(a - b).abs()).exp().ln_1p()
    }
}

/// The log-sum-exp algebra at temperature τ: `smin(a, b) = min − τ ln(1 + e^(−|a−b|/τ))`,
/// associative and commutative like min itself, so windows and the until's chain are
/// computed by the same code as exact robustness.
#[derive(Clone, Copy)]
struct Soft<F> {
    tau: F,
    inverse: F,
}

impl<F: Real> Algebra<F> for Soft<F> {
    #[inline]
    fn min(self, a: F, b: F) -> F {
        let d = (a - b).abs();
        // An infinite operand (`true`, `false`) leaves the other one as it is.
        if d.is_finite() {
            a.min2(b) - self.tau * (-(d * self.inverse)).exp().ln_1p()
        } else {
            a.min2(b)
        }
    }
    #[inline]
    fn max(self, a: F, b: F) -> F {
        -self.min(-a, -b)
    }
}

impl<F: Real> Soft<F> {
    fn new(tau: F) -> Self {
        Soft {
            tau,
            inverse: F::from_f64(1.0) / tau,
        }
    }

    /// ∂y/∂x for `y = smin(…, x, …)` (or smax with `max`): `e^(∓(x − y)/τ)`, at most 1; zero for
    /// an infinite value (a constant, or an operand that `false` or `true` overrides).
    #[inline]
    fn weight(self, max: bool, y: F, x: F) -> F {
        if !(x.is_finite() && y.is_finite()) {
            return F::ZERO;
        }
        let d = if max { x - y } else { y - x };
        (d * self.inverse).exp()
    }

    /// `xbar[i] += Σ_t ybar[t] · ∂y[t]/∂x[i]` for `y[t] = smin(x[t..t + w])` (smax with
    /// `max`; with `w = None`, the suffix `x[t..]`), in O(len) whatever `w`.
    ///
    /// With c a reference value, `∂y[t]/∂x[i] = e^(σ(y[t] − c)/τ) · e^(−σ(x[i] − c)/τ)`
    /// (σ = 1 for min, −1 for max), so the sum over the outputs whose window holds `i` is a
    /// sliding sum of the first factors weighted by ybar: a sliding log-sum-exp in the log
    /// domain (no overflow), for the positive and the negative adjoints in turn.
    #[allow(clippy::too_many_arguments)]
    fn window_backward(
        self,
        max: bool,
        x: &[F],
        y: &[F],
        ybar: &[F],
        w: Option<usize>,
        xbar: &mut [F],
        temps: &mut [F],
    ) {
        let Some(c) = y.iter().copied().find(|v| v.is_finite()) else {
            return;
        };
        let sigma = |v: F| if max { c - v } else { v - c };
        let m = x.len();
        let (logs, rest) = temps.split_at_mut(2 * m);
        let (suffix, rest) = rest.split_at_mut(2 * m);
        let sums = &mut rest[..m];
        for positive in [true, false] {
            // ln(±ybar[t]) + σ(y[t] − c)/τ for the outputs of this sign, −∞ for the others.
            let log = |t: usize| {
                let g = if positive { ybar[t] } else { -ybar[t] };
                if g > F::ZERO && y[t].is_finite() {
                    g.ln() + sigma(y[t]) * self.inverse
                } else {
                    F::NEG_INFINITY
                }
            };
            match w {
                Some(w) => {
                    // Padded by w − 1 values of −∞ on both sides, so that the window of
                    // width w ending at output t ≤ i covers exactly the outputs holding i.
                    let padded = &mut logs[..y.len() + 2 * (w - 1)];
                    padded.fill(F::NEG_INFINITY);
                    for t in 0..y.len() {
                        padded[w - 1 + t] = log(t);
                    }
                    sliding(padded, w, sums, suffix, log_add_exp);
                }
                None => {
                    // Input i is read by every output t ≤ i: a running log-sum-exp.
                    let mut acc = F::NEG_INFINITY;
                    for (i, s) in sums.iter_mut().enumerate() {
                        if i < y.len() {
                            acc = log_add_exp(acc, log(i));
                        }
                        *s = acc;
                    }
                }
            }
            for ((g, &v), &s) in xbar.iter_mut().zip(x).zip(sums.iter()) {
                if v.is_finite() && s != F::NEG_INFINITY {
                    let share = (s - sigma(v) * self.inverse).exp();
                    *g = if positive { *g + share } else { *g - share };
                }
            }
        }
    }

    /// The adjoints of an until's operands: the decomposition of [`crate::robustness`]
    /// recomputed in `temps` and differentiated piece by piece.
    ///
    /// `window` is the interval's `(lo, width)`; `rows` the operands' value rows, `at` where
    /// their adjoint rows start in `adjoints`.
    fn until_backward(
        self,
        (a, width): (usize, Option<usize>),
        (phi, psi): (&[F], &[F]),
        ybar: &[F],
        adjoints: &mut [F],
        (at_phi, at_psi): (usize, usize),
        temps: &mut [F],
    ) {
        let len = ybar.len();
        let m = phi.len().min(psi.len());
        let n = temps.len() / BACKWARD_ROWS;
        let (chain, rest) = temps.split_at_mut(n);
        let (inner, rest) = rest.split_at_mut(n);
        let (first, rest) = rest.split_at_mut(n);
        let (window, rest) = rest.split_at_mut(n);
        let (chain_bar, rest) = rest.split_at_mut(n);
        let (first_bar, rest) = rest.split_at_mut(n);
        let (window_bar, rest) = rest.split_at_mut(n);
        // U∞(s) = smax(ψ(s), V(s)), V(s) = smin(φ(s), U∞(s + 1)), as the forward pass.
        chain[m - 1] = psi[m - 1];
        for s in (0..m - 1).rev() {
            inner[s] = self.min(phi[s], chain[s + 1]);
            chain[s] = self.max(psi[s], inner[s]);
        }
        let (first, window) = (&mut first[..len], &mut window[..len]);
        if a == 0 {
            first.fill(F::INFINITY);
        } else {
            sliding(phi, a, first, rest, |p, q| self.min(p, q));
        }
        if let Some(w) = width {
            sliding(&psi[a..], w, window, rest, |p, q| self.max(p, q));
        }
        chain_bar[..m].fill(F::ZERO);
        for t in 0..len {
            let u = chain[t + a];
            let rest_value = if width.is_some() {
                self.min(u, window[t])
            } else {
                u
            };
            let y = self.min(first[t], rest_value);
            first_bar[t] = ybar[t] * self.weight(false, y, first[t]);
            let rest_bar = ybar[t] * self.weight(false, y, rest_value);
            if width.is_some() {
                chain_bar[t + a] = chain_bar[t + a] + rest_bar * self.weight(false, rest_value, u);
                window_bar[t] = rest_bar * self.weight(false, rest_value, window[t]);
            } else {
                chain_bar[t + a] = chain_bar[t + a] + rest_bar;
            }
        }
        if a > 0 {
            let xbar = &mut adjoints[at_phi..at_phi + len + a - 1];
            self.window_backward(
                false,
                &phi[..len + a - 1],
                first,
                &first_bar[..len],
                Some(a),
                xbar,
                rest,
            );
        }
        if let Some(w) = width {
            let x = &psi[a..a + len + w - 1];
            let xbar = &mut adjoints[at_psi + a..at_psi + a + x.len()];
            self.window_backward(true, x, window, &window_bar[..len], Some(w), xbar, rest);
        }
        // Down the chain: U∞(s)'s adjoint reaches ψ(s), φ(s) and U∞(s + 1).
        for s in 0..m {
            let g = chain_bar[s];
            if g == F::ZERO {
                continue;
            }
            if s + 1 == m {
                adjoints[at_psi + s] = adjoints[at_psi + s] + g;
                break;
            }
            let to_psi = g * self.weight(true, chain[s], psi[s]);
            let to_inner = g * self.weight(true, chain[s], inner[s]);
            adjoints[at_psi + s] = adjoints[at_psi + s] + to_psi;
            adjoints[at_phi + s] =
                adjoints[at_phi + s] + to_inner * self.weight(false, inner[s], phi[s]);
            chain_bar[s + 1] =
                chain_bar[s + 1] + to_inner * self.weight(false, inner[s], chain[s + 1]);
        }
    }
}
