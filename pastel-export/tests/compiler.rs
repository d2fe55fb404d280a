//! The MICP compiler against the evaluator, on formulas nobody wrote by hand.
//!
//! Random bounded formulas over the planar signal (`x, y, vx, vy, ux, uy`), with every operator
//! of the dialect in both polarities (negated until and implications of temporal formulas
//! included), repeated operands and repeated predicate terms, are compiled and solved. Every
//! solution, and its QP-smoothed version, is re-simulated and must have ρ(φ, 0) ≥ ρ_min − 1e-6
//! by `pastel-stl` (soundness). When random in-bounds trajectories show that φ can be satisfied
//! with room to spare, the solver must not prove the program infeasible (completeness).

use std::cell::Cell;
use std::time::Duration;

use pastel_export::data::expert::{self, Cost, Microlp, Solver};
use pastel_export::data::micp;
use pastel_export::data::qp;
use pastel_export::data::scenario::{CHANNELS, Dynamics, Region, Scenario, SpecFormula};
use pastel_stl::{Formula, Trace, robustness};
use proptest::prelude::*;
use proptest::test_runner::{Config, TestRunner};
use rand::{Rng, SeedableRng};

fn number(lo: i32, hi: i32, step: f64) -> impl Strategy<Value = f64> {
    (lo..=hi).prop_map(move |k| f64::from(k) * step)
}

/// A predicate over the planar channels, with constants where the bounds make it undecided
/// (mostly), or decided (sometimes), and repeated terms.
fn predicate() -> impl Strategy<Value = String> {
    let op = prop_oneof![Just(">"), Just(">="), Just("<"), Just("<=")];
    let position = prop_oneof![Just("x"), Just("y")];
    let rate = prop_oneof![Just("vx"), Just("vy"), Just("ux"), Just("uy")];
    prop_oneof![
        4 => (position.clone(), op.clone(), number(-1, 22, 0.5))
            .prop_map(|(c, o, k)| format!("{c} {o} {k}")),
        2 => (rate, op.clone(), number(-3, 3, 0.25)).prop_map(|(c, o, k)| format!("{c} {o} {k}")),
        1 => (position.clone(), op.clone(), number(0, 40, 0.5))
            .prop_map(|(c, o, k)| format!("{c} + {c} {o} {k}")),
        1 => (op.clone(), number(0, 40, 0.5)).prop_map(|(o, k)| format!("x + 0.5*y - vx {o} {k}")),
        1 => (position, op).prop_map(|(c, o)| format!("{c} - {c} + 2 {o} 1")),
        2 => (number(0, 16, 0.5), number(0, 16, 0.5), number(2, 8, 0.5)).prop_map(|(a, b, w)| {
            format!(
                "(x >= {a} & x <= {} & y >= {b} & y <= {})",
                a + w,
                b + w
            )
        }),
    ]
}

fn interval() -> impl Strategy<Value = String> {
    prop_oneof![
        4 => (0u32..=3, 0u32..=3).prop_map(|(a, d)| format!("[{a},{}]", a + d)),
        1 => Just(String::new()),
        1 => (0u32..=2).prop_map(|a| format!("[{a},inf]")),
    ]
}

/// Formula text in the surface syntax; every operand parenthesised.
fn formula() -> impl Strategy<Value = String> {
    let leaf = prop_oneof![
        1 => Just("true".to_owned()),
        1 => Just("false".to_owned()),
        12 => predicate(),
    ];
    leaf.prop_recursive(3, 24, 3, |inner| {
        prop_oneof![
            2 => inner.clone().prop_map(|a| format!("!({a})")),
            2 => (inner.clone(), inner.clone()).prop_map(|(a, b)| format!("({a}) & ({b})")),
            2 => (inner.clone(), inner.clone()).prop_map(|(a, b)| format!("({a}) | ({b})")),
            2 => (inner.clone(), inner.clone()).prop_map(|(a, b)| format!("({a}) -> ({b})")),
            1 => inner.clone().prop_map(|a| format!("({a}) | ({a})")),
            1 => inner.clone().prop_map(|a| format!("({a}) & ({a})")),
            3 => (interval(), inner.clone()).prop_map(|(i, a)| format!("G{i} ({a})")),
            3 => (interval(), inner.clone()).prop_map(|(i, a)| format!("F{i} ({a})")),
            3 => (interval(), inner.clone(), inner.clone())
                .prop_map(|(i, a, b)| format!("({a}) U{i} ({b})")),
            2 => (interval(), inner.clone(), inner.clone())
                .prop_map(|(i, a, b)| format!("!(({a}) U{i} ({b}))")),
        ]
    })
}

