//! STL → mixed-integer program over a trajectory of the scenario's double integrator.
//!
//! Every (subformula, polarity, time) is encoded once and shared. Negation is pushed to the
//! predicates (negation normal form). Binaries sit only at the leaves: one per predicate at a
//! time, except that a conjunction of predicates (a box) shares one. Every other node is a
//! continuous `z ∈ [0, 1]`: `z ≤ z_child` for a conjunction, `z ≤ Σ z_child` for a
//! disjunction. So `z > 0` implies the subformula holds, and fixing the root to 1 makes the
//! program feasible exactly for trajectories that satisfy φ with robustness ≥ `ρ_min`.
//! Big-M constants are computed per predicate from the scenario's channel bounds.
//!
//! Every construct of the dialect is encoded, in both polarities:
//! - `φ -> ψ` as `¬φ ∨ ψ` (and its negation as `φ ∧ ¬ψ`), whatever φ and ψ are;
//! - `φ U[a,b] ψ` at t as `∨_{t' ∈ [t+a, t+b]} (ψ(t') ∧ P(t'))`, where `P(t')` is φ on
//!   `[t, t'-1]` (true when empty), built as a chain `P(t'+1) = P(t') ∧ φ(t')`, so the cost is
//!   linear in the window. Its negation is the dual ("release") on the same z variables:
//!   `∧_{t'} (¬ψ(t') ∨ Q(t'))` with `Q(t')` = ¬φ somewhere on `[t, t'-1]` (false when empty);
//!   no release operator is needed in the surface syntax;
//! - unbounded windows `[a, inf]` run to the last sample where the operand is defined, as in
//!   `docs/stl.md` (the trajectory is finite, so every spec whose horizon fits is encoded);
//! - repeated operands (`R2 | R2`, which the parser stores as one node used twice) and
//!   repeated terms of a predicate are merged: every constraint row holds each variable once.
//!
//! A trajectory may start with a fixed prefix ([`encode_from`]: the states at t = 0..=k and the
//! actions at t = 0..k, as `expert::continue_from` needs). Its values are fixed through the
//! variables' bounds, and every predicate at a time where the channels it reads are fixed is
//! folded into a constant (true when it holds with the margin), so the prefix costs no binary.
//! The full-horizon program ([`encode`], k = 0) keeps the t = 0 leaves as binaries, as it
//! always did (the paper's specs take 157, 150 and 47).
//!
//! The program depends only on its inputs: the memo tables below are hash maps that are looked
//! up, never iterated, so the order of variables and rows is the formula's own.
//!
//! Two things are refused, with an error that names them: a program past [`MAX_VARIABLES`] or
//! [`MAX_NONZEROS`] ([`Error::TooLarge`]), and an undecided predicate whose range over the
//! channel bounds is not finite or wider than [`MAX_BIG_M`] ([`Error::Unsupported`], with its
//! position: such a big-M row would swamp the solver's tolerances).

use std::collections::{HashMap, HashSet};

use microlp::{ComparisonOp, OptimizationDirection, Problem, Variable};
use pastel_stl::{Caret, Interval, Node, NodeId, Predicate};

use crate::Error;
use crate::data::dynamics::{CHANNELS, Dynamics, SpecFormula};

/// Most variables one program may have (the two programs of an [`Encoding`] count apart).
pub const MAX_VARIABLES: usize = 1_000_000;

/// Most nonzero constraint coefficients one program may have (about 16 bytes each in the
/// solver, plus its factorisation).
pub const MAX_NONZEROS: usize = 2_000_000;

/// How far a fixed prefix value may lie outside its channel bounds (the QP and the solver keep
/// bounds to about 1e-8, and a verified trajectory may carry that).
pub const PREFIX_TOLERANCE: f64 = 1e-6;

/// Widest range `[min, max]` of `a·s − c` over the channel bounds that an undecided predicate
/// may span (its big-M, `ρ_min − min`, is at most that).
pub const MAX_BIG_M: f64 = 1e9;

/// A size limit of the compiler, as [`Error::TooLarge`] names it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[non_exhaustive]
pub enum Limit {
    /// [`MAX_VARIABLES`].
    Variables,
    /// [`MAX_NONZEROS`].
    Nonzeros,
}

impl Limit {
    /// The limit's value.
    pub fn max(self) -> usize {
        match self {
            Limit::Variables => MAX_VARIABLES,
            Limit::Nonzeros => MAX_NONZEROS,
        }
    }
}

impl std::fmt::Display for Limit {
    /// What it counts: `variables`, `constraint coefficients`.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Limit::Variables => "variables",
            Limit::Nonzeros => "constraint coefficients",
        })
    }
}

