//! One spec, as every part of the runtime reads it: the [`Formula`], its [`Split`] into the
//! conjuncts a shield may enforce and the mission, the model's [`SpecTokens`], and the
//! episode's length. Parsed once, checked once, handed to [`Policy::reset`](crate::policy::Policy::reset)
//! of every policy, so that a planner, its shield and its guidance can never read two specs.
//!
//! ```
//! use pastel_rt::spec::{Spec, SpecError};
//!
//! let text = "let O1 = x >= 4 & x <= 6 & y >= 4 & y <= 6;
//!             F[0,15] (x <= 3 & y >= 7) & G[0,30] !O1 & !F[0,30] vx >= 0.8";
//! let spec: Spec = Spec::parse(text, 30).unwrap();
//! assert_eq!(spec.split().invariants().count(), 2); // the obstacle and the speed limit
//! assert_eq!(spec.split().mission().count(), 1);    // reaching the region
//! assert_eq!(spec.steps(), 30);
//!
//! // A spec that looks past the episode is refused, with both numbers.
//! let err = Spec::<64>::parse("F[0,50] x >= 1", 30).unwrap_err();
//! assert_eq!(err, SpecError::Horizon { horizon: 50, steps: 30 });
//! ```
//!
//! # What the split means
//! The spec's top-level conjunction is flattened, with negations pushed through it
//! (`!(A | B)` is `!A & !B`, `!(A -> B)` is `A & !B`, `!!A` is `A`), and each conjunct is
//! classified:
//! - an **invariant** `G[a,b] ψ`, or `!F[a,b] ψ` (that is `G[a,b] !ψ`), with `ψ` free of
//!   temporal operators: a condition on each sample of a window. The shield enforces it once
//!   its backup (braking to rest) can keep it, which it decides at run time from the state:
//!   see [`shield`](crate::shield);
//! - the **mission**, everything else (`F[20,30] R3`, `G[0,10] F[0,5] R1`, a top-level `|`):
//!   reported on and aimed at (guidance), never enforced.
//!
//! ρ of the conjunction of the conjuncts, each with its polarity, is exactly ρ(φ).

use heapless::Vec;
use pastel_stl::tokens::{DEFAULT_TOKENS, TokenError, Tokens};
use pastel_stl::{DEFAULT_CAPACITY, Formula, Interval, Node, NodeId, ParseError, Real};

use crate::signal::{CHANNEL_NAMES, CHANNELS, STATE_DIM};

/// A tokenized spec as the models read it: at most 64 tokens over the six channels.
pub type SpecTokens = Tokens<DEFAULT_TOKENS, CHANNELS>;

/// Most steps an episode may have: its samples, one more, still count in a `u32` (an interval
/// bound's range), on a 32-bit target too.
pub const MAX_STEPS: usize = (u32::MAX - 1) as usize;

/// Most top-level conjuncts a spec may have.
pub const MAX_CONJUNCTS: usize = 32;

/// One conjunct of the spec's top-level conjunction.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Conjunct {
    /// `G[a,b] ψ` (or `!F[a,b] ψ`, with `negated`), `ψ` without temporal operators: must
    /// hold at every sample of `[a, b]`.
    Invariant {
        /// The `G` (or `F`) node.
        node: NodeId,
        /// `[a, b]` (`b` may be `inf`: to the last sample).
        interval: Interval,
        /// `ψ`.
        body: NodeId,
        /// Whether the condition is `!ψ` (the conjunct was `!F[a,b] ψ`).
        negated: bool,
        /// Whether `ψ` reads an action channel (`ux`, `uy`), so that it constrains the action
        /// taken at a sample rather than only the state.
        reads_actions: bool,
    },
    /// Anything else: reported on, never enforced.
    Mission {
        /// The conjunct's node.
        node: NodeId,
        /// Whether the conjunct is `!node`.
        negated: bool,
    },
}

