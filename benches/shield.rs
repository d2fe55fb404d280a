//! The safety shield on the committed PACT and PASTEL, bare against shielded, in one run:
//! closed-loop satisfaction of φ1–φ3 (ρ(φ, 0) > 0 on the executed trajectory, by the runtime's
//! judge), invariant violations (the obstacle), the shield's interventions and corrections
//! (grid and QP), its
//! cost per tick next to the decoder's; then mission guidance, with its cost and the bytes
//! each look-ahead copies.
//!
//! ```sh
//! cargo bench --bench shield                          # guidance with K = 8 on 100 starts
//! PASTEL_GUIDANCE=4:30,16:30 cargo bench --bench shield   # other K, fewer starts
//! ```
//!
//! Prints numbers only; nothing here is a test.

use std::ops::ControlFlow;
use std::path::PathBuf;
use std::time::Instant;

use pastel::timed::Timed;
use pastel_export::data::scenario::{Scenario, ScenarioSpec};
use pastel_rt::KvCache;
use pastel_rt::dynamics::DoubleIntegrator;
use pastel_rt::guidance::Guided;
use pastel_rt::judge::{self, Verdict};
use pastel_rt::policy::{Native, Planner};
use pastel_rt::rollout::{rollout, rollout_with};
use pastel_rt::shield::{Closest, Intervention, Shield};
use pastel_rt::weights::{AlignedBytes, Weights};
use rand::SeedableRng;

/// Rollouts per spec.
const N: usize = 100;
/// Guidance runs as `K:N` pairs (candidates per tick, rollouts per spec), from
/// `PASTEL_GUIDANCE` (e.g. `4:30,16:30`); by default K = 8 on the 100 starts.
fn guidance_runs() -> Vec<(usize, usize)> {
    let text = std::env::var("PASTEL_GUIDANCE").unwrap_or_else(|_| "8:100".into());
    text.split(',')
        .filter_map(|pair| {
            let (k, n) = pair.trim().split_once(':')?;
            Some((k.parse().ok()?, n.parse::<usize>().ok()?.min(N)))
        })
        .filter(|&(k, n)| k >= 1 && n >= 1)
        .collect()
}
/// The candidates' spread (actions' units), as the issue's reference.
const SIGMA: f64 = 0.2;

/// The runtime's judge on an executed trajectory.
fn judged(
    spec: &ScenarioSpec,
    robot: &DoubleIntegrator,
    states: &[[f64; 4]],
    actions: &[[f64; 2]],
) -> Verdict {
    let mut scratch = vec![0.0; judge::scratch_len(spec)];
    judge::judge(spec, robot, states, actions, &mut scratch).unwrap()
}

