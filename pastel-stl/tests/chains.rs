//! Long flat chains of `&` and `|` and heavily shared formulas: they parse whatever their length
//! (chains are stored balanced, not nested), evaluate exactly (offline and online), and print
//! in linear size, round-tripping through the parser.

use pastel_stl::{Formula, Monitor, ParseErrorKind, Trace, robustness};
use proptest::prelude::*;

const CHANNELS: [&str; 2] = ["x", "y"];

/// Predicate `i` of the test chains: `a·x + b·y > c` with small quarter-unit numbers, so every
/// value is exact in f32 and f64.
fn predicate(i: usize) -> (String, [f64; 3]) {
    let a = ((i * 7) % 9) as f64 / 4.0 - 1.0;
    let b = ((i * 5) % 7) as f64 / 4.0 - 0.75;
    let c = ((i * 3) % 11) as f64 / 4.0;
    let sign = if b < 0.0 { '-' } else { '+' };
    (format!("{a} * x {sign} {} * y > {c}", b.abs()), [a, b, c])
}

/// A deterministic signal of `n` (x, y) samples in quarter units.
fn signal(n: usize) -> Vec<f64> {
    (0..2 * n)
        .map(|i| ((i * 13) % 17) as f64 / 4.0 - 2.0)
        .collect()
}

fn value(p: [f64; 3], s: &[f64]) -> f64 {
    p[0] * s[0] + p[1] * s[1] - p[2]
}

/// Offline and online (f64) robustness, which must agree.
fn both_ways<const N: usize, const B: usize>(phi: &Formula<N>, samples: &[f64]) -> Vec<f64> {
    let trace = Trace::new(samples, 2).unwrap();
    let offline = robustness::evaluate_vec(phi, &trace).unwrap();
    let mut monitor = Box::new(Monitor::<f64, N, B>::new(phi).unwrap());
    let online: Vec<f64> = samples
        .chunks(2)
        .filter_map(|s| monitor.push(s).unwrap().robustness.map(|(_, r)| r))
        .collect();
    assert_eq!(offline, online, "offline and online differ");
    offline
}

/// Runs `f` on a thread with a large stack: the 2,048-node monitor is built by value.
fn with_big_stack(f: impl FnOnce() + Send + 'static) {
    std::thread::Builder::new()
        .stack_size(256 << 20)
        .spawn(f)
        .unwrap()
        .join()
        .unwrap();
}

#[test]
fn a_conjunction_of_1000_predicates_parses_prints_and_evaluates_exactly() {
    with_big_stack(|| {
        let preds: Vec<_> = (0..1000).map(predicate).collect();
        let samples = signal(6);
        for (op, spellings) in [("&", ["&", "&&", "and"]), ("|", ["|", "||", "or"])] {
            let text = preds
                .iter()
                .enumerate()
                .map(|(i, (p, _))| format!("{p} {} ", spellings[i % 3]))
                .collect::<String>();
            let text = format!("G[0,2] ({} 0 * x > -1)", text);
            let phi: Formula<2048> = Formula::parse(&text, &CHANNELS).unwrap();
            // 1001 predicates (some coincide and are shared), one G.
            assert!(phi.len() > 1000);

            let printed = phi.display(&CHANNELS).to_string();
            assert_eq!(printed.matches('(').count(), 1, "a flat chain prints flat");
            assert!(printed.contains(&format!(" {op} ")));
            let again: Formula<2048> = Formula::parse(&printed, &CHANNELS).unwrap();
            assert!(again == phi);
            assert_eq!(again.display(&CHANNELS).to_string(), printed);

            let got = both_ways::<2048, 4096>(&phi, &samples);
            let expected: Vec<f64> = (0..samples.len() / 2 - 2)
                .map(|t| {
                    (t..=t + 2)
                        .map(|k| {
                            let s = &samples[2 * k..2 * k + 2];
                            let values = preds.iter().map(|(_, p)| value(*p, s)).chain([1.0]);
                            if op == "&" {
                                values.fold(f64::INFINITY, f64::min)
                            } else {
                                values.fold(f64::NEG_INFINITY, f64::max)
                            }
                        })
                        .fold(f64::INFINITY, f64::min)
                })
                .collect();
            assert_eq!(got, expected, "{op}");
        }
    });
}

#[test]
fn a_spec_of_more_than_4096_nodes_parses_and_evaluates() {
    with_big_stack(|| {
        // Distinct predicates: x > i/8 for i = 0..1100, and y < i/8, in one conjunction.
        let text = (0..1100)
            .map(|i| format!("x > {} & y < {}", i as f64 / 8.0, i as f64 / 8.0))
            .collect::<Vec<_>>()
            .join(" & ");
        let phi: Formula<8192> = Formula::parse(&text, &CHANNELS).unwrap();
        assert!(phi.len() > 4096, "{}", phi.len());
        let samples = [300.0, -1.0, 0.5, 0.25];
        let trace = Trace::new(&samples, 2).unwrap();
        let rho = robustness::evaluate_vec(&phi, &trace).unwrap();
        // min over i of min(x − i/8, i/8 − y) = min(x − 137.375, −y).
        assert_eq!(rho, vec![1.0, -136.875]);
        let printed = phi.display(&CHANNELS).to_string();
        assert!(!printed.contains('('));
        assert!(Formula::<8192>::parse(&printed, &CHANNELS).unwrap() == phi);
    });
}

