//! The gradient of robustness against finite differences, over random formulas in every
//! surface syntax (shared subformulas, untils, unbounded windows) and random signals.

mod support;

use pastel_stl::{EvalError, Formula, Trace, gradient, parse, robustness};
use proptest::prelude::*;
use support::{CHANNELS, case, horizon, signal};

/// The generator's quarter-step signal moved off the grid, so that ties (kinks of ρ) are
/// the exception: at a tie a one-sided difference differs from the gradient of either side.
fn jittered(max_len: usize) -> impl Strategy<Value = Vec<f64>> {
    (
        signal(max_len),
        prop::collection::vec(-0.1..0.1f64, 3 * max_len),
    )
        .prop_map(|(s, noise)| s.iter().flatten().zip(&noise).map(|(v, e)| v + e).collect())
}

fn rho(phi: &Formula, values: &[f64]) -> f64 {
    let trace = Trace::new(values, CHANNELS.len()).unwrap();
    robustness::evaluate_vec(phi, &trace).unwrap()[0]
}

fn smooth(phi: &Formula, values: &[f64], tau: f64) -> f64 {
    let trace = Trace::new(values, CHANNELS.len()).unwrap();
    let mut scratch = vec![0.0; gradient::scratch_len(phi, trace.len())];
    let mut grad = vec![0.0; values.len()];
    gradient::smooth(phi, &trace, tau, &mut grad, &mut scratch).unwrap()
}

/// A parsed case with a signal long enough for ρ(φ, 0).
fn defined(text: &str, expr_horizon: u32, values: &[f64]) -> Option<Formula> {
    let phi = parse(text, &CHANNELS).unwrap();
    (values.len() / CHANNELS.len() > expr_horizon as usize).then_some(phi)
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(2_000))]

    /// ρ is the exact robustness, it equals its critical predicate, and wherever ρ is linear
    /// around the signal (both one-sided differences agree) the subgradient is its slope.
    #[test]
    fn the_exact_gradient_is_the_slope_of_rho(case in case(), values in jittered(24)) {
        let Some(phi) = defined(&case.text, horizon(&case.expr), &values) else { return Ok(()) };
        let trace = Trace::new(&values, CHANNELS.len()).unwrap();
        let mut scratch = vec![0.0; gradient::scratch_len(&phi, trace.len())];
        let mut grad = vec![f64::NAN; values.len()];
        let exact = gradient::exact(&phi, &trace, &mut grad, &mut scratch).unwrap();
        let reference = rho(&phi, &values);
        prop_assert_eq!(exact.rho, reference);
        match exact.critical {
            None => {
                prop_assert!(exact.rho.is_infinite());
                prop_assert!(grad.iter().all(|&g| g == 0.0));
            }
            Some(critical) => {
                // Only the critical sample's channels can be non-zero.
                for (i, &g) in grad.iter().enumerate() {
                    prop_assert!(g == 0.0 || i / CHANNELS.len() == critical.sample);
                }
            }
        }
        if !reference.is_finite() {
            return Ok(());
        }
        let h = 1e-6;
        for i in 0..values.len() {
            let mut moved = values.clone();
            moved[i] = values[i] + h;
            let up = (rho(&phi, &moved) - reference) / h;
            moved[i] = values[i] - h;
            let down = (reference - rho(&phi, &moved)) / h;
            if (up - down).abs() < 1e-6 {
                prop_assert!((grad[i] - up).abs() < 1e-6,
                    "∂ρ/∂x[{}]: {} against {}\n{}\n{:?}", i, grad[i], up, case.text, values);
            }
        }
    }

    /// The smooth gradient is the derivative of the smooth robustness, everywhere.
    #[test]
    fn the_smooth_gradient_matches_finite_differences(
        case in case(), values in jittered(16), tau in prop_oneof![Just(0.5), Just(0.1)],
    ) {
        let Some(phi) = defined(&case.text, horizon(&case.expr), &values) else { return Ok(()) };
        let trace = Trace::new(&values, CHANNELS.len()).unwrap();
        let mut scratch = vec![0.0; gradient::scratch_len(&phi, trace.len())];
        let mut grad = vec![f64::NAN; values.len()];
        let value = gradient::smooth(&phi, &trace, tau, &mut grad, &mut scratch).unwrap();
        if !value.is_finite() {
            prop_assert!(grad.iter().all(|&g| g == 0.0));
            return Ok(());
        }
        let h = 1e-5;
        for i in 0..values.len() {
            let mut moved = values.clone();
            moved[i] = values[i] + h;
            let up = smooth(&phi, &moved, tau);
            moved[i] = values[i] - h;
            let down = smooth(&phi, &moved, tau);
            let slope = (up - down) / (2.0 * h);
            prop_assert!((grad[i] - slope).abs() < 1e-5 * (1.0 + slope.abs()),
                "∂ρ̃/∂x[{}]: {} against {}\n{}\n{:?}", i, grad[i], slope, case.text, values);
        }
    }

    /// The smooth robustness is within its stated bound of ρ at every temperature, so it
    /// converges to ρ as the temperature falls; f32 follows f64.
    #[test]
    fn the_smooth_robustness_converges_to_rho_within_its_bound(case in case(), values in jittered(24)) {
        let Some(phi) = defined(&case.text, horizon(&case.expr), &values) else { return Ok(()) };
        let n = values.len() / CHANNELS.len();
        let exact = rho(&phi, &values);
        for tau in [1.0, 0.1, 0.01, 0.001] {
            let value = smooth(&phi, &values, tau);
            if exact.is_infinite() {
                prop_assert_eq!(value, exact);
                continue;
            }
            let bound = gradient::smooth_bound(&phi, n, tau);
            prop_assert!((value - exact).abs() <= bound + 1e-9,
                "τ = {}: ρ̃ = {}, ρ = {}, bound {}\n{}", tau, value, exact, bound, case.text);
        }
        let narrow: Vec<f32> = values.iter().map(|&v| v as f32).collect();
        let trace = Trace::new(&narrow, CHANNELS.len()).unwrap();
        let mut scratch = vec![0.0_f32; gradient::scratch_len(&phi, n)];
        let mut grad = vec![0.0_f32; narrow.len()];
        let value = gradient::smooth(&phi, &trace, 0.1_f32, &mut grad, &mut scratch).unwrap();
        let wide = smooth(&phi, &values, 0.1);
        prop_assert!(value == wide as f32 || (f64::from(value) - wide).abs() < 1e-3 * (1.0 + wide.abs()));
    }
}