impl Conjunct {
    /// The conjunct's own node (its robustness, with [`Conjunct::negated`], is the
    /// conjunct's).
    pub fn node(&self) -> NodeId {
        match *self {
            Conjunct::Invariant { node, .. } | Conjunct::Mission { node, .. } => node,
        }
    }

    /// Whether the conjunct is the negation of [`Conjunct::node`].
    pub fn negated(&self) -> bool {
        match *self {
            Conjunct::Invariant { negated, .. } | Conjunct::Mission { negated, .. } => negated,
        }
    }

    /// `±1`: the sign that turns the node's robustness into the conjunct's.
    pub fn sign(&self) -> f64 {
        if self.negated() { -1.0 } else { 1.0 }
    }

    /// An invariant's condition at a sample, its polarity applied, read off the timeless
    /// values already computed there; `None` for a mission conjunct.
    pub(crate) fn condition_in<R: Real>(&self, values: &[R]) -> Option<R> {
        let Conjunct::Invariant { body, negated, .. } = *self else {
            return None;
        };
        let v = *values.get(body.index())?;
        Some(if negated { -v } else { v })
    }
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
    /// No conjuncts (the split of nothing, before a spec is loaded).
    pub const fn empty() -> Self {
        Split {
            conjuncts: Vec::new(),
        }
    }

    /// Splits `formula`'s top-level conjunction (see the [module docs](self)).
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
        // Depth-first from the root with each node's polarity, left operand first.
        let mut conjuncts = Vec::new();
        let mut stack: Vec<(NodeId, bool), MAX_CONJUNCTS> = Vec::new();
        fn overflow<T>(_: T) -> SplitError {
            SplitError::TooManyConjuncts
        }
        stack.push((formula.root(), false)).map_err(overflow)?;
        while let Some((id, negated)) = stack.pop() {
            let conjunct = match (*formula.node(id), negated) {
                // A conjunction, or a negated disjunction or implication: its operands are
                // conjuncts (right pushed first, so the left comes out first).
                (Node::And(l, r), false) => {
                    stack.push((r, false)).map_err(overflow)?;
                    stack.push((l, false)).map_err(overflow)?;
                    continue;
                }
                (Node::Or(l, r), true) => {
                    stack.push((r, true)).map_err(overflow)?;
                    stack.push((l, true)).map_err(overflow)?;
                    continue;
                }
                (Node::Implies(l, r), true) => {
                    stack.push((r, true)).map_err(overflow)?;
                    stack.push((l, false)).map_err(overflow)?;
                    continue;
                }
                (Node::Not(c), _) => {
                    stack.push((c, !negated)).map_err(overflow)?;
                    continue;
                }
                (Node::Always(interval, body), false)
                | (Node::Eventually(interval, body), true)
                    if timeless[body.index()] =>
                {
                    Conjunct::Invariant {
                        node: id,
                        interval,
                        body,
                        negated,
                        reads_actions: actions[body.index()],
                    }
                }
                _ => Conjunct::Mission { node: id, negated },
            };
            conjuncts.push(conjunct).map_err(overflow)?;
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

/// Why a spec was refused.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[non_exhaustive]
pub enum SpecError {
    /// The text is not a formula over `x, y, vx, vy, ux, uy` (positioned in that text).
    Parse(ParseError),
    /// An episode needs at least one step.
    NoSteps,
    /// More steps than [`MAX_STEPS`].
    TooManySteps {
        /// The steps asked for.
        steps: usize,
    },
    /// The spec looks further ahead than the episode lasts: ρ(φ, 0) would be undefined.
    Horizon {
        /// hor(φ), in samples after t = 0.
        horizon: u32,
        /// Steps of the episode (it has `steps + 1` samples).
        steps: usize,
    },
    /// The spec cannot be split into conjuncts.
    Split(SplitError),
    /// The models cannot read it.
    Tokens(TokenError),
}

impl core::fmt::Display for SpecError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            SpecError::Parse(e) => e.fmt(f),
            SpecError::NoSteps => f.write_str("an episode needs at least one step"),
            SpecError::TooManySteps { steps } => {
                write!(f, "an episode of {steps} steps: at most {MAX_STEPS}")
            }
            SpecError::Horizon { horizon, steps } => write!(
                f,
                "the spec looks {horizon} steps ahead but an episode has {steps}: shorten its \
                 intervals to end by {steps}, or lengthen the episode"
            ),
            SpecError::Split(e) => e.fmt(f),
            SpecError::Tokens(e) => write!(f, "the model cannot read the spec: {e}"),
        }
    }
}