/// A truth value in the program: a constant, or a variable in [0, 1].
#[derive(Clone, Copy, Debug, PartialEq)]
enum Lit {
    True,
    False,
    Var(Variable),
}

/// Size of a compiled program.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Size {
    /// Variables (continuous and binary).
    pub variables: usize,
    /// Constraint rows.
    pub constraints: usize,
    /// Nonzero coefficients over all rows.
    pub nonzeros: usize,
}

/// The compiled program and the variables a solution is read from.
pub struct Encoding {
    /// The MILP: minimise the L1 control effort Σ |u|.
    pub problem: Problem,
    /// The same program with a zero objective: any feasible point (a warm start for
    /// `problem`; its variables are the same, in the same order).
    pub feasibility: Problem,
    /// (x, y, vx, vy) at t = 0..=H.
    pub states: Vec<[Variable; 4]>,
    /// (ux, uy) at t = 0..=H.
    pub actions: Vec<[Variable; 2]>,
    /// Binary variables created.
    pub binaries: usize,
    /// Every leaf inequality and the binary that switches it on: with the binaries fixed, the
    /// ones switched on are all a trajectory needs to satisfy φ (the smoothing QP uses them).
    pub leaves: Vec<Leaf>,
    /// `Some(value)` when the channel bounds alone decide φ with the margin: `Some(false)`
    /// means that no trajectory within the bounds satisfies it (the program is infeasible by
    /// construction), `Some(true)` that every one does.
    pub constant: Option<bool>,
    /// Size of `problem`.
    pub size: Size,
}

/// `Σ coefficient · s(t)[channel] >= bound` whenever `binary` is 1.
#[derive(Clone, Debug, PartialEq)]
pub struct Leaf {
    /// The binary that activates it.
    pub binary: Variable,
    /// `(t, channel, coefficient)`, one per channel read (repeated channels merged).
    pub terms: Vec<(usize, usize, f64)>,
    /// The right-hand side when active (ρ_min plus the predicate's constant).
    pub bound: f64,
}

/// A predicate in one polarity, against the channel bounds.
enum Row {
    /// The bounds decide it.
    Constant(bool),
    /// `Σ coefficients · s ≥ bound` when active; `big_m` relaxes it when not.
    Open {
        coefficients: [f64; 6],
        bound: f64,
        big_m: f64,
    },
}

struct Compiler<'a> {
    formula: &'a SpecFormula,
    /// The spec's text, for carets in errors (absent: byte offsets only).
    source: Option<&'a str>,
    problem: Problem,
    /// Channel variables at each time, in [`crate::data::scenario::CHANNELS`] order.
    signal: Vec<[Variable; 6]>,
    /// `[lo, hi]` of each channel at each time: the channel bounds, or the value where the
    /// prefix fixes it (predicates there fold into constants).
    bounds: Vec<[(f64, f64); 6]>,
    rho: f64,
    last: usize,
    /// Looked up, never iterated (so no hash order reaches the program).
    memo: HashMap<(NodeId, bool, usize), Lit>,
    /// Looked up, never iterated.
    boxes: HashMap<NodeId, bool>,
    binaries: usize,
    leaves: Vec<Leaf>,
    size: Size,
}

/// What the compiler may decide before the solver runs, beyond the channel bounds.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Presolve {
    /// The structural program: a fixed prefix of k ≥ 1 steps is folded (its predicates become
    /// constants), every later leaf is a binary. With k = 0 the t = 0 leaves stay binaries too,
    /// as they always have (the paper's specs take 157, 150 and 47).
    #[default]
    Structural,
    /// Also reachability: from the last fixed state, each later state lies within what the
    /// speed and acceleration bounds allow (|v| grows by at most `max_accel` a step, the
    /// position by at most |v|). Those intervals bound the state variables and decide every
    /// predicate they settle, and the big-M of the rest is computed over them. Exact: every
    /// trajectory of the program lies within them. The expert solves with it.
    Reach,
}

/// Compiles `formula` for the trajectory starting at `initial` (x, y, vx, vy).
///
/// # Errors
/// [`Error::Scenario`] if `dynamics` is invalid; [`Error::Input`] if the formula's horizon
/// exceeds it, `initial` is not finite and within the bounds or `min_robustness` is not
/// finite; [`Error::Unsupported`] for a predicate with no usable big-M; [`Error::TooLarge`]
/// past the size limits.
pub fn encode(
    formula: &SpecFormula,
    dynamics: &Dynamics,
    initial: [f64; 4],
    min_robustness: f64,
) -> Result<Encoding, Error> {
    let structural = Presolve::Structural;
    encode_in(
        formula,
        None,
        dynamics,
        &[initial],
        &[],
        min_robustness,
        structural,
    )
}

