//! The spec tokenizer: every formula tokenizes in canonical order and decodes back to a formula
//! with the same meaning (the same arena, up to the order of terms inside predicates).

mod support;

use pastel_stl::tokens::{Kind, Scale, Token, TokenError, Tokens, feature_len};
use pastel_stl::{Formula, Trace, parse, robustness};
use proptest::prelude::*;
use support::{CHANNELS, case, flatten, signal};

const PLANAR: [&str; 6] = ["x", "y", "vx", "vy", "ux", "uy"];

fn paper_specs() -> Vec<String> {
    let boxes = "let R1 = x >= 1 & x <= 3 & y >= 7 & y <= 9;
                 let R2 = x >= 7 & x <= 9 & y >= 7 & y <= 9;
                 let R3 = x >= 7 & x <= 9 & y >= 1 & y <= 3;
                 let O1 = x >= 4 & x <= 6 & y >= 4 & y <= 6;";
    [
        "(F[0,10] R1 | F[10,20] R2) & F[20,30] R3 & G[0,30] !O1",
        "F[0,15] G[0,10] R1 & G[0,30] !O1",
        "F[0,15] (R1 & F[0,15] R2)",
    ]
    .iter()
    .map(|s| format!("{boxes}\n{s}"))
    .collect()
}

#[test]
fn the_paper_specs_tokenize_compactly_and_decode_exactly() {
    let mut lengths = Vec::new();
    for spec in paper_specs() {
        let phi = parse(&spec, &PLANAR).unwrap();
        let tokens: Tokens = Tokens::encode(&phi).unwrap();
        lengths.push(tokens.len());
        let back: Formula = tokens.decode().unwrap();
        assert_eq!(back, phi, "{spec}");
        assert_eq!(
            back.display(&PLANAR).to_string(),
            phi.display(&PLANAR).to_string()
        );
    }
    // φ1: ∧(3) ∨(2) F ∧(4) p p p p F ∧(4) …: every box is one arity-4 chain. In φ3,
    // `R1 & F R2` is one chain of five: R1's four predicates and the F.
    assert_eq!(lengths, [27, 15, 12]);
}

#[test]
fn the_first_spec_reads_as_its_structure() {
    let phi = parse(&paper_specs()[0], &PLANAR).unwrap();
    let tokens: Tokens = Tokens::encode(&phi).unwrap();
    let kinds: Vec<Kind> = tokens.iter().take(4).map(|t| t.kind).collect();
    assert_eq!(kinds, [Kind::And, Kind::Or, Kind::Eventually, Kind::And]);
    assert_eq!(tokens.get(0).unwrap().arity, 3);
    assert_eq!(tokens.get(3).unwrap().arity, 4);
    let f = tokens.get(2).unwrap();
    assert_eq!((f.interval.lo, f.interval.hi), (0, Some(10)));
    // x >= 1: coefficient 1 on x, constant 1, not strict.
    let p = tokens.get(4).unwrap();
    assert_eq!(p.coefficients, [1.0, 0.0, 0.0, 0.0, 0.0, 0.0]);
    assert_eq!((p.constant, p.strict), (1.0, false));

    let lo = [0.0, 0.0, -1.0, -1.0, -0.5, -0.5];
    let hi = [10.0, 10.0, 1.0, 1.0, 0.5, 0.5];
    let scale = Scale::new(30, lo, hi).unwrap();
    let mut v = [0.0f32; feature_len(6)];
    scale.features(f, &mut v).unwrap();
    assert_eq!(&v[..3], &[0.0, 1.0 / 3.0, 0.0]);
    scale.features(p, &mut v).unwrap();
    // x >= 1 on [0, 10]: x̂ >= (1 − 5) / 5.
    assert_eq!(&v[4..], &[0.0, -0.8, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0]);
}

#[test]
fn shared_subformulas_are_written_once_then_referred_to() {
    let spec = "let box = x >= 1 & x <= 3 & y >= 7 & y <= 9;
                F[0,5] box & G[0,9] (vx > 0 -> box)";
    let phi = parse(spec, &PLANAR).unwrap();
    let tokens: Tokens = Tokens::encode(&phi).unwrap();
    let refs: Vec<&Token<6>> = tokens
        .iter()
        .filter(|t| t.kind == Kind::Reference)
        .collect();
    assert_eq!(refs.len(), 1);
    assert_eq!(tokens.get(refs[0].target as usize).unwrap().kind, Kind::And);
    assert_eq!(tokens.decode::<128>().unwrap(), phi);

    // A doubling chain of lets: the tokens stay linear in the arena.
    let mut src = String::from("let d0 = x >= 1 & x <= 3 & y >= 7 & y <= 9;\n");
    for i in 1..24 {
        src.push_str(&format!("let d{i} = d{p} | G[0,1] d{p};\n", p = i - 1));
    }
    src.push_str("d23");
    let phi = parse(&src, &PLANAR).unwrap();
    let tokens: Tokens<256, 6> = Tokens::encode(&phi).unwrap();
    assert!(
        tokens.len() <= 4 * phi.len(),
        "{} tokens, {} nodes",
        tokens.len(),
        phi.len()
    );
    assert_eq!(tokens.decode::<128>().unwrap(), phi);
}

