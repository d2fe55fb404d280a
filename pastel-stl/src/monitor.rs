//! The online monitor: one sample per control tick, fixed memory, bounded work.
//!
//! A [`Monitor`] runs every subformula as a stream: after sample k it knows ρ(ψ, k − hor(ψ))
//! for each node ψ. Each node keeps a ring of its recent values, just long enough for its
//! parents; `G`/`F` keep a [`Streaming`] window. All of it lives in one array of `B` scalars
//! inside the monitor, laid out once in [`Monitor::new`]: no heap, ever, and `Clone` gives an
//! independent copy to look ahead on.
//!
//! # Work per sample (worst case, not amortised)
//! - predicates: one pass over their terms; `!`, `&`, `|`, `->`: O(1);
//! - `G[a,b]`, `F[a,b]`: O(1) whatever `b − a` (at most ~8 min/max operations);
//! - `φ U[a,b] ψ`: O(b) (a direct scan of the window; the offline evaluator is linear).
//!
//! # Predictive bounds
//! Alongside the exact delayed value, each [`Verdict`] carries sound bounds `lo <= ρ(φ, 0) <= hi`
//! from the prefix seen so far: values not yet known count as ±∞, so `G` can only fall and `F`
//! only rise. `lo > 0` means the mission is already secured; `hi <= 0` that it is already lost.

use crate::ast::{Formula, Node, NodeId};
use crate::window::{Streaming, streaming_len};
use crate::{DEFAULT_CAPACITY, Real};

/// The default scalar capacity of a [`Monitor`]: enough for the paper's specifications.
pub const DEFAULT_BUFFER: usize = 512;

/// What went wrong building or stepping a monitor.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[non_exhaustive]
pub enum MonitorError {
    /// An operator with an unbounded interval: its value is never determined online.
    Unbounded {
        /// `"G"`, `"F"` or `"U"`.
        operator: &'static str,
        /// Byte offset of the operator in the spec text.
        offset: usize,
    },
    /// The formula needs more buffer than the monitor's `B`.
    CapacityExceeded {
        /// Scalars needed ([`Monitor::required_len`]).
        needed: usize,
        /// The monitor's `B`.
        capacity: usize,
    },
    /// A sample with fewer channels than the formula reads.
    SampleWidth {
        /// Channels the formula reads.
        needed: usize,
        /// Channels in the sample.
        got: usize,
    },
    /// A NaN or infinite channel value; the monitor is unchanged.
    NonFinite {
        /// Index of the channel in the list the spec was parsed against.
        channel: usize,
    },
    /// A predicate's arithmetic overflowed into NaN; the monitor is unchanged.
    NotANumber {
        /// The predicate node.
        node: NodeId,
    },
}

impl core::fmt::Display for MonitorError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match *self {
            MonitorError::Unbounded { operator, offset } => write!(
                f,
                "unbounded `{operator}` at byte {offset}: an online monitor needs a finite interval"
            ),
            MonitorError::CapacityExceeded { needed, capacity } => {
                write!(f, "monitor needs {needed} buffer values, has {capacity}")
            }
            MonitorError::SampleWidth { needed, got } => {
                write!(f, "sample has {got} channels, the formula reads {needed}")
            }
            MonitorError::NonFinite { channel } => {
                write!(f, "non-finite value in channel {channel}")
            }
            MonitorError::NotANumber { node } => {
                write!(f, "predicate node {} evaluates to NaN", node.index())
            }
        }
    }
}

impl core::error::Error for MonitorError {}

/// Sound bounds `lo <= ρ(φ, 0) <= hi` given the samples so far.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Bounds<F> {
    /// Lower bound.
    pub lo: F,
    /// Upper bound.
    pub hi: F,
}

impl<F: Real> Bounds<F> {
    const UNKNOWN: Bounds<F> = Bounds {
        lo: F::NEG_INFINITY,
        hi: F::INFINITY,
    };

    /// Satisfied whatever comes next: `lo > 0`.
    pub fn secured(&self) -> bool {
        self.lo > F::ZERO
    }

    /// Violated whatever comes next: `hi <= 0` (robustness 0 does not satisfy).
    pub fn lost(&self) -> bool {
        self.hi <= F::ZERO
    }
}

/// What one [`Monitor::push`] learned.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Verdict<F> {
    /// Index of the sample just pushed.
    pub step: usize,
    /// `(t, ρ(φ, t))` for t = step − hor(φ), once step >= hor(φ): equal to the offline value.
    pub robustness: Option<(usize, F)>,
    /// Bounds on ρ(φ, 0); exact (`lo == hi`) from step hor(φ) on.
    pub bounds: Bounds<F>,
}

