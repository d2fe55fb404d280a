//! The online monitor against `sentil` 0.3.1 (the fastest installable STL monitor), in one run
//! on the same signal: mean ns/sample online and offline, and the worst single-sample latency
//! (p99.99 and max) online.
//!
//! `cargo bench -p pastel-stl --bench monitor` (add `-- --quick` for a short run).
//!
//! Our monitor emits ρ(φ, t) for every t (delayed by hor(φ)) plus bounds on ρ(φ, 0); sentil's
//! online monitor tracks ρ(φ, 0) only. Both take one `f64` sample per call.

mod common;

use common::walk;
use std::hint::black_box;
use std::time::Instant;

use pastel_stl::{Formula, Monitor, Trace, robustness};

const SAMPLES: usize = 100_000;

struct Case {
    name: String,
    ours: String,
    sentil: String,
}

fn cases() -> Vec<Case> {
    let o1 = "x >= 4 && x <= 6 && y >= 4 && y <= 6";
    let r1 = "x >= 1 && x <= 3 && y >= 7 && y <= 9";
    let mut cases = vec![Case {
        name: "G[0,30] !O1 & F[0,15] G[0,10] R1".into(),
        ours: format!("G[0,30] !({o1}) && F[0,15] G[0,10] ({r1})"),
        sentil: format!("G[0,30] !({o1}) && F[0,15] (G[0,10] ({r1}))"),
    }];
    for b in [10, 100, 1000, 10_000] {
        cases.push(Case {
            name: format!("G[0,{b}] (x > 0)"),
            ours: format!("G[0,{b}] (x > 0)"),
            sentil: format!("G[0,{b}] (x > 0)"),
        });
    }
    cases
}

/// Best of `reps` runs of `f` over the whole signal, in ns per sample.
fn mean_ns(reps: usize, mut f: impl FnMut()) -> f64 {
    (0..reps)
        .map(|_| {
            let start = Instant::now();
            f();
            start.elapsed().as_nanos() as f64 / SAMPLES as f64
        })
        .fold(f64::INFINITY, f64::min)
}

/// p99.99 and max of single-call latencies, in ns.
fn tail(mut ns: Vec<u64>) -> (u64, u64) {
    ns.sort_unstable();
    (
        ns[(ns.len() as f64 * 0.9999) as usize - 1],
        *ns.last().unwrap(),
    )
}

type Ours = Monitor<f64, 64, 32_768>;

fn main() {
    let quick = std::env::args().any(|a| a == "--quick");
    let reps = if quick { 2 } else { 7 };
    let values: Vec<f64> = walk(SAMPLES);
    let samples: Vec<[f64; 2]> = values.chunks_exact(2).map(|s| [s[0], s[1]]).collect();
    println!("{SAMPLES} samples, best of {reps} runs; latency over one run, Instant per call\n");
    println!(
        "| formula | online ns/sample: ours | sentil | ratio | offline ns/sample: ours | sentil | ratio | online p99.99 / max ns: ours | sentil |"
    );
    println!("|---|---|---|---|---|---|---|---|---|");
    for case in cases() {
        let phi: Formula<64> = Formula::parse(&case.ours, &["x", "y"]).unwrap();

        // Ours, online.
        let mut ours: Box<Ours> = Box::new(Ours::new(&phi).unwrap());
        let ours_online = mean_ns(reps, || {
            ours.reset();
            for s in &samples {
                black_box(ours.push(s).unwrap());
            }
        });
        ours.reset();
        let ours_tail = tail(
            samples
                .iter()
                .map(|s| {
                    let t = Instant::now();
                    black_box(ours.push(s).unwrap());
                    t.elapsed().as_nanos() as u64
                })
                .collect(),
        );

        // sentil, online.
        let config = sentil::MonitorConfig::new();
        let mut theirs = sentil::Monitor::new(&case.sentil, config).unwrap();
        let order: Vec<usize> = ["x", "y"]
            .iter()
            .filter_map(|n| theirs.symbol_index(n).unwrap())
            .collect();
        let packed: Vec<Vec<f64>> = samples
            .iter()
            .map(|s| {
                let mut p = vec![0.0; order.len()];
                for (channel, &slot) in order.iter().enumerate() {
                    p[slot] = s[channel];
                }
                p
            })
            .collect();
        let sentil_online = mean_ns(reps, || {
            theirs.reset();
            for (t, p) in packed.iter().enumerate() {
                black_box(theirs.update_packed(t as f64, p).unwrap());
            }
        });
        theirs.reset();
        let sentil_tail = tail(
            packed
                .iter()
                .enumerate()
                .map(|(t, p)| {
                    let start = Instant::now();
                    black_box(theirs.update_packed(t as f64, p).unwrap());
                    start.elapsed().as_nanos() as u64
                })
                .collect(),
        );

        // Offline, every t.
        let trace = Trace::new(&values, 2).unwrap();
        let mut scratch = vec![0.0; robustness::scratch_len(&phi, SAMPLES)];
        let ours_offline = mean_ns(reps, || {
            black_box(robustness::evaluate(&phi, &trace, &mut scratch).unwrap()[0]);
        });
        let formula = sentil::Formula::parse(&case.sentil).unwrap();
        let mut strace =
            sentil::Trace::new((0..SAMPLES).map(|t| t as f64).collect::<Vec<_>>()).unwrap();
        strace
            .add_signal("x", samples.iter().map(|s| s[0]).collect::<Vec<_>>())
            .unwrap();
        strace
            .add_signal("y", samples.iter().map(|s| s[1]).collect::<Vec<_>>())
            .unwrap();
        let sentil_offline = mean_ns(reps, || {
            black_box(formula.robustness_signal(&strace).unwrap());
        });

        println!(
            "| `{}` | {:.1} | {:.1} | {:.2}× | {:.1} | {:.1} | {:.2}× | {} / {} | {} / {} |",
            case.name,
            ours_online,
            sentil_online,
            ours_online / sentil_online,
            ours_offline,
            sentil_offline,
            ours_offline / sentil_offline,
            ours_tail.0,
            ours_tail.1,
            sentil_tail.0,
            sentil_tail.1,
        );
    }
}