fn main() {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let s = Scenario::load(&root.join("scenarios/paper.toml")).unwrap();
    let robot: DoubleIntegrator = s.dynamics.system().unwrap();
    let starts = |n: usize| {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
        (0..n)
            .map(|_| s.sample_initial(&mut rng).unwrap())
            .collect::<Vec<[f64; 4]>>()
    };
    println!(
        "The committed models, {N} rollouts per spec from seeded starts (seed 0), bare and \
         through the shield (grid; and the `qp` feature's closest action)"
    );
    println!();
    println!(
        "| model | spec | satisfied, bare | satisfied, shielded | invariant broken, bare | \
         invariant broken, shielded | interventions | correction, grid | correction, QP | decoder \
         per tick | shield per tick, grid | shield per tick, QP |"
    );
    println!("|---|---|---|---|---|---|---|---|---|---|---|---|");
    for model in ["pact", "pastel"] {
        let file =
            AlignedBytes::new(&std::fs::read(root.join(format!("models/{model}.pstw"))).unwrap());
        let weights = Weights::parse(file.as_bytes()).unwrap();
        let mut storage = vec![0.0_f32; KvCache::required_len(weights.header())];
        for name in ["phi1", "phi2", "phi3"] {
            let spec = s.spec(name).unwrap();
            let (mut sat, mut hits, mut sat_s, mut hits_s, mut interventions) = (0, 0, 0, 0, 0);
            let (mut decoder_ns, mut grid_ns, mut qp_ns) = (0.0, 0.0, 0.0);
            let (mut grid_fix, mut qp_fix, mut unsafe_ticks) = (0.0, 0.0, 0);
            let (mut states, mut actions) = ([[0.0; 4]; 31], [[0.0; 2]; 30]);
            for x0 in starts(N) {
                let planner =
                    Planner::new(Native::new(weights, &mut storage).unwrap(), &robot, 30).unwrap();
                let mut bare = Timed::new(planner);
                rollout(&mut bare, &robot, &spec, x0, &mut states, &mut actions).unwrap();
                let verdict = judged(&spec, &robot, &states, &actions);
                sat += usize::from(verdict.satisfied);
                hits += usize::from(verdict.invariant_violated());
                let mut planner = bare;
                for closest in [Closest::Grid, Closest::Qp] {
                    planner.clear();
                    let mut shield = Shield::new(planner, robot);
                    shield.set_closest(closest);
                    let t0 = Instant::now();
                    // The one loop, observed: every tick's report.
                    rollout_with(
                        &mut shield,
                        &robot,
                        &spec,
                        x0,
                        (&mut states, &mut actions),
                        |step, shield| {
                            // Paired: at each unsafe tick of the QP's rollout, its correction
                            // and the grid's at the same state.
                            if let Some(tick) =
                                shield.last_tick().filter(|_| step.proposed.is_some())
                                && closest == Closest::Qp
                                && tick.intervention == Some(Intervention::Unsafe)
                            {
                                qp_fix += tick.correction;
                                grid_fix += tick.grid_correction;
                                unsafe_ticks += 1;
                            }
                            ControlFlow::Continue(())
                        },
                    )
                    .unwrap();
                    let total = t0.elapsed().as_nanos() as f64;
                    // The model's work (PASTEL encodes the spec at reset), not the shield's.
                    let model = shield.policy().reset + shield.policy().acting();
                    let model = model.as_nanos() as f64;
                    let own = total - model;
                    if closest == Closest::Grid {
                        let verdict = judged(&spec, &robot, &states, &actions);
                        sat_s += usize::from(verdict.satisfied);
                        hits_s += usize::from(verdict.invariant_violated());
                        interventions += shield.interventions();
                        decoder_ns += model;
                        grid_ns += own;
                    } else {
                        qp_ns += own;
                    }
                    planner = shield.into_policy();
                }
            }
            let ticks = (N * 30) as f64;
            let per = |fix: f64| fix / unsafe_ticks.max(1) as f64;
            println!(
                "| {model} | {name} | {sat} % | {sat_s} % | {hits} | {hits_s} | {interventions} \
                 of {} ticks | {:.3} | {:.3} | {:.0} µs | {:.1} µs | {:.1} µs |",
                N * 30,
                per(grid_fix),
                per(qp_fix),
                decoder_ns / ticks / 1e3,
                grid_ns / ticks / 1e3,
                qp_ns / ticks / 1e3
            );
        }
    }
    println!();
    println!(
        "(correction: mean ‖executed − proposal‖ over the ticks of the QP's rollout at which \
         the proposal was unsafe, in actuator units, the QP's and the grid's at the same \
         states. Shield per tick: the shielded rollout's time less the decoder's, so it \
         includes the dynamics and the monitor's report)"
    );

    // Mission guidance inside the shield, on the first N of the same starts.
    let file = AlignedBytes::new(&std::fs::read(root.join("models/pastel.pstw")).unwrap());
    let weights = Weights::parse(file.as_bytes()).unwrap();
    let mut storage = vec![0.0_f32; KvCache::required_len(weights.header())];
    let mut storage_b = vec![0.0_f32; KvCache::required_len(weights.header())];
    let full_copy = {
        // What a look-ahead copied before: the whole live cache at the horizon.
        let header = weights.header();
        (header.n_layers as usize * 2 + 2)
            * header.d_model as usize
            * 4
            * header.max_tokens() as usize
            + 2 * header.d_model as usize * 4
    };
    for (k, n_guided) in guidance_runs() {
        println!();
        println!(
            "guidance: K = {k} candidates (the model's action and {} Gaussian perturbations, σ \
             = {SIGMA}), each completed greedily to the horizon on a copy of the KV cache and \
             the monitor, scored by ρ(φ, 0); then the shield; {n_guided} rollouts per spec",
            k - 1
        );
        println!();
        println!(
            "| spec | satisfied, shielded | satisfied, guided + shielded | invariant broken | time \
             per tick | imagined ticks per tick | bytes copied per candidate (before: {full_copy}) |"
        );
        println!("|---|---|---|---|---|---|---|");
        for name in ["phi1", "phi2", "phi3"] {
            let spec = s.spec(name).unwrap();
            let (mut sat, mut sat_g, mut hits) = (0, 0, 0);
            let (mut nanos, mut imagined, mut copied, mut scored) = (0.0, 0, 0, 0);
            let (mut states, mut actions) = ([[0.0; 4]; 31], [[0.0; 2]; 30]);
            for (i, x0) in starts(n_guided).iter().enumerate() {
                let main =
                    Planner::new(Native::new(weights, &mut storage).unwrap(), &robot, 30).unwrap();
                let mut shield = Shield::new(main, robot);
                rollout(&mut shield, &robot, &spec, *x0, &mut states, &mut actions).unwrap();
                sat += usize::from(judged(&spec, &robot, &states, &actions).satisfied);
                let main =
                    Planner::new(Native::new(weights, &mut storage).unwrap(), &robot, 30).unwrap();
                let imagine =
                    Planner::new(Native::new(weights, &mut storage_b).unwrap(), &robot, 30)
                        .unwrap();
                let guided = Guided::new(main, imagine, robot, (k, SIGMA, i as u64)).unwrap();
                let mut shield = Shield::new(guided, robot);
                let t0 = Instant::now();
                rollout_with(
                    &mut shield,
                    &robot,
                    &spec,
                    *x0,
                    (&mut states, &mut actions),
                    |step, shield| {
                        if let Some(look) = shield
                            .policy()
                            .last_look_ahead()
                            .filter(|_| step.proposed.is_some())
                        {
                            imagined += look.imagined_ticks;
                            copied += look.bytes_copied;
                            scored += look.candidates;
                        }
                        ControlFlow::Continue(())
                    },
                )
                .unwrap();
                nanos += t0.elapsed().as_nanos() as f64;
                let verdict = judged(&spec, &robot, &states, &actions);
                sat_g += usize::from(verdict.satisfied);
                hits += usize::from(verdict.invariant_violated());
            }
            let pct = |c: usize| 100.0 * c as f64 / n_guided as f64;
            let ticks = (n_guided * 30) as f64;
            println!(
                "| {name} | {:.0} % | {:.0} % | {hits} | {:.1} ms | {:.0} | {:.0} |",
                pct(sat),
                pct(sat_g),
                nanos / ticks / 1e6,
                imagined as f64 / ticks,
                copied as f64 / scored.max(1) as f64
            );
        }
    }
}
