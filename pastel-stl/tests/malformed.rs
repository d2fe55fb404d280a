//! Malformed input: every case gives a positioned error, none panics or overflows the stack.

use pastel_stl::{Formula, ParseErrorKind as K, parse};

const CHANNELS: [&str; 3] = ["x", "y", "vx"];

#[test]
fn each_malformed_input_gives_a_positioned_error() {
    let expected = |e: &'static str| K::UnexpectedToken { expected: e };
    #[rustfmt::skip]
    let table: &[(&str, usize, K)] = &[
        ("", 0, expected("a formula")),
        ("x >", 3, expected("a number or a channel")),
        ("x > 0 &", 7, expected("a formula")),
        ("(x > 0", 6, expected("`)`")),
        ("x > 0)", 5, K::TrailingInput),
        ("x > 0 y > 0", 6, K::TrailingInput),
        ("x", 1, K::MissingComparison),
        ("x + 1", 5, K::MissingComparison),
        ("x == 1", 2, K::MissingComparison),
        ("z > 0", 0, K::UnknownName),
        ("G[0,5] (x > 0 & speed < 1)", 16, K::UnknownName),
        ("x * y > 0", 2, K::NonLinear),
        ("x * 2 > 0", 2, K::NonLinear),
        ("2 * 3 > x", 4, K::NonLinear),
        ("2 * x * y > 0", 6, K::NonLinear),
        ("x > - - 1", 6, expected("a number or a channel")),
        ("x > 1e999", 4, K::NumberOutOfRange),
        ("x > 1.", 4, K::InvalidNumber),
        ("x > 1e+", 4, K::InvalidNumber),
        ("x > 0 ∧ y > 0", 6, K::UnexpectedChar('∧')),
        ("x > 0 @", 6, K::UnexpectedChar('@')),
        ("G[5,2] x > 0", 1, K::EmptyInterval { lo: 5, hi: 2 }),
        ("G[0.5,2] x > 0", 2, K::IntervalBoundNotInteger),
        ("G[1e3,2000] x > 0", 2, K::IntervalBoundNotInteger),
        ("G[0,99999999999] x > 0", 4, K::IntervalBoundOutOfRange),
        ("G[-1,2] x > 0", 2, expected("an integer interval bound")),
        ("G[0,2 x > 0", 6, expected("`]` to close the interval")),
        ("G[0;2] x > 0", 3, expected("`,` between interval bounds")),
        ("G[inf,2] x > 0", 2, expected("an integer interval bound")),
        ("G[0,4294967295] G[0,1] x > 0", 0, K::HorizonOverflow),
        ("x > 0 U[0,4294967295] F[0,1] y > 0", 6, K::HorizonOverflow),
        ("let x = y > 0; x", 4, K::LetShadowsChannel),
        ("let a = y > 0; let a = x > 0; a", 19, K::DuplicateLet),
        ("let a = y > 0 a", 14, expected("`;` after the `let` definition")),
        ("let = y > 0; x > 0", 4, expected("a name after `let`")),
        ("let a y > 0; a", 6, expected("`=`")),
        ("let a = b; let b = x > 0; a", 8, K::UnknownName),
        ("let a = a; a", 8, K::UnknownName),
        ("let a = x > 0; a + 1 > 0", 17, K::TrailingInput),
        ("let a = x > 0; 2 * a > 0", 19, K::FormulaInArithmetic),
        ("let a = x > 0; x + a > 0", 19, K::FormulaInArithmetic),
        ("let G = x > 0; G", 4, expected("a name after `let`")),
        ("x > 0 U[0,1] y > 0 U[0,1] x > 0", 19, K::TrailingInput),
        ("1e309 * x > 0", 0, K::NumberOutOfRange),
        ("1e308*x + 1e308*x > 0", 0, K::CoefficientOverflow),
        ("1e308 + 1e308 > x", 0, K::CoefficientOverflow),
    ];
    for &(src, offset, kind) in table {
        let err = parse(src, &CHANNELS).expect_err(src);
        assert_eq!(
            (err.offset, err.kind),
            (offset, kind),
            "{src:?}: {}",
            err.with_source(src)
        );
        // Rendering never panics and names the offset.
        assert!(
            err.with_source(src)
                .to_string()
                .contains(&format!("byte {offset}"))
        );
    }
}