#[test]
fn an_until_hands_its_gradient_to_the_part_that_decides_it() {
    // x ≥ 1 must hold until y ≥ 1, which happens at sample 2 within [1, 3].
    let phi = parse("x >= 1 U[1,3] y >= 1", &["x", "y"]).unwrap();
    let values = [3.0, 0.0, 2.0, 0.0, 1.5, 4.0, 0.0, 0.0];
    let trace = Trace::new(&values, 2).unwrap();
    let mut scratch = vec![0.0; gradient::scratch_len(&phi, 4)];
    let mut grad = [0.0; 8];
    let exact = gradient::exact(&phi, &trace, &mut grad, &mut scratch).unwrap();
    // max over t' ∈ [1, 3] of min(y(t') − 1, min x[0..t'] − 1): t' = 2 gives min(3, 1) = 1,
    // decided by x at sample 1 (x = 2 − 1 = 1 < 3 = y − 1).
    assert_eq!(exact.rho, 1.0);
    assert_eq!(grad, [0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0]);
}

#[test]
fn bad_buffers_and_temperatures_are_errors() {
    let phi = parse("G[0,2] x >= 0", &["x"]).unwrap();
    let values = [1.0, 2.0, 3.0];
    let trace = Trace::new(&values, 1).unwrap();
    let mut scratch = vec![0.0; gradient::scratch_len(&phi, 3)];
    let mut grad = [0.0; 3];
    assert_eq!(
        gradient::exact(&phi, &trace, &mut grad[..2], &mut scratch),
        Err(EvalError::GradientShape { needed: 3, got: 2 })
    );
    assert!(matches!(
        gradient::exact(&phi, &trace, &mut grad, &mut scratch[..4]),
        Err(EvalError::ScratchTooSmall { .. })
    ));
    for tau in [0.0, -1.0, f64::NAN, f64::INFINITY] {
        assert_eq!(
            gradient::smooth(&phi, &trace, tau, &mut grad, &mut scratch),
            Err(EvalError::Temperature)
        );
    }
    let short = Trace::new(&values[..2], 1).unwrap();
    assert!(matches!(
        gradient::exact(&phi, &short, &mut grad[..2], &mut scratch),
        Err(EvalError::Undefined { .. })
    ));
    let nan = [1.0, f64::NAN, 3.0];
    let trace = Trace::new(&nan, 1).unwrap();
    assert!(matches!(
        gradient::smooth(&phi, &trace, 0.1, &mut grad, &mut scratch),
        Err(EvalError::NonFinite { sample: 1, .. })
    ));
    // A temperature so small that x / τ overflows f32: an error, not NaN in the gradient.
    let wide = [1.0e5_f32, -1.0e5, 3.0];
    let trace = Trace::new(&wide, 1).unwrap();
    let mut scratch = vec![0.0_f32; gradient::scratch_len(&phi, 3)];
    let mut grad = [0.0_f32; 3];
    match gradient::smooth(&phi, &trace, 1e-36, &mut grad, &mut scratch) {
        Ok(v) => assert!(!v.is_nan() && grad.iter().all(|g| g.is_finite())),
        Err(e) => assert_eq!(e, EvalError::Temperature),
    }
}
