//! Expert trajectories for the paper's specs: every one that comes back satisfies its spec
//! with the requested margin, re-checked independently of the generator.

use std::time::Duration;

use pastel_export::data::expert::{self, Cost, Failure, Microlp};
use pastel_export::data::micp;
use pastel_export::data::scenario::{CHANNELS, Scenario};
use pastel_stl::{Formula, Trace, robustness};
use rand::SeedableRng;

fn scenario() -> Scenario {
    Scenario::from_toml(include_str!("../../scenarios/paper.toml")).unwrap()
}

/// Re-checks a trajectory from scratch: dynamics and bounds by hand, robustness by re-parsing
/// the spec text (not the generator's formula).
fn check_independently(s: &Scenario, name: &str, t: &expert::Trajectory) {
    check_with_margin(s, name, t, s.expert.min_robustness);
}

fn check_with_margin(s: &Scenario, name: &str, t: &expert::Trajectory, margin: f64) {
    let d = &s.dynamics;
    assert_eq!(t.states.len(), d.horizon as usize + 1);
    for k in 0..t.states.len() {
        let [x, y, vx, vy] = t.states[k];
        let [ux, uy] = t.actions[k];
        let tol = 1e-6;
        assert!(d.workspace.contains(x.clamp(0.0, 10.0), y.clamp(0.0, 10.0)));
        assert!(
            (-tol..=10.0 + tol).contains(&x) && (-tol..=10.0 + tol).contains(&y),
            "position at {k}"
        );
        assert!(
            vx.abs() <= d.max_speed + tol && vy.abs() <= d.max_speed + tol,
            "speed at {k}"
        );
        assert!(
            ux.abs() <= d.max_accel + tol && uy.abs() <= d.max_accel + tol,
            "accel at {k}"
        );
        if k + 1 < t.states.len() {
            assert_eq!(
                t.states[k + 1],
                [x + vx, y + vy, vx + ux, vy + uy],
                "dynamics at {k}"
            );
        }
    }
    let text = s.spec_text(name).unwrap();
    let phi: Formula<256> = Formula::parse(&text, &CHANNELS).unwrap();
    let signal = t.signal();
    let rho = robustness::evaluate_vec(&phi, &Trace::new(&signal, 6).unwrap()).unwrap();
    assert!(rho[0] >= margin - 1e-6, "{name}: ρ = {}", rho[0]);
    assert_eq!(rho[0], t.robustness);
}

fn bits<const N: usize>(rows: &[[f64; N]]) -> Vec<u64> {
    rows.iter().flatten().map(|v| v.to_bits()).collect()
}

#[test]
fn paper_specs_give_verified_trajectories_from_seeded_states() {
    let s = scenario();
    // The node cap decides; the clock is only a backstop nobody reaches.
    let solver = Microlp {
        mip_gap: s.expert.mip_gap,
        node_limit: Some(5000),
        time_limit: Duration::from_secs(3600),
    };
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(2026);
    for name in ["phi1", "phi2", "phi3"] {
        let phi = s.formula(name).unwrap();
        let mut solved = 0;
        for _ in 0..4 {
            let x0 = s.sample_initial(&mut rng).unwrap();
            let started = std::time::Instant::now();
            let enc = micp::encode(&phi, &s.dynamics, x0, s.expert.min_robustness).unwrap();
            let binaries = enc.binaries;
            match expert::trajectory(&s, &phi, x0, &solver).unwrap() {
                Ok(t) => {
                    check_independently(&s, name, &t);
                    solved += 1;
                    eprintln!(
                        "{name} from {x0:?}: ρ = {:.3}, {binaries} binaries, {:?}",
                        t.robustness,
                        started.elapsed()
                    );
                }
                Err(Failure::Rejected { robustness }) => {
                    panic!("{name}: verification failed, ρ = {robustness}")
                }
                Err(other) => eprintln!("{name} from {x0:?}: {other:?}"),
            }
        }
        assert!(solved >= 2, "{name}: only {solved} of 4 solved");
    }
}