/// Compiles `formula` for the trajectory whose first k + 1 states (`states`, t = 0..=k) and
/// first k actions (`actions`, t = 0..k) are fixed; the rest is free. With k = 0 and
/// [`Presolve::Structural`] this is [`encode`]. Every predicate at a time where the prefix (or,
/// with [`Presolve::Reach`], reachability) fixes the channels it reads is decided with the
/// margin at compile time, to [`PREFIX_TOLERANCE`] as the verifier decides it, so
/// [`Encoding::constant`] is `Some(false)` when the prefix alone rules φ out.
///
/// # Errors
/// As [`encode`], and [`Error::Input`] for a prefix that is not k + 1 states and k ≤
/// horizon actions, holds a non-finite value or one more than [`PREFIX_TOLERANCE`] outside
/// its bounds, or whose states do not follow from the one before through the dynamics (to
/// [`PREFIX_TOLERANCE`]).
pub fn encode_from(
    formula: &SpecFormula,
    dynamics: &Dynamics,
    states: &[[f64; 4]],
    actions: &[[f64; 2]],
    min_robustness: f64,
    presolve: Presolve,
) -> Result<Encoding, Error> {
    encode_in(
        formula,
        None,
        dynamics,
        states,
        actions,
        min_robustness,
        presolve,
    )
}

/// As [`encode_from`], with the spec's text for carets in errors.
pub(crate) fn encode_in(
    formula: &SpecFormula,
    source: Option<&str>,
    dynamics: &Dynamics,
    states: &[[f64; 4]],
    actions: &[[f64; 2]],
    min_robustness: f64,
    presolve: Presolve,
) -> Result<Encoding, Error> {
    let prefix = Prefix {
        states,
        actions,
        presolve,
    };
    let feasibility = build(formula, source, dynamics, prefix, min_robustness, 0.0)?.problem;
    let mut encoding = build(formula, source, dynamics, prefix, min_robustness, 1.0)?;
    encoding.feasibility = feasibility;
    Ok(encoding)
}

/// The fixed start of a trajectory: states at t = 0..=k, actions at t = 0..k; and what else
/// may be decided before solving.
#[derive(Clone, Copy)]
struct Prefix<'a> {
    states: &'a [[f64; 4]],
    actions: &'a [[f64; 2]],
    presolve: Presolve,
}

/// Checks what the compiler assumes of its inputs, so that nothing below can panic or
/// produce a non-finite coefficient.
fn check_inputs(
    formula: &SpecFormula,
    dynamics: &Dynamics,
    prefix: Prefix<'_>,
    min_robustness: f64,
) -> Result<(), Error> {
    dynamics.validate()?;
    let h = formula.horizon(formula.root());
    if h > dynamics.horizon {
        return Err(Error::input(
            "formula",
            format!("horizon {h} > dynamics.horizon = {}", dynamics.horizon),
        ));
    }
    let Prefix {
        states, actions, ..
    } = prefix;
    let Some(initial) = states.first() else {
        return Err(Error::input(
            "prefix",
            "no state; give at least the initial one",
        ));
    };
    if actions.len() + 1 != states.len() || actions.len() > dynamics.horizon as usize {
        return Err(Error::input(
            "prefix",
            format!(
                "{} states and {} actions; need k + 1 states and k actions, with k <= \
                 dynamics.horizon = {}",
                states.len(),
                actions.len(),
                dynamics.horizon
            ),
        ));
    }
    let bounds = dynamics.channel_bounds();
    for (c, &v) in initial.iter().enumerate() {
        let (lo, hi) = bounds[c];
        if !(v.is_finite() && lo <= v && v <= hi) {
            return Err(Error::input(
                "initial state",
                format!(
                    "{} = {v:?} is not finite and within [{lo:?}, {hi:?}]",
                    CHANNELS[c]
                ),
            ));
        }
    }
    let tol = PREFIX_TOLERANCE;
    let within = |what: &str, t: usize, c: usize, v: f64| {
        let (lo, hi) = bounds[c];
        if v.is_finite() && lo - tol <= v && v <= hi + tol {
            Ok(())
        } else {
            Err(Error::input(
                format!("prefix {what} at t = {t}"),
                format!(
                    "{} = {v:?} is not finite and within [{lo:?}, {hi:?}] (± {tol:e})",
                    CHANNELS[c]
                ),
            ))
        }
    };
    for (t, (pair, action)) in states.windows(2).zip(actions).enumerate() {
        for (c, &v) in action.iter().enumerate() {
            within("action", t, c + 4, v)?;
        }
        for (c, &v) in pair[1].iter().enumerate() {
            within("state", t + 1, c, v)?;
        }
        let next = dynamics.step(pair[0], *action);
        if let Some(c) = (0..4).find(|&c| (next[c] - pair[1][c]).abs() > tol) {
            return Err(Error::input(
                format!("prefix state at t = {}", t + 1),
                format!(
                    "{} = {:?}, but the dynamics give {:?} from the state and action at t = {t}",
                    CHANNELS[c], pair[1][c], next[c]
                ),
            ));
        }
    }
    if !min_robustness.is_finite() {
        return Err(Error::input(
            "min_robustness",
            format!("{min_robustness:?} is not finite"),
        ));
    }
    Ok(())
}

