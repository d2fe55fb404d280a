//! The generator's throughput on one core, per spec of the paper scenario, with its
//! machine-independent cost beside the time: expert trajectories (redraws included, as the
//! dataset makes them), recovery records (perturbed step, re-solved rest, retries included),
//! and `continue_from` from the middle of a verified trajectory (the DAgger call).
//!
//! `cargo bench -p pastel-export --bench expert [-- N]` (N expert trajectories per spec,
//! default 40). Wall-clock figures vary about 2× between machines of one kind; nodes and LP
//! iterations do not vary at all.

use std::time::Instant;

use pastel_export::data::dataset;
use pastel_export::data::expert::{self, Cost, Microlp, Trajectory};
use pastel_export::data::scenario::Scenario;
use rand::SeedableRng;

#[derive(Default)]
struct Tally {
    count: u64,
    failed: u64,
    seconds: f64,
    slowest: f64,
    cost: Cost,
}

impl Tally {
    fn time(&mut self, started: Instant) {
        let s = started.elapsed().as_secs_f64();
        self.seconds += s;
        self.slowest = self.slowest.max(s);
    }

    fn row(&self, what: &str, name: &str, binaries: &str) -> String {
        let n = self.count.max(1) as f64;
        format!(
            "| {name} | {what} | {binaries} | {} | {} | {:.3} | {:.2} | {:.0} | {:.0} | {:.0} | {:.0}% |",
            self.count,
            self.failed,
            self.seconds / n,
            self.slowest,
            n / self.seconds * 60.0,
            self.cost.nodes as f64 / n,
            self.cost.lp_iterations as f64 / n,
            100.0 * self.cost.node_capped as f64 / n,
        )
    }
}

fn main() {
    let n: usize = std::env::args()
        .skip(1)
        .find_map(|a| a.parse().ok())
        .unwrap_or(40);
    let scenario = Scenario::from_toml(include_str!("../../scenarios/paper.toml")).unwrap();
    let solver = Microlp::from_scenario(&scenario).unwrap();
    let expert_margin = scenario.expert.min_robustness;
    let recovery_margin = scenario.recovery.min_robustness;
    println!(
        "| spec | records | binaries | kept | failed tries | s / record | slowest call, s | \
         records / min / core | nodes / record | LP iterations / record | stopped at the node \
         cap |"
    );
    println!("|---|---|---|---|---|---|---|---|---|---|---|");
    let mut rows = Vec::new();
    for (spec, name) in scenario.specs.keys().enumerate() {
        let phi = scenario.formula(name).unwrap();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(42);
        let binaries = pastel_export::data::micp::encode(
            &phi,
            &scenario.dynamics,
            [0.5, 0.5, 0.0, 0.0],
            expert_margin,
        )
        .unwrap()
        .binaries;
        // Expert trajectories, redraws in the cost and the time.
        let mut experts: Vec<Trajectory> = Vec::with_capacity(n);
        let mut tally = Tally::default();
        while experts.len() < n {
            let x0 = scenario.sample_initial(&mut rng).unwrap();
            let started = Instant::now();
            let got = expert::continue_from(
                &scenario,
                &phi,
                &[x0],
                &[],
                expert_margin,
                &solver,
                &mut tally.cost,
            )
            .unwrap();
            tally.time(started);
            match got {
                Ok(t) => experts.push(t),
                Err(_) => tally.failed += 1,
            }
        }
        tally.count = n as u64;
        rows.push(tally.row("expert", name, &binaries.to_string()));
        // One recovery per expert trajectory, exactly as the dataset draws it.
        let mut recovery = Tally::default();
        for (index, t) in experts.iter().enumerate() {
            for attempt in 0..scenario.recovery.attempts {
                let (states, actions) =
                    dataset::recovery_prefix(&scenario, 0, spec, index, 1, attempt, t);
                let started = Instant::now();
                let got = expert::continue_from(
                    &scenario,
                    &phi,
                    &states,
                    &actions,
                    recovery_margin,
                    &solver,
                    &mut recovery.cost,
                )
                .unwrap();
                recovery.time(started);
                if got.is_ok() {
                    recovery.count += 1;
                    break;
                }
                recovery.failed += 1;
            }
        }
        rows.push(recovery.row("recovery", name, "-"));
        // continue_from at fixed k from the expert's own states: one call each, no retry.
        for k in [5, 15, 25] {
            let mut call = Tally::default();
            for t in &experts {
                let started = Instant::now();
                let got = expert::continue_from(
                    &scenario,
                    &phi,
                    &t.states[..=k],
                    &t.actions[..k],
                    expert_margin,
                    &solver,
                    &mut call.cost,
                )
                .unwrap();
                call.time(started);
                call.count += 1;
                if got.is_err() {
                    call.failed += 1;
                }
            }
            rows.push(call.row(&format!("continue_from, k = {k}"), name, "-"));
        }
    }
    for row in rows {
        println!("{row}");
    }
}
