//! Expert trajectories for the paper's specs: every one that comes back satisfies its spec
//! with the requested margin, re-checked independently of the generator.

use std::time::Duration;

use pastel_export::expert::{self, Failure, Microlp};
use pastel_export::micp;
use pastel_export::scenario::{CHANNELS, Scenario};
use pastel_stl::{Formula, Trace, robustness};
use rand::SeedableRng;

fn scenario() -> Scenario {
    Scenario::from_toml(include_str!("../../scenarios/paper.toml")).unwrap()
}

/// Re-checks a trajectory from scratch: dynamics and bounds by hand, robustness by re-parsing
/// the spec text (not the generator's formula).
fn check_independently(s: &Scenario, name: &str, t: &expert::Trajectory) {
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
    assert!(
        rho[0] >= s.expert.min_robustness - 1e-6,
        "{name}: ρ = {}",
        rho[0]
    );
    assert_eq!(rho[0], t.robustness);
}

#[test]
fn paper_specs_give_verified_trajectories_from_seeded_states() {
    let s = scenario();
    let solver = Microlp {
        mip_gap: s.expert.mip_gap,
        node_limit: None,
        time_limit: Duration::from_secs(20),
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
        time_limit: Duration::from_secs(20),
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