/// The program with `effort` × Σ|u| as its objective.
fn build(
    formula: &SpecFormula,
    source: Option<&str>,
    dynamics: &Dynamics,
    prefix: Prefix<'_>,
    min_robustness: f64,
    effort: f64,
) -> Result<Encoding, Error> {
    check_inputs(formula, dynamics, prefix, min_robustness)?;
    // At most MAX_HORIZON + 1 (validated above): no overflow, even with a 32-bit usize.
    let n = dynamics.horizon as usize + 1;
    let channel_bounds = dynamics.channel_bounds();
    // k fixed steps: states at 0..=k, actions at 0..k (k <= horizon, checked).
    let k = prefix.actions.len();
    let fixed = |t: usize, ch: usize| -> Option<f64> {
        if ch < 4 {
            prefix.states.get(t).map(|s| s[ch])
        } else {
            prefix.actions.get(t).map(|a| a[ch - 4])
        }
    };
    // Predicates fold where the prefix fixes their channels; the structural full-horizon
    // program (k = 0) keeps its t = 0 leaves as binaries, as it always has.
    let reach = prefix.presolve == Presolve::Reach;
    let mut bounds: Vec<[(f64, f64); 6]> = (0..n)
        .map(|t| {
            let mut b = channel_bounds;
            for (ch, range) in b.iter_mut().enumerate() {
                if let Some(v) = fixed(t, ch).filter(|_| k > 0 || reach) {
                    *range = (v, v);
                }
            }
            b
        })
        .collect();
    if reach {
        reachable(dynamics, prefix.states[k], k, &mut bounds);
    }
    let mut c = Compiler {
        formula,
        source,
        problem: Problem::new(OptimizationDirection::Minimize),
        signal: Vec::with_capacity(n),
        bounds: Vec::new(),
        rho: min_robustness,
        last: n - 1,
        memo: HashMap::new(),
        boxes: HashMap::new(),
        binaries: 0,
        leaves: Vec::new(),
        size: Size::default(),
    };
    // A spec that reads the actions sees zero at the last sample: the solver may not use it.
    // (One that does not read them is left as it was: the effort term keeps the last action at
    // zero anyway, and the solver's search, hence the committed data, stays the same.)
    let pin_last = formula.channels_read() > 4;
    for (t, reachable) in bounds.iter().enumerate() {
        let mut s = Vec::with_capacity(6);
        for (ch, &range) in channel_bounds.iter().enumerate() {
            // The prefix's values, or (with reachability) the reachable interval; the last
            // sample takes no action (`pastel_rt::signal`: its action channels read zero).
            let range = if reach { reachable[ch] } else { range };
            let range = fixed(t, ch).map_or(range, |v| (v, v));
            let range = if pin_last && t + 1 == n && ch >= 4 {
                (0.0, 0.0)
            } else {
                range
            };
            s.push(c.var(0.0, range)?);
        }
        c.signal.push([s[0], s[1], s[2], s[3], s[4], s[5]]);
    }
    c.bounds = bounds;
    // Dynamics: state(t+1)[i] = Σ A[i][j] state(t)[j] + Σ B[i][k] u(t)[k] (for the double
    // integrator p(t+1) = p(t) + v(t), v(t+1) = v(t) + u(t)); the prefix's own steps (every
    // variable fixed, consistency checked above) need no row.
    let rows = dynamics.rows();
    for t in k..n - 1 {
        let (now, next) = (c.signal[t], c.signal[t + 1]);
        for (i, terms) in &rows {
            let row =
                std::iter::once((next[*i], 1.0)).chain(terms.iter().map(|&(ch, a)| (now[ch], -a)));
            c.row(row, ComparisonOp::Eq, 0.0)?;
        }
    }
    // L1 effort: e >= |u|, minimise Σ e (the prefix's fixed actions are a constant).
    for t in k..n {
        let s = c.signal[t];
        for u in [s[4], s[5]] {
            let e = c.var(effort, (0.0, f64::INFINITY))?;
            c.row([(e, 1.0), (u, -1.0)], ComparisonOp::Ge, 0.0)?;
            c.row([(e, 1.0), (u, 1.0)], ComparisonOp::Ge, 0.0)?;
        }
    }
    let constant = match c.node(formula.root(), true, 0)? {
        Lit::True => Some(true),
        Lit::False => {
            // Unsatisfiable within the bounds whatever the trajectory: a variable fixed to 0
            // that must be 1.
            let never = c.var(0.0, (0.0, 0.0))?;
            c.row([(never, 1.0)], ComparisonOp::Eq, 1.0)?;
            Some(false)
        }
        Lit::Var(z) => {
            c.row([(z, 1.0)], ComparisonOp::Eq, 1.0)?;
            None
        }
    };
    let states = c.signal.iter().map(|s| [s[0], s[1], s[2], s[3]]).collect();
    let actions = c.signal.iter().map(|s| [s[4], s[5]]).collect();
    Ok(Encoding {
        problem: c.problem,
        feasibility: Problem::new(OptimizationDirection::Minimize),
        states,
        actions,
        binaries: c.binaries,
        leaves: c.leaves,
        constant,
        size: c.size,
    })
}