/// Per-node layout and scalar state.
#[derive(Clone, Copy, Debug)]
struct Slot<F> {
    /// Start of this node's ring of values in the buffer; value at time t is at `t % keep`.
    history: usize,
    keep: usize,
    /// Start of the `G`/`F` window buffer.
    window_at: usize,
    window: Streaming<F>,
    /// Bounds on this node's ρ at time 0.
    zero: Bounds<F>,
    /// Aggregate of the exact child values seen inside `[a, b]`, for `zero`.
    zero_acc: F,
}

/// An online STL monitor with storage for `N` formula nodes and `B` buffered scalars.
///
/// # Examples
/// ```
/// use pastel_stl::{parse, Monitor};
/// let phi = parse("G[0,2] x > 0 & F[0,2] x > 5", &["x"]).unwrap();
/// let mut m: Monitor<f32> = Monitor::new(&phi).unwrap();
/// let v = m.push(&[1.0]).unwrap();
/// assert_eq!(v.robustness, None);            // determined after hor(φ) = 2 more samples
/// assert!(v.bounds.hi <= 1.0);               // G can only fall
/// m.push(&[6.0]).unwrap();                   // F[0,2] x > 5 is met: margin 1
/// let v = m.push(&[2.0]).unwrap();
/// assert_eq!(v.robustness, Some((0, 1.0)));  // min(G: 1, F: 1)
/// assert!(v.bounds.secured());
/// ```
#[derive(Clone, Debug)]
pub struct Monitor<F: Real, const N: usize = DEFAULT_CAPACITY, const B: usize = DEFAULT_BUFFER> {
    formula: Formula<N>,
    slots: [Slot<F>; N],
    buffer: [F; B],
    /// Samples pushed so far.
    steps: usize,
}

impl<F: Real, const N: usize, const B: usize> Monitor<F, N, B> {
    /// Buffer scalars the formula needs: compare with `B` before building.
    ///
    /// # Errors
    /// [`MonitorError::Unbounded`] for an operator with an `inf` interval.
    pub fn required_len(formula: &Formula<N>) -> Result<usize, MonitorError> {
        let (keep, windows) = Self::plan(formula)?;
        Ok(keep[..formula.len()].iter().sum::<usize>() + windows)
    }

    /// History length of each node and total window storage.
    fn plan(formula: &Formula<N>) -> Result<([usize; N], usize), MonitorError> {
        let mut keep = [1usize; N];
        let mut windows = 0;
        let hor = |id: NodeId| formula.horizon(id) as usize;
        for (id, node) in formula.nodes() {
            let h = hor(id);
            match *node {
                Node::And(l, r) | Node::Or(l, r) | Node::Implies(l, r) => {
                    keep[l.index()] = keep[l.index()].max(h - hor(l) + 1);
                    keep[r.index()] = keep[r.index()].max(h - hor(r) + 1);
                }
                Node::Always(i, _) | Node::Eventually(i, _) | Node::Until(i, _, _) => {
                    let operator = match node {
                        Node::Always(..) => "G",
                        Node::Eventually(..) => "F",
                        _ => "U",
                    };
                    let Some(hi) = i.hi else {
                        return Err(MonitorError::Unbounded {
                            operator,
                            offset: formula.offset(id),
                        });
                    };
                    if let Node::Until(_, l, r) = *node {
                        keep[l.index()] = keep[l.index()].max(h - hor(l) + 1);
                        keep[r.index()] = keep[r.index()].max(h - i.lo as usize - hor(r) + 1);
                    } else {
                        windows += streaming_len((hi - i.lo) as usize + 1);
                    }
                }
                _ => {}
            }
        }
        Ok((keep, windows))
    }

    /// Builds a monitor for `formula`, laying out all its storage now.
    ///
    /// # Errors
    /// [`MonitorError::Unbounded`] (with the operator's byte offset) for an `inf` interval,
    /// [`MonitorError::CapacityExceeded`] if [`Monitor::required_len`] exceeds `B`.
    pub fn new(formula: &Formula<N>) -> Result<Self, MonitorError> {
        let (keep, _) = Self::plan(formula)?;
        let needed = Self::required_len(formula)?;
        if needed > B {
            return Err(MonitorError::CapacityExceeded {
                needed,
                capacity: B,
            });
        }
        let mut next = 0;
        let slots = core::array::from_fn(|i| {
            let mut slot = Slot {
                history: 0,
                keep: 1,
                window_at: 0,
                window: Streaming::new(1),
                zero: Bounds::UNKNOWN,
                zero_acc: F::ZERO,
            };
            if let Some(entry) = formula.entries.get(i) {
                slot.history = next;
                slot.keep = keep[i];
                next += keep[i];
                if let Node::Always(iv, _) | Node::Eventually(iv, _) = entry.node {
                    let w = (iv.hi.unwrap_or(iv.lo) - iv.lo) as usize + 1;
                    slot.window = Streaming::new(w);
                    slot.window_at = next;
                    next += streaming_len(w);
                }
            }
            slot
        });
        let mut monitor = Monitor {
            formula: formula.clone(),
            slots,
            buffer: [F::ZERO; B],
            steps: 0,
        };
        monitor.reset();
        Ok(monitor)
    }

