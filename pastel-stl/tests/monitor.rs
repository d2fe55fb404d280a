//! The online monitor against offline robustness and the brute-force oracle.

mod support;

use std::sync::Mutex;

use pastel_stl::{Monitor, MonitorError, Trace, parse, robustness};
use proptest::prelude::*;
use support::{CHANNELS, bounded_case, case, flatten, oracle, signal};

type M64 = Monitor<f64, 128, 4096>;
type M32 = Monitor<f32, 128, 4096>;

/// One monitor in a `static`, built by `const fn` and loaded in place, case after case: each
/// `load` replaces the previous case's formula.
static IN_PLACE: Mutex<M64> = Mutex::new(Monitor::empty());

proptest! {
    #![proptest_config(ProptestConfig::with_cases(10_000))]

    /// Pushed one by one, samples give exactly the offline values, in order, each as soon as
    /// it is determined; bounds on ρ(φ, 0) contain the final value and only tighten.
    #[test]
    fn online_equals_offline_and_bounds_are_sound(case in bounded_case(), signal in signal(40)) {
        let phi = parse(&case.text, &CHANNELS).unwrap();
        let expected = oracle(&case.expr, &signal);
        let values = flatten::<f64>(&signal);
        let offline = robustness::evaluate_vec(&phi, &Trace::new(&values, 3).unwrap()).unwrap();
        prop_assert_eq!(&offline, &expected);

        let mut m = M64::new(&phi).unwrap();
        let mut m32 = M32::new(&phi).unwrap();
        let horizon = phi.horizon(phi.root()) as usize;
        let (mut online, mut online32) = (Vec::new(), Vec::new());
        let (mut lo, mut hi) = (f64::NEG_INFINITY, f64::INFINITY);
        for (k, s) in signal.iter().enumerate() {
            let v = m.push(s).unwrap();
            prop_assert_eq!(v.step, k);
            // Bounds on the newest pending time contain its final value.
            let newest = m.bounds_at_newest().unwrap();
            if let Some(&final_value) = expected.get(k) {
                prop_assert!(newest.lo <= final_value && final_value <= newest.hi,
                    "t = {}: {} not in {:?}\nformula: {}", k, final_value, newest, case.text);
            }
            if let Some((t, r)) = v.robustness {
                prop_assert_eq!(t + horizon, k);
                online.push(r);
            } else {
                prop_assert!(k < horizon);
            }
            // Sound and monotone.
            prop_assert!(v.bounds.lo >= lo && v.bounds.hi <= hi, "bounds widened at {}: {:?}", k, v.bounds);
            (lo, hi) = (v.bounds.lo, v.bounds.hi);
            if let Some(&final_value) = expected.first() {
                prop_assert!(lo <= final_value && final_value <= hi,
                    "step {}: {} not in [{}, {}]\nformula: {}", k, final_value, lo, hi, case.text);
            }
            if k >= horizon {
                prop_assert_eq!((lo, hi), (expected[0], expected[0]));
            }
            let s32 = s.map(|x| x as f32);
            if let Some((_, r)) = m32.push(&s32).unwrap().robustness {
                online32.push(f64::from(r));
            }
        }
        prop_assert_eq!(&online, &expected, "formula: {}", case.text);
        prop_assert_eq!(&online32, &expected, "f32, formula: {}", case.text);
        prop_assert_eq!(m.value(phi.root()).map(|(_, r)| r), expected.last().copied());
    }

    /// A rejected sample leaves the monitor exactly as it was; `reset` makes it new.
    #[test]
    fn rejected_samples_change_nothing(case in bounded_case(), signal in signal(30), bad in 0usize..30, channel in 0usize..3) {
        let phi = parse(&case.text, &CHANNELS).unwrap();
        let mut m = M64::new(&phi).unwrap();
        let mut reference = M64::new(&phi).unwrap();
        for (k, s) in signal.iter().enumerate() {
            if k == bad {
                let mut poisoned = *s;
                poisoned[channel] = if k % 2 == 0 { f64::NAN } else { f64::INFINITY };
                // Rejected whether the formula reads the channel or not (STL.md).
                prop_assert_eq!(m.push(&poisoned), Err(MonitorError::NonFinite { sample: k, channel }));
                prop_assert_eq!(m.push(&[1.0, 2.0][..]).err(), (phi.channels_read() > 2).then_some(
                    MonitorError::SampleWidth { needed: phi.channels_read(), got: 2 }));
                if phi.channels_read() <= 2 {
                    reference.push(&[1.0, 2.0]).unwrap();
                }
            }
            prop_assert_eq!(m.push(s).unwrap(), reference.push(s).unwrap());
        }
        let replay: Vec<_> = signal.iter().map(|s| reference.push(s).unwrap().robustness).collect();
        let mut fresh = M64::new(&phi).unwrap();
        reference.reset();
        for (s, _) in signal.iter().zip(&replay) {
            prop_assert_eq!(reference.push(s).unwrap(), fresh.push(s).unwrap());
        }
    }

    /// A monitor loaded in place (a `static`, reused for formula after formula) gives the same
    /// verdicts as a fresh `new`, and answers the same queries.
    #[test]
    fn load_in_place_equals_new(case in bounded_case(), signal in signal(40)) {
        let phi = parse(&case.text, &CHANNELS).unwrap();
        let mut fresh = M64::new(&phi).unwrap();
        let mut reused = IN_PLACE.lock().unwrap();
        // Whatever it held before (the previous case, half-way through its signal).
        reused.load(&phi).unwrap();
        prop_assert_eq!(reused.root(), Some(phi.root()));
        for (id, _) in phi.nodes() {
            prop_assert_eq!(reused.horizon(id), phi.horizon(id));
        }
        for (k, s) in signal.iter().enumerate() {
            prop_assert_eq!(reused.push(s).unwrap(), fresh.push(s).unwrap(), "formula: {}", case.text);
            prop_assert_eq!(reused.bounds_at_newest(), fresh.bounds_at_newest());
            if k == signal.len() / 2 {
                for (id, _) in phi.nodes() {
                    prop_assert_eq!(reused.value(id), fresh.value(id));
                    prop_assert_eq!(reused.bounds_at_zero(id), fresh.bounds_at_zero(id));
                }
                // Leave it mid-signal for the next case's `load`.
                if case.text.len() % 2 == 0 {
                    break;
                }
            }
        }
    }

    /// Unbounded operators are rejected with the operator's position.
    #[test]
    fn unbounded_operators_are_rejected(case in case()) {
        let phi = parse(&case.text, &CHANNELS).unwrap();
        let unbounded = phi.nodes().find(|(_, n)| n.interval().is_some_and(|i| !i.is_bounded()));
        match (M64::new(&phi), unbounded) {
            (Ok(_), None) => {}
            (Err(MonitorError::Unbounded { offset, .. }), Some(_)) => {
                let op = &case.text[offset..];
                prop_assert!(["G", "F", "U", "always", "globally", "eventually", "finally", "until"]
                    .iter().any(|k| op.starts_with(k)), "offset {} points at {:?}", offset, op);
            }
            (Err(MonitorError::CapacityExceeded { .. }), _) => {}
            (r, u) => prop_assert!(false, "{:?} / {:?}", r.err(), u),
        }
    }
}

