//! The online monitor against `sentil` 0.3.1 (the fastest installable STL monitor), in one run
//! on the same signal: mean ns/sample online and offline, and the worst single-sample latency
//! (p99.99 and max) online. Ratios are ours / sentil's: below 1 is faster.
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

/// Best of `reps` runs of `ours` and of `theirs`, alternating so that both see the same
/// machine, in ns per sample.
fn side_by_side(reps: usize, mut ours: impl FnMut(), mut theirs: impl FnMut()) -> (f64, f64) {
    let time = |f: &mut dyn FnMut()| {
        let start = Instant::now();
        f();
        start.elapsed().as_nanos() as f64 / SAMPLES as f64
    };
    let (mut a, mut b) = (f64::INFINITY, f64::INFINITY);
    for _ in 0..reps {
        a = a.min(time(&mut ours));
        b = b.min(time(&mut theirs));
    }
    (a, b)
}

/// Passes over the signal for the latency measurement.
const LATENCY_PASSES: usize = 5;

/// p99.99 and max single-call latency in ns. Each sample's latency is its minimum over
/// [`LATENCY_PASSES`] identical passes (after `reset`), which removes interrupts and
/// preemption that hit one pass but keeps any sample that is intrinsically slow.
fn tail(mut pass: impl FnMut(&mut Vec<u64>)) -> (u64, u64) {
    let mut best = vec![u64::MAX; SAMPLES];
    let mut ns = Vec::with_capacity(SAMPLES);
    for _ in 0..LATENCY_PASSES {
        ns.clear();
        pass(&mut ns);
        for (b, &n) in best.iter_mut().zip(&ns) {
            *b = (*b).min(n);
        }
    }
    best.sort_unstable();
    (
        best[(best.len() as f64 * 0.9999) as usize - 1],
        *best.last().unwrap(),
    )
}

type Ours = Monitor<f64, 64, 32_768>;

fn main() {
    let quick = std::env::args().any(|a| a == "--quick");
    let reps = if quick { 3 } else { 21 };
    let values: Vec<f64> = walk(SAMPLES);
    let samples: Vec<[f64; 2]> = values.chunks_exact(2).map(|s| [s[0], s[1]]).collect();
    println!(
        "{SAMPLES} samples; means: best of {reps} alternating runs each; latency: Instant around each call, \
         per-sample minimum over {LATENCY_PASSES} passes\n"
    );
    println!(
        "| formula | online ns/sample: ours | sentil | ratio | offline ns/sample: ours | sentil | ratio | online p99.99 / max ns: ours | sentil |"
    );
    println!("|---|---|---|---|---|---|---|---|---|");
    for case in cases() {
        let phi: Formula<64> = Formula::parse(&case.ours, &["x", "y"]).unwrap();
        let mut ours: Box<Ours> = Box::new(Ours::new(&phi).unwrap());
        let mut theirs = sentil::Monitor::new(&case.sentil, sentil::MonitorConfig::new()).unwrap();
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

        // Online, one sample per call.
        let (ours_online, sentil_online) = side_by_side(
            reps,
            || {
                ours.reset();
                for s in &samples {
                    black_box(ours.push(s).unwrap());
                }
            },
            || {
                theirs.reset();
                for (t, p) in packed.iter().enumerate() {
                    black_box(theirs.update_packed(t as f64, p).unwrap());
                }
            },
        );
        let ours_tail = tail(|ns| {
            ours.reset();
            for s in &samples {
                let t = Instant::now();
                black_box(ours.push(s).unwrap());
                ns.push(t.elapsed().as_nanos() as u64);
            }
        });
        let sentil_tail = tail(|ns| {
            theirs.reset();
            for (t, p) in packed.iter().enumerate() {
                let start = Instant::now();
                black_box(theirs.update_packed(t as f64, p).unwrap());
                ns.push(start.elapsed().as_nanos() as u64);
            }
        });

        // Offline, every t.
        let trace = Trace::new(&values, 2).unwrap();
        let mut scratch = vec![0.0; robustness::scratch_len(&phi, SAMPLES)];
        let formula = sentil::Formula::parse(&case.sentil).unwrap();
        let mut strace =
            sentil::Trace::new((0..SAMPLES).map(|t| t as f64).collect::<Vec<_>>()).unwrap();
        strace
            .add_signal("x", samples.iter().map(|s| s[0]).collect::<Vec<_>>())
            .unwrap();
        strace
            .add_signal("y", samples.iter().map(|s| s[1]).collect::<Vec<_>>())
            .unwrap();
        let (ours_offline, sentil_offline) = side_by_side(
            reps,
            || {
                black_box(robustness::evaluate(&phi, &trace, &mut scratch).unwrap()[0]);
            },
            || {
                black_box(formula.robustness_signal(&strace).unwrap());
            },
        );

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