    /// Forgets every sample: the monitor is as new.
    pub fn reset(&mut self) {
        self.steps = 0;
        for (slot, entry) in self.slots.iter_mut().zip(self.formula.entries.iter()) {
            slot.window.reset();
            slot.zero = Bounds::UNKNOWN;
            slot.zero_acc = match entry.node {
                Node::Always(..) => F::INFINITY,
                _ => F::NEG_INFINITY,
            };
        }
    }

    /// The formula being monitored.
    pub fn formula(&self) -> &Formula<N> {
        &self.formula
    }

    /// Samples pushed since construction or [`Monitor::reset`].
    pub fn steps(&self) -> usize {
        self.steps
    }

    /// The newest determined value `(t, ρ(ψ, t))` of subformula `id`, if any.
    pub fn value(&self, id: NodeId) -> Option<(usize, F)> {
        let h = self.formula.horizon(id) as usize;
        let t = self.steps.checked_sub(h + 1)?;
        Some((t, self.at(id, t)))
    }

    /// Bounds on ρ(ψ, 0) for subformula `id` given the samples so far.
    pub fn bounds_at_zero(&self, id: NodeId) -> Bounds<F> {
        self.slots[id.index()].zero
    }

    #[inline(always)]
    fn at(&self, id: NodeId, t: usize) -> F {
        let slot = &self.slots[id.index()];
        self.buffer[slot.history + t % slot.keep]
    }

    /// Takes the next sample (channels in the order the spec was parsed against).
    ///
    /// # Errors
    /// [`MonitorError::SampleWidth`], [`MonitorError::NonFinite`] or
    /// [`MonitorError::NotANumber`]; the monitor is then exactly as before the call.
    pub fn push(&mut self, sample: &[F]) -> Result<Verdict<F>, MonitorError> {
        let needed = self.formula.channels_read();
        if sample.len() < needed {
            return Err(MonitorError::SampleWidth {
                needed,
                got: sample.len(),
            });
        }
        if let Some(channel) = sample[..needed].iter().position(|v| !v.is_finite()) {
            return Err(MonitorError::NonFinite { channel });
        }
        // Predicates first, so that a NaN leaves no trace.
        let mut predicates = [F::ZERO; N];
        for (id, node) in self.formula.nodes() {
            if let Node::Predicate(ref p) = *node {
                let terms = self.formula.terms(p);
                let mut acc = match terms.split_first() {
                    Some((first, _)) => {
                        F::from_f64(first.coefficient) * sample[first.channel as usize]
                    }
                    None => F::ZERO,
                };
                for term in terms.iter().skip(1) {
                    acc = acc + F::from_f64(term.coefficient) * sample[term.channel as usize];
                }
                let value = acc - F::from_f64(p.constant);
                if value.is_nan() {
                    return Err(MonitorError::NotANumber { node: id });
                }
                predicates[id.index()] = value;
            }
        }

        let k = self.steps;
        let root_horizon = self.formula.horizon(self.formula.root()) as usize;
        for i in 0..self.formula.len() {
            let entry = self.formula.entries[i];
            let id = NodeId(i as u16);
            let h = entry.horizon as usize;
            let value = self.step_node(id, &entry.node, k, h, &predicates);
            if let Some(v) = value {
                let slot = &self.slots[i];
                self.buffer[slot.history + (k - h) % slot.keep] = v;
            }
            if k <= root_horizon {
                self.slots[i].zero = self.zero_bounds(id, &entry.node, k, h, value);
            }
        }
        self.steps = k + 1;
        let root = self.formula.root();
        Ok(Verdict {
            step: k,
            robustness: self.value(root).filter(|&(t, _)| t + root_horizon == k),
            bounds: self.slots[root.index()].zero,
        })
    }

