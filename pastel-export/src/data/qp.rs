//! The smoothing stage: with the MILP's binaries fixed, a convex QP in `clarabel`.
//!
//! The MILP finds *which* leaves to satisfy when (which boxes to be in, which obstacle faces to
//! stay beyond), with an L1 cost that makes bang-bang controls. With those choices fixed the
//! rest is convex: the leaves switched on become plain linear constraints (still with margin
//! ρ_min, so the spec still holds), and the trajectory minimises stlpy's quadratic cost
//! Σ 0.1‖v‖² + ‖u‖², which gives smooth controls a learner can imitate.

use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettings, DefaultSolver, IPSolver, NonnegativeConeT, SolverStatus, ZeroConeT,
};

use crate::data::dynamics::Dynamics;
use crate::data::micp::Leaf;

/// Weight of ‖v‖² in the cost (‖u‖² has weight 1), as in stlpy.
pub const VELOCITY_WEIGHT: f64 = 0.1;

/// Actions (ux, uy) per sample of the smoothed trajectory, or `None` if the QP is not solved
/// to full accuracy (the caller keeps the MILP trajectory then). Inputs the program could not
/// be built from (invalid dynamics, a non-finite initial state, a leaf outside the trajectory
/// or with a non-finite coefficient) also give `None`, never a panic.
pub fn smooth(dynamics: &Dynamics, initial: [f64; 4], leaves: &[&Leaf]) -> Option<Vec<[f64; 2]>> {
    smooth_from(dynamics, initial, &[], leaves)
}

/// As [`smooth`], with the first k actions fixed to `prefix` (t = 0..k), so that the states
/// up to t = k are the prefix's own (`expert::continue_from`). The returned actions at
/// t < k are `prefix`'s, bit for bit. `None` also for a prefix longer than the horizon or with
/// a non-finite action.
pub fn smooth_from(
    dynamics: &Dynamics,
    initial: [f64; 4],
    prefix: &[[f64; 2]],
    leaves: &[&Leaf],
) -> Option<Vec<[f64; 2]>> {
    dynamics.validate().ok()?;
    // At most MAX_HORIZON + 1 once validated.
    let steps = dynamics.horizon as usize + 1;
    let k = prefix.len();
    if k >= steps || !prefix.iter().flatten().all(|a| a.is_finite()) {
        return None;
    }
    let sound = |l: &&Leaf| {
        l.bound.is_finite()
            && l.terms
                .iter()
                .all(|&(t, c, a)| t < steps && c < 6 && a.is_finite())
    };
    if !(initial.iter().all(|v| v.is_finite()) && leaves.iter().all(sound)) {
        return None;
    }
    let n = steps * 6;
    let var = |t: usize, c: usize| t * 6 + c;
    // Rows of A x + s = b: equalities (s = 0) first, then inequalities (s >= 0: A x <= b).
    let (mut rows, mut cols, mut vals, mut b) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let mut row = |entries: &[(usize, f64)], rhs: f64, b: &mut Vec<f64>| {
        let r = b.len();
        for &(c, v) in entries {
            rows.push(r);
            cols.push(c);
            vals.push(v);
        }
        b.push(rhs);
    };
    for (c, &x) in initial.iter().enumerate() {
        row(&[(var(0, c), 1.0)], x, &mut b);
    }
    for (t, action) in prefix.iter().enumerate() {
        for (c, &u) in action.iter().enumerate() {
            row(&[(var(t, c + 4), 1.0)], u, &mut b);
        }
    }
    // Dynamics rows from the runtime's A and B: state(t+1)[i] − Σ coefficient · channel(t) = 0.
    let dynamics_rows = dynamics.rows();
    for t in 0..steps - 1 {
        for (i, terms) in &dynamics_rows {
            let mut entries = vec![(var(t + 1, *i), 1.0)];
            entries.extend(terms.iter().map(|&(ch, a)| (var(t, ch), -a)));
            row(&entries, 0.0, &mut b);
        }
    }
    let equalities = b.len();
    let bounds = dynamics.channel_bounds();
    // What the prefix fixes needs no bound (it was checked by the compiler, within
    // `micp::PREFIX_TOLERANCE`, and a bound a hair off it would make the QP infeasible).
    let fixed = |t: usize, c: usize| k > 0 && if c < 4 { t <= k } else { t < k };
    for t in 0..steps {
        for (c, &(lo, hi)) in bounds.iter().enumerate() {
            if fixed(t, c) {
                continue;
            }
            row(&[(var(t, c), 1.0)], hi, &mut b);
            row(&[(var(t, c), -1.0)], -lo, &mut b);
        }
    }
    for leaf in leaves {
        // Σ a s >= bound  ⇔  −Σ a s <= −bound.
        let entries: Vec<(usize, f64)> = leaf
            .terms
            .iter()
            .map(|&(t, c, a)| (var(t, c), -a))
            .collect();
        row(&entries, -leaf.bound, &mut b);
    }
    let m = b.len();
    let a = CscMatrix::new_from_triplets(m, n, rows, cols, vals);
    // ½ xᵀ P x with P diagonal: 2·0.1 on velocities, 2 on actions.
    let (mut pi, mut pv) = (Vec::new(), Vec::new());
    for t in 0..steps {
        for (c, w) in [
            (2, VELOCITY_WEIGHT),
            (3, VELOCITY_WEIGHT),
            (4, 1.0),
            (5, 1.0),
        ] {
            pi.push(var(t, c));
            pv.push(2.0 * w);
        }
    }
    let p = CscMatrix::new_from_triplets(n, n, pi.clone(), pi, pv);
    let q = vec![0.0; n];
    let cones = [ZeroConeT(equalities), NonnegativeConeT(m - equalities)];
    let settings = DefaultSettings {
        verbose: false,
        ..DefaultSettings::default()
    };
    let mut solver = DefaultSolver::new(&p, &q, &a, &b, &cones, settings).ok()?;
    solver.solve();
    if solver.solution.status != SolverStatus::Solved {
        return None;
    }
    let x = &solver.solution.x;
    Some(
        (0..steps)
            .map(|t| {
                prefix
                    .get(t)
                    .copied()
                    .unwrap_or([x[var(t, 4)], x[var(t, 5)]])
            })
            .collect(),
    )
}
