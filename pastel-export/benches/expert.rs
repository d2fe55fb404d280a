//! Expert trajectories per minute per core, for each spec of the paper scenario: one thread,
//! seeded initial states, every trajectory verified (redraws included in the time).
//!
//! `cargo bench -p pastel-export --bench expert [-- N]` (N trajectories per spec, default 40).

use std::time::Instant;

use pastel_export::expert::{self, Microlp};
use pastel_export::scenario::Scenario;
use rand::SeedableRng;

fn main() {
    let n: usize = std::env::args()
        .skip(1)
        .find_map(|a| a.parse().ok())
        .unwrap_or(40);
    let scenario = Scenario::from_toml(include_str!("../../scenarios/paper.toml")).unwrap();
    let solver = Microlp::from_scenario(&scenario).unwrap();
    println!("| spec | binaries | kept | redrawn | s / trajectory | trajectories / min / core |");
    println!("|---|---|---|---|---|---|");
    for name in scenario.specs.keys() {
        let phi = scenario.formula(name).unwrap();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(42);
        let (mut kept, mut redrawn, mut binaries) = (0, 0, 0);
        let started = Instant::now();
        while kept < n {
            let x0 = scenario.sample_initial(&mut rng).unwrap();
            let enc = pastel_export::micp::encode(
                &phi,
                &scenario.dynamics,
                x0,
                scenario.expert.min_robustness,
            )
            .unwrap();
            binaries = enc.binaries;
            match expert::trajectory(&scenario, &phi, x0, &solver).unwrap() {
                Ok(_) => kept += 1,
                Err(_) => redrawn += 1,
            }
        }
        let secs = started.elapsed().as_secs_f64();
        println!(
            "| {name} | {binaries} | {kept} | {redrawn} | {:.3} | {:.0} |",
            secs / n as f64,
            n as f64 / secs * 60.0
        );
    }
}
