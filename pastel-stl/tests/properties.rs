//! Property tests: the parser and offline robustness against the brute-force oracle, over
//! random formulas in every surface syntax and random signals.

mod support;

use pastel_stl::{Formula, Trace, parse, robustness};
use proptest::prelude::*;
use support::{CHANNELS, case, flatten, horizon, oracle, signal};

proptest! {
    #![proptest_config(ProptestConfig::with_cases(10_000))]

    /// ρ(φ, t) equals the oracle at every t where it is defined, in f64 and in f32.
    #[test]
    fn offline_robustness_equals_oracle(case in case(), signal in signal(40)) {
        let phi = parse(&case.text, &CHANNELS)
            .map_err(|e| TestCaseError::fail(format!("{}\n{}", e.with_source(&case.text), case.text)))?;
        prop_assert_eq!(phi.horizon(phi.root()), horizon(&case.expr));
        let expected = oracle(&case.expr, &signal);

        let values64 = flatten::<f64>(&signal);
        let trace = Trace::new(&values64, CHANNELS.len()).unwrap();
        let got = robustness::evaluate_vec(&phi, &trace).unwrap();
        prop_assert_eq!(&got, &expected, "f64\nformula: {}\nsignal: {:?}", case.text, signal);

        let values32 = flatten::<f32>(&signal);
        let trace = Trace::new(&values32, CHANNELS.len()).unwrap();
        let got: Vec<f64> = robustness::evaluate_vec(&phi, &trace).unwrap().into_iter().map(f64::from).collect();
        prop_assert_eq!(&got, &expected, "f32\nformula: {}\nsignal: {:?}", case.text, signal);

        let mut scratch = vec![0.0; robustness::scratch_len(&phi, signal.len())];
        let trace = Trace::new(&values64, CHANNELS.len()).unwrap();
        match robustness::satisfied(&phi, &trace, &mut scratch) {
            Ok(sat) => prop_assert_eq!(sat, expected[0] > 0.0),
            Err(_) => prop_assert!(expected.is_empty()),
        }
    }

    /// `parse(print(f)) == f`, and printing is a fixed point.
    #[test]
    fn printer_round_trips(case in case()) {
        let phi = parse(&case.text, &CHANNELS).unwrap();
        let printed = phi.display(&CHANNELS).to_string();
        let again = parse(&printed, &CHANNELS)
            .map_err(|e| TestCaseError::fail(format!("{}\nfrom: {}", e.with_source(&printed), case.text)))?;
        prop_assert_eq!(&again, &phi, "source: {}\nprinted: {}", case.text, printed);
        prop_assert_eq!(again.display(&CHANNELS).to_string(), printed);
    }

    /// The same formula parses identically into a larger arena.
    #[test]
    fn capacity_does_not_change_the_result(case in case()) {
        let small: Formula<128> = Formula::parse(&case.text, &CHANNELS).unwrap();
        let large: Formula<1024> = Formula::parse(&case.text, &CHANNELS).unwrap();
        prop_assert_eq!(small, large);
    }
}

/// Shared subformulas are stored once, however they were written.
#[test]
fn let_definitions_and_repeats_are_shared() {
    let spec = "let R1 = x >= 1 & x <= 3 & y >= 7 & y <= 9;
                let unused = vx > 100;
                F[0,15] (R1 & F[0,15] R1) | (x >= 1 & x <= 3 & y >= 7 & y <= 9)";
    let phi = parse(spec, &CHANNELS).unwrap();
    // R1: 4 predicates and 3 ands; then `F R1`, `R1 & F R1`, the outer F and the or.
    assert_eq!(phi.len(), 11);
    let inline = "F[0,15] ((x >= 1 & x <= 3 & y >= 7 & y <= 9) & F[0,15] (x >= 1 & x <= 3 & y >= 7 & y <= 9)) \
                  | x >= 1 & x <= 3 & y >= 7 & y <= 9";
    assert_eq!(parse(inline, &CHANNELS).unwrap(), phi);
}

/// The paper's three specifications parse, with horizon 30.
#[test]
fn paper_specifications_parse() {
    let boxes = "let R1 = x >= 1 & x <= 3 & y >= 7 & y <= 9;
                 let R2 = x >= 7 & x <= 9 & y >= 7 & y <= 9;
                 let R3 = x >= 7 & x <= 9 & y >= 1 & y <= 3;
                 let O1 = x >= 4 & x <= 6 & y >= 4 & y <= 6;";
    for spec in [
        "(F[0,10] R1 | F[10,20] R2) & F[20,30] R3 & G[0,30] !O1",
        "F[0,15] G[0,10] R1 & G[0,30] !O1",
        "F[0,15] (R1 & F[0,15] R2)",
    ] {
        let phi = parse(&format!("{boxes}\n{spec}"), &CHANNELS).unwrap();
        assert_eq!(phi.horizon(phi.root()), 30, "{spec}");
    }
}