impl core::error::Error for SpecError {
    fn source(&self) -> Option<&(dyn core::error::Error + 'static)> {
        match self {
            SpecError::Parse(e) => Some(e),
            SpecError::Split(e) => Some(e),
            SpecError::Tokens(e) => Some(e),
            SpecError::NoSteps | SpecError::TooManySteps { .. } | SpecError::Horizon { .. } => None,
        }
    }
}

/// A spec for episodes of [`Spec::steps`] ticks: its formula (at most `N` nodes), split and
/// tokens, consistent by construction.
#[derive(Clone, Debug)]
pub struct Spec<const N: usize = DEFAULT_CAPACITY> {
    formula: Formula<N>,
    split: Split,
    tokens: SpecTokens,
    steps: usize,
}

impl<const N: usize> Default for Spec<N> {
    fn default() -> Self {
        Self::empty()
    }
}

impl<const N: usize> Spec<N> {
    /// No spec yet, to be filled in place by [`Spec::load`] (it can initialise a `static`).
    /// A policy refuses to be reset with it.
    pub const fn empty() -> Self {
        Spec {
            formula: Formula::empty(),
            split: Split::empty(),
            tokens: Tokens::empty(),
            steps: 0,
        }
    }

    /// Parses `text` over [`CHANNEL_NAMES`] for episodes of `steps` ticks.
    ///
    /// # Errors
    /// As [`Spec::load`].
    pub fn parse(text: &str, steps: usize) -> Result<Self, SpecError> {
        let mut spec = Self::empty();
        spec.load(text, steps)?;
        Ok(spec)
    }

    /// The spec of an already parsed `formula` (over [`CHANNEL_NAMES`]).
    ///
    /// # Errors
    /// As [`Spec::load`], but for parsing.
    pub fn from_formula(formula: Formula<N>, steps: usize) -> Result<Self, SpecError> {
        let mut spec = Spec {
            formula,
            ..Self::empty()
        };
        spec.derive(steps)?;
        Ok(spec)
    }

    /// Parses `text` into this spec in place (no allocation; firmware loads one into a
    /// `static`), replacing what it held. On an error the spec is empty.
    ///
    /// # Errors
    /// [`SpecError::Parse`] (offsets into `text`), [`SpecError::NoSteps`],
    /// [`SpecError::Horizon`] if hor(φ) > `steps`, [`SpecError::Split`],
    /// [`SpecError::Tokens`].
    pub fn load(&mut self, text: &str, steps: usize) -> Result<(), SpecError> {
        self.clear();
        self.formula
            .load(text, &CHANNEL_NAMES)
            .map_err(SpecError::Parse)?;
        self.derive(steps)
    }

    /// Checks the formula against `steps` and derives the split and the tokens.
    fn derive(&mut self, steps: usize) -> Result<(), SpecError> {
        let result = (|| {
            if steps == 0 {
                return Err(SpecError::NoSteps);
            }
            if steps > MAX_STEPS {
                return Err(SpecError::TooManySteps { steps });
            }
            if self.formula.is_empty() {
                return Err(SpecError::Split(SplitError::Empty));
            }
            let horizon = self.formula.horizon(self.formula.root());
            if horizon as usize > steps {
                return Err(SpecError::Horizon { horizon, steps });
            }
            self.split = Split::of(&self.formula).map_err(SpecError::Split)?;
            // In place: a token array is kilobytes, too much for a small stack twice over.
            self.tokens.load(&self.formula).map_err(SpecError::Tokens)?;
            self.steps = steps;
            Ok(())
        })();
        if result.is_err() {
            self.clear();
        }
        result
    }

