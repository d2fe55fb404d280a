//! Exact offline robustness ρ(φ, t) for every t where it is defined (STL.md).
//!
//! Nodes are evaluated bottom-up in arena order, each into its own row of a caller-given
//! scratch buffer: node `i` gets `n − hor(i)` values, one per t where it is defined.
//! Every operator costs O(n), independent of interval widths:
//! - `G`/`F` use the van Herk–Gil-Werman sliding window (`window.rs`);
//! - `φ U[a,b] ψ` uses the decomposition (exact for min/max robustness, the quantitative
//!   form of the identity in Donzé, Ferrère, Maler 2013)
//!   `ρ(t) = min( min φ[t, t+a-1],  U∞(t+a),  max ψ[t+a, t+b] )`
//!   where `U∞(s) = max(ψ(s), min(φ(s), U∞(s+1)))` is the unbounded until from `s` to the
//!   last sample where both operands are defined.

use crate::Real;
use crate::ast::{Formula, Node, NodeId};
use crate::error::EvalError;
use crate::trace::Trace;
use crate::window::{sliding, suffixes};

/// Temporary rows (of the trace length) used by `G`, `F` and `U`.
const TEMP_ROWS: usize = 3;

/// Values ρ(φ, t) are defined at for a trace of `n` samples: `n − hor(φ)`, or 0.
#[inline]
pub fn defined_len(horizon: u32, n: usize) -> usize {
    n.saturating_sub(horizon as usize)
}

/// Length of the scratch buffer that [`evaluate`] needs for `formula` on `n` samples.
///
/// Saturates at `usize::MAX` (no buffer is that long, so [`evaluate`] then reports
/// [`EvalError::ScratchTooSmall`]) rather than wrapping on a 32-bit target.
pub fn scratch_len<const N: usize>(formula: &Formula<N>, n: usize) -> usize {
    formula
        .entries
        .iter()
        .map(|e| defined_len(e.horizon, n))
        .fold(TEMP_ROWS.saturating_mul(n), usize::saturating_add)
}

/// ρ(φ, t) for t = 0 .. n − hor(φ), written into `scratch` and returned as a slice of it.
///
/// Uses no heap: `scratch` must hold [`scratch_len`] values. Every channel of the trace is
/// checked for finiteness, read by the formula or not (STL.md: non-finite values are rejected
/// at the input boundary).
///
/// # Errors
/// [`EvalError::MissingChannel`] if the trace is narrower than the formula's channels,
/// [`EvalError::NonFinite`] for a NaN or infinite input, [`EvalError::ScratchTooSmall`],
/// and [`EvalError::NotANumber`] if a predicate's arithmetic overflows into NaN.
///
/// # Examples
/// ```
/// use pastel_stl::{parse, robustness, Trace};
/// let phi = parse("F[0,2] x > 1", &["x"]).unwrap();
/// let x = [0.0, 0.5, 3.0, 2.0];
/// let trace = Trace::new(&x, 1).unwrap();
/// let mut scratch = [0.0; 32];
/// assert!(robustness::scratch_len(&phi, x.len()) <= scratch.len());
/// let rho = robustness::evaluate(&phi, &trace, &mut scratch).unwrap();
/// assert_eq!(rho, &[2.0, 2.0]);
/// ```
pub fn evaluate<'s, F: Real, const N: usize>(
    formula: &Formula<N>,
    trace: &Trace<'_, F>,
    scratch: &'s mut [F],
) -> Result<&'s [F], EvalError> {
    let n = trace.len();
    check(formula, trace, scratch.len(), scratch_len(formula, n))?;
    let total = scratch_len(formula, n);
    let (rows, temps) = scratch[..total].split_at_mut(total - TEMP_ROWS * n);
    let mut starts = [0; N];
    row_starts(formula, n, &mut starts);
    forward(formula, trace, &starts, rows, temps, Exact)?;
    // The root is the arena's last node: its row ends the rows.
    let len = defined_len(formula.horizon(formula.root()), n);
    Ok(&rows[rows.len() - len..])
}

/// The checks every evaluation makes before it reads the trace: the formula's channels are
/// there, every value is finite, and `scratch` holds `needed` values.
pub(crate) fn check<F: Real, const N: usize>(
    formula: &Formula<N>,
    trace: &Trace<'_, F>,
    scratch: usize,
    needed: usize,
) -> Result<(), EvalError> {
    let channels = formula.channels_read();
    if trace.width() < channels {
        return Err(EvalError::MissingChannel {
            needed: channels,
            width: trace.width(),
        });
    }
    trace.check_finite()?;
    if scratch < needed {
        return Err(EvalError::ScratchTooSmall {
            needed,
            got: scratch,
        });
    }
    Ok(())
}

