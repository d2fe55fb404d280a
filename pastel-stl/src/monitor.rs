//! The online monitor: one sample per control tick, fixed memory, bounded work.
//!
//! A [`Monitor`] runs every subformula as a stream: after sample k it knows ρ(ψ, k − hor(ψ))
//! for each node ψ. A node whose parents read older values keeps a ring just long enough for
//! them; `G`/`F` keep a streaming window (`window::Streaming`). All of it lives in one array of `B` scalars
//! inside the monitor, laid out once in [`Monitor::new`]: no heap, ever, and `Clone` gives an
//! independent copy to look ahead on.
//!
//! # Work per sample (worst case, not amortised)
//! - predicates: one pass over their terms; `!`, `&`, `|`, `->`: O(1);
//! - `G[a,b]`, `F[a,b]`: O(1) whatever `b − a`: one prefix and one suffix step and at most three
//!   min/max, no loop, no division;
//! - `φ U[a,b] ψ`: O(b) (a direct scan of the window; the offline evaluator is linear).
//!
//! Measured against `sentil` 0.3.1 (`benches/monitor.rs`): 0.41–0.45× its time per sample on
//! the reach-avoid formula and on `G[0,b]` for b up to 10,000.
//!
//! # Predictive bounds
//! Alongside the exact delayed value, each [`Verdict`] carries sound bounds `lo <= ρ(φ, 0) <= hi`
//! from the prefix seen so far: values not yet known count as ±∞, so `G` can only fall and `F`
//! only rise. `lo > 0` means the mission is already secured; `hi <= 0` that it is already lost.