    /// Empties the spec in place (no formula-sized temporary on the stack).
    fn clear(&mut self) {
        self.formula.clear();
        self.split = Split::empty();
        self.tokens.clear();
        self.steps = 0;
    }

    /// Whether no spec is loaded.
    pub fn is_empty(&self) -> bool {
        self.steps == 0
    }

    /// The formula.
    pub fn formula(&self) -> &Formula<N> {
        &self.formula
    }

    /// Its top-level conjuncts, classified.
    pub fn split(&self) -> &Split {
        &self.split
    }

    /// Its tokens, as the models read them.
    pub fn tokens(&self) -> &SpecTokens {
        &self.tokens
    }

    /// Ticks of an episode: states `s_0 ..= s_steps`, actions `a_0 .. a_{steps-1}`.
    pub fn steps(&self) -> usize {
        self.steps
    }

    /// Samples of an episode: `steps + 1`.
    pub fn samples(&self) -> usize {
        self.steps + 1
    }

    /// The robustness of an invariant's condition at one sample (its polarity applied):
    /// positive where the invariant allows the sample. `None` for a mission conjunct.
    ///
    /// ```
    /// use pastel_rt::spec::Spec;
    /// let spec: Spec<32> = Spec::parse("G[0,30] !(x >= 4 & x <= 6) & F[0,30] x >= 8", 30).unwrap();
    /// let [wall, goal] = spec.split().conjuncts() else { unreachable!() };
    /// assert_eq!(spec.condition(wall, &[5.0, 0.0, 0.0, 0.0, 0.0, 0.0]), Some(-1.0));
    /// assert_eq!(spec.condition(wall, &[3.0, 0.0, 0.0, 0.0, 0.0, 0.0]), Some(1.0));
    /// assert_eq!(spec.condition(goal, &[3.0, 0.0, 0.0, 0.0, 0.0, 0.0]), None);
    /// ```
    pub fn condition(&self, conjunct: &Conjunct, sample: &[f64; CHANNELS]) -> Option<f64> {
        condition(&self.formula, conjunct, sample, &mut [0.0_f64; N])
    }

    /// Whether the candidate invariant `conjunct` is a **mission obligation** for an episode
    /// that starts at `first` (at rest): its window opens later and its condition fails at the
    /// first state, so it asks the robot to get somewhere (a reach-and-stay `G[25,30] R3` from
    /// outside `R3`). Every other candidate is a **safety invariant**, which the shield
    /// enforces and the judge counts as broken where it fails.
    ///
    /// ```
    /// use pastel_rt::spec::Spec;
    /// let spec: Spec<32> = Spec::parse("G[25,30] x >= 8 & G[0,30] x <= 9", 30).unwrap();
    /// let [stay, fence] = spec.split().conjuncts() else { unreachable!() };
    /// assert!(spec.is_obligation(stay, &[1.0, 1.0, 0.0, 0.0]));
    /// assert!(!spec.is_obligation(stay, &[8.5, 1.0, 0.0, 0.0]));
    /// assert!(!spec.is_obligation(fence, &[9.5, 1.0, 0.0, 0.0])); // broken at once, not an obligation
    /// ```
    pub fn is_obligation(&self, conjunct: &Conjunct, first: &[f64; STATE_DIM]) -> bool {
        let sample = [first[0], first[1], first[2], first[3], 0.0, 0.0];
        is_obligation(&self.formula, conjunct, &sample, &mut [0.0_f64; N])
    }
}