/// Narrows `bounds` at t > k to the states reachable from `start` (the state at k): per axis,
/// v(t) within v(k) ± max_accel·(t − k) and ±max_speed, p(t) within p(k) plus the sum of those
/// velocity intervals over [k, t − 1], and the workspace. Every trajectory of the program lies
/// within them (they follow from the dynamics rows and the variables' bounds).
fn reachable(dynamics: &Dynamics, start: [f64; 4], k: usize, bounds: &mut [[(f64, f64); 6]]) {
    let (vmax, umax) = (dynamics.max_speed, dynamics.max_accel);
    let channel = dynamics.channel_bounds();
    for axis in 0..2 {
        let (mut plo, mut phi) = (start[axis], start[axis]);
        let (mut vlo, mut vhi) = (start[axis + 2], start[axis + 2]);
        for b in bounds.iter_mut().skip(k + 1) {
            plo += vlo;
            phi += vhi;
            vlo = (vlo - umax).max(-vmax);
            vhi = (vhi + umax).min(vmax);
            // Within the workspace; an interval that leaves it entirely (a prefix already off
            // its edge) collapses onto the edge, and the dynamics rows make that infeasible.
            let (wlo, whi) = channel[axis];
            b[axis] = (plo.clamp(wlo, whi), phi.clamp(wlo, whi));
            b[axis + 2] = (vlo, vhi);
        }
    }
}