#[test]
fn limits_and_malformed_sequences_are_errors() {
    let phi = parse(&paper_specs()[0], &PLANAR).unwrap();
    assert_eq!(
        Tokens::<16, 6>::encode(&phi).unwrap_err(),
        TokenError::TooManyTokens { capacity: 16 }
    );
    assert_eq!(
        Tokens::<64, 1>::encode(&phi).unwrap_err(),
        TokenError::ChannelOutOfRange {
            channel: 1,
            channels: 1
        }
    );
    assert_eq!(
        Tokens::<64, 6>::encode(&Formula::<8>::empty()).unwrap_err(),
        TokenError::Empty
    );
    let tokens: Tokens = Tokens::encode(&phi).unwrap();
    let good = tokens.as_slice();
    // Truncated, extended, wrong arity, forward reference, NaN, empty window.
    let mut cases: Vec<Vec<Token<6>>> = vec![good[..good.len() - 1].to_vec()];
    let mut extra = good.to_vec();
    extra.push(good[4]);
    cases.push(extra);
    let mut arity = good.to_vec();
    arity[0].arity = 1;
    cases.push(arity);
    let mut forward = good.to_vec();
    forward[4] = Token {
        kind: Kind::Reference,
        target: 9,
        ..good[4]
    };
    cases.push(forward);
    let mut nan = good.to_vec();
    nan[4].coefficients[0] = f64::NAN;
    cases.push(nan);
    let mut window = good.to_vec();
    window[2].interval.lo = 11;
    cases.push(window);
    for case in cases {
        let tokens = Tokens::<64, 6>::from_slice(&case).unwrap();
        assert!(matches!(
            tokens.decode::<128>(),
            Err(TokenError::Malformed { .. })
        ));
    }
    assert_eq!(
        tokens.decode::<8>().unwrap_err(),
        TokenError::CapacityExceeded { capacity: 8 }
    );
    assert_eq!(
        Scale::new(0, [0.0], [1.0]).unwrap_err(),
        TokenError::BadScale
    );
    assert_eq!(
        Scale::new(1, [0.0], [f64::INFINITY]).unwrap_err(),
        TokenError::BadScale
    );
    assert_eq!(
        Scale::new(1, [1.0], [1.0]).unwrap_err(),
        TokenError::BadScale
    );
    let scale = Scale::new(30, [0.0; 6], [1.0; 6]).unwrap();
    assert!(matches!(
        scale.features(&good[0], &mut [0.0; 3]),
        Err(TokenError::FeatureLength {
            expected: 12,
            got: 3
        })
    ));
}

/// A constant finite in `f64` but past `f32::MAX` once scaled is refused, not read as
/// infinity; one just inside is kept.
#[test]
fn a_feature_past_f32_is_non_finite() {
    let scale = Scale::new(30, [0.0], [10.0]).unwrap();
    for (text, overflows) in [("x > 1e308", true), ("x > 2e39", true), ("x > 1e38", false)] {
        let phi = parse(text, &["x"]).unwrap();
        let tokens: Tokens<4, 1> = Tokens::encode(&phi).unwrap();
        let mut out = [0.0_f32; feature_len(1)];
        let got = scale.features(&tokens.as_slice()[0], &mut out);
        if overflows {
            assert_eq!(got, Err(TokenError::NonFinite), "{text}");
        } else {
            assert!(got.is_ok() && out.iter().all(|v| v.is_finite()), "{text}");
        }
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(2_000))]

    /// Random formulas in every surface syntax: decoding gives a formula with the same values
    /// everywhere, and re-tokenizing it gives the same tokens (the sequence is canonical).
    #[test]
    fn decode_inverts_encode(case in case(), signal in signal(24)) {
        let phi = parse(&case.text, &CHANNELS).unwrap();
        let tokens: Tokens<512, 3> = Tokens::encode(&phi).unwrap();
        let back: Formula<256> = tokens.decode().unwrap();
        prop_assert_eq!(back.horizon(back.root()), phi.horizon(phi.root()));
        let again: Tokens<512, 3> = Tokens::encode(&back).unwrap();
        prop_assert_eq!(&again, &tokens, "{}", case.text);

        let values = flatten::<f64>(&signal);
        let trace = Trace::new(&values, CHANNELS.len()).unwrap();
        let a = robustness::evaluate_vec(&phi, &trace).unwrap();
        let b = robustness::evaluate_vec(&back, &trace).unwrap();
        prop_assert_eq!(a, b, "{}", case.text);
    }
}

/// Any token: a random kind, arity, window, numbers (NaN and infinities included), target.
fn any_token() -> impl Strategy<Value = Token<3>> {
    let kinds = [
        Kind::True,
        Kind::False,
        Kind::Predicate,
        Kind::Not,
        Kind::And,
        Kind::Or,
        Kind::Implies,
        Kind::Always,
        Kind::Eventually,
        Kind::Until,
        Kind::Reference,
    ];
    let number = prop_oneof![
        4 => (-8i32..8).prop_map(|q| f64::from(q) / 4.0),
        1 => Just(f64::NAN),
        1 => Just(f64::INFINITY),
        1 => Just(f64::MAX),
    ];
    (
        0..kinds.len(),
        0u16..5,
        (0u32..6, prop::option::weighted(0.8, 0u32..8)),
        [number.clone(), number.clone(), number.clone()],
        number,
        any::<bool>(),
        0u16..12,
    )
        .prop_map(
            move |(k, arity, (lo, hi), coefficients, constant, strict, target)| Token {
                kind: kinds[k],
                arity,
                interval: pastel_stl::Interval { lo, hi },
                coefficients,
                constant,
                strict,
                target,
            },
        )
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(20_000))]

    /// Decoding arbitrary token sequences never panics; whatever decodes is a formula whose
    /// own tokens decode to it again.
    #[test]
    fn arbitrary_tokens_decode_to_a_formula_or_an_error(
        tokens in prop::collection::vec(any_token(), 0..24),
    ) {
        let tokens = Tokens::<32, 3>::from_slice(&tokens).unwrap();
        if let Ok(phi) = tokens.decode::<64>() {
            let again: Tokens<128, 3> = Tokens::encode(&phi).unwrap();
            let back: Formula<64> = again.decode().unwrap();
            prop_assert!(back == phi);
        }
    }
}