#[test]
fn nesting_past_the_limit_is_an_error_not_a_stack_overflow() {
    for (open, close) in [
        ("(", ")"),
        ("!", ""),
        ("not ", ""),
        ("G[0,1] ", ""),
        ("F ", ""),
    ] {
        let src = format!("{}x > 0{}", open.repeat(100_000), close.repeat(100_000));
        let err = parse(&src, &CHANNELS).unwrap_err();
        assert_eq!(err.kind, K::TooDeep, "{open}");
    }
    let implies = "x > 0 -> ".repeat(100_000) + "x > 0";
    assert_eq!(parse(&implies, &CHANNELS).unwrap_err().kind, K::TooDeep);
    // Long flat chains are not deep: they are stored balanced (see tests/chains.rs).
    let chain = (0..200)
        .map(|i| format!("x > {i}"))
        .collect::<Vec<_>>()
        .join(" & ");
    assert!(Formula::<1024>::parse(&chain, &CHANNELS).is_ok());
    // But 65 nested parentheses around a chain still are.
    let nested = format!("{}{chain}{}", "(".repeat(65), ")".repeat(65));
    let err = Formula::<1024>::parse(&nested, &CHANNELS).unwrap_err();
    assert_eq!(err.kind, K::TooDeep);
}

#[test]
fn over_capacity_is_an_error() {
    let chain = (0..40)
        .map(|i| format!("x > {i}"))
        .collect::<Vec<_>>()
        .join(" | ");
    let err = Formula::<16>::parse(&chain, &CHANNELS).unwrap_err();
    assert_eq!(err.kind, K::CapacityExceeded { capacity: 16 });
    // Terms are bounded by the same capacity.
    let wide = format!("{} > 0", ["x", "y"].repeat(3).join(" + ")); // two distinct terms
    assert!(Formula::<2>::parse(&wide, &CHANNELS).is_ok());
    let err = Formula::<2>::parse("x + y + vx > 0", &CHANNELS).unwrap_err();
    assert_eq!(err.kind, K::CapacityExceeded { capacity: 2 });
}

#[test]
fn let_expansion_depth_is_bounded() {
    // Each definition doubles the tree; sharing keeps it small, the depth limit keeps it finite.
    let mut src = String::from("let d0 = x > 0;\n");
    for i in 1..32 {
        src.push_str(&format!("let d{i} = d{} & G[0,1] d{};\n", i - 1, i - 1));
    }
    src.push_str("d31");
    let phi = parse(&src, &CHANNELS).expect("sharing keeps 32 doublings small");
    assert_eq!(phi.len(), 1 + 2 * 31);
    let mut deep = String::from("let d0 = x > 0;\n");
    for i in 1..32 {
        deep.push_str(&format!("let d{i} = !(!d{});\n", i - 1));
    }
    deep.push_str("d31");
    assert_eq!(parse(&deep, &CHANNELS).unwrap_err().kind, K::TooDeep);
}

#[test]
fn non_finite_values_in_unread_channels_are_rejected_offline() {
    use pastel_stl::{EvalError, Trace, robustness};
    let phi = parse("G[0,1] x > 0", &CHANNELS).unwrap();
    // `vx` (channel 2) is never read, and still may not be NaN (STL.md).
    let samples = [1.0, 0.0, 0.0, 2.0, 0.0, f64::NAN];
    let trace = Trace::new(&samples, 3).unwrap();
    let mut scratch = [0.0; 64];
    assert_eq!(
        robustness::evaluate(&phi, &trace, &mut scratch),
        Err(EvalError::NonFinite {
            sample: 1,
            channel: 2
        })
    );
}

#[test]
fn errors_on_a_long_line_quote_an_excerpt_around_the_caret() {
    let chain = (0..3000)
        .map(|i| format!("x > {i}"))
        .collect::<Vec<_>>()
        .join(" & ");
    let spec = format!("{chain} & y >> 2 & {chain}");
    let mut phi = Box::new(Formula::<16384>::empty());
    let err = phi.load(&spec, &CHANNELS).unwrap_err();
    let shown = err.with_source(&spec).to_string();
    assert!(shown.len() < 400, "{} bytes:\n{shown}", shown.len());
    let lines: Vec<&str> = shown.lines().collect();
    assert!(
        lines[1].starts_with("  | …") && lines[1].ends_with('…'),
        "{shown}"
    );
    // The caret sits under the offending `>`.
    let column = lines[2].find('^').unwrap();
    assert_eq!(lines[1].chars().nth(column), Some('>'), "{shown}");
    assert!(shown.contains(&format!("column {}", err.offset + 1)));
}