fn dynamics(horizon: u32) -> Dynamics {
    Dynamics {
        horizon,
        max_speed: 1.0,
        max_accel: 0.5,
        workspace: Region::from([0.0, 10.0, 0.0, 10.0]),
    }
}

fn simulate(d: &Dynamics, initial: [f64; 4], actions: &[[f64; 2]]) -> Vec<f64> {
    let mut state = initial;
    let mut signal = Vec::with_capacity(actions.len() * 6);
    for (t, a) in actions.iter().enumerate() {
        // The one signal rule: the last sample takes no action (`pastel_rt::signal`).
        let a = if t + 1 == actions.len() { [0.0; 2] } else { *a };
        signal.extend([state[0], state[1], state[2], state[3], a[0], a[1]]);
        if t + 1 < actions.len() {
            state = d.step(state, a);
        }
    }
    signal
}

fn rho(phi: &SpecFormula, signal: &[f64]) -> f64 {
    let trace = Trace::new(signal, CHANNELS.len()).unwrap();
    robustness::evaluate_vec(phi, &trace).unwrap()[0]
}

/// Whether a signal keeps every channel within the bounds (what the program assumes).
fn in_bounds(d: &Dynamics, signal: &[f64]) -> bool {
    signal.chunks_exact(6).all(|s| {
        d.channel_bounds()
            .iter()
            .zip(s)
            .all(|(&(lo, hi), &v)| lo <= v && v <= hi)
    })
}

#[derive(Default)]
struct Tally {
    solved: Cell<usize>,
    smoothed: Cell<usize>,
    infeasible: Cell<usize>,
    capped: Cell<usize>,
    decided: Cell<usize>,
    continued: Cell<usize>,
}

fn bump(c: &Cell<usize>) {
    c.set(c.get() + 1);
}