use crate::ast::{Formula, Node, NodeId};
use crate::window::{Streaming, op, streaming_len};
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

    /// Interval arithmetic of a Boolean operator from its operands' bounds (`None` for other
    /// nodes): `!` swaps and negates, `&` and `|` take min and max of each end.
    fn of_boolean(node: &Node, of: impl Fn(NodeId) -> Bounds<F>) -> Option<Bounds<F>> {
        Some(match *node {
            Node::Not(c) => Bounds {
                lo: -of(c).hi,
                hi: -of(c).lo,
            },
            Node::And(l, r) => Bounds {
                lo: of(l).lo.min2(of(r).lo),
                hi: of(l).hi.min2(of(r).hi),
            },
            Node::Or(l, r) => Bounds {
                lo: of(l).lo.max2(of(r).lo),
                hi: of(l).hi.max2(of(r).hi),
            },
            Node::Implies(l, r) => Bounds {
                lo: (-of(l).hi).max2(of(r).lo),
                hi: (-of(l).lo).max2(of(r).hi),
            },
            _ => return None,
        })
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

/// An operator node's instruction, resolved once at construction (the hot loop reads only
/// these). Leaves are not in the program: predicates are evaluated in one pass over the
/// compiled [`Linear`]s, and constants never change.
#[derive(Clone, Copy, Debug)]
enum Op {
    Not(u16),
    And(u16, u16),
    Or(u16, u16),
    Implies(u16, u16),
    Always(u16),
    Eventually(u16),
    Until { phi: u16, psi: u16, a: u32, b: u32 },
}

/// One instruction: the op, hor(node), and how far back (in samples) it reads each child:
/// `hor(node) − hor(child)` for `&`, `|`, `->`; for `U` the lags of φ at t and of ψ at t + a.
#[derive(Clone, Copy, Debug)]
struct Step {
    /// The node this instruction computes.
    node: u16,
    op: Op,
    horizon: u32,
    lags: [u32; 2],
    /// Whether a parent reads this node's older values (it then keeps a ring).
    ring: bool,
}

/// A predicate `c0·s[ch0] + Σ rest − constant`, with its coefficients converted once.
#[derive(Clone, Copy, Debug)]
struct Linear<F> {
    node: u16,
    /// Whether there is a first term (`channel`, `coefficient`).
    has_term: bool,
    channel: u16,
    coefficient: F,
    constant: F,
    /// Further terms (beyond the first) in the formula's term pool: start, count.
    rest: (u16, u16),
    /// Whether a parent reads this predicate's older values (it then keeps a ring).
    ring: bool,
    /// Whether finite samples can make it NaN: with several terms (`inf − inf`), or with a
    /// coefficient or constant that overflowed converting to `F`. A single finite term can't.
    may_be_nan: bool,
}

impl<F: Real> Linear<F> {
    #[inline(always)]
    fn evaluate(&self, sample: &[F], terms: &[crate::Term]) -> F {
        let mut acc = if self.has_term {
            self.coefficient * sample[self.channel as usize]
        } else {
            F::ZERO
        };
        let (start, count) = (self.rest.0 as usize, self.rest.1 as usize);
        if count > 0 {
            for term in &terms[start..start + count] {
                acc = acc + F::from_f64(term.coefficient) * sample[term.channel as usize];
            }
        }
        acc - self.constant
    }
}

/// Everything `push` changes, apart from the program it runs (so the two borrow apart).
#[derive(Clone, Debug)]
#[repr(C)]
struct State<F, const N: usize, const B: usize> {
    /// Every node's newest determined value.
    newest: [F; N],
    slots: [Slot<F>; N],
    /// Rings (nodes with keep > 1) and `G`/`F` windows.
    buffer: [F; B],
}

/// Per-node storage and the state behind the bounds.
#[derive(Clone, Copy, Debug)]
struct Slot<F> {
    /// Ring of the newest `keep` values in the buffer (only when a parent reads back, keep > 1).
    history: usize,
    keep: usize,
    /// Ring position of the newest value.
    pos: usize,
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
// `repr(C)`: the fields `push` touches come first and stay together; the formula (read only
// while the bounds are tracked) and the large buffer come last. Letting the compiler reorder
// them made the reach-avoid benchmark swing by ±20 % from run to run.
#[derive(Clone, Debug)]
#[repr(C)]
pub struct Monitor<F: Real, const N: usize = DEFAULT_CAPACITY, const B: usize = DEFAULT_BUFFER> {
    /// Samples pushed so far.
    steps: usize,
    program_len: usize,
    predicate_count: usize,
    /// The first `checked_count` predicates may be NaN on finite input.
    checked_count: usize,
    /// The operator nodes in post-order.
    program: [Step; N],
    /// The predicates, compiled: coefficients already in `F`.
    predicates: [Linear<F>; N],
    /// This sample's predicate values, checked before any state changes (scratch, not state).
    scratch: [F; N],
    state: State<F, N, B>,
    formula: Formula<N>,
}

impl<F: Real, const N: usize, const B: usize> Monitor<F, N, B> {
    /// Buffer scalars the formula needs: compare with `B` before building.
    ///
    /// # Errors
    /// [`MonitorError::Unbounded`] for an operator with an `inf` interval.
    pub fn required_len(formula: &Formula<N>) -> Result<usize, MonitorError> {
        let (keep, windows) = Self::plan(formula)?;
        Ok(keep[..formula.len()]
            .iter()
            .filter(|&&k| k > 1)
            .sum::<usize>()
            + windows)
    }

    /// Ring length of each node (1: only the newest value is read) and total window storage.
    fn plan(formula: &Formula<N>) -> Result<([usize; N], usize), MonitorError> {
        let mut keep = [1usize; N];
        let mut windows = 0;
        for (id, node) in formula.nodes() {
            let lags = lags(formula, id, node);
            for (child, lag) in node.children().zip(lags) {
                if !matches!(node, Node::Always(..) | Node::Eventually(..)) {
                    keep[child.index()] = keep[child.index()].max(lag as usize + 1);
                }
            }
            if let Some(i) = node.interval() {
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
                if !matches!(node, Node::Until(..)) {
                    windows += streaming_len((hi - i.lo) as usize + 1);
                }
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
        let mut predicates = [Linear {
            node: 0,
            has_term: false,
            channel: 0,
            coefficient: F::ZERO,
            constant: F::ZERO,
            rest: (0, 0),
            ring: false,
            may_be_nan: false,
        }; N];
        let mut predicate_count = 0;
        let slots = core::array::from_fn(|i| {
            let mut slot = Slot {
                history: 0,
                keep: 1,
                pos: 0,
                window_at: 0,
                window: Streaming::new(1),
                zero: Bounds::UNKNOWN,
                zero_acc: F::ZERO,
            };
            if let Some(entry) = formula.entries.get(i) {
                slot.keep = keep[i];
                if keep[i] > 1 {
                    slot.history = next;
                    next += keep[i];
                }
                if let Node::Always(iv, _) | Node::Eventually(iv, _) = entry.node {
                    let w = (iv.hi.unwrap_or(iv.lo) - iv.lo) as usize + 1;
                    slot.window = Streaming::new(w);
                    slot.window_at = next;
                    next += streaming_len(w);
                }
                if let Node::Predicate(ref p) = entry.node {
                    let terms = formula.terms(p);
                    let (channel, coefficient) = terms
                        .first()
                        .map_or((0, F::ZERO), |t| (t.channel, F::from_f64(t.coefficient)));
                    let constant = F::from_f64(p.constant);
                    predicates[predicate_count] = Linear {
                        node: i as u16,
                        has_term: !terms.is_empty(),
                        channel,
                        coefficient,
                        constant,
                        may_be_nan: terms.len() > 1
                            || !coefficient.is_finite()
                            || !constant.is_finite(),
                        rest: match p.term_count {
                            0 => (0, 0),
                            n => (p.first_term + 1, n - 1),
                        },
                        ring: keep[i] > 1,
                    };
                    predicate_count += 1;
                }
            }
            slot
        });
        // Those that may be NaN first: `push` checks them before it changes anything.
        predicates[..predicate_count].sort_unstable_by_key(|p| !p.may_be_nan);
        let checked_count = predicates[..predicate_count]
            .iter()
            .filter(|p| p.may_be_nan)
            .count();
        let mut program = [Step {
            node: 0,
            op: Op::Not(0),
            horizon: 0,
            lags: [0; 2],
            ring: false,
        }; N];
        let mut program_len = 0;
        for (id, node) in formula.nodes() {
            let op = match *node {
                Node::True | Node::False | Node::Predicate(_) => continue,
                Node::Not(c) => Op::Not(c.0),
                Node::And(l, r) => Op::And(l.0, r.0),
                Node::Or(l, r) => Op::Or(l.0, r.0),
                Node::Implies(l, r) => Op::Implies(l.0, r.0),
                Node::Always(_, c) => Op::Always(c.0),
                Node::Eventually(_, c) => Op::Eventually(c.0),
                Node::Until(iv, l, r) => Op::Until {
                    phi: l.0,
                    psi: r.0,
                    a: iv.lo,
                    b: iv.hi.unwrap_or(iv.lo),
                },
            };
            program[program_len] = Step {
                node: id.0,
                op,
                horizon: formula.horizon(id),
                lags: lags(formula, id, node),
                ring: keep[id.index()] > 1,
            };
            program_len += 1;
        }
        let newest = core::array::from_fn(|i| match formula.entries.get(i).map(|e| e.node) {
            Some(Node::True) => F::INFINITY,
            Some(Node::False) => F::NEG_INFINITY,
            _ => F::ZERO,
        });
        let mut monitor = Monitor {
            formula: formula.clone(),
            program,
            program_len,
            checked_count,
            state: State {
                slots,
                newest,
                buffer: [F::ZERO; B],
            },
            predicates,
            predicate_count,
            scratch: [F::ZERO; N],
            steps: 0,
        };
        monitor.reset();
        Ok(monitor)
    }

    /// Forgets every sample: the monitor is as new.
    pub fn reset(&mut self) {
        self.steps = 0;
        for (slot, entry) in self.state.slots.iter_mut().zip(self.formula.entries.iter()) {
            // The first value goes to ring position 0.
            slot.pos = slot.keep - 1;
            // Constants are not in the program: their value, and ring if read back, is fixed.
            let constant = match entry.node {
                Node::True => Some(F::INFINITY),
                Node::False => Some(F::NEG_INFINITY),
                _ => None,
            };
            if let (Some(c), true) = (constant, slot.keep > 1) {
                self.state.buffer[slot.history..slot.history + slot.keep].fill(c);
            }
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
        Some((t, self.state.newest[id.index()]))
    }

    /// Bounds on ρ(ψ, 0) for subformula `id` given the samples so far.
    pub fn bounds_at_zero(&self, id: NodeId) -> Bounds<F> {
        self.state.slots[id.index()].zero
    }

    /// Sound bounds on ρ(φ, k) for the newest sample's time k = steps − 1 (pending until
    /// step k + hor(φ)), or `None` before the first sample.
    ///
    /// A query, not part of `push`: one pass over the nodes, O(nodes), no allocation. At time k
    /// only time-k values are known, so `G[0,b]` is bounded above and `F[0,b]` below by their
    /// operand at k, and an operator whose window starts later is unknown (±∞).
    ///
    /// # Examples
    /// ```
    /// use pastel_stl::{parse, Monitor};
    /// let phi = parse("G[0,5] x > 1", &["x"]).unwrap();
    /// let mut m: Monitor<f64> = Monitor::new(&phi).unwrap();
    /// m.push(&[0.5]).unwrap();
    /// let b = m.bounds_at_newest().unwrap();
    /// assert_eq!((b.lo, b.hi), (f64::NEG_INFINITY, -0.5)); // ρ(φ, 0) <= x(0) − 1
    /// ```
    pub fn bounds_at_newest(&self) -> Option<Bounds<F>> {
        self.steps.checked_sub(1)?;
        let mut at = [Bounds::UNKNOWN; N];
        for (id, node) in self.formula.nodes() {
            let i = id.index();
            let b = |c: NodeId| at[c.index()];
            at[i] = if self.formula.horizon(id) == 0 {
                // Determined at time k already.
                let v = self.state.newest[i];
                Bounds { lo: v, hi: v }
            } else {
                match *node {
                    _ if let Some(bounds) = Bounds::of_boolean(node, b) => bounds,
                    Node::Always(iv, c) if iv.lo == 0 => Bounds {
                        lo: F::NEG_INFINITY,
                        hi: b(c).hi,
                    },
                    Node::Eventually(iv, c) if iv.lo == 0 => Bounds {
                        lo: b(c).lo,
                        hi: F::INFINITY,
                    },
                    // Every term of the max is at most φ(k), and with a = 0 one term is ψ(k).
                    Node::Until(iv, l, r) if iv.lo == 0 => Bounds {
                        lo: b(r).lo,
                        hi: b(r).hi.max2(b(l).hi),
                    },
                    Node::Until(_, l, _) => Bounds {
                        lo: F::NEG_INFINITY,
                        hi: b(l).hi,
                    },
                    _ => Bounds::UNKNOWN,
                }
            };
        }
        Some(at[self.formula.root().index()])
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
        // Predicates that can be NaN first, into scratch, so that a NaN leaves no trace.
        let terms = &self.formula.terms[..];
        for p in &self.predicates[..self.checked_count] {
            let value = p.evaluate(sample, terms);
            if value.is_nan() {
                return Err(MonitorError::NotANumber {
                    node: NodeId(p.node),
                });
            }
            self.scratch[p.node as usize] = value;
        }

        let k = self.steps;
        let root = self.formula.root();
        let root_horizon = self.formula.horizon(root) as usize;
        let early = k <= root_horizon;
        let state = &mut self.state;
        let checked = self.checked_count;
        for (n, p) in self.predicates[..self.predicate_count].iter().enumerate() {
            let value = if n < checked {
                self.scratch[p.node as usize]
            } else {
                p.evaluate(sample, terms)
            };
            state.record(p.node as usize, p.ring, Some(value));
        }
        let ctx = Context {
            formula: &self.formula,
        };
        let program = &self.program[..self.program_len];
        if early {
            for step in program {
                let value = state.step_node::<true>(&ctx, step, k);
                state.record(step.node as usize, step.ring, value);
            }
            for i in 0..self.formula.len() {
                state.slots[i].zero = state.zero_bounds(&ctx, i, k);
            }
        } else {
            // Steady state: every node is determined, no bounds left to track.
            for step in program {
                let value = state.step_node::<false>(&ctx, step, k);
                state.record(step.node as usize, step.ring, value);
            }
        }
        self.steps = k + 1;
        Ok(Verdict {
            step: k,
            robustness: (k >= root_horizon)
                .then(|| (k - root_horizon, self.state.newest[root.index()])),
            bounds: self.state.slots[root.index()].zero,
        })
    }
}

/// What the nodes read but never change during a push.
struct Context<'a, const N: usize> {
    formula: &'a Formula<N>,
}

impl<F: Real, const N: usize, const B: usize> State<F, N, B> {
    /// Stores node `i`'s value determined this step (if any).
    #[inline(always)]
    fn record(&mut self, i: usize, ring: bool, value: Option<F>) {
        if let Some(v) = value {
            self.newest[i] = v;
            if ring {
                let slot = &mut self.slots[i];
                slot.pos = if slot.pos + 1 == slot.keep {
                    0
                } else {
                    slot.pos + 1
                };
                self.buffer[slot.history + slot.pos] = v;
            }
        }
    }

    /// The value of node `c` from `lag` samples before its newest (`lag < keep` by construction).
    #[inline(always)]
    fn back(&self, c: u16, lag: u32) -> F {
        if lag == 0 {
            return self.newest[c as usize];
        }
        let slot = &self.slots[c as usize];
        let lag = lag as usize;
        let i = if slot.pos >= lag {
            slot.pos - lag
        } else {
            slot.pos + slot.keep - lag
        };
        self.buffer[slot.history + i]
    }

    /// ρ(node i, k − hor) if it is determined at step k. Children were stepped already.
    /// `EARLY`: the first hor(φ) + 1 steps, when nodes may be undetermined and bounds tracked.
    #[inline(always)]
    fn step_node<const EARLY: bool>(
        &mut self,
        ctx: &Context<'_, N>,
        step: &Step,
        k: usize,
    ) -> Option<F> {
        let i = step.node as usize;
        let h = step.horizon as usize;
        let [la, lb] = step.lags;
        // Every node but the windows waits until it is determined; windows take every value.
        let determined = !EARLY || k >= h;
        match step.op {
            Op::Always(c) | Op::Eventually(c) => {
                let tc = if EARLY {
                    k.checked_sub(ctx.formula.horizon(NodeId(c)) as usize)?
                } else {
                    0
                };
                let aggregate = if matches!(step.op, Op::Always(_)) {
                    self.feed_window::<false, EARLY>(ctx, i, c, tc)
                } else {
                    self.feed_window::<true, EARLY>(ctx, i, c, tc)
                };
                // Full from k = b − a + hor(c) on, but ρ(t) needs t = k − h >= 0.
                aggregate.filter(|_| determined)
            }
            _ if !determined => None,
            Op::Not(c) => Some(-self.back(c, 0)),
            Op::And(l, r) => Some(self.back(l, la).min2(self.back(r, lb))),
            Op::Or(l, r) => Some(self.back(l, la).max2(self.back(r, lb))),
            Op::Implies(l, r) => Some((-self.back(l, la)).max2(self.back(r, lb))),
            Op::Until { phi, psi, a, b } => {
                // ρ(t) = max over t1 in [t+a, t+b] of min(ψ(t1), min φ[t, t1-1]); d = t1 − t.
                let mut best = F::NEG_INFINITY;
                let mut run = F::INFINITY;
                for d in 0..=b {
                    if d >= a {
                        best = best.max2(self.back(psi, lb + a - d).min2(run));
                    }
                    if d < b {
                        run = run.min2(self.back(phi, la - d));
                    }
                }
                Some(best)
            }
        }
    }

    /// Pushes child `c`'s value at time `tc` into node `i`'s `G` (`MAX = false`) or `F` window.
    #[inline(always)]
    fn feed_window<const MAX: bool, const EARLY: bool>(
        &mut self,
        ctx: &Context<'_, N>,
        i: usize,
        c: u16,
        tc: usize,
    ) -> Option<F> {
        let v = self.newest[c as usize];
        let slot = &mut self.slots[i];
        if EARLY {
            // Track the time-0 window [a, b] for the bounds.
            if let Some(iv) = ctx.formula.entries[i].node.interval()
                && (iv.lo as usize..=iv.hi.unwrap_or(iv.lo) as usize).contains(&tc)
            {
                slot.zero_acc = op::<F, MAX>(slot.zero_acc, v);
            }
        }
        let buffer =
            &mut self.buffer[slot.window_at..slot.window_at + streaming_len(slot.window.width())];
        slot.window.push::<MAX>(buffer, v)
    }

    /// Bounds on ρ(node i, 0) after step k (runs only until the root's time 0 is determined).
    fn zero_bounds(&self, ctx: &Context<'_, N>, i: usize, k: usize) -> Bounds<F> {
        let h = ctx.formula.horizon(NodeId(i as u16)) as usize;
        if k >= h {
            // Time 0 was determined at step hor(node); at that step `newest` holds it.
            return if k == h {
                Bounds {
                    lo: self.newest[i],
                    hi: self.newest[i],
                }
            } else {
                self.slots[i].zero
            };
        }
        let z = |c: NodeId| self.slots[c.index()].zero;
        let node = ctx.formula.entries[i].node;
        match node {
            _ if let Some(bounds) = Bounds::of_boolean(&node, z) => bounds,
            Node::Always(iv, c) | Node::Eventually(iv, c) => {
                let acc = self.slots[i].zero_acc;
                // With a = 0, the child's own time-0 bounds also constrain the window.
                let child = if iv.lo == 0 { z(c) } else { Bounds::UNKNOWN };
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
            // Leaves (before step 0), and until until it is determined.
            _ => Bounds::UNKNOWN,
        }
    }
}

/// How far back node `id` reads each child (see [`Step::lags`]).
fn lags<const N: usize>(formula: &Formula<N>, id: NodeId, node: &Node) -> [u32; 2] {
    let h = formula.horizon(id);
    match *node {
        Node::And(l, r) | Node::Or(l, r) | Node::Implies(l, r) => {
            [h - formula.horizon(l), h - formula.horizon(r)]
        }
        Node::Until(iv, l, r) => [h - formula.horizon(l), h - iv.lo - formula.horizon(r)],
        _ => [0, 0],
    }
}