#[test]
fn unbounded_error_names_operator_and_byte() {
    let phi = parse("x > 0 & F[2,inf] y > 1", &CHANNELS).unwrap();
    assert_eq!(
        M64::new(&phi).unwrap_err(),
        MonitorError::Unbounded {
            operator: "F",
            offset: 8
        }
    );
    assert!(M64::new(&phi).unwrap_err().to_string().contains("byte 8"));
}

#[test]
fn capacity_is_checked_before_the_first_sample() {
    let phi = parse("G[0,10000] x > 0", &CHANNELS).unwrap();
    let needed = Monitor::<f32, 128, 64>::required_len(&phi).unwrap();
    // The window (values and block suffixes); nodes that keep one value need no ring.
    assert_eq!(needed, 2 * 10_001);
    assert_eq!(
        Monitor::<f32, 128, 64>::new(&phi).unwrap_err(),
        MonitorError::CapacityExceeded {
            needed,
            capacity: 64
        }
    );
}

#[test]
fn bounds_detect_secured_and_lost_early() {
    // Reach x > 5 within 10 steps while staying below 8 for 10 steps.
    let phi = parse("F[0,10] x > 5 & G[0,10] x < 8", &CHANNELS).unwrap();
    let mut m = M64::new(&phi).unwrap();
    let v = m.push(&[6.0, 0.0, 0.0]).unwrap();
    assert!(!v.bounds.secured() && !v.bounds.lost()); // G still open
    let v = m.push(&[9.0, 0.0, 0.0]).unwrap();
    assert!(v.bounds.lost(), "{:?}", v.bounds); // x = 9 broke G at step 1
    assert_eq!(v.bounds.hi, -1.0);

    let phi = parse("F[0,10] x > 5 | G[0,10] x < 8", &CHANNELS).unwrap();
    let mut m = M64::new(&phi).unwrap();
    assert!(!m.push(&[1.0, 0.0, 0.0]).unwrap().bounds.secured());
    let v = m.push(&[7.0, 0.0, 0.0]).unwrap();
    assert!(v.bounds.secured() && v.bounds.lo == 2.0, "{:?}", v.bounds); // F met at step 1
}