#[test]
fn random_formulas_compile_to_programs_whose_solutions_satisfy_them() {
    let strategy = (
        formula(),
        (number(0, 20, 0.5), number(0, 20, 0.5)),
        (number(-2, 2, 0.5), number(-2, 2, 0.5)),
        prop_oneof![Just(0.0), Just(0.1), Just(0.25)],
        any::<u64>(),
    );
    let mut runner = TestRunner::new(Config {
        cases: 300,
        failure_persistence: None,
        ..Config::default()
    });
    let tally = Tally::default();
    let solver = Microlp {
        mip_gap: 0.01,
        node_limit: Some(300),
        // The node cap decides; the clock is only a backstop nobody reaches.
        time_limit: Duration::from_secs(3600),
    };
    let result = runner.run(&strategy, |(text, (x, y), (vx, vy), margin, seed)| {
        let phi: SpecFormula = match Formula::parse(&text, &CHANNELS) {
            Ok(phi) => phi,
            Err(e) => panic!("generated text does not parse: {}", e.with_source(&text)),
        };
        let hor = phi.horizon(phi.root());
        prop_assume!(hor <= 14);
        let d = dynamics(hor + 2);
        let initial = [x, y, vx, vy];
        let steps = d.horizon as usize + 1;
        // Random in-bounds trajectories: witnesses that φ is satisfiable with room to spare.
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let mut witness = None;
        for k in 0..24 {
            let actions: Vec<[f64; 2]> = (0..steps)
                .map(|_| match k {
                    0 => [0.0, 0.0],
                    _ => [rng.random_range(-0.5..=0.5), rng.random_range(-0.5..=0.5)],
                })
                .collect();
            let signal = simulate(&d, initial, &actions);
            if in_bounds(&d, &signal) && rho(&phi, &signal) >= margin + 1e-3 {
                witness = Some(signal);
                break;
            }
        }

        // The structural program and the one with the reachability presolve (the expert's):
        // both sound, both complete.
        for presolve in [micp::Presolve::Structural, micp::Presolve::Reach] {
            let encoding = micp::encode_from(&phi, &d, &[initial], &[], margin, presolve)
                .unwrap_or_else(|e| panic!("{text} ({presolve:?}): does not compile: {e}"));
            if encoding.constant == Some(false) {
                bump(&tally.decided);
                prop_assert!(
                    witness.is_none(),
                    "{text} ({presolve:?}): decided false by the bounds, but a trajectory has ρ >= {margin}"
                );
                continue;
            }
            let values = match solver.solve(&encoding, &mut Cost::default()).unwrap() {
                Ok(values) => values,
                Err(expert::Failure::Infeasible) => {
                    bump(&tally.infeasible);
                    prop_assert!(
                        witness.is_none(),
                        "{text} ({presolve:?}) from {initial:?}: proved infeasible, but a trajectory has ρ >= {margin} + 1e-3"
                    );
                    continue;
                }
                Err(_) => {
                    bump(&tally.capped);
                    continue;
                }
            };
            bump(&tally.solved);
            let value = |v: microlp::Variable| values[v.idx()];
            let actions: Vec<[f64; 2]> = encoding
                .actions
                .iter()
                .map(|&[ux, uy]| [value(ux), value(uy)])
                .collect();
            let signal = simulate(&d, initial, &actions);
            let got = rho(&phi, &signal);
            prop_assert!(
                got >= margin - 1e-6,
                "{text} ({presolve:?}) from {initial:?}: the MILP's trajectory has ρ = {got} < {margin}"
            );
            // The smoothing stage keeps the leaves that are on: the spec must still hold.
            let on: Vec<&micp::Leaf> = encoding
                .leaves
                .iter()
                .filter(|l| value(l.binary) > 0.5)
                .collect();
            if let Some(actions) = qp::smooth(&d, initial, &on) {
                bump(&tally.smoothed);
                let smoothed = rho(&phi, &simulate(&d, initial, &actions));
                prop_assert!(
                    smoothed >= margin - 1e-6,
                    "{text} ({presolve:?}) from {initial:?}: the smoothed trajectory has ρ = {smoothed} < {margin}"
                );
            }
        }
        // From the middle of a witness: the program with its first k steps fixed must not be
        // infeasible, and what it returns keeps that prefix and satisfies φ.
        if let Some(signal) = &witness {
            let k = (seed % steps as u64) as usize;
            let row = |t: usize| &signal[t * 6..t * 6 + 6];
            let states: Vec<[f64; 4]> = (0..=k).map(|t| {
                let s = row(t);
                [s[0], s[1], s[2], s[3]]
            }).collect();
            let actions: Vec<[f64; 2]> = (0..k).map(|t| [row(t)[4], row(t)[5]]).collect();
            let reach = micp::Presolve::Reach;
            let encoding = micp::encode_from(&phi, &d, &states, &actions, margin, reach)
                .unwrap_or_else(|e| panic!("{text}, prefix of {k}: does not compile: {e}"));
            prop_assert!(encoding.constant != Some(false), "{text}: a witness's prefix of {k} steps was ruled out");
            match solver.solve(&encoding, &mut Cost::default()).unwrap() {
                Ok(values) => {
                    bump(&tally.continued);
                    let planned: Vec<[f64; 2]> = encoding
                        .actions
                        .iter()
                        .enumerate()
                        .map(|(t, &[ux, uy])| actions.get(t).copied().unwrap_or([values[ux.idx()], values[uy.idx()]]))
                        .collect();
                    let got = rho(&phi, &simulate(&d, initial, &planned));
                    prop_assert!(
                        got >= margin - 1e-6,
                        "{text}, prefix of {k}: the trajectory has ρ = {got} < {margin}"
                    );
                }
                Err(expert::Failure::Infeasible) => prop_assert!(
                    false,
                    "{text} from {initial:?}: a witness's prefix of {k} steps was proved infeasible"
                ),
                Err(_) => bump(&tally.capped),
            }
        }
        Ok(())
    });
    eprintln!(
        "solved {} (smoothed {}; from a witness's prefix {}), proved infeasible {}, decided by the bounds {}, capped {}",
        tally.solved.get(),
        tally.smoothed.get(),
        tally.continued.get(),
        tally.infeasible.get(),
        tally.decided.get(),
        tally.capped.get()
    );
    if let Err(e) = result {
        panic!("{e}");
    }
    // Not vacuous: a good share of the cases reach a solution and get verified.
    assert!(
        tally.solved.get() >= 60,
        "only {} solved",
        tally.solved.get()
    );
}

