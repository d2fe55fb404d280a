//! Offline robustness, ns per sample, over 100,000 samples:
//! - the reach-avoid formula `G[0,30] !O1 & F[0,15] G[0,10] R1` (boxes as four inequalities),
//!   in `f64` and `f32`;
//! - `G[0,b] (x > 0)` for b = 10, 100, 1000, 10000 (the cost must not grow with b).
//!
//! `cargo bench -p pastel-stl --bench offline`; criterion's `thrpt` is samples per second.

use criterion::{BenchmarkId, Criterion, Throughput, criterion_group, criterion_main};
use pastel_stl::{Formula, Real, Trace, robustness};
mod common;

use common::walk;
use std::hint::black_box;

const SAMPLES: usize = 100_000;
const CHANNELS: [&str; 2] = ["x", "y"];
const REACH_AVOID: &str = "let R1 = x >= 1 & x <= 3 & y >= 7 & y <= 9;
                           let O1 = x >= 4 & x <= 6 & y >= 4 & y <= 6;
                           G[0,30] !O1 & F[0,15] G[0,10] R1";

fn bench_formula<F: Real>(c: &mut Criterion, group: &str, id: BenchmarkId, spec: &str) {
    let phi: Formula = Formula::parse(spec, &CHANNELS).unwrap();
    let values = walk::<F>(SAMPLES);
    let trace = Trace::new(&values, 2).unwrap();
    let mut scratch = vec![F::ZERO; robustness::scratch_len(&phi, SAMPLES)];
    let mut g = c.benchmark_group(group);
    g.throughput(Throughput::Elements(SAMPLES as u64));
    g.bench_function(id, |b| {
        b.iter(|| {
            let rho = robustness::evaluate(&phi, &trace, &mut scratch).unwrap();
            black_box(rho[0]);
        })
    });
    g.finish();
}

fn reach_avoid(c: &mut Criterion) {
    bench_formula::<f64>(
        c,
        "offline/reach_avoid",
        BenchmarkId::from_parameter("f64"),
        REACH_AVOID,
    );
    bench_formula::<f32>(
        c,
        "offline/reach_avoid",
        BenchmarkId::from_parameter("f32"),
        REACH_AVOID,
    );
}

fn always_window(c: &mut Criterion) {
    for b in [10, 100, 1000, 10_000] {
        let spec = format!("G[0,{b}] (x > 0)");
        bench_formula::<f64>(c, "offline/always", BenchmarkId::from_parameter(b), &spec);
    }
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(30);
    targets = reach_avoid, always_window
}
criterion_main!(benches);