#[test]
fn an_impossible_spec_is_proved_infeasible() {
    let s = scenario();
    // From (0.5, 0.5) at rest, R2 (x >= 7) cannot be reached in 3 steps.
    let text = s.spec_text("phi1").unwrap().replace(
        "(F[0,10] R1 | F[10,20] R2) & F[20,30] R3 & G[0,30] !O1",
        "F[0,3] R2",
    );
    let phi = Formula::parse(&text, &CHANNELS).unwrap();
    let solver = Microlp {
        mip_gap: 0.01,
        node_limit: None,
        time_limit: Duration::from_secs(3600),
    };
    let got = expert::trajectory(&s, &phi, [0.5, 0.5, 0.0, 0.0], &solver).unwrap();
    assert_eq!(got, Err(Failure::Infeasible));
}

/// The QP stage keeps the margin and lowers stlpy's quadratic cost below the MILP's own
/// (L1-optimal, bang-bang) trajectory from the same state.
#[test]
fn smoothing_keeps_the_margin_and_lowers_the_quadratic_cost() {
    let cost = |t: &expert::Trajectory| -> f64 {
        let v: f64 = t.states.iter().map(|s| s[2] * s[2] + s[3] * s[3]).sum();
        let u: f64 = t.actions.iter().map(|a| a[0] * a[0] + a[1] * a[1]).sum();
        0.1 * v + u
    };
    let smooth = scenario();
    let mut rough = scenario();
    rough.expert.smooth = false;
    let solver = Microlp::from_scenario(&smooth).unwrap();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(99);
    for name in ["phi2", "phi3"] {
        let phi = smooth.formula(name).unwrap();
        let x0 = smooth.sample_initial(&mut rng).unwrap();
        let a = expert::trajectory(&smooth, &phi, x0, &solver)
            .unwrap()
            .unwrap();
        let b = expert::trajectory(&rough, &phi, x0, &solver)
            .unwrap()
            .unwrap();
        assert!(a.smoothed && !b.smoothed);
        check_independently(&smooth, name, &a);
        assert!(
            cost(&a) < cost(&b),
            "{name}: smoothed {} vs MILP {}",
            cost(&a),
            cost(&b)
        );
    }
}

/// From states on a verified trajectory, `continue_from` returns a verified trajectory whose
/// prefix is exactly the given one (states and actions, bit for bit); with the initial state
/// alone it is the full solve.
#[test]
fn continue_from_keeps_the_exact_prefix_and_verifies_the_whole_trajectory() {
    let s = scenario();
    let solver = Microlp::from_scenario(&s).unwrap();
    let margin = s.expert.min_robustness;
    for (name, x0) in [
        ("phi1", [0.5, 0.5, 0.0, 0.0]),
        ("phi2", [9.0, 1.0, 0.0, 0.0]),
        ("phi3", [5.0, 1.0, 0.0, 0.0]),
    ] {
        let phi = s.formula(name).unwrap();
        let full = expert::trajectory(&s, &phi, x0, &solver).unwrap().unwrap();
        let mut cost = Cost::default();
        let again = expert::continue_from(&s, &phi, &[x0], &[], margin, &solver, &mut cost)
            .unwrap()
            .unwrap();
        assert_eq!(bits(&again.actions), bits(&full.actions), "{name}: k = 0");
        assert!(cost.nodes > 0 || cost.lp_iterations > 0);
        for k in [1, 7, 15, 24, 29, 30] {
            let (states, actions) = (&full.states[..=k], &full.actions[..k]);
            let mut cost = Cost::default();
            let t = expert::continue_from(&s, &phi, states, actions, margin, &solver, &mut cost)
                .unwrap()
                .unwrap_or_else(|f| panic!("{name}, k = {k}: {f:?}"));
            assert_eq!(
                bits(&t.states[..=k]),
                bits(states),
                "{name}, k = {k}: states"
            );
            assert_eq!(
                bits(&t.actions[..k]),
                bits(actions),
                "{name}, k = {k}: actions"
            );
            check_independently(&s, name, &t);
            eprintln!(
                "{name}, k = {k}: ρ = {:.3}, {} nodes, {} LP iterations",
                t.robustness, cost.nodes, cost.lp_iterations
            );
        }
    }
}

