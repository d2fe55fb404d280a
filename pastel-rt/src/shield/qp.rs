//! The closest safe action by a small convex QP (feature `qp`, `clarabel`): minimise
//! ‖u − proposal‖² over the actuator box subject to the shield's check, linearised around a
//! safe reference action (the grid's pick).
//!
//! The check rolls the next state and the braking manoeuvre after it; the QP asks every state
//! of that manoeuvre, as an affine function of `u` (its Jacobian by finite differences around
//! the reference), to keep the state bounds and the invariants open at its time. An
//! invariant's body is a boolean combination of linear predicates: the QP keeps, for every
//! `|` (and every `!` of an `&`), the branch that holds best at the reference's state, so
//! each is a set of half-spaces. The region is convex and contains the reference; where the
//! linearisation is off, the shield checks the QP's answer like any candidate and moves back
//! toward the reference until one passes.

use std::vec::Vec;

use clarabel::algebra::CscMatrix;
use clarabel::solver::{DefaultSettings, DefaultSolver, IPSolver, NonnegativeConeT, SolverStatus};
use pastel_stl::{Formula, Node, NodeId};

use crate::dynamics::DoubleIntegrator;

/// One half-space of the sample `s = (x, y, vx, vy, ux, uy)`: `a · s >= b`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct HalfSpace {
    pub a: [f64; 6],
    pub b: f64,
}

/// The half-spaces that make `node` (with `positive` polarity) hold, choosing at each
/// disjunction the branch with the larger robustness in `values` (the reference sample's);
/// `None` if a branch is the constant `false`.
pub(crate) fn linearise<const N: usize>(
    formula: &Formula<N>,
    node: NodeId,
    positive: bool,
    values: &[f64; N],
    margin: f64,
    out: &mut Vec<HalfSpace>,
) -> Option<()> {
    let v = |c: NodeId| values[c.index()];
    // The robustness of `c` under polarity `p`.
    let signed = |c: NodeId, p: bool| if p { v(c) } else { -v(c) };
    match *formula.node(node) {
        Node::True => positive.then_some(()),
        Node::False => (!positive).then_some(()),
        Node::Predicate(ref p) => {
            // Σ a·s − c > margin, or its negation.
            let sign = if positive { 1.0 } else { -1.0 };
            let mut a = [0.0; 6];
            for t in formula.terms(p) {
                *a.get_mut(usize::from(t.channel))? += sign * t.coefficient;
            }
            out.push(HalfSpace {
                a,
                b: sign * p.constant + margin,
            });
            Some(())
        }
        Node::Not(c) => linearise(formula, c, !positive, values, margin, out),
        // Both operands must hold: `&` as itself, `|` negated.
        Node::And(l, r) if positive => {
            linearise(formula, l, true, values, margin, out)?;
            linearise(formula, r, true, values, margin, out)
        }
        Node::Or(l, r) if !positive => {
            linearise(formula, l, false, values, margin, out)?;
            linearise(formula, r, false, values, margin, out)
        }
        Node::Implies(l, r) if !positive => {
            linearise(formula, l, true, values, margin, out)?;
            linearise(formula, r, false, values, margin, out)
        }
        // One operand must hold: the one that holds best at the reference.
        Node::And(l, r) | Node::Or(l, r) => {
            let c = if signed(l, positive) >= signed(r, positive) {
                l
            } else {
                r
            };
            linearise(formula, c, positive, values, margin, out)
        }
        Node::Implies(l, r) => {
            if -v(l) >= v(r) {
                linearise(formula, l, false, values, margin, out)
            } else {
                linearise(formula, r, true, values, margin, out)
            }
        }
        Node::Always(..) | Node::Eventually(..) | Node::Until(..) => None,
    }
}

/// The action closest to `target` in the actuator box that keeps every row `g · u <= r`;
/// `None` if the QP is infeasible or fails.
pub(crate) fn closest(
    dynamics: &DoubleIntegrator,
    target: &[f64; 2],
    constraints: &[([f64; 2], f64)],
) -> Option<[f64; 2]> {
    let mut rows: Vec<([f64; 2], f64)> = Vec::with_capacity(constraints.len() + 4);
    for (i, &(lo, hi)) in dynamics.action_bounds().iter().enumerate() {
        let mut e = [0.0; 2];
        e[i] = 1.0;
        rows.push((e, hi));
        rows.push((e.map(|v| -v), -lo));
    }
    rows.extend_from_slice(constraints);
    let finite = |(g, r): &([f64; 2], f64)| g.iter().all(|v| v.is_finite()) && r.is_finite();
    if !rows.iter().all(finite) || !target.iter().all(|v| v.is_finite()) {
        return None;
    }
    let (mut ri, mut ci, mut vals, mut rhs) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    for (r, (g, bound)) in rows.iter().enumerate() {
        for (c, &v) in g.iter().enumerate() {
            if v != 0.0 {
                ri.push(r);
                ci.push(c);
                vals.push(v);
            }
        }
        rhs.push(*bound);
    }
    let a = CscMatrix::new_from_triplets(rows.len(), 2, ri, ci, vals);
    let p = CscMatrix::new_from_triplets(2, 2, std::vec![0, 1], std::vec![0, 1], std::vec![1.0; 2]);
    let q = std::vec![-target[0], -target[1]];
    let cones = [NonnegativeConeT(rows.len())];
    let settings = DefaultSettings {
        verbose: false,
        ..DefaultSettings::default()
    };
    let mut solver = DefaultSolver::new(&p, &q, &a, &rhs, &cones, settings).ok()?;
    solver.solve();
    if solver.solution.status != SolverStatus::Solved {
        return None;
    }
    let u = [solver.solution.x[0], solver.solution.x[1]];
    u.iter().all(|v| v.is_finite()).then_some(u)
}
