//! The property the `parse` fuzz target checks, shared with the corpus-replay test
//! (`tests/fuzz_corpus.rs`) so that CI exercises it on stable.
//!
//! Any input: parsing returns (never panics). A parsed formula prints, re-parses to an equal
//! formula, prints identically again, and evaluates on a short trace without panicking.

use pastel_stl::{Formula, Trace, robustness};

/// Channels the fuzzer's specs may name (the planar robot's).
pub const CHANNELS: [&str; 6] = ["x", "y", "vx", "vy", "ux", "uy"];

pub fn parse_round_trip(data: &[u8]) {
    let Ok(text) = core::str::from_utf8(data) else {
        return;
    };
    let Ok(phi) = Formula::<128>::parse(text, &CHANNELS) else {
        return;
    };
    let printed = phi.display(&CHANNELS).to_string();
    let again = match Formula::<128>::parse(&printed, &CHANNELS) {
        Ok(f) => f,
        Err(e) => panic!(
            "printed text does not parse: {}\n{printed}",
            e.with_source(&printed)
        ),
    };
    assert!(
        again == phi,
        "round trip changed the formula:\n{text}\n{printed}"
    );
    assert_eq!(again.display(&CHANNELS).to_string(), printed);

    // Evaluation of whatever parsed: errors are fine, panics are not.
    let samples: Vec<f64> = (0..12 * CHANNELS.len())
        .map(|i| ((i * 37) % 11) as f64 - 5.0)
        .collect();
    let trace = Trace::new(&samples, CHANNELS.len()).unwrap();
    let a = robustness::evaluate_vec(&phi, &trace);
    let b = robustness::evaluate_vec(&again, &trace);
    assert_eq!(a.is_ok(), b.is_ok());
    if let (Ok(a), Ok(b)) = (a, b) {
        assert_eq!(a.len(), b.len());
        assert!(
            a.iter()
                .zip(&b)
                .all(|(x, y)| x == y || (x.is_nan() && y.is_nan()))
        );
    }
}