#[test]
fn nesting_still_counts_but_chains_do_not() {
    let chain = (0..500).map(|i| predicate(i).0).collect::<Vec<_>>();
    let chain = chain.join(" & ");
    let ok = format!("{}{chain}{}", "(".repeat(60), ")".repeat(60));
    assert!(Formula::<2048>::parse(&ok, &CHANNELS).is_ok());
    let too_deep = format!("{}{chain}{}", "!(".repeat(64), ")".repeat(64));
    let err = Formula::<2048>::parse(&too_deep, &CHANNELS).unwrap_err();
    assert_eq!(err.kind, ParseErrorKind::TooDeep);
}

#[test]
fn grouping_that_differs_from_the_balanced_tree_is_printed_and_kept() {
    let ch = ["a", "b", "c", "d", "e"];
    for (text, printed) in [
        ("a > 0 & b > 0 & c > 0", "a > 0.0 & b > 0.0 & c > 0.0"),
        ("(a > 0 & b > 0) & c > 0", "a > 0.0 & b > 0.0 & c > 0.0"),
        ("a > 0 & (b > 0 & c > 0)", "a > 0.0 & (b > 0.0 & c > 0.0)"),
        (
            "(a > 0 & b > 0) & (c > 0 & d > 0)",
            "a > 0.0 & b > 0.0 & c > 0.0 & d > 0.0",
        ),
        (
            "(a > 0 & b > 0 & c > 0) & d > 0",
            "(a > 0.0 & b > 0.0 & c > 0.0) & d > 0.0",
        ),
        (
            "a > 0 | b > 0 & c > 0 | d > 0 | e > 0",
            "a > 0.0 | b > 0.0 & c > 0.0 | d > 0.0 | e > 0.0",
        ),
        (
            "(a > 0 | b > 0) & (c > 0 | d > 0)",
            "(a > 0.0 | b > 0.0) & (c > 0.0 | d > 0.0)",
        ),
    ] {
        let phi: Formula<64> = Formula::parse(text, &ch).unwrap();
        assert_eq!(phi.display(&ch).to_string(), printed, "{text}");
        assert!(Formula::<64>::parse(printed, &ch).unwrap() == phi, "{text}");
    }
}

#[test]
fn a_chain_of_lets_that_doubles_prints_in_linear_size() {
    // d_i uses d_{i-1} twice: the expanded tree has 2^24 leaves, the arena a few per level.
    for body in ["d{p} & d{p}", "d{p} | G[0,1] d{p}", "!d{p} -> F[1,2] d{p}"] {
        let mut src = String::from("let d0 = x > 0 & y < 1;\n");
        for i in 1..24 {
            src.push_str(&format!(
                "let d{i} = {};\n",
                body.replace("{p}", &(i - 1).to_string())
            ));
        }
        src.push_str("d23 & G[0,3] d22");
        let phi: Formula<256> = Formula::parse(&src, &CHANNELS).unwrap();
        let printed = phi.display(&CHANNELS).to_string();
        assert!(
            printed.len() < 60 * phi.len(),
            "{} bytes for {} nodes:\n{printed}",
            printed.len(),
            phi.len()
        );
        let again: Formula<256> = Formula::parse(&printed, &CHANNELS).unwrap();
        assert!(again == phi, "{printed}");
        assert_eq!(again.display(&CHANNELS).to_string(), printed);
    }
}

#[test]
fn let_names_never_clash_with_channels() {
    let channels = ["x", "_f6", "__f6", "_fx"];
    let spec = "let b = x >= 1 & x <= 3 & _f6 >= 7 & _f6 <= 9; F[0,5] b & G[0,9] (__f6 > 0 -> b)";
    let phi: Formula<64> = Formula::parse(spec, &channels).unwrap();
    let printed = phi.display(&channels).to_string();
    assert!(printed.starts_with("let ___f6 = "), "{printed}");
    assert!(Formula::<64>::parse(&printed, &channels).unwrap() == phi);
}

/// An `|` of `&`-chains (operands `(group, index)`) written with random spellings and
/// redundant parentheses.
fn chains() -> impl Strategy<Value = (Vec<Vec<usize>>, Vec<u8>)> {
    (
        prop::collection::vec(prop::collection::vec(0usize..300, 1..40), 1..30),
        prop::collection::vec(any::<u8>(), 64),
    )
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(300))]

    /// Random or-of-and chains, hundreds of operands long, grouped at random: exact values
    /// offline and online, and the printer round-trips.
    #[test]
    fn random_chains_are_exact_and_round_trip((groups, choices) in chains()) {
        let mut pick = choices.iter().cycle();
        let mut next = || *pick.next().unwrap() as usize;
        let text = groups
            .iter()
            .map(|g| {
                let inner = g
                    .iter()
                    .map(|&i| predicate(i).0)
                    .collect::<Vec<_>>()
                    .join([" & ", " && ", " and "][next() % 3]);
                if next() % 2 == 0 { format!("({inner})") } else { inner }
            })
            .collect::<Vec<_>>()
            .join([" | ", " || ", " or "][next() % 3]);
        let phi: Formula<2048> = Formula::parse(&text, &CHANNELS).unwrap();
        let samples = signal(3);
        let trace = Trace::new(&samples, 2).unwrap();
        let got = robustness::evaluate_vec(&phi, &trace).unwrap();
        let expected: Vec<f64> = samples
            .chunks(2)
            .map(|s| {
                groups
                    .iter()
                    .map(|g| g.iter().map(|&i| value(predicate(i).1, s)).fold(f64::INFINITY, f64::min))
                    .fold(f64::NEG_INFINITY, f64::max)
            })
            .collect();
        prop_assert_eq!(&got, &expected, "{}", text);
        let printed = phi.display(&CHANNELS).to_string();
        let again: Formula<2048> = Formula::parse(&printed, &CHANNELS).unwrap();
        prop_assert!(again == phi, "{}\n{}", text, printed);
    }
}
