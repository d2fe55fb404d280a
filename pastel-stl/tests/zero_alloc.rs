//! A counting global allocator proves that parsing, building a monitor (by value or in place
//! in a `static`), pushing samples, evaluating offline into a caller buffer, and a rejected
//! sample allocate nothing, and neither do robustness gradients.

use std::sync::Mutex;

use pastel_stl::{Formula, Monitor, Trace, gradient, robustness};

#[path = "support/counting.rs"]
mod counting;
use counting::allocations;

const SPEC: &str = "let R1 = x >= 1 & x <= 3 & y >= 7 & y <= 9;
                    let O1 = x >= 4 & x <= 6 & y >= 4 & y <= 6;
                    G[0,30] !O1 & F[0,15] G[0,10] R1 & (x > 0 U[0,5] y > 1)";

static IN_PLACE: Mutex<Monitor<f64, 64, 512>> = Mutex::new(Monitor::empty());

#[test]
fn parse_build_push_and_offline_allocate_nothing() {
    // Everything the test itself needs is made before counting starts.
    let samples: [[f64; 2]; 200] = core::array::from_fn(|t| [2.0 + (t % 3) as f64 * 0.1, 8.0]);
    let flat: [f64; 400] = core::array::from_fn(|i| samples[i / 2][i % 2]);
    let mut scratch = [0.0_f64; 8192];
    let mut results = [0.0_f64; 200];
    let mut count = 0;

    let before = allocations();
    let phi: Formula<64> = Formula::parse(SPEC, &["x", "y"]).unwrap();
    let mut monitor: Monitor<f64, 64, 512> = Monitor::new(&phi).unwrap();
    for s in &samples {
        if let Some((_, r)) = monitor.push(s).unwrap().robustness {
            results[count] = r;
            count += 1;
        }
    }
    assert!(monitor.push(&[f64::NAN, 0.0]).is_err());
    assert!(monitor.push(&[0.0, f64::INFINITY]).is_err());
    let copy = monitor.clone();
    monitor.reset();
    // In place: a `static` built at compile time, loaded, pushed, and loaded again.
    let mut in_place = IN_PLACE.lock().unwrap();
    in_place.load(&phi).unwrap();
    let same_in_place = samples.iter().all(|s| {
        in_place
            .push(s)
            .unwrap()
            .robustness
            .map(|(t, r)| r == results[t])
            != Some(false)
    });
    in_place.load(&phi).unwrap();
    drop(in_place);
    let trace = Trace::new(&flat, 2).unwrap();
    let offline = robustness::evaluate(&phi, &trace, &mut scratch).unwrap();
    let same = offline.len() == count && offline.iter().zip(&results).all(|(a, b)| a == b);
    let after = allocations();

    assert_eq!(
        after - before,
        0,
        "allocations in parse / new / load / push / evaluate"
    );
    assert!(same, "online and offline disagree");
    assert!(same_in_place, "a monitor loaded in place disagrees");
    assert_eq!(copy.steps(), samples.len());
}

#[test]
fn gradients_allocate_nothing() {
    let phi: Formula<64> = Formula::parse(SPEC, &["x", "y"]).unwrap();
    let flat: [f32; 80] = core::array::from_fn(|i| if i % 2 == 0 { i as f32 * 0.1 } else { 8.0 });
    let trace = Trace::new(&flat, 2).unwrap();
    let mut scratch = [0.0_f32; 4096];
    let mut grad = [0.0_f32; 80];
    assert!(gradient::scratch_len(&phi, 40) <= scratch.len());

    let before = allocations();
    let exact = gradient::exact(&phi, &trace, &mut grad, &mut scratch).unwrap();
    let smooth = gradient::smooth(&phi, &trace, 0.1, &mut grad, &mut scratch).unwrap();
    let refused = gradient::smooth(&phi, &trace, f32::NAN, &mut grad, &mut scratch).is_err();
    let after = allocations();

    assert_eq!(after - before, 0, "allocations in exact / smooth");
    assert!(exact.rho.is_finite() && smooth.is_finite() && refused);
}

#[test]
fn the_counter_counts() {
    let before = allocations();
    let v = std::hint::black_box(vec![1u8; 16]);
    assert!(
        allocations() > before,
        "the counting allocator is not in effect"
    );
    drop(v);
}