impl Compiler<'_> {
    /// The literal of subformula `id` (negated unless `positive`) at time `t`.
    ///
    /// Recursion follows the formula's nesting, which the parser bounds
    /// ([`pastel_stl::MAX_NESTING`]); time windows are loops.
    fn node(&mut self, id: NodeId, positive: bool, t: usize) -> Result<Lit, Error> {
        if let Some(&lit) = self.memo.get(&(id, positive, t)) {
            return Ok(lit);
        }
        let lit = match *self.formula.node(id) {
            Node::True => constant(positive),
            Node::False => constant(!positive),
            Node::Not(c) => self.node(c, !positive, t)?,
            Node::Predicate(ref p) => match self.row_of(id, p, positive, t)? {
                Row::Constant(value) => constant(value),
                open => {
                    let z = self.binary()?;
                    self.activate(&open, t, z)?;
                    Lit::Var(z)
                }
            },
            Node::And(..) | Node::Or(..) => self.junction(id, positive, t)?,
            Node::Implies(l, r) => {
                // a -> b = !a | b;  !(a -> b) = a & !b.
                let lits = [self.node(l, !positive, t)?, self.node(r, positive, t)?];
                self.combine(!positive, &lits)?
            }
            Node::Always(iv, c) | Node::Eventually(iv, c) => {
                let conjunction = matches!(self.formula.node(id), Node::Always(..)) == positive;
                let (lo, hi) = self.window(iv, self.formula.horizon(c), t)?;
                let absorbing = constant(!conjunction);
                let mut lits = Vec::with_capacity(hi - lo + 1);
                for t1 in lo..=hi {
                    let lit = self.node(c, positive, t1)?;
                    if lit == absorbing {
                        lits.clear();
                        lits.push(lit);
                        break;
                    }
                    lits.push(lit);
                }
                self.combine(conjunction, &lits)?
            }
            Node::Until(iv, l, r) => self.until(iv, l, r, positive, t)?,
        };
        self.memo.insert((id, positive, t), lit);
        Ok(lit)
    }

    /// Whether `id` is a conjunction (`Some(true)`) or a disjunction (`Some(false)`) and its
    /// operands. The one place that knows how `And` and `Or` hold their children.
    fn operands(&self, id: NodeId) -> Option<(bool, Vec<NodeId>)> {
        match *self.formula.node(id) {
            Node::And(l, r) => Some((true, vec![l, r])),
            Node::Or(l, r) => Some((false, vec![l, r])),
            _ => None,
        }
    }

    /// An n-ary conjunction or disjunction in polarity `positive` at `t`; a positive
    /// conjunction of predicates only is a box with one binary.
    fn junction(&mut self, id: NodeId, positive: bool, t: usize) -> Result<Lit, Error> {
        let Some((and, operands)) = self.operands(id) else {
            let node = format!("node {:?}", self.formula.node(id));
            return Err(self.refuse_as(id, node, "is not a conjunction or disjunction"));
        };
        if and && positive && self.is_box(id) {
            return self.boxed(id, t);
        }
        let conjunction = and == positive;
        let absorbing = constant(!conjunction);
        let mut lits = Vec::with_capacity(operands.len());
        for c in operands {
            let lit = self.node(c, positive, t)?;
            if lit == absorbing {
                return Ok(lit);
            }
            lits.push(lit);
        }
        self.combine(conjunction, &lits)
    }

    /// `φ U[a,b] ψ` (or its negation) at `t`, with the prefix chain of the module docs.
    fn until(
        &mut self,
        iv: Interval,
        l: NodeId,
        r: NodeId,
        positive: bool,
        t: usize,
    ) -> Result<Lit, Error> {
        let child = self.formula.horizon(l).max(self.formula.horizon(r));
        let (lo, hi) = self.window(iv, child, t)?;
        // Positive: prefix = φ on [t, next - 1] (∧, true when empty); options are ∨-ed.
        // Negative: prefix = ¬φ somewhere on [t, next - 1] (∨, false when empty); clauses ∧-ed.
        let mut prefix = constant(positive);
        let mut next = t;
        let mut parts = Vec::with_capacity(hi - lo + 1);
        for t1 in lo..=hi {
            while next < t1 {
                let phi = self.node(l, positive, next)?;
                prefix = self.combine(positive, &[prefix, phi])?;
                next += 1;
            }
            if prefix == constant(!positive) {
                // Every later option is false (positive) or clause true (negative).
                break;
            }
            let psi = self.node(r, positive, t1)?;
            parts.push(self.combine(positive, &[psi, prefix])?);
        }
        self.combine(!positive, &parts)
    }

    /// Times `[t + a, t + b]`; an unbounded window runs to the last time the operand (of
    /// horizon `child`) is defined.
    fn window(&self, iv: Interval, child: u32, t: usize) -> Result<(usize, usize), Error> {
        let lo = t.checked_add(iv.lo as usize);
        let hi = match iv.hi {
            Some(b) => t.checked_add(b as usize),
            None => self.last.checked_sub(child as usize),
        };
        match (lo, hi) {
            (Some(lo), Some(hi)) if lo <= hi && hi <= self.last => Ok((lo, hi)),
            _ => Err(Error::input(
                "formula",
                format!(
                    "a window at t = {t} leaves the trajectory of {} samples",
                    self.last + 1
                ),
            )),
        }
    }

    fn var(&mut self, cost: f64, range: (f64, f64)) -> Result<Variable, Error> {
        self.size.variables += 1;
        if self.size.variables > MAX_VARIABLES {
            return Err(self.too_large(Limit::Variables));
        }
        Ok(self.problem.add_var(cost, range))
    }

    fn binary(&mut self) -> Result<Variable, Error> {
        self.size.variables += 1;
        if self.size.variables > MAX_VARIABLES {
            return Err(self.too_large(Limit::Variables));
        }
        self.binaries += 1;
        Ok(self.problem.add_binary_var(0.0))
    }

    /// Adds `Σ a·v op rhs`, each variable once (repeated ones are merged by summing their
    /// coefficients; `microlp` refuses a row with a repeated variable).
    fn row(
        &mut self,
        terms: impl IntoIterator<Item = (Variable, f64)>,
        op: ComparisonOp,
        rhs: f64,
    ) -> Result<(), Error> {
        let mut terms: Vec<(Variable, f64)> = terms.into_iter().collect();
        // The solver sorts each row by variable anyway: sorting here costs nothing in meaning.
        terms.sort_by_key(|&(v, _)| v.idx());
        let mut merged: Vec<(Variable, f64)> = Vec::with_capacity(terms.len());
        for (v, a) in terms {
            match merged.last_mut() {
                Some((w, b)) if *w == v => *b += a,
                _ => merged.push((v, a)),
            }
        }
        merged.retain(|&(_, a)| a != 0.0);
        if !rhs.is_finite() || merged.iter().any(|&(_, a)| !a.is_finite()) {
            return Err(Error::Unsupported {
                construct: "a constraint".into(),
                at: None,
                reason: format!("has a non-finite coefficient or bound ({merged:?} vs {rhs})"),
                caret: None,
            });
        }
        self.size.constraints += 1;
        self.size.nonzeros += merged.len();
        if self.size.nonzeros > MAX_NONZEROS {
            return Err(self.too_large(Limit::Nonzeros));
        }
        self.problem.add_constraint(merged, op, rhs);
        Ok(())
    }

    /// An error about the predicate at `id`: its byte offset, `what`, then a caret under it
    /// in the spec's text when the compiler has it.
    fn refuse(&self, id: NodeId, what: &str) -> Error {
        self.refuse_as(id, "the predicate".into(), what)
    }

    /// [`Error::Unsupported`] for `construct` at `id`, with a caret when the compiler has the
    /// spec's text.
    fn refuse_as(&self, id: NodeId, construct: String, reason: &str) -> Error {
        let offset = self.formula.offset(id);
        Error::Unsupported {
            construct,
            at: Some(offset),
            reason: reason.into(),
            caret: self
                .source
                .map(|text| Caret::new(text, offset, 1).to_string()),
        }
    }

    /// [`Error::TooLarge`] for `limit` over this trajectory.
    fn too_large(&self, limit: Limit) -> Error {
        Error::TooLarge {
            limit,
            max: limit.max(),
            samples: self.last + 1,
        }
    }

    /// Predicate `p` (node `id`) in polarity `positive` at time `t`: decided by the bounds
    /// there, or the row `±(a·s − c) ≥ ρ` with the tightest big-M over them. Terms on the
    /// same channel are merged first.
    fn row_of(&self, id: NodeId, p: &Predicate, positive: bool, t: usize) -> Result<Row, Error> {
        let sign = if positive { 1.0 } else { -1.0 };
        let mut coefficients = [0.0f64; 6];
        for term in self.formula.terms(p) {
            let Some(slot) = coefficients.get_mut(term.channel as usize) else {
                let what = format!("reads channel {}, not one of {CHANNELS:?}", term.channel);
                return Err(self.refuse(id, &what));
            };
            *slot += sign * term.coefficient;
        }
        let c = sign * p.constant;
        let (mut lowest, mut highest) = (-c, -c);
        for (channel, &a) in coefficients.iter().enumerate() {
            if a != 0.0 {
                let (lo, hi) = self.bounds[t][channel];
                lowest += (a * lo).min(a * hi);
                highest += (a * lo).max(a * hi);
            }
        }
        if !(lowest.is_finite()
            && highest.is_finite()
            && coefficients.iter().all(|a| a.is_finite()))
        {
            let what = format!(
                "ranges over [{lowest:e}, {highest:e}] on the channel bounds: not finite, so it \
                 has no big-M"
            );
            return Err(self.refuse(id, &what));
        }
        // A predicate the prefix fixes is decided as the verifier decides it: it holds when it
        // reaches the margin within PREFIX_TOLERANCE (a verified trajectory may sit a hair
        // below it), so that continuing a verified trajectory from its own prefix is feasible.
        let reads = || coefficients.iter().enumerate().filter(|&(_, &a)| a != 0.0);
        let decided = reads().next().is_some()
            && reads().all(|(channel, _)| {
                let (lo, hi) = self.bounds[t][channel];
                lo == hi
            });
        let slack = if decided { PREFIX_TOLERANCE } else { 0.0 };
        if lowest >= self.rho - slack {
            return Ok(Row::Constant(true));
        }
        if highest < self.rho - slack {
            return Ok(Row::Constant(false));
        }
        // Σ a·s − c ≥ ρ − M(1 − z)  ⇔  Σ a·s − M z ≥ ρ − M + c,  M = ρ − lowest ≤ the range.
        let big_m = self.rho - lowest;
        let range = highest - lowest;
        if range.is_nan() || big_m.is_nan() || range > MAX_BIG_M || big_m > MAX_BIG_M {
            let what = format!(
                "ranges over [{lowest:e}, {highest:e}] on the channel bounds, wider than \
                 {MAX_BIG_M:e}: its big-M row would swamp the solver's tolerances"
            );
            return Err(self.refuse(id, &what));
        }
        Ok(Row::Open {
            coefficients,
            bound: self.rho + c,
            big_m,
        })
    }

    /// `z = 1 ⇒ row(t)`; records the leaf for the smoothing stage.
    fn activate(&mut self, row: &Row, t: usize, z: Variable) -> Result<(), Error> {
        let Row::Open {
            coefficients,
            bound,
            big_m,
        } = *row
        else {
            return Ok(());
        };
        let s = self.signal[t];
        let read = || {
            coefficients
                .iter()
                .enumerate()
                .filter(|&(_, &a)| a != 0.0)
                .map(|(channel, &a)| (channel, a))
        };
        let expr: Vec<(Variable, f64)> = read()
            .map(|(channel, a)| (s[channel], a))
            .chain([(z, -big_m)])
            .collect();
        self.row(expr, ComparisonOp::Ge, bound - big_m)?;
        self.leaves.push(Leaf {
            binary: z,
            terms: read().map(|(channel, a)| (t, channel, a)).collect(),
            bound,
        });
        Ok(())
    }

    /// A conjunction of predicates only (a box): true when every leaf is a predicate.
    fn is_box(&mut self, id: NodeId) -> bool {
        if let Some(&known) = self.boxes.get(&id) {
            return known;
        }
        let answer = match self.operands(id) {
            Some((true, operands)) => operands
                .into_iter()
                .all(|c| matches!(self.formula.node(c), Node::Predicate(_)) || self.is_box(c)),
            _ => false,
        };
        self.boxes.insert(id, answer);
        answer
    }

    /// The predicates of a box, each once, in the order written. Every node is visited once:
    /// `let`s make the formula a DAG (`let b2 = b1 & b1; let b3 = b2 & b2; …`), whose paths
    /// can be exponentially many.
    fn box_leaves(&self, id: NodeId, seen: &mut HashSet<NodeId>, out: &mut Vec<NodeId>) {
        if !seen.insert(id) {
            return;
        }
        if matches!(self.formula.node(id), Node::Predicate(_)) {
            out.push(id);
        } else if let Some((true, operands)) = self.operands(id) {
            for c in operands {
                self.box_leaves(c, seen, out);
            }
        }
    }

    /// One binary for the whole box at time `t` (none if the bounds decide it).
    fn boxed(&mut self, id: NodeId, t: usize) -> Result<Lit, Error> {
        let mut ids = Vec::new();
        self.box_leaves(id, &mut HashSet::new(), &mut ids);
        let mut open = Vec::with_capacity(ids.len());
        for leaf in ids {
            if let Node::Predicate(p) = *self.formula.node(leaf) {
                match self.row_of(leaf, &p, true, t)? {
                    Row::Constant(false) => return Ok(Lit::False),
                    Row::Constant(true) => {}
                    row => open.push(row),
                }
            }
        }
        if open.is_empty() {
            return Ok(Lit::True);
        }
        let z = self.binary()?;
        for row in &open {
            self.activate(row, t, z)?;
        }
        Ok(Lit::Var(z))
    }

    /// A conjunction (`z ≤ each`) or disjunction (`z ≤ Σ`) of literals, folded where constant;
    /// a literal repeated among them counts once.
    fn combine(&mut self, conjunction: bool, lits: &[Lit]) -> Result<Lit, Error> {
        let (absorbing, neutral) = if conjunction {
            (Lit::False, Lit::True)
        } else {
            (Lit::True, Lit::False)
        };
        if lits.contains(&absorbing) {
            return Ok(absorbing);
        }
        let mut seen = HashSet::new();
        let vars: Vec<Variable> = lits
            .iter()
            .filter_map(|l| match l {
                Lit::Var(v) => Some(*v),
                _ => None,
            })
            .filter(|v| seen.insert(v.idx()))
            .collect();
        match vars.as_slice() {
            [] => Ok(neutral),
            [v] => Ok(Lit::Var(*v)),
            _ => {
                let z = self.var(0.0, (0.0, 1.0))?;
                if conjunction {
                    for &v in &vars {
                        self.row([(z, 1.0), (v, -1.0)], ComparisonOp::Le, 0.0)?;
                    }
                } else {
                    let expr: Vec<(Variable, f64)> = std::iter::once((z, 1.0))
                        .chain(vars.iter().map(|&v| (v, -1.0)))
                        .collect();
                    self.row(expr, ComparisonOp::Le, 0.0)?;
                }
                Ok(Lit::Var(z))
            }
        }
    }
}

fn constant(value: bool) -> Lit {
    if value { Lit::True } else { Lit::False }
}