/// Robustness of every timeless node at one sample `(x, y, vx, vy, ux, uy)`, in post-order,
/// in `R` (temporal nodes, and nodes above them, are left at NaN and never read by an
/// invariant).
pub(crate) fn timeless_values<R: Real, const N: usize>(
    formula: &Formula<N>,
    sample: &[R; CHANNELS],
    out: &mut [R; N],
) {
    let nan = R::from_f64(f64::NAN);
    for (id, node) in formula.nodes() {
        let v = |c: NodeId| out[c.index()];
        out[id.index()] = match *node {
            Node::True => R::INFINITY,
            Node::False => R::NEG_INFINITY,
            Node::Predicate(ref p) => {
                // A spec's channels are the six (checked when it was made).
                let sum = formula.terms(p).iter().fold(R::ZERO, |sum, t| {
                    let x = sample.get(usize::from(t.channel)).copied().unwrap_or(nan);
                    sum + R::from_f64(t.coefficient) * x
                });
                sum - R::from_f64(p.constant)
            }
            Node::Not(c) => -v(c),
            Node::And(l, r) => min(v(l), v(r)),
            Node::Or(l, r) => max(v(l), v(r)),
            Node::Implies(l, r) => max(-v(l), v(r)),
            Node::Always(..) | Node::Eventually(..) | Node::Until(..) => nan,
        };
    }
}

/// Sound bounds on the value of every node without temporal operators over a box of samples,
/// each channel `c` anywhere in `[lo[c], hi[c]]`: interval arithmetic through the linear
/// predicates and the min / max above them. `lower` and `upper` receive them (NaN for
/// temporal nodes, and wherever a bound is NaN).
pub(crate) fn timeless_bounds<R: Real, const N: usize>(
    formula: &Formula<N>,
    (lo, hi): (&[R; CHANNELS], &[R; CHANNELS]),
    lower: &mut [R; N],
    upper: &mut [R; N],
) {
    let nan = R::from_f64(f64::NAN);
    for (id, node) in formula.nodes() {
        let b = |c: NodeId| (lower[c.index()], upper[c.index()]);
        let (a, z) = match *node {
            Node::True => (R::INFINITY, R::INFINITY),
            Node::False => (R::NEG_INFINITY, R::NEG_INFINITY),
            Node::Predicate(ref p) => {
                let c = R::from_f64(p.constant);
                formula.terms(p).iter().fold((-c, -c), |(a, z), t| {
                    let k = usize::from(t.channel);
                    let (x0, x1) = (
                        lo.get(k).copied().unwrap_or(nan),
                        hi.get(k).copied().unwrap_or(nan),
                    );
                    let w = R::from_f64(t.coefficient);
                    let (p, q) = (w * x0, w * x1);
                    (a + min(p, q), z + max(p, q))
                })
            }
            Node::Not(c) => {
                let (a, z) = b(c);
                (-z, -a)
            }
            Node::And(l, r) => {
                let ((a, z), (c, d)) = (b(l), b(r));
                (min(a, c), min(z, d))
            }
            Node::Or(l, r) => {
                let ((a, z), (c, d)) = (b(l), b(r));
                (max(a, c), max(z, d))
            }
            Node::Implies(l, r) => {
                let ((a, z), (c, d)) = (b(l), b(r));
                (max(-z, c), max(-a, d))
            }
            Node::Always(..) | Node::Eventually(..) | Node::Until(..) => (nan, nan),
        };
        lower[id.index()] = a;
        upper[id.index()] = z;
    }
}

/// Whether `v > by` (false for NaN): a condition holds by `by`.
pub(crate) fn above<R: Real>(v: R, by: R) -> bool {
    v.partial_cmp(&by) == Some(core::cmp::Ordering::Greater)
}

/// The smaller, NaN if either is (as robustness propagates a NaN predicate).
fn min<R: Real>(a: R, b: R) -> R {
    if a.is_nan() || b.is_nan() {
        a + b
    } else {
        a.min2(b)
    }
}

/// The larger, NaN if either is.
fn max<R: Real>(a: R, b: R) -> R {
    if a.is_nan() || b.is_nan() {
        a + b
    } else {
        a.max2(b)
    }
}