/// The two connectives robustness is built from: `min` (∧, `G`, the until's "φ holds") and
/// `max` (∨, `F`, the until's "ψ happens"). [`Exact`] robustness is min and max; the smooth
/// robustness of [`crate::gradient`] replaces them by their log-sum-exp. Both must be
/// associative and commutative: windows combine neighbouring runs in any grouping.
pub(crate) trait Algebra<F>: Copy {
    fn min(self, a: F, b: F) -> F;
    fn max(self, a: F, b: F) -> F;
}

/// Exact min/max robustness.
#[derive(Clone, Copy)]
pub(crate) struct Exact;

impl<F: Real> Algebra<F> for Exact {
    #[inline(always)]
    fn min(self, a: F, b: F) -> F {
        a.min2(b)
    }
    #[inline(always)]
    fn max(self, a: F, b: F) -> F {
        a.max2(b)
    }
}

/// Start of each node's row in `rows` (children first, so a node's operands are done
/// before it): node `i` holds ρ(node, t) for its `defined_len` values of t. Written into the
/// caller's array, not returned: a returned `[usize; N]` is copied between frames, 512 bytes
/// of stack on a 32-bit board for 128 nodes.
pub(crate) fn row_starts<const N: usize>(formula: &Formula<N>, n: usize, starts: &mut [usize; N]) {
    let mut next = 0;
    for (start, entry) in starts.iter_mut().zip(formula.entries.iter()) {
        *start = next;
        next += defined_len(entry.horizon, n);
    }
}

/// Fills every node's row of `rows`, at `starts` (from [`row_starts`]), under `algebra`.
///
/// `rows` holds the rows (the part of [`scratch_len`] before its temporary rows), `temps` at
/// least `TEMP_ROWS · n` values; [`check`] has passed.
pub(crate) fn forward<F: Real, A: Algebra<F>, const N: usize>(
    formula: &Formula<N>,
    trace: &Trace<'_, F>,
    starts: &[usize; N],
    rows: &mut [F],
    temps: &mut [F],
    algebra: A,
) -> Result<(), EvalError> {
    let n = trace.len();
    let (temp_a, rest) = temps.split_at_mut(n);
    let (temp_b, rest) = rest.split_at_mut(n);
    let mut temps = Temps {
        block: temp_a,
        until: temp_b,
        window: &mut rest[..n],
    };
    for (i, entry) in formula.entries.iter().enumerate() {
        let len = defined_len(entry.horizon, n);
        let (done, rest) = rows.split_at_mut(starts[i]);
        let out = &mut rest[..len];
        let row = |c: NodeId| {
            let e = &formula.entries[c.index()];
            &done[starts[c.index()]..starts[c.index()] + defined_len(e.horizon, n)]
        };
        eval_node(
            formula,
            NodeId(i as u16),
            &entry.node,
            trace,
            out,
            row,
            &mut temps,
            algebra,
        )?;
    }
    Ok(())
}

/// Whether the trace satisfies φ: ρ(φ, 0) > 0, using `scratch` as for [`evaluate`].
///
/// # Errors
/// As [`evaluate`], and [`EvalError::Undefined`] when the trace is shorter than hor(φ) + 1.
pub fn satisfied<F: Real, const N: usize>(
    formula: &Formula<N>,
    trace: &Trace<'_, F>,
    scratch: &mut [F],
) -> Result<bool, EvalError> {
    let rho = evaluate(formula, trace, scratch)?;
    match rho.first() {
        Some(&r) => Ok(r > F::ZERO),
        None => Err(EvalError::Undefined {
            t: 0,
            horizon: formula.horizon(formula.root()),
            len: trace.len(),
        }),
    }
}

/// [`evaluate`] into a freshly allocated buffer.
///
/// # Errors
/// As [`evaluate`], and [`EvalError::OutOfMemory`] if the scratch buffer cannot be allocated
/// (an error, not an abort).
#[cfg(feature = "alloc")]
pub fn evaluate_vec<F: Real, const N: usize>(
    formula: &Formula<N>,
    trace: &Trace<'_, F>,
) -> Result<alloc::vec::Vec<F>, EvalError> {
    let needed = scratch_len(formula, trace.len());
    let mut scratch = alloc::vec::Vec::new();
    scratch
        .try_reserve_exact(needed)
        .map_err(|_| EvalError::OutOfMemory { needed })?;
    scratch.resize(needed, F::ZERO);
    let len = evaluate(formula, trace, &mut scratch)?.len();
    let root_start = needed - TEMP_ROWS * trace.len() - len;
    scratch.truncate(root_start + len);
    scratch.drain(..root_start);
    Ok(scratch)
}