/// The paper's specs keep their binary counts (the README and the stlpy comparison cite them).
#[test]
fn paper_specs_take_157_150_and_47_binaries() {
    let s = Scenario::from_toml(include_str!("../../scenarios/paper.toml")).unwrap();
    let counts: Vec<usize> = ["phi1", "phi2", "phi3"]
        .iter()
        .map(|name| {
            let phi = s.formula(name).unwrap();
            micp::encode(&phi, &s.dynamics, [0.5, 0.5, 0.0, 0.0], 0.25)
                .unwrap()
                .binaries
        })
        .collect();
    assert_eq!(counts, [157, 150, 47]);
}

/// Specs the issue named, and their relatives, give verified trajectories through the whole
/// expert (compile, solve, smooth, re-simulate, verify).
#[test]
fn repeated_operands_negated_until_and_implications_give_verified_trajectories() {
    let good = include_str!("../../scenarios/paper.toml");
    let s = Scenario::from_toml(good).unwrap();
    let solver = Microlp::from_scenario(&s).unwrap();
    // 2^20 paths to the box's leaves through shared `let`s (the parser allows 32 `let`s, four
    // of them the regions'); an Or chain doubles too.
    let mut doubling = "let b0 = R2; let o0 = !O1;".to_owned();
    for k in 1..=20 {
        doubling += &format!(" let b{k} = b{} & b{};", k - 1, k - 1);
    }
    for k in 1..=5 {
        doubling += &format!(" let o{k} = o{} | o{};", k - 1, k - 1);
    }
    doubling += " F[0,20] b20 & G[0,30] o5";
    // A flat conjunction of 100 half-planes, a polygon of radius 0.9 around R2's centre, to
    // be reached: nested 100 deep before chains were stored balanced, refused by the parser.
    let polygon = (0..100)
        .map(|k| {
            let (sin, cos) = (f64::from(k) * std::f64::consts::TAU / 100.0).sin_cos();
            let sign = if sin < 0.0 { '-' } else { '+' };
            let c = 8.0 * (cos + sin) + 0.9;
            format!("{cos} * x {sign} {} * y <= {c}", sin.abs())
        })
        .collect::<Vec<_>>()
        .join(" & ");
    let polygon = format!("F[0,25] ({polygon}) & G[0,30] !O1");
    for spec in [
        "F[0,20] (R2 | R2)",
        "F[0,20] (R2 & R2)",
        "F[0,20] ((R2 | R2) & (R2 | R2)) & G[0,30] !(O1 | O1)",
        "!(O1 U[0,10] R2)",
        "!(!O1 U[0,30] (R2 & x > 7.5))",
        "F[0,10] R1 -> (!O1 U[0,25] R3)",
        "(O1 U[0,10] R2) -> F[0,30] R3",
        "!(F[0,15] R1 -> G[0,15] O1)",
        "G (x + x >= 1) & F (y - y + x > 8)",
        // A DAG with 2^20 paths to its leaves: every node must be visited once, not per path.
        doubling.as_str(),
        polygon.as_str(),
    ] {
        let text = s.spec_text("phi1").unwrap().replace(&s.specs["phi1"], spec);
        let phi = Formula::parse(&text, &CHANNELS).unwrap();
        let mut kept = 0;
        for x0 in [
            [0.5, 0.5, 0.0, 0.0],
            [5.0, 1.0, 0.0, 0.0],
            [9.5, 5.0, 0.0, 0.0],
        ] {
            match expert::trajectory(&s, &phi, x0, &solver).unwrap() {
                Ok(t) => {
                    let got = rho(&phi, &t.signal());
                    assert!(got >= 0.25 - 1e-6, "{spec}: ρ = {got}");
                    assert_eq!(got, t.robustness);
                    kept += 1;
                }
                Err(expert::Failure::Rejected { robustness }) => {
                    panic!("{spec}: a solution failed verification (ρ = {robustness})")
                }
                Err(_) => {}
            }
        }
        assert!(kept >= 2, "{spec}: only {kept} of 3 states solved");
    }
}