/// The robustness of an invariant's condition at `sample`, its polarity applied; `None` for a
/// mission conjunct.
pub(crate) fn condition<R: Real, const N: usize>(
    formula: &Formula<N>,
    conjunct: &Conjunct,
    sample: &[R; CHANNELS],
    values: &mut [R; N],
) -> Option<R> {
    if !matches!(conjunct, Conjunct::Invariant { body, .. } if body.index() < formula.len()) {
        return None;
    }
    timeless_values(formula, sample, values);
    conjunct.condition_in(values)
}

/// Whether the candidate invariant `conjunct` is a mission obligation for an episode whose
/// first sample, at rest, is `first`: its window opens later and its condition fails there
/// (a reach-and-stay `G[25,30] R3` from outside `R3`). Otherwise it is a safety invariant.
pub(crate) fn is_obligation<R: Real, const N: usize>(
    formula: &Formula<N>,
    conjunct: &Conjunct,
    first: &[R; CHANNELS],
    values: &mut [R; N],
) -> bool {
    match *conjunct {
        Conjunct::Invariant { interval, .. } if interval.lo > 0 => {
            condition(formula, conjunct, first, values).is_some_and(|v| !above(v, R::ZERO))
        }
        _ => false,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const REGIONS: &str = "let R1 = x >= 1 & x <= 3 & y >= 7 & y <= 9;
        let R2 = x >= 7 & x <= 9 & y >= 7 & y <= 9;
        let R3 = x >= 7 & x <= 9 & y >= 1 & y <= 3;
        let O1 = x >= 4 & x <= 6 & y >= 4 & y <= 6;
        let O2 = x >= 1 & x <= 2 & y >= 1 & y <= 2;";

    fn spec(text: &str) -> Spec<256> {
        Spec::parse(&std::format!("{REGIONS} {text}"), 30).unwrap()
    }

    /// An invariant's (lo, hi, negated, reads actions).
    type Shape = (u32, Option<u32>, bool, bool);

    /// (the invariants' shapes, mission count).
    fn shape(text: &str) -> (std::vec::Vec<Shape>, usize) {
        let s = spec(text);
        let inv = s
            .split()
            .invariants()
            .map(|c| match *c {
                Conjunct::Invariant {
                    interval,
                    negated,
                    reads_actions,
                    ..
                } => (interval.lo, interval.hi, negated, reads_actions),
                Conjunct::Mission { .. } => unreachable!(),
            })
            .collect();
        (inv, s.split().mission().count())
    }

    #[test]
    fn the_papers_specs_split_into_the_obstacle_and_the_mission() {
        let phi1 = "(F[0,10] R1 | F[10,20] R2) & F[20,30] R3 & G[0,30] !O1";
        assert_eq!(shape(phi1), (std::vec![(0, Some(30), false, false)], 2));
        let phi2 = "F[0,15] G[0,10] R1 & G[0,30] !O1";
        assert_eq!(shape(phi2), (std::vec![(0, Some(30), false, false)], 1));
        let phi3 = "F[0,15] (R1 & F[0,15] R2)";
        assert_eq!(shape(phi3), (std::vec![], 1));
    }

    #[test]
    fn edited_specs_split_the_same_way_without_code_changes() {
        // A second obstacle, unbounded; nested conjunctions; an action limit.
        let text = "(G !O1 & F[0,20] R2) & (G[5,30] !O2 & G[0,30] ux <= 0.3)";
        assert_eq!(
            shape(text),
            (
                std::vec![
                    (0, None, false, false),
                    (5, Some(30), false, false),
                    (0, Some(30), false, true)
                ],
                1
            )
        );
        // The mission conjunct is the F node, written second.
        let s = spec(text);
        let Conjunct::Mission { node, negated } = s.split().conjuncts()[1] else {
            panic!("{:?}", s.split().conjuncts())
        };
        assert!(!negated && matches!(s.formula().node(node), Node::Eventually(..)));
        // Temporal operators inside G make it a mission conjunct; so does a top-level `|`.
        assert_eq!(shape("G[0,27] (x >= 1 U[0,3] y >= 2)"), (std::vec![], 1));
        assert_eq!(shape("G[0,30] !O1 | G[0,30] !O2"), (std::vec![], 1));
        assert_eq!(
            shape("G[0,30] (!O1 & !O2)"),
            (std::vec![(0, Some(30), false, false)], 0)
        );
    }

    #[test]
    fn negations_are_pushed_through_the_top_level() {
        // !F ψ is G !ψ; !(A | B) is !A & !B; !(A -> B) is A & !B; !!A is A.
        assert_eq!(
            shape("!F[0,30] O1"),
            (std::vec![(0, Some(30), true, false)], 0)
        );
        assert_eq!(
            shape("!(F[0,30] O1 | F[2,9] O2)"),
            (
                std::vec![(0, Some(30), true, false), (2, Some(9), true, false)],
                0
            )
        );
        assert_eq!(
            shape("!(F[0,9] R1 -> F[0,30] O1)"),
            (std::vec![(0, Some(30), true, false)], 1)
        );
        assert_eq!(
            shape("!!G[0,30] !O1"),
            (std::vec![(0, Some(30), false, false)], 0)
        );
        // A negated G is a mission conjunct (`F !ψ`), with its polarity.
        let s = spec("!G[0,30] O1");
        let Node::Not(g) = *s.formula().node(s.formula().root()) else {
            panic!("the root is the negation")
        };
        assert_eq!(
            s.split().conjuncts(),
            &[Conjunct::Mission {
                node: g,
                negated: true
            }]
        );
    }

    #[test]
    fn too_many_conjuncts_is_an_error() {
        let many: std::vec::Vec<std::string::String> =
            (0..40).map(|i| std::format!("G[0,3] x >= {i}")).collect();
        let phi: Formula<512> = Formula::parse(&many.join(" & "), &CHANNEL_NAMES).unwrap();
        let e = Split::of(&phi).unwrap_err();
        assert_eq!(e, SplitError::TooManyConjuncts);
        assert!(e.to_string().contains("32"));
        let ok: Formula<512> = Formula::parse(&many[..32].join(" & "), &CHANNEL_NAMES).unwrap();
        assert_eq!(Split::of(&ok).unwrap().invariants().count(), 32);
    }

    #[test]
    fn a_spec_checks_its_horizon_steps_and_text() {
        let e = Spec::<64>::parse("G[0,31] x >= 1", 30).unwrap_err();
        assert_eq!(
            e,
            SpecError::Horizon {
                horizon: 31,
                steps: 30
            }
        );
        assert!(e.to_string().contains("31") && e.to_string().contains("30"));
        assert_eq!(
            Spec::<64>::parse("x >= 1", 0).unwrap_err(),
            SpecError::NoSteps
        );
        assert_eq!(
            Spec::<64>::parse("x >= 1", usize::MAX).unwrap_err(),
            SpecError::TooManySteps { steps: usize::MAX }
        );
        let Err(SpecError::Parse(p)) = Spec::<64>::parse("F[0,3] z >= 1", 30) else {
            panic!()
        };
        assert_eq!(p.offset, 7);
        // A failed load leaves the spec empty, never half of the old one.
        let mut s = Spec::<64>::parse("F[0,3] x >= 1", 30).unwrap();
        assert!(s.load("F[0,40] x >= 1", 30).is_err());
        assert!(s.is_empty() && s.formula().is_empty());
        s.load("G[0,30] ux <= 0.1", 30).unwrap();
        assert_eq!((s.steps(), s.samples()), (30, 31));
        assert!(core::error::Error::source(&SpecError::Parse(p)).is_some());
        // An empty formula is refused, not indexed.
        let e = Spec::<64>::from_formula(Formula::empty(), 30).unwrap_err();
        assert_eq!(e, SpecError::Split(SplitError::Empty));
    }
}