struct Temps<'a, F> {
    /// Block-suffix scratch for the sliding window.
    block: &'a mut [F],
    /// U∞ of an until.
    until: &'a mut [F],
    /// max ψ over an until's window.
    window: &'a mut [F],
}

#[allow(clippy::too_many_arguments)]
fn eval_node<'r, F: Real, A: Algebra<F>, const N: usize>(
    formula: &Formula<N>,
    id: NodeId,
    node: &Node,
    trace: &Trace<'_, F>,
    out: &mut [F],
    row: impl Fn(NodeId) -> &'r [F],
    temps: &mut Temps<'_, F>,
    alg: A,
) -> Result<(), EvalError> {
    let (min, max) = (|a, b| alg.min(a, b), |a, b| alg.max(a, b));
    match *node {
        Node::True => out.fill(F::INFINITY),
        Node::False => out.fill(F::NEG_INFINITY),
        Node::Predicate(ref p) => {
            // Term by term, each coefficient converted to `F` once (not once per sample: on an
            // FPU without doubles that would be a soft-float call per sample). The sum is
            // still c0·s0 + c1·s1 + … − c, in that order, as the monitor computes it.
            let terms = formula.terms(p);
            match terms.split_first() {
                Some((first, rest)) => {
                    let (a, ch) = (F::from_f64(first.coefficient), first.channel as usize);
                    for (t, o) in out.iter_mut().enumerate() {
                        *o = a * trace.sample(t)[ch];
                    }
                    for term in rest {
                        let (a, ch) = (F::from_f64(term.coefficient), term.channel as usize);
                        for (t, o) in out.iter_mut().enumerate() {
                            *o = *o + a * trace.sample(t)[ch];
                        }
                    }
                }
                None => out.fill(F::ZERO),
            }
            let c = F::from_f64(p.constant);
            for (t, o) in out.iter_mut().enumerate() {
                *o = *o - c;
                if o.is_nan() {
                    return Err(EvalError::NotANumber {
                        node: id,
                        sample: t,
                    });
                }
            }
        }
        Node::Not(c) => {
            for (o, &v) in out.iter_mut().zip(row(c)) {
                *o = -v;
            }
        }
        Node::And(l, r) => zip(out, row(l), row(r), min),
        Node::Or(l, r) => zip(out, row(l), row(r), max),
        Node::Implies(l, r) => zip(out, row(l), row(r), |a, b| max(-a, b)),
        Node::Always(i, c) | Node::Eventually(i, c) => {
            let child = &row(c)[(i.lo as usize).min(row(c).len())..];
            let always = matches!(node, Node::Always(..));
            match (i.width(), always) {
                (Some(w), true) => sliding(child, w, out, temps.block, min),
                (Some(w), false) => sliding(child, w, out, temps.block, max),
                (None, true) => suffixes(child, out, min),
                (None, false) => suffixes(child, out, max),
            }
        }
        Node::Until(i, l, r) => {
            if out.is_empty() {
                return Ok(());
            }
            let a = i.lo as usize;
            // Both operands are defined on s = 0 .. m.
            let m = row(l).len().min(row(r).len());
            let (phi, psi) = (&row(l)[..m], &row(r)[..m]);
            let until = &mut temps.until[..m];
            until[m - 1] = psi[m - 1];
            for s in (0..m - 1).rev() {
                until[s] = max(psi[s], min(phi[s], until[s + 1]));
            }
            // φ must hold on [t, t+a-1].
            if a == 0 {
                out.fill(F::INFINITY);
            } else {
                sliding(phi, a, out, temps.block, min);
            }
            match i.width() {
                Some(w) => {
                    let window = &mut temps.window[..out.len()];
                    sliding(&psi[a..], w, window, temps.block, max);
                    for (t, o) in out.iter_mut().enumerate() {
                        *o = min(*o, min(until[t + a], window[t]));
                    }
                }
                None => {
                    for (t, o) in out.iter_mut().enumerate() {
                        *o = min(*o, until[t + a]);
                    }
                }
            }
        }
    }
    Ok(())
}

fn zip<F: Real>(out: &mut [F], l: &[F], r: &[F], op: impl Fn(F, F) -> F) {
    for ((o, &a), &b) in out.iter_mut().zip(l).zip(r) {
        *o = op(a, b);
    }
}