#[test]
fn arithmetic_overflow_into_nan_is_rejected_and_changes_nothing() {
    // f32: the coefficient 1e300 becomes ∞, and ∞ · 0 is NaN.
    let phi = parse("G[0,2] (1e300 * x > 0 | y > 0)", &CHANNELS).unwrap();
    let mut m = M32::new(&phi).unwrap();
    let mut reference = M32::new(&phi).unwrap();
    for s in [[1.0, 1.0, 0.0], [2.0, -1.0, 0.0]] {
        assert_eq!(m.push(&s).unwrap(), reference.push(&s).unwrap());
    }
    assert!(matches!(
        m.push(&[0.0, 1.0, 0.0]),
        Err(MonitorError::NotANumber { .. })
    ));
    for s in [[1.0, 1.0, 0.0], [3.0, 2.0, 0.0]] {
        assert_eq!(m.push(&s).unwrap(), reference.push(&s).unwrap());
    }
    // f64: two finite terms that overflow to +∞ and −∞.
    let phi = parse("1e308 * x + 1e308 * y > 0", &CHANNELS).unwrap();
    let mut m = M64::new(&phi).unwrap();
    assert!(matches!(
        m.push(&[10.0, -10.0, 0.0]),
        Err(MonitorError::NotANumber { .. })
    ));
    assert_eq!(m.steps(), 0);
    // 1e308 + 1e308 overflows to +∞: a legitimate (ordered) robustness.
    assert_eq!(
        m.push(&[1.0, 1.0, 0.0]).unwrap().robustness,
        Some((0, f64::INFINITY))
    );
}

#[test]
fn a_non_finite_unread_channel_is_rejected_and_changes_nothing() {
    // The formula reads x only; y and vx are in the sample but unread.
    let phi = parse("F[0,2] x > 1", &CHANNELS).unwrap();
    assert_eq!(phi.channels_read(), 1);
    let mut m = M32::new(&phi).unwrap();
    let mut reference = M32::new(&phi).unwrap();
    let good = [
        [0.0, 0.0, 0.0],
        [2.0, 5.0, 0.0],
        [1.5, 0.0, 3.0],
        [0.5, 1.0, 1.0],
    ];
    assert_eq!(m.push(&good[0]).unwrap(), reference.push(&good[0]).unwrap());
    for (channel, bad) in [(1, f32::NAN), (2, f32::INFINITY), (1, f32::NEG_INFINITY)] {
        let mut sample = good[1];
        sample[channel] = bad;
        assert_eq!(
            m.push(&sample),
            Err(MonitorError::NonFinite { sample: 1, channel })
        );
        assert_eq!(m.steps(), 1);
    }
    for s in &good[1..] {
        assert_eq!(m.push(s).unwrap(), reference.push(s).unwrap());
    }
    // A wider sample than the formula reads is checked whole too.
    assert_eq!(
        m.push(&[1.0, 1.0, 1.0, f32::NAN]),
        Err(MonitorError::NonFinite {
            sample: 4,
            channel: 3
        })
    );
}

#[test]
fn an_empty_monitor_refuses_samples_until_loaded() {
    static IDLE: Monitor<f32> = Monitor::empty();
    assert!(IDLE.is_empty());

    let mut m = M64::empty();
    assert_eq!(m.push(&[1.0, 2.0, 3.0]), Err(MonitorError::Empty));
    assert_eq!((m.steps(), m.root(), m.bounds_at_newest()), (0, None, None));
    assert!(MonitorError::Empty.to_string().contains("load"));

    let phi = parse("G[0,1] x > 0", &CHANNELS).unwrap();
    m.load(&phi).unwrap();
    assert!(!m.is_empty());
    m.push(&[1.0, 0.0, 0.0]).unwrap();
    assert_eq!(m.push(&[2.0, 0.0, 0.0]).unwrap().robustness, Some((0, 1.0)));

    // A failed load leaves it empty, whatever it held.
    let unbounded = parse("F[0,inf] x > 0", &CHANNELS).unwrap();
    assert!(matches!(
        m.load(&unbounded),
        Err(MonitorError::Unbounded { .. })
    ));
    assert!(m.is_empty());
    assert_eq!(m.push(&[1.0, 0.0, 0.0]), Err(MonitorError::Empty));
    let wide = parse("G[0,10000] x > 0", &CHANNELS).unwrap();
    assert!(matches!(
        m.load(&wide),
        Err(MonitorError::CapacityExceeded { .. })
    ));
    assert_eq!(m.push(&[1.0, 0.0, 0.0]), Err(MonitorError::Empty));
    // And loads again.
    m.load(&phi).unwrap();
    assert_eq!(m.push(&[3.0, 0.0, 0.0]).unwrap().step, 0);
}

#[test]
fn the_formula_can_go_once_loaded() {
    let samples: [[f64; 3]; 3] = [[1.0, -1.0, 0.0], [1.0, -1.0, 0.0], [0.5, 2.0, 0.0]];
    let spec = "x > 0 U[1,2] y > 0";
    let mut m = M32::empty();
    {
        let phi = parse(spec, &CHANNELS).unwrap();
        m.load(&phi).unwrap();
    } // `phi` dropped: the monitor holds all it needs.
    let verdicts: Vec<_> = samples
        .iter()
        .map(|s| m.push(&s.map(|v| v as f32)).unwrap().robustness)
        .collect();
    // ρ(0) = max over t' in [1, 2] of min(y(t'), min x[0, t'-1]) = max(min(-1, 1), min(2, 1)).
    assert_eq!(verdicts, [None, None, Some((0, 1.0))]);
    let values = flatten::<f32>(&samples);
    let phi = parse(spec, &CHANNELS).unwrap();
    let offline = robustness::evaluate_vec(&phi, &Trace::new(&values, 3).unwrap()).unwrap();
    assert_eq!(offline, [1.0]);
}
