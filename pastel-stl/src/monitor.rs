//! The online monitor: one sample per control tick, fixed memory, bounded work.
//!
//! A [`Monitor`] runs every subformula as a stream: after sample k it knows ρ(ψ, k − hor(ψ))
//! for each node ψ. A node whose parents read older values keeps a ring just long enough for
//! them; `G`/`F` keep a streaming window (`window::Streaming`). All of it lives in one array of
//! `B` scalars inside the monitor, laid out once in [`Monitor::load`]: no heap, ever, and
//! `Clone` gives an independent copy to look ahead on.
//!
//! The monitor is self-contained: `load` compiles the formula into the monitor's own arrays
//! (one instruction per node, every predicate coefficient already converted to `F`), so the
//! [`Formula`] can be dropped, or reused for the next parse, once it returns. Node ids
//! ([`NodeId`]) stay the formula's.
//!
//! # Memory
//! `Monitor<F, N, B>` is one value with no pointers. Per node of capacity `N` it holds a
//! 32-byte instruction (40 for `f64`), its place in the program (2 bytes), a predicate term (8;
//! 16), the newest value and a scratch value (4 each; 8), a 40-byte ring and window slot (56),
//! and the bounds at time 0 (12; 24): 102 bytes per node for `f32`, 154 for `f64`. Then `B`
//! scalars of rings and windows, and 24 bytes (28) of counts. With the defaults
//! (`N` = 128, `B` = 512), from `size_of` (checked by a unit test on the host), rounded up to a
//! multiple of 64: the monitor is aligned to a cache line, which made `push` on reach-avoid
//! about 12 % faster (57 ns against 62–68 ns, alternating runs of the benchmark):
//!
//! | | 32-bit target (thumbv7m) | 64-bit host | before (32-bit, with a copy of the `Formula`) |
//! |---|---|---|---|
//! | `Monitor<f32>` | 15,168 bytes | 15,168 bytes | 25,128 bytes |
//! | `Monitor<f64>` | 23,872 bytes | 23,872 bytes | 32,808 bytes |
//! | `Monitor<f32, 32, 256>` | 4,352 bytes | 4,352 bytes | |
//!
//! On a microcontroller put the monitor in a `static` and load the formula into it in place:
//! [`Monitor::empty`] is a `const fn` whose value is all zero bytes, so a mutable static (behind
//! a mutex or a cell) lands in `.bss` and costs no flash. Stack frames on thumbv7m (release, saved registers included):
//! [`Monitor::load`] 168 bytes (208 for `f64`): it writes straight into the monitor and holds
//! no array on the stack; [`Monitor::push`] 136 bytes; [`Monitor::bounds_at_newest`] 1,088
//! (`N` bounds); [`Monitor::required_len`] 576 (`N` ring lengths). [`Monitor::new`] returns the
//! monitor by value, so it needs one monitor's size of stack (15.2 KB for `Monitor<f32>`) on
//! top of wherever the caller puts it: fine on a host, not on a 64 KiB board.
//!
//! # Work per sample (worst case, not amortised)
//! - predicates: one pass over their terms; `!`, `&`, `|`, `->`: O(1);
//! - `G[a,b]`, `F[a,b]`: O(1) whatever `b − a`: one prefix and one suffix step and at most three
//!   min/max, no loop, no division;
//! - `φ U[a,b] ψ`: O(b) (a direct scan of the window; the offline evaluator is linear).
//!
//! Measured against `sentil` 0.3.1 (`benches/monitor.rs`, x86-64): 0.42–0.45× its time per
//! sample on the reach-avoid formula (about 55 ns) and on `G[0,b]` for b up to 10,000 (about
//! 13.5 ns). Timings of this loop move by up to 2× with where the monitor sits in memory (see
//! `window::Streaming::push`): compare builds side by side, on several placements.
//!
//! # Predictive bounds
//! Alongside the exact delayed value, each [`Verdict`] carries sound bounds `lo <= ρ(φ, 0) <= hi`
//! from the prefix seen so far: values not yet known count as ±∞, so `G` can only fall and `F`
//! only rise. `lo > 0` means the mission is already secured; `hi <= 0` that it is already lost.