    /// ρ(node, k − h) if it is determined at step k.
    #[inline]
    fn step_node(
        &mut self,
        id: NodeId,
        node: &Node,
        k: usize,
        h: usize,
        predicates: &[F; N],
    ) -> Option<F> {
        if k < h {
            // Not yet determined; a `G`/`F` still feeds its window below.
            if let Node::Always(_, c) | Node::Eventually(_, c) = *node {
                self.feed_window(id, node, c, k);
            }
            return None;
        }
        let t = k - h;
        Some(match *node {
            Node::True => F::INFINITY,
            Node::False => F::NEG_INFINITY,
            Node::Predicate(_) => predicates[id.index()],
            Node::Not(c) => -self.at(c, t),
            Node::And(l, r) => self.at(l, t).min2(self.at(r, t)),
            Node::Or(l, r) => self.at(l, t).max2(self.at(r, t)),
            Node::Implies(l, r) => (-self.at(l, t)).max2(self.at(r, t)),
            Node::Always(_, c) | Node::Eventually(_, c) => {
                // k >= h = b + hor(c): the window is full.
                self.feed_window(id, node, c, k).unwrap_or(F::NEG_INFINITY)
            }
            Node::Until(i, l, r) => {
                let (a, b) = (i.lo as usize, i.hi.unwrap_or(i.lo) as usize);
                let mut best = F::NEG_INFINITY;
                let mut phi = F::INFINITY;
                for t1 in t..=t + b {
                    if t1 >= t + a {
                        best = best.max2(self.at(r, t1).min2(phi));
                    }
                    if t1 < t + b {
                        phi = phi.min2(self.at(l, t1));
                    }
                }
                best
            }
        })
    }

    /// Pushes the child's newest value (if it has one at step k) into a `G`/`F` window.
    #[inline]
    fn feed_window(&mut self, id: NodeId, node: &Node, child: NodeId, k: usize) -> Option<F> {
        let tc = k.checked_sub(self.formula.horizon(child) as usize)?;
        let v = self.at(child, tc);
        let op: fn(F, F) -> F = if matches!(node, Node::Always(..)) {
            F::min2
        } else {
            F::max2
        };
        let slot = &mut self.slots[id.index()];
        let w = slot.window.width();
        let buffer = &mut self.buffer[slot.window_at..slot.window_at + streaming_len(w)];
        // Track the time-0 window [a, b] for the bounds.
        if let Some(interval) = node.interval() {
            if (interval.lo as usize..=interval.hi.unwrap_or(interval.lo) as usize).contains(&tc) {
                slot.zero_acc = op(slot.zero_acc, v);
            }
        }
        slot.window.push(buffer, v, op)
    }

    /// Bounds on ρ(node, 0) after step k, given its value determined at this step (if any).
    fn zero_bounds(
        &self,
        id: NodeId,
        node: &Node,
        k: usize,
        h: usize,
        value: Option<F>,
    ) -> Bounds<F> {
        if k == h {
            // Time 0 is determined exactly at step hor(node).
            if let Some(v) = value {
                return Bounds { lo: v, hi: v };
            }
        }
        if k > h {
            // Settled earlier: keep it.
            return self.slots[id.index()].zero;
        }
        let z = |c: NodeId| self.slots[c.index()].zero;
        match *node {
            Node::True | Node::False | Node::Predicate(_) => Bounds::UNKNOWN,
            Node::Not(c) => Bounds {
                lo: -z(c).hi,
                hi: -z(c).lo,
            },
            Node::And(l, r) => Bounds {
                lo: z(l).lo.min2(z(r).lo),
                hi: z(l).hi.min2(z(r).hi),
            },
            Node::Or(l, r) => Bounds {
                lo: z(l).lo.max2(z(r).lo),
                hi: z(l).hi.max2(z(r).hi),
            },
            Node::Implies(l, r) => Bounds {
                lo: (-z(l).hi).max2(z(r).lo),
                hi: (-z(l).lo).max2(z(r).hi),
            },
            Node::Always(i, c) | Node::Eventually(i, c) => {
                let acc = self.slots[id.index()].zero_acc;
                // With a = 0, the child's own time-0 bounds also constrain the window.
                let child = if i.lo == 0 { z(c) } else { Bounds::UNKNOWN };
                if matches!(node, Node::Always(..)) {
                    Bounds {
                        lo: F::NEG_INFINITY,
                        hi: acc.min2(child.hi),
                    }
                } else {
                    Bounds {
                        lo: acc.max2(child.lo),
                        hi: F::INFINITY,
                    }
                }
            }
            Node::Until(..) => Bounds::UNKNOWN,
        }
    }
}
