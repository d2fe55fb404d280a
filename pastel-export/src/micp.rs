//! STL → mixed-integer program over a trajectory of the scenario's double integrator.
//!
//! Every (subformula, polarity, time) is encoded once and shared. Negation is pushed to the
//! predicates (negation normal form). Binaries sit only at the leaves: one per predicate at a
//! time, except that a conjunction of predicates (a box) shares one. Every other node is a
//! continuous `z ∈ [0, 1]`: `z ≤ z_child` for a conjunction, `z ≤ Σ z_child` for a
//! disjunction. So `z > 0` implies the subformula holds, and fixing the root to 1 makes the
//! program feasible exactly for trajectories that satisfy φ with robustness ≥ `ρ_min`.
//! Big-M constants are computed per predicate from the scenario's channel bounds.

use std::collections::HashMap;

use microlp::{ComparisonOp, OptimizationDirection, Problem, Variable};
use pastel_stl::{Node, NodeId, Predicate};

use crate::Error;
use crate::scenario::{Dynamics, SpecFormula};

/// A truth value in the program: a constant, or a variable in [0, 1].
#[derive(Clone, Copy, Debug, PartialEq)]
enum Lit {
    True,
    False,
    Var(Variable),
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
}

/// `Σ coefficient · s(t)[channel] >= bound` whenever `binary` is 1.
#[derive(Clone, Debug, PartialEq)]
pub struct Leaf {
    /// The binary that activates it.
    pub binary: Variable,
    /// `(t, channel, coefficient)`.
    pub terms: Vec<(usize, usize, f64)>,
    /// The right-hand side when active (ρ_min plus the predicate's constant).
    pub bound: f64,
}

struct Compiler<'a> {
    formula: &'a SpecFormula,
    problem: Problem,
    /// Channel variables at each time, in [`crate::scenario::CHANNELS`] order.
    signal: Vec<[Variable; 6]>,
    bounds: [(f64, f64); 6],
    rho: f64,
    last: usize,
    memo: HashMap<(NodeId, bool, usize), Lit>,
    binaries: usize,
    leaves: Vec<Leaf>,
}

/// Compiles `formula` for the trajectory starting at `initial` (x, y, vx, vy).
///
/// # Errors
/// [`Error::Unsupported`] for a negated until (not in negation normal form).
pub fn encode(
    formula: &SpecFormula,
    dynamics: &Dynamics,
    initial: [f64; 4],
    min_robustness: f64,
) -> Result<Encoding, Error> {
    let feasibility = build(formula, dynamics, initial, min_robustness, 0.0)?.problem;
    let mut encoding = build(formula, dynamics, initial, min_robustness, 1.0)?;
    encoding.feasibility = feasibility;
    Ok(encoding)
}

/// The program with `effort` × Σ|u| as its objective.
fn build(
    formula: &SpecFormula,
    dynamics: &Dynamics,
    initial: [f64; 4],
    min_robustness: f64,
    effort: f64,
) -> Result<Encoding, Error> {
    let mut problem = Problem::new(OptimizationDirection::Minimize);
    let bounds = dynamics.channel_bounds();
    let n = dynamics.horizon as usize + 1;
    let mut signal = Vec::with_capacity(n);
    for t in 0..n {
        let var = |p: &mut Problem, c: usize| {
            if t == 0 && c < 4 {
                p.add_var(0.0, (initial[c], initial[c]))
            } else {
                p.add_var(0.0, bounds[c])
            }
        };
        let s: [Variable; 6] = std::array::from_fn(|c| var(&mut problem, c));
        signal.push(s);
    }
    // Dynamics: p(t+1) = p(t) + v(t), v(t+1) = v(t) + u(t).
    for t in 0..n - 1 {
        let (now, next) = (signal[t], signal[t + 1]);
        for axis in 0..2 {
            let eq = ComparisonOp::Eq;
            problem.add_constraint(
                [(next[axis], 1.0), (now[axis], -1.0), (now[axis + 2], -1.0)],
                eq,
                0.0,
            );
            problem.add_constraint(
                [
                    (next[axis + 2], 1.0),
                    (now[axis + 2], -1.0),
                    (now[axis + 4], -1.0),
                ],
                eq,
                0.0,
            );
        }
    }
    // L1 effort: e >= |u|, minimise Σ e.
    for s in &signal {
        for u in [s[4], s[5]] {
            let e = problem.add_var(effort, (0.0, f64::INFINITY));
            problem.add_constraint([(e, 1.0), (u, -1.0)], ComparisonOp::Ge, 0.0);
            problem.add_constraint([(e, 1.0), (u, 1.0)], ComparisonOp::Ge, 0.0);
        }
    }
    let mut c = Compiler {
        formula,
        problem,
        signal,
        bounds,
        rho: min_robustness,
        last: n - 1,
        memo: HashMap::new(),
        binaries: 0,
        leaves: Vec::new(),
    };
    match c.node(formula.root(), true, 0)? {
        Lit::True => {}
        Lit::False => {
            // Unsatisfiable on this horizon whatever the trajectory: 0 = 1.
            c.problem
                .add_constraint(std::iter::empty::<(Variable, f64)>(), ComparisonOp::Eq, 1.0);
        }
        Lit::Var(z) => c.problem.add_constraint([(z, 1.0)], ComparisonOp::Eq, 1.0),
    }
    let states = c.signal.iter().map(|s| [s[0], s[1], s[2], s[3]]).collect();
    let actions = c.signal.iter().map(|s| [s[4], s[5]]).collect();
    Ok(Encoding {
        problem: c.problem,
        feasibility: Problem::new(OptimizationDirection::Minimize),
        states,
        actions,
        binaries: c.binaries,
        leaves: c.leaves,
    })
}