use crate::ast::{Formula, Node, NodeId, Predicate};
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
    /// A NaN or infinite channel value (in any channel of the sample, read by the formula or
    /// not); the monitor is unchanged.
    NonFinite {
        /// Index of the rejected sample: [`Monitor::steps`] when it was pushed.
        sample: usize,
        /// Index of the channel in the list the spec was parsed against.
        channel: usize,
    },
    /// A predicate's arithmetic overflowed into NaN; the monitor is unchanged.
    NotANumber {
        /// The predicate node.
        node: NodeId,
    },
    /// A sample pushed into a monitor with no formula ([`Monitor::empty`], or a failed
    /// [`Monitor::load`]); the monitor is unchanged.
    Empty,
    /// [`Monitor::copy_run_from`] between monitors loaded with formulas of other shapes.
    PlanMismatch,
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
            MonitorError::NonFinite { sample, channel } => {
                write!(f, "non-finite value at sample {sample}, channel {channel}")
            }
            MonitorError::NotANumber { node } => {
                write!(f, "predicate node {} evaluates to NaN", node.index())
            }
            MonitorError::Empty => write!(f, "the monitor has no formula: load one first"),
            MonitorError::PlanMismatch => {
                write!(
                    f,
                    "the two monitors were loaded with formulas of other shapes"
                )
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
    fn of_boolean(op: &Op<F>, of: impl Fn(u16) -> Bounds<F>) -> Option<Bounds<F>> {
        Some(match *op {
            Op::Not(c) => Bounds {
                lo: -of(c).hi,
                hi: -of(c).lo,
            },
            Op::And(l, r) => Bounds {
                lo: of(l).lo.min2(of(r).lo),
                hi: of(l).hi.min2(of(r).hi),
            },
            Op::Or(l, r) => Bounds {
                lo: of(l).lo.max2(of(r).lo),
                hi: of(l).hi.max2(of(r).hi),
            },
            Op::Implies(l, r) => Bounds {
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

/// What a node computes, resolved once in [`Monitor::load`]; children are node indices.
///
/// 16 bytes for `f32` (24 for `f64`): the predicate's fields sit directly in its variant, not in
/// a nested struct, so that they pack around the tag.
#[derive(Clone, Copy, Debug)]
enum Op<F> {
    /// `true` (the first variant, so that an empty monitor is all zero bytes).
    True,
    /// `false`.
    False,
    /// `coefficient·s[channel] + Σ rest − constant`, evaluated in that order (as offline).
    Predicate {
        /// Number of terms, the first one included (0: the constant alone).
        terms: u16,
        /// The first term.
        channel: u16,
        coefficient: F,
        /// Start of the other `terms − 1` in the monitor's term pool.
        rest: u16,
        constant: F,
    },
    Not(u16),
    And(u16, u16),
    Or(u16, u16),
    Implies(u16, u16),
    /// `G[lo,hi]`: the window width is `hi − lo + 1`; `lo` and `hi` track the bounds at time 0.
    Always {
        child: u16,
        lo: u32,
        hi: u32,
    },
    /// `F[lo,hi]`.
    Eventually {
        child: u16,
        lo: u32,
        hi: u32,
    },
    Until {
        phi: u16,
        psi: u16,
        a: u32,
        b: u32,
    },
}

/// One node of the compiled formula (32 bytes for `f32`, 40 for `f64`): the node, its op,
/// hor(node), and how far back (in samples) it reads each child: `hor(node) − hor(child)` for
/// `&`, `|`, `->`; for `U` the lags of φ at t and of ψ at t + a.
#[derive(Clone, Copy, Debug)]
struct Instr<F> {
    op: Op<F>,
    horizon: u32,
    lags: [u32; 2],
    /// The node this computes (its `NodeId`: the index of its value and slot).
    node: u16,
    /// Whether a parent reads this node's older values (it then keeps a ring).
    ring: bool,
}

impl<F: Real> Instr<F> {
    /// All zero bytes: what an empty monitor holds.
    const EMPTY: Self = Instr {
        op: Op::True,
        horizon: 0,
        lags: [0; 2],
        node: 0,
        ring: false,
    };
}

/// A predicate term after the first, its coefficient converted to `F` once.
#[derive(Clone, Copy, Debug)]
struct LinearTerm<F> {
    coefficient: F,
    channel: u16,
}

/// Everything fixed once the formula is loaded: what `push` runs and the queries read.
///
/// The program holds one instruction per node in the order `push` runs them: the constants,
/// the predicates (those that may be NaN first), then the operators in post-order (children
/// first). Two tight runs of predicates and operators, rather than one loop over the nodes in
/// id order, measured 61 → 55 ns per sample on the reach-avoid benchmark (`f64`, x86-64).
#[derive(Clone, Debug)]
#[repr(C)]
struct Plan<F, const N: usize> {
    /// Nodes in the formula (0: empty).
    len: u16,
    root: u16,
    /// A sample needs at least this many channels.
    channels_read: u16,
    /// Program ranges: constants `[0, constants)`, predicates that may be NaN
    /// `[constants, checked)`, the other predicates `[checked, predicates)`, operators after.
    constants: u16,
    checked: u16,
    predicates: u16,
    /// hor(root).
    horizon: u32,
    /// Buffer scalars the layout uses (`buffer[..used]`).
    used: u32,
    program: [Instr<F>; N],
    /// Position in `program` of each node, by `NodeId`.
    index: [u16; N],
    /// The predicates' terms after their first, in `F`.
    terms: [LinearTerm<F>; N],
}

/// Everything `push` changes, apart from the plan it runs (so the two borrow apart).
#[derive(Clone, Debug)]
#[repr(C)]
struct State<F, const N: usize, const B: usize> {
    /// Every node's newest determined value.
    newest: [F; N],
    slots: [Slot<F>; N],
    /// Every node's bounds at time 0 (read and written only in the first hor(φ) + 1 steps).
    zero: [Zero<F>; N],
    /// Rings (nodes with keep > 1) and `G`/`F` windows.
    buffer: [F; B],
}

/// A node's ring and window (40 bytes for `f32`, 56 for `f64`), what `push` reads and writes
/// every step; the bounds at time 0, needed only in the first hor(φ) + 1 steps, are apart
/// in [`Zero`].
#[derive(Clone, Copy, Debug)]
struct Slot<F> {
    /// Start of this node's storage in the buffer: its ring (`keep` values), then its window.
    at: u32,
    /// Ring length: 0 without a ring (only the newest value is read), else at least 2.
    keep: u32,
    /// Ring position of the newest value.
    pos: u32,
    window: Streaming<F>,
}

/// What the bounds at time 0 need of a node (12 bytes for `f32`).
#[derive(Clone, Copy, Debug)]
struct Zero<F> {
    /// Bounds on this node's ρ at time 0.
    bounds: Bounds<F>,
    /// Aggregate of the exact child values seen inside `[a, b]` (`G`, `F`).
    acc: F,
}

impl<F: Real> Slot<F> {
    /// All zero bytes: what an empty monitor holds ([`Monitor::load`] lays it out).
    const EMPTY: Self = Slot {
        at: 0,
        keep: 0,
        pos: 0,
        window: Streaming::new(0),
    };
}

impl<F: Real> Zero<F> {
    /// All zero bytes: what an empty monitor holds ([`Monitor::reset`] sets the bounds).
    const EMPTY: Self = Zero {
        bounds: Bounds {
            lo: F::ZERO,
            hi: F::ZERO,
        },
        acc: F::ZERO,
    };
}

/// An online STL monitor with storage for `N` formula nodes and `B` buffered scalars.
///
/// Self-contained once loaded (it keeps no reference to, and no copy of, the [`Formula`]);
/// see the [module docs](self) for its size.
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
///
/// In place, in a `static` (here behind a `std` mutex; on a microcontroller a critical-section
/// mutex, or a `static mut` taken once at start-up):
/// ```
/// use pastel_stl::{parse, Monitor};
/// use std::sync::Mutex;
/// static MONITOR: Mutex<Monitor<f32>> = Mutex::new(Monitor::empty());
///
/// let phi = parse("F[0,1] x > 5", &["x"]).unwrap();
/// let mut m = MONITOR.lock().unwrap();
/// m.load(&phi).unwrap();                     // compiled in place: nothing big on the stack
/// drop(phi);                                 // the monitor needs the formula no more
/// m.push(&[1.0]).unwrap();
/// assert_eq!(m.push(&[7.0]).unwrap().robustness, Some((0, 2.0)));
/// ```
// `repr(C)`: the fields `push` touches come first and stay together, the large buffer last.
// Letting the compiler reorder them made the reach-avoid benchmark swing by ±20 % from run to run.
// Aligned to a cache line: 57 ns a push on reach-avoid against 62–68 unaligned (the loop's speed
// depended on where the monitor happened to sit).
#[derive(Clone, Debug)]
#[repr(C, align(64))]
pub struct Monitor<F: Real, const N: usize = DEFAULT_CAPACITY, const B: usize = DEFAULT_BUFFER> {
    /// Samples pushed so far.
    steps: usize,
    plan: Plan<F, N>,
    /// This sample's values of the predicates that may be NaN (by position in the program),
    /// checked before any state changes (scratch, not state).
    scratch: [F; N],
    state: State<F, N, B>,
}

impl<F: Real, const N: usize, const B: usize> Default for Monitor<F, N, B> {
    /// [`Monitor::empty`].
    fn default() -> Self {
        Self::empty()
    }
}

impl<F: Real, const N: usize, const B: usize> Monitor<F, N, B> {
    const CAPACITY_OK: () = assert!(
        N > 0 && N <= u16::MAX as usize && B < u32::MAX as usize,
        "Monitor capacities: N in 1..=65535 (as Formula), B below u32::MAX"
    );

    /// A monitor with no formula, every byte zero: a `const fn`, so it can initialise a
    /// `static` (a mutable one, behind a mutex or a cell, then lands in `.bss` and costs no
    /// flash). [`Monitor::load`] gives it a formula; until then [`Monitor::push`] returns
    /// [`MonitorError::Empty`] and the queries see no nodes.
    ///
    /// # Examples
    /// ```
    /// use pastel_stl::Monitor;
    /// static IDLE: Monitor<f32> = Monitor::empty();
    /// assert!(IDLE.is_empty() && IDLE.root().is_none());
    /// ```
    pub const fn empty() -> Self {
        #[allow(clippy::let_unit_value)]
        let () = Self::CAPACITY_OK;
        Monitor {
            steps: 0,
            plan: Plan {
                len: 0,
                root: 0,
                channels_read: 0,
                constants: 0,
                checked: 0,
                predicates: 0,
                horizon: 0,
                used: 0,
                program: [Instr::EMPTY; N],
                index: [0; N],
                terms: [LinearTerm {
                    coefficient: F::ZERO,
                    channel: 0,
                }; N],
            },
            scratch: [F::ZERO; N],
            state: State {
                newest: [F::ZERO; N],
                slots: [Slot::EMPTY; N],
                zero: [Zero::EMPTY; N],
                buffer: [F::ZERO; B],
            },
        }
    }

    /// Buffer scalars the formula needs: compare with `B` before building.
    ///
    /// Uses `N` `u32`s of stack (the ring length of each node).
    ///
    /// # Errors
    /// [`MonitorError::Unbounded`] for an operator with an `inf` interval.
    pub fn required_len(formula: &Formula<N>) -> Result<usize, MonitorError> {
        let mut keep = [1u32; N];
        let mut windows = 0usize;
        for (id, node) in formula.nodes() {
            bounded(formula, id, node)?;
            for (child, lag) in ring_reads(formula, id, node) {
                keep[child] = keep[child].max(lag.saturating_add(1));
            }
            windows = windows.saturating_add(window_len(node));
        }
        Ok(ring_len(&keep[..formula.len()]).saturating_add(windows))
    }

    /// Builds a monitor for `formula`, laying out all its storage now: [`Monitor::empty`] then
    /// [`Monitor::load`]. The monitor is returned by value; on a small stack, `load` one in
    /// place instead.
    ///
    /// # Errors
    /// As [`Monitor::load`].
    pub fn new(formula: &Formula<N>) -> Result<Self, MonitorError> {
        // `const`: a zero fill, not a second monitor built at run time and copied (25 KB of
        // stack for `Monitor<f32>` on thumbv7m without it, 15 KB with).
        let mut monitor = const { Self::empty() };
        monitor.load(formula)?;
        Ok(monitor)
    }

    /// Compiles `formula` into this monitor in place, replacing what it monitored before, and
    /// resets it. Afterwards the monitor no longer needs `formula`.
    ///
    /// Its stack frame holds a few scalars and one node's instruction at a time (168 bytes for
    /// `Monitor<f32>` on thumbv7m): everything else is written straight into the monitor's own
    /// arrays. Work: O(nodes + terms), plus filling the rings of constants.
    ///
    /// # Errors
    /// [`MonitorError::Unbounded`] (with the operator's byte offset) for an `inf` interval,
    /// [`MonitorError::CapacityExceeded`] if [`Monitor::required_len`] exceeds `B`. The
    /// monitor is then empty (as [`Monitor::empty`]: `push` returns [`MonitorError::Empty`]),
    /// whatever it held before.
    pub fn load(&mut self, formula: &Formula<N>) -> Result<(), MonitorError> {
        // Empty until the end: an error below leaves it so.
        self.plan.len = 0;
        self.steps = 0;
        let (plan, state) = (&mut self.plan, &mut self.state);
        let len = formula.len();

        // Pass 1: check, count each part of the program, and find the ring length each child
        // needs (a child comes before its parents, so its `keep` is 1 before they read it).
        let (mut constants, mut checked, mut predicates) = (0u16, 0u16, 0u16);
        let mut windows = 0usize;
        for (id, node) in formula.nodes() {
            bounded(formula, id, node)?;
            match *node {
                Node::True | Node::False => constants += 1,
                Node::Predicate(ref p) => {
                    predicates += 1;
                    if may_be_nan::<F, N>(formula, p) {
                        checked += 1;
                    }
                }
                _ => {}
            }
            state.slots[id.index()].keep = 1;
            for (child, lag) in ring_reads(formula, id, node) {
                let keep = &mut state.slots[child].keep;
                *keep = (*keep).max(lag.saturating_add(1));
            }
            windows = windows.saturating_add(window_len(node));
        }
        let slots = &mut state.slots[..len];
        let needed = slots
            .iter()
            .filter(|s| s.keep > 1)
            .fold(windows, |n, s| n.saturating_add(s.keep as usize));
        if needed > B {
            return Err(MonitorError::CapacityExceeded {
                needed,
                capacity: B,
            });
        }

        // Pass 2: each node's instruction, at the next place of its part of the program.
        // Nothing can fail from here on; sizes fit in u16 (N) and u32 (B) now.
        let mut next = [0, constants, constants + checked, constants + predicates];
        let mut pool = 0;
        for (id, node) in formula.nodes() {
            let (op, part) = match *node {
                Node::True => (Op::True, 0),
                Node::False => (Op::False, 0),
                Node::Predicate(ref p) => {
                    let terms = formula.terms(p);
                    let (channel, coefficient) = terms
                        .first()
                        .map_or((0, F::ZERO), |t| (t.channel, F::from_f64(t.coefficient)));
                    // A Formula<N> holds at most N terms in all, so the pool has room.
                    let rest = pool;
                    for t in terms.iter().skip(1) {
                        plan.terms[pool] = LinearTerm {
                            coefficient: F::from_f64(t.coefficient),
                            channel: t.channel,
                        };
                        pool += 1;
                    }
                    let op = Op::Predicate {
                        terms: terms.len() as u16,
                        channel,
                        coefficient,
                        rest: rest as u16,
                        constant: F::from_f64(p.constant),
                    };
                    // Those that may be NaN run first: `push` checks them before it changes
                    // anything.
                    (op, if may_be_nan::<F, N>(formula, p) { 1 } else { 2 })
                }
                Node::Not(c) => (Op::Not(c.0), 3),
                Node::And(l, r) => (Op::And(l.0, r.0), 3),
                Node::Or(l, r) => (Op::Or(l.0, r.0), 3),
                Node::Implies(l, r) => (Op::Implies(l.0, r.0), 3),
                Node::Always(iv, c) => {
                    let (lo, hi) = (iv.lo, iv.horizon());
                    (Op::Always { child: c.0, lo, hi }, 3)
                }
                Node::Eventually(iv, c) => {
                    let (lo, hi) = (iv.lo, iv.horizon());
                    (Op::Eventually { child: c.0, lo, hi }, 3)
                }
                Node::Until(iv, l, r) => {
                    let (a, b) = (iv.lo, iv.horizon());
                    (
                        Op::Until {
                            phi: l.0,
                            psi: r.0,
                            a,
                            b,
                        },
                        3,
                    )
                }
            };
            let at = next[part];
            next[part] += 1;
            plan.index[id.index()] = at;
            plan.program[at as usize] = Instr {
                op,
                horizon: formula.horizon(id),
                lags: lags(formula, id, node),
                node: id.0,
                ring: state.slots[id.index()].keep > 1,
            };
        }

        // Pass 3: lay out the buffer, node by node: ring, then window.
        let mut next = 0u32;
        for (i, slot) in state.slots[..len].iter_mut().enumerate() {
            let instr = &plan.program[plan.index[i] as usize];
            slot.at = next;
            if !instr.ring {
                slot.keep = 0;
            }
            next += slot.keep;
            let width = match instr.op {
                Op::Always { lo, hi, .. } | Op::Eventually { lo, hi, .. } => hi - lo + 1,
                _ => 1,
            };
            slot.window = Streaming::new(width);
            next += streaming_len(width as usize) as u32;
            // Constants are not stepped: their value, and ring if read back, is fixed now.
            let value = match instr.op {
                Op::True => F::INFINITY,
                Op::False => F::NEG_INFINITY,
                _ => F::ZERO,
            };
            state.newest[i] = value;
            if matches!(instr.op, Op::True | Op::False) {
                let at = slot.at as usize;
                state.buffer[at..at + slot.keep as usize].fill(value);
            }
        }

        plan.constants = constants;
        plan.checked = constants + checked;
        plan.predicates = constants + predicates;
        plan.root = formula.root().0;
        plan.horizon = formula.horizon(formula.root());
        plan.channels_read = formula.channels_read() as u16;
        plan.used = next;
        plan.len = len as u16;
        self.reset();
        Ok(())
    }

    /// Whether the monitor has no formula ([`Monitor::empty`], or after a failed
    /// [`Monitor::load`]).
    pub const fn is_empty(&self) -> bool {
        self.plan.len == 0
    }

    /// The root node (the whole formula), `None` when empty. Node ids are the formula's.
    pub const fn root(&self) -> Option<NodeId> {
        if self.is_empty() {
            None
        } else {
            Some(NodeId(self.plan.root))
        }
    }

    /// hor(ψ) of subformula `id`: its value at t is determined at step t + hor(ψ).
    ///
    /// Panics if `id` is not a node of the loaded formula.
    pub fn horizon(&self, id: NodeId) -> u32 {
        self.plan.instr(id.0).horizon
    }

    /// Forgets every sample: the monitor is as just loaded.
    pub fn reset(&mut self) {
        self.steps = 0;
        for node in self.plan.program() {
            let slot = &mut self.state.slots[node.node as usize];
            // The first value goes to ring position 0.
            slot.pos = slot.keep.saturating_sub(1);
            slot.window.reset();
            self.state.zero[node.node as usize] = Zero {
                bounds: Bounds::UNKNOWN,
                acc: match node.op {
                    Op::Always { .. } => F::INFINITY,
                    _ => F::NEG_INFINITY,
                },
            };
        }
    }

    /// Makes this monitor's run a copy of `other`'s (the samples seen, every ring, window and
    /// bound), not its plan: a look-ahead on a second monitor loaded once with the same
    /// formula copies only what `push` changes, and of that only the nodes and buffer the
    /// formula uses. Returns the bytes copied.
    ///
    /// A `clone` copies the whole monitor instead (15,168 bytes for `Monitor<f32>`, the
    /// program and the unused capacity included); for the reach-avoid spec of the benchmark
    /// this copies a few hundred (see the unit test `a_run_copy_moves_only_what_push_changes`).
    ///
    /// The two must be loaded with the same formula; this is checked on the plan's shape (node
    /// count, root, horizon, channels, predicates, buffer layout), not node by node: a
    /// different formula of the same shape gives wrong values, never unsoundness.
    ///
    /// # Examples
    /// ```
    /// use pastel_stl::{parse, Monitor};
    /// let phi = parse("F[0,3] x > 5", &["x"]).unwrap();
    /// let mut live: Monitor<f32> = Monitor::new(&phi).unwrap();
    /// let mut ahead: Monitor<f32> = Monitor::new(&phi).unwrap();
    /// live.push(&[1.0]).unwrap();
    /// for candidate in [2.0, 9.0] {
    ///     ahead.copy_run_from(&live).unwrap();   // back to the live run, cheaply
    ///     let v = ahead.push(&[candidate]).unwrap();
    ///     assert_eq!(v.bounds.secured(), candidate > 5.0);
    /// }
    /// assert_eq!(live.steps(), 1);               // the live run is untouched
    /// ```
    ///
    /// # Errors
    /// [`MonitorError::PlanMismatch`] if the plans differ in shape; `self` is then unchanged.
    pub fn copy_run_from(&mut self, other: &Self) -> Result<usize, MonitorError> {
        let (a, b) = (&self.plan, &other.plan);
        let same = (
            a.len,
            a.root,
            a.horizon,
            a.channels_read,
            a.predicates,
            a.used,
        ) == (
            b.len,
            b.root,
            b.horizon,
            b.channels_read,
            b.predicates,
            b.used,
        );
        if !same {
            return Err(MonitorError::PlanMismatch);
        }
        let (len, used) = (a.len as usize, a.used as usize);
        let (to, from) = (&mut self.state, &other.state);
        to.newest[..len].copy_from_slice(&from.newest[..len]);
        to.slots[..len].copy_from_slice(&from.slots[..len]);
        to.zero[..len].copy_from_slice(&from.zero[..len]);
        to.buffer[..used].copy_from_slice(&from.buffer[..used]);
        self.steps = other.steps;
        Ok(core::mem::size_of::<usize>()
            + len
                * (core::mem::size_of::<F>()
                    + core::mem::size_of::<Slot<F>>()
                    + core::mem::size_of::<Zero<F>>())
            + used * core::mem::size_of::<F>())
    }

    /// Samples pushed since construction or [`Monitor::reset`].
    pub fn steps(&self) -> usize {
        self.steps
    }

    /// The newest determined value `(t, ρ(ψ, t))` of subformula `id`, if any.
    ///
    /// Panics if `id` is not a node of the loaded formula.
    pub fn value(&self, id: NodeId) -> Option<(usize, F)> {
        let h = self.horizon(id) as usize;
        let t = self.steps.checked_sub(h + 1)?;
        Some((t, self.state.newest[id.index()]))
    }

    /// Bounds on ρ(ψ, 0) for subformula `id` given the samples so far.
    ///
    /// Panics if `id` is not a node of the loaded formula.
    pub fn bounds_at_zero(&self, id: NodeId) -> Bounds<F> {
        self.state.zero[..self.plan.len as usize][id.index()].bounds
    }

    /// Sound bounds on ρ(φ, k) for the newest sample's time k = steps − 1 (pending until
    /// step k + hor(φ)), or `None` before the first sample.
    ///
    /// A query, not part of `push`: one pass over the nodes, O(nodes), no allocation (it uses
    /// `N` bounds of stack). At time k only time-k values are known, so `G[0,b]` is bounded
    /// above and `F[0,b]` below by their operand at k, and an operator whose window starts
    /// later is unknown (±∞).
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
        for node in self.plan.program() {
            let i = node.node as usize;
            let b = |c: u16| at[c as usize];
            at[i] = if node.horizon == 0 {
                // Determined at time k already.
                let v = self.state.newest[i];
                Bounds { lo: v, hi: v }
            } else {
                match node.op {
                    _ if let Some(bounds) = Bounds::of_boolean(&node.op, b) => bounds,
                    Op::Always { child, lo: 0, .. } => Bounds {
                        lo: F::NEG_INFINITY,
                        hi: b(child).hi,
                    },
                    Op::Eventually { child, lo: 0, .. } => Bounds {
                        lo: b(child).lo,
                        hi: F::INFINITY,
                    },
                    // Every term of the max is at most φ(k), and with a = 0 one term is ψ(k).
                    Op::Until { phi, psi, a: 0, .. } => Bounds {
                        lo: b(psi).lo,
                        hi: b(psi).hi.max2(b(phi).hi),
                    },
                    Op::Until { phi, .. } => Bounds {
                        lo: F::NEG_INFINITY,
                        hi: b(phi).hi,
                    },
                    _ => Bounds::UNKNOWN,
                }
            };
        }
        Some(at[self.plan.root as usize])
    }

    /// Takes the next sample (channels in the order the spec was parsed against).
    ///
    /// Every channel of `sample` must be finite, also those the formula does not read.
    ///
    /// # Errors
    /// [`MonitorError::SampleWidth`], [`MonitorError::NonFinite`],
    /// [`MonitorError::NotANumber`], or [`MonitorError::Empty`] before a formula is loaded;
    /// the monitor is then exactly as before the call.
    pub fn push(&mut self, sample: &[F]) -> Result<Verdict<F>, MonitorError> {
        let plan = &self.plan;
        if plan.len == 0 {
            return Err(MonitorError::Empty);
        }
        let needed = plan.channels_read as usize;
        if sample.len() < needed {
            return Err(MonitorError::SampleWidth {
                needed,
                got: sample.len(),
            });
        }
        if let Some(channel) = sample.iter().position(|v| !v.is_finite()) {
            return Err(MonitorError::NonFinite {
                sample: self.steps,
                channel,
            });
        }
        // Predicates that can be NaN first, into scratch, so that a NaN leaves no trace.
        let checked = &plan.program[plan.constants as usize..plan.checked as usize];
        for (n, p) in checked.iter().enumerate() {
            let value = p.op.predicate(sample, &plan.terms);
            if value.is_nan() {
                return Err(MonitorError::NotANumber {
                    node: NodeId(p.node),
                });
            }
            self.scratch[n] = value;
        }

        let k = self.steps;
        let root_horizon = plan.horizon as usize;
        if k <= root_horizon {
            self.state.run::<true>(plan, &self.scratch, sample, k);
        } else {
            // Steady state: every node is determined, no bounds left to track.
            self.state.run::<false>(plan, &self.scratch, sample, k);
        }
        self.steps = k + 1;
        let root = plan.root as usize;
        Ok(Verdict {
            step: k,
            robustness: (k >= root_horizon).then(|| (k - root_horizon, self.state.newest[root])),
            bounds: self.state.zero[root].bounds,
        })
    }
}

impl<F: Real, const N: usize> Plan<F, N> {
    /// The loaded program, in the order `push` runs it.
    fn program(&self) -> &[Instr<F>] {
        &self.program[..self.len as usize]
    }

    /// The instruction of node `id`; panics if it is not a node of the loaded formula.
    fn instr(&self, id: u16) -> &Instr<F> {
        &self.program[self.index[..self.len as usize][id as usize] as usize]
    }
}

impl<F: Real> Op<F> {
    /// A predicate's value on `sample` (0 for any other op, which `push` never asks).
    #[inline(always)]
    fn predicate(&self, sample: &[F], pool: &[LinearTerm<F>]) -> F {
        let Op::Predicate {
            terms,
            channel,
            coefficient,
            rest,
            constant,
            ..
        } = *self
        else {
            return F::ZERO;
        };
        let mut acc = if terms > 0 {
            coefficient * sample[channel as usize]
        } else {
            F::ZERO
        };
        if terms > 1 {
            let start = rest as usize;
            for t in &pool[start..start + terms as usize - 1] {
                acc = acc + t.coefficient * sample[t.channel as usize];
            }
        }
        acc - constant
    }
}

impl<F: Real, const N: usize, const B: usize> State<F, N, B> {
    /// One sample through every node, children first. `EARLY`: the first hor(φ) + 1 steps,
    /// when nodes may be undetermined and the bounds at time 0 are tracked.
    #[inline(always)]
    fn run<const EARLY: bool>(
        &mut self,
        plan: &Plan<F, N>,
        scratch: &[F; N],
        sample: &[F],
        k: usize,
    ) {
        let program = plan.program();
        let (constants, rest) = program.split_at(plan.constants as usize);
        let (predicates, operators) = rest.split_at((plan.predicates - plan.constants) as usize);
        if EARLY {
            // Constants were set when loaded; only their bounds at time 0 change (at step 0).
            for c in constants {
                self.zero[c.node as usize].bounds = self.zero_bounds(c, k);
            }
        }
        let checked = (plan.checked - plan.constants) as usize;
        for (n, p) in predicates.iter().enumerate() {
            let value = if n < checked {
                scratch[n]
            } else {
                p.op.predicate(sample, &plan.terms)
            };
            self.record(p.node as usize, p.ring, Some(value));
            if EARLY {
                self.zero[p.node as usize].bounds = self.zero_bounds(p, k);
            }
        }
        for node in operators {
            let value = self.step_node::<EARLY>(plan, node, k);
            self.record(node.node as usize, node.ring, value);
            if EARLY {
                // After the node's own value, and its children's bounds, of this step.
                self.zero[node.node as usize].bounds = self.zero_bounds(node, k);
            }
        }
    }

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
                self.buffer[(slot.at + slot.pos) as usize] = v;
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
        let i = if slot.pos >= lag {
            slot.pos - lag
        } else {
            slot.pos + slot.keep - lag
        };
        self.buffer[(slot.at + i) as usize]
    }

    /// ρ(node i, k − hor) if it is determined at step k. Children were stepped already.
    #[inline(always)]
    fn step_node<const EARLY: bool>(
        &mut self,
        plan: &Plan<F, N>,
        node: &Instr<F>,
        k: usize,
    ) -> Option<F> {
        let i = node.node as usize;
        let h = node.horizon as usize;
        let [la, lb] = node.lags;
        // Every node but the windows waits until it is determined; windows take every value.
        let determined = !EARLY || k >= h;
        match node.op {
            Op::Always { child, lo, hi } | Op::Eventually { child, lo, hi } => {
                let tc = if EARLY {
                    k.checked_sub(plan.instr(child).horizon as usize)?
                } else {
                    0
                };
                let aggregate = if matches!(node.op, Op::Always { .. }) {
                    self.feed_window::<false, EARLY>(i, child, tc, lo, hi)
                } else {
                    self.feed_window::<true, EARLY>(i, child, tc, lo, hi)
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
            // Leaves are not stepped.
            Op::True | Op::False | Op::Predicate { .. } => None,
        }
    }

    /// Pushes child `c`'s value at time `tc` into node `i`'s `G[lo,hi]` (`MAX = false`) or
    /// `F[lo,hi]` window.
    #[inline(always)]
    fn feed_window<const MAX: bool, const EARLY: bool>(
        &mut self,
        i: usize,
        c: u16,
        tc: usize,
        lo: u32,
        hi: u32,
    ) -> Option<F> {
        let v = self.newest[c as usize];
        // Track the time-0 window [lo, hi] for the bounds.
        if EARLY && (lo as usize..=hi as usize).contains(&tc) {
            let acc = &mut self.zero[i].acc;
            *acc = op::<F, MAX>(*acc, v);
        }
        let slot = &mut self.slots[i];
        // The window follows the node's ring (`keep` is 0 without one).
        let at = (slot.at + slot.keep) as usize;
        let buffer = &mut self.buffer[at..at + streaming_len(slot.window.width())];
        slot.window.push::<MAX>(buffer, v)
    }

    /// Bounds on ρ(node i, 0) after step k (runs only until the root's time 0 is determined).
    fn zero_bounds(&self, node: &Instr<F>, k: usize) -> Bounds<F> {
        let i = node.node as usize;
        let h = node.horizon as usize;
        if k >= h {
            // Time 0 was determined at step hor(node); at that step `newest` holds it.
            return if k == h {
                Bounds {
                    lo: self.newest[i],
                    hi: self.newest[i],
                }
            } else {
                self.zero[i].bounds
            };
        }
        let z = |c: u16| self.zero[c as usize].bounds;
        match node.op {
            _ if let Some(bounds) = Bounds::of_boolean(&node.op, z) => bounds,
            Op::Always { child, lo, .. } | Op::Eventually { child, lo, .. } => {
                let acc = self.zero[i].acc;
                // With a = 0, the child's own time-0 bounds also constrain the window.
                let child = if lo == 0 { z(child) } else { Bounds::UNKNOWN };
                if matches!(node.op, Op::Always { .. }) {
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

/// [`MonitorError::Unbounded`] if `node` is a temporal operator with an `inf` interval.
fn bounded<const N: usize>(
    formula: &Formula<N>,
    id: NodeId,
    node: &Node,
) -> Result<(), MonitorError> {
    match node.interval() {
        Some(i) if !i.is_bounded() => Err(MonitorError::Unbounded {
            operator: match node {
                Node::Always(..) => "G",
                Node::Eventually(..) => "F",
                _ => "U",
            },
            offset: formula.offset(id),
        }),
        _ => Ok(()),
    }
}

/// How far back node `id` reads each child (see [`Instr::lags`]).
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

/// The children node `id` reads from a ring, with how far back: all but those of `G`/`F`
/// (whose windows take each newest value).
fn ring_reads<const N: usize>(
    formula: &Formula<N>,
    id: NodeId,
    node: &Node,
) -> impl Iterator<Item = (usize, u32)> {
    let windowed = matches!(node, Node::Always(..) | Node::Eventually(..));
    let lags = lags(formula, id, node);
    node.children()
        .zip(lags)
        .filter(move |_| !windowed)
        .map(|(c, lag)| (c.index(), lag))
}

/// Whether finite samples can make predicate `p` NaN in `F`: with several terms (`inf − inf`),
/// or with a coefficient or constant that overflows converting to `F`. A single finite term
/// can't.
fn may_be_nan<F: Real, const N: usize>(formula: &Formula<N>, p: &Predicate) -> bool {
    let terms = formula.terms(p);
    terms.len() > 1
        || terms
            .first()
            .is_some_and(|t| !F::from_f64(t.coefficient).is_finite())
        || !F::from_f64(p.constant).is_finite()
}

/// Buffer scalars of a `G`/`F` window (0 for other nodes and for width 1).
fn window_len(node: &Node) -> usize {
    match *node {
        Node::Always(iv, _) | Node::Eventually(iv, _) => {
            streaming_len(((iv.horizon() - iv.lo) as usize).saturating_add(1))
        }
        _ => 0,
    }
}

/// Buffer scalars of the rings: nodes that keep more than their newest value.
fn ring_len(keep: &[u32]) -> usize {
    keep.iter()
        .filter(|&&k| k > 1)
        .fold(0, |n, &k| n.saturating_add(k as usize))
}

#[cfg(test)]
mod tests {
    use super::*;
    use core::mem::size_of;

    /// The sizes the module docs state, exactly on this host; a regression that bloats the
    /// monitor fails here. On a 32-bit target only the 4-byte `steps` differs (see the docs).
    #[test]
    fn sizes_are_as_documented() {
        std::println!(
            "Monitor<f32>: {} bytes, Monitor<f64>: {} bytes, Monitor<f32, 32, 256>: {} bytes",
            size_of::<Monitor<f32>>(),
            size_of::<Monitor<f64>>(),
            size_of::<Monitor<f32, 32, 256>>()
        );
        // Per node.
        assert_eq!(size_of::<Instr<f32>>(), 32);
        assert_eq!(size_of::<Instr<f64>>(), 40);
        assert_eq!(size_of::<LinearTerm<f32>>(), 8);
        assert_eq!(size_of::<Slot<f32>>(), 40);
        assert_eq!(size_of::<Zero<f32>>(), 12);
        // Whole monitors at the defaults: 7.2 KB of formula and 25 KB of monitor before.
        let (m32, m64) = (size_of::<Monitor<f32>>(), size_of::<Monitor<f64>>());
        // Cache-line aligned: the sizes round up to a multiple of 64.
        assert_eq!((m32, m64), (15_168, 23_872));
        let small = size_of::<usize>() + 20 + 102 * 32 + 4 * 256;
        assert_eq!(
            size_of::<Monitor<f32, 32, 256>>(),
            small.next_multiple_of(64)
        );
    }

    #[test]
    fn an_empty_monitor_is_all_zero_bytes_and_refuses_samples() {
        static IDLE: Monitor<f32> = Monitor::empty();
        let mut m = IDLE.clone();
        assert!(m.is_empty() && m.root().is_none());
        assert_eq!(m.push(&[1.0]), Err(MonitorError::Empty));
        assert_eq!(m.push(&[]), Err(MonitorError::Empty));
        assert_eq!(m.steps(), 0);
        assert_eq!(m.bounds_at_newest(), None);
        m.reset();
        assert!(m.is_empty());
        // The constants behind `empty()` are zero bits, so a `static` of it needs no flash image.
        assert!(IDLE.scratch.iter().all(|v| v.to_bits() == 0));
        assert!(IDLE.state.buffer.iter().all(|v| v.to_bits() == 0));
        assert!(IDLE.state.zero.iter().all(|z| z.bounds.lo.to_bits() == 0));
    }

    /// The reach-avoid spec of the benchmark, over (x, y).
    const REACH_AVOID: &str = "F[0,10] (x >= 7 & x <= 9 & y >= 7 & y <= 9) \
        & G[0,20] !(x >= 4 & x <= 6 & y >= 4 & y <= 6)";

    #[test]
    fn a_run_copy_moves_only_what_push_changes() {
        let phi = crate::parse(REACH_AVOID, &["x", "y"]).unwrap();
        let mut live: Monitor<f32> = Monitor::new(&phi).unwrap();
        let mut ahead: Monitor<f32> = Monitor::new(&phi).unwrap();
        let sample = |k: usize| [0.4 * k as f32, 0.5 * k as f32 - 1.0];
        for k in 0..6 {
            live.push(&sample(k)).unwrap();
        }
        let bytes = ahead.copy_run_from(&live).unwrap();
        std::println!(
            "run copy: {bytes} bytes against a clone's {}",
            size_of::<Monitor<f32>>()
        );
        assert!(bytes * 10 < size_of::<Monitor<f32>>(), "{bytes}");
        // From the copy on, the two agree on every verdict and query, in and past the horizon.
        for k in 6..30 {
            assert_eq!(ahead.push(&sample(k)), live.push(&sample(k)));
            assert_eq!(ahead.bounds_at_newest(), live.bounds_at_newest());
            assert_eq!(ahead.steps(), live.steps());
        }
        // Back to an earlier run: the copy forgets its own future.
        let mut early: Monitor<f32> = Monitor::new(&phi).unwrap();
        early.push(&sample(0)).unwrap();
        ahead.copy_run_from(&early).unwrap();
        assert_eq!(ahead.steps(), 1);
        assert_eq!(ahead.push(&sample(1)), early.push(&sample(1)));
    }

    #[test]
    fn a_run_copy_between_other_formulas_is_refused_and_changes_nothing() {
        let phi = crate::parse(REACH_AVOID, &["x", "y"]).unwrap();
        let other = crate::parse("G[0,3] x > 1", &["x", "y"]).unwrap();
        let mut a: Monitor<f64> = Monitor::new(&phi).unwrap();
        let mut b: Monitor<f64> = Monitor::new(&other).unwrap();
        b.push(&[2.0, 0.0]).unwrap();
        assert_eq!(a.copy_run_from(&b), Err(MonitorError::PlanMismatch));
        assert_eq!(a.steps(), 0);
        assert!(
            MonitorError::PlanMismatch
                .to_string()
                .contains("other shapes")
        );
        let mut empty: Monitor<f64> = Monitor::empty();
        assert_eq!(empty.copy_run_from(&a), Err(MonitorError::PlanMismatch));
    }
}