/// From a prefix after which the spec cannot be met any more, the answer is `Infeasible`,
/// decided by the solver or, when the prefix itself breaks the spec, at compile time (no
/// solver work).
#[test]
fn continue_from_says_infeasible_where_the_spec_has_become_impossible() {
    let s = scenario();
    let solver = Microlp::from_scenario(&s).unwrap();
    let margin = s.expert.min_robustness;
    let rest = |x0: [f64; 4], k: usize| {
        let actions = vec![[0.0, 0.0]; k];
        let states = expert::simulate(&s, x0, &[actions.clone(), vec![[0.0, 0.0]]].concat());
        (states, actions)
    };
    // φ2 needs R1 = [1,3]×[7,9] from some t <= 15 on; at rest in the far corner until t = 14,
    // one step is not enough.
    let phi2 = s.formula("phi2").unwrap();
    let (states, actions) = rest([9.5, 0.5, 0.0, 0.0], 14);
    let mut cost = Cost::default();
    let got = expert::continue_from(&s, &phi2, &states, &actions, margin, &solver, &mut cost);
    assert_eq!(got.unwrap(), Err(Failure::Infeasible));
    // φ1 avoids O1 = [4,6]×[4,6] at all times: a prefix that stood in it is ruled out by the
    // compiler, before any solve.
    let phi1 = s.formula("phi1").unwrap();
    let (states, actions) = rest([5.0, 5.0, 0.0, 0.0], 3);
    let mut cost = Cost::default();
    let got = expert::continue_from(&s, &phi1, &states, &actions, margin, &solver, &mut cost);
    assert_eq!(got.unwrap(), Err(Failure::Infeasible));
    assert_eq!(cost, Cost::default(), "decided at compile time");
    let structural = micp::Presolve::Structural;
    let encoding =
        micp::encode_from(&phi1, &s.dynamics, &states, &actions, margin, structural).unwrap();
    assert_eq!(encoding.constant, Some(false));
    // φ3 must visit R1 by t = 15: a prefix that is still far from it at t = 15 cannot.
    let phi3 = s.formula("phi3").unwrap();
    let (states, actions) = rest([9.5, 0.5, 0.0, 0.0], 15);
    let got = expert::continue_from(&s, &phi3, &states, &actions, margin, &solver, &mut cost);
    assert_eq!(got.unwrap(), Err(Failure::Infeasible));
}

/// The prefix costs no binary: its predicates are folded into constants. Reachability
/// decides more of the rest.
#[test]
fn a_fixed_prefix_folds_its_predicates() {
    let s = scenario();
    let phi = s.formula("phi1").unwrap();
    let solver = Microlp::from_scenario(&s).unwrap();
    let x0 = [0.5, 0.5, 0.0, 0.0];
    let full = expert::trajectory(&s, &phi, x0, &solver).unwrap().unwrap();
    let margin = s.expert.min_robustness;
    let count = |k: usize, presolve| {
        let (states, actions) = (&full.states[..=k], &full.actions[..k]);
        micp::encode_from(&phi, &s.dynamics, states, actions, margin, presolve)
            .unwrap()
            .binaries
    };
    let (structural, reach) = (micp::Presolve::Structural, micp::Presolve::Reach);
    assert_eq!(count(0, structural), 157);
    let mut last = 157;
    for k in [5, 10, 20, 30] {
        let (b, r) = (count(k, structural), count(k, reach));
        eprintln!("k = {k}: {b} binaries, {r} with reachability");
        assert!(
            b < last && r <= b,
            "k = {k}: {b} binaries, {r} with reachability"
        );
        last = b;
    }
    assert_eq!(last, 0, "a whole fixed trajectory needs no binary");
    let from_start = count(0, reach);
    eprintln!("k = 0: {from_start} binaries with reachability");
    assert!(from_start < 157);
}