impl Compiler<'_> {
    /// The literal of subformula `id` (negated unless `positive`) at time `t`.
    fn node(&mut self, id: NodeId, positive: bool, t: usize) -> Result<Lit, Error> {
        if let Some(&lit) = self.memo.get(&(id, positive, t)) {
            return Ok(lit);
        }
        let lit = match *self.formula.node(id) {
            Node::True => constant(positive),
            Node::False => constant(!positive),
            Node::Not(c) => self.node(c, !positive, t)?,
            Node::Predicate(ref p) => self.predicate(p, positive, t, None),
            Node::And(..) if positive && self.is_box(id) => self.boxed(id, t),
            Node::And(l, r) | Node::Or(l, r) => {
                let conjunction = matches!(self.formula.node(id), Node::And(..)) == positive;
                let lits = [self.node(l, positive, t)?, self.node(r, positive, t)?];
                self.combine(conjunction, &lits)
            }
            Node::Implies(l, r) => {
                // a -> b = !a | b;  !(a -> b) = a & !b.
                let lits = [self.node(l, !positive, t)?, self.node(r, positive, t)?];
                self.combine(!positive, &lits)
            }
            Node::Always(iv, c) | Node::Eventually(iv, c) => {
                let conjunction = matches!(self.formula.node(id), Node::Always(..)) == positive;
                let (lo, hi) = self.window(iv.lo, iv.hi, c, t);
                let mut lits = Vec::with_capacity(hi.saturating_sub(lo) + 1);
                for t1 in lo..=hi {
                    lits.push(self.node(c, positive, t1)?);
                }
                self.combine(conjunction, &lits)
            }
            Node::Until(iv, l, r) => {
                if !positive {
                    return Err(Error::Unsupported(
                        "a negated until has no negation normal form in this dialect".into(),
                    ));
                }
                let horizon = self.formula.horizon(l).max(self.formula.horizon(r));
                let lo = t + iv.lo as usize;
                let hi = match iv.hi {
                    Some(b) => t + b as usize,
                    None => self.last - horizon as usize,
                };
                let mut options = Vec::new();
                for t1 in lo..=hi {
                    let mut lits = vec![self.node(r, true, t1)?];
                    for t2 in t..t1 {
                        lits.push(self.node(l, true, t2)?);
                    }
                    options.push(self.combine(true, &lits));
                }
                self.combine(false, &options)
            }
        };
        self.memo.insert((id, positive, t), lit);
        Ok(lit)
    }

    /// Times `[t + a, t + b]`; an unbounded window runs to the last time the child is defined.
    fn window(&self, a: u32, b: Option<u32>, child: NodeId, t: usize) -> (usize, usize) {
        let hi = match b {
            Some(b) => t + b as usize,
            None => self.last - self.formula.horizon(child) as usize,
        };
        (t + a as usize, hi)
    }

    fn binary(&mut self) -> Variable {
        self.binaries += 1;
        self.problem.add_binary_var(0.0)
    }

    /// `z = 1 ⇒ ±(a·s(t) − c) ≥ ρ`, with the tightest big-M over the channel bounds. `z` is a
    /// binary shared with other leaves (a box), or a new one. A predicate that the bounds
    /// already decide is a constant and costs no variable.
    fn predicate(&mut self, p: &Predicate, positive: bool, t: usize, z: Option<Variable>) -> Lit {
        let sign = if positive { 1.0 } else { -1.0 };
        let terms = self.formula.terms(p);
        let (mut lowest, mut highest) = (-sign * p.constant, -sign * p.constant);
        for term in terms {
            let a = sign * term.coefficient;
            let (lo, hi) = self.bounds[term.channel as usize];
            lowest += (a * lo).min(a * hi);
            highest += (a * lo).max(a * hi);
        }
        if lowest >= self.rho {
            return Lit::True;
        }
        if highest < self.rho {
            return Lit::False;
        }
        let z = z.unwrap_or_else(|| self.binary());
        // Σ a·s − c ≥ ρ − M(1 − z)  ⇔  Σ a·s − M z ≥ ρ − M + c,  M = ρ − lowest.
        let m = self.rho - lowest;
        let s = self.signal[t];
        let mut expr: Vec<(Variable, f64)> = terms
            .iter()
            .map(|term| (s[term.channel as usize], sign * term.coefficient))
            .collect();
        expr.push((z, -m));
        self.problem
            .add_constraint(expr, ComparisonOp::Ge, self.rho - m + sign * p.constant);
        self.leaves.push(Leaf {
            binary: z,
            terms: terms
                .iter()
                .map(|term| (t, term.channel as usize, sign * term.coefficient))
                .collect(),
            bound: self.rho + sign * p.constant,
        });
        Lit::Var(z)
    }

    /// A conjunction of predicates only (a box): true when every leaf is a predicate.
    fn is_box(&self, id: NodeId) -> bool {
        match *self.formula.node(id) {
            Node::Predicate(_) => true,
            Node::And(l, r) => self.is_box(l) && self.is_box(r),
            _ => false,
        }
    }

    /// One binary for the whole box at time `t`.
    fn boxed(&mut self, id: NodeId, t: usize) -> Lit {
        let mut leaves = Vec::new();
        self.leaves(id, &mut leaves);
        let mut z = None;
        for p in leaves {
            match self.predicate(&p, true, t, z) {
                Lit::False => return Lit::False,
                Lit::True => {}
                Lit::Var(v) => z = Some(v),
            }
        }
        z.map_or(Lit::True, Lit::Var)
    }

    fn leaves(&self, id: NodeId, out: &mut Vec<Predicate>) {
        match *self.formula.node(id) {
            Node::Predicate(p) => out.push(p),
            Node::And(l, r) => {
                self.leaves(l, out);
                self.leaves(r, out);
            }
            _ => {}
        }
    }

    /// A conjunction (`z ≤ each`) or disjunction (`z ≤ Σ`) of literals, folded where constant.
    fn combine(&mut self, conjunction: bool, lits: &[Lit]) -> Lit {
        let (absorbing, neutral) = if conjunction {
            (Lit::False, Lit::True)
        } else {
            (Lit::True, Lit::False)
        };
        if lits.contains(&absorbing) {
            return absorbing;
        }
        let vars: Vec<Variable> = lits
            .iter()
            .filter_map(|l| match l {
                Lit::Var(v) => Some(*v),
                _ => None,
            })
            .collect();
        match vars.as_slice() {
            [] => neutral,
            [v] => Lit::Var(*v),
            _ => {
                let z = self.problem.add_var(0.0, (0.0, 1.0));
                if conjunction {
                    for &v in &vars {
                        self.problem
                            .add_constraint([(z, 1.0), (v, -1.0)], ComparisonOp::Le, 0.0);
                    }
                } else {
                    let mut expr = vec![(z, 1.0)];
                    expr.extend(vars.iter().map(|&v| (v, -1.0)));
                    self.problem.add_constraint(expr, ComparisonOp::Le, 0.0);
                }
                Lit::Var(z)
            }
        }
    }
}

fn constant(value: bool) -> Lit {
    if value { Lit::True } else { Lit::False }
}
