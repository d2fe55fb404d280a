//! The printed table: one row per model and wrapping, each cell the specs' values side by side.

use crate::Row;
use crate::run::{Guidance, Mode, Record};

/// The paper's Table 2 (satisfaction over 100 rollouts, %): PACT, then PASTEL.
const PAPER: [(&str, [u32; 3]); 2] = [("PACT", [14, 41, 46]), ("PASTEL", [26, 75, 71])];

fn label(row: &Row, guidance: Guidance) -> String {
    let model = row.model.title();
    match row.mode {
        Mode::Off => model.to_owned(),
        Mode::Safety => format!("{model} + shield (safety)"),
        Mode::Guided => format!("{model} + shield (guided, K = {})", guidance.candidates),
        Mode::Repair => format!("{model} + shield (repair)"),
    }
}

/// `f` of each spec's records of `row`, joined with " / ".
fn cells(records: &[Record], row: &Row, specs: usize, f: impl Fn(&[&Record]) -> String) -> String {
    (0..specs)
        .map(|s| {
            let mine: Vec<&Record> = records
                .iter()
                .filter(|r| {
                    r.model == row.model
                        && r.shield_mode.unwrap_or(Mode::Off) == row.mode
                        && r.spec == s
                })
                .collect();
            f(&mine)
        })
        .collect::<Vec<_>>()
        .join(" / ")
}

fn percent(part: usize, whole: usize) -> String {
    format!("{:.0}", 100.0 * part as f64 / whole.max(1) as f64)
}

/// Prints the table of `records` and the paper's Table 2 under it.
pub fn table(
    rows: &[Row],
    specs: &[String],
    records: &[Record],
    backend: &str,
    n: usize,
    seed: u64,
    guidance: Guidance,
) {
    let names = specs.join(" / ");
    println!(
        "Closed loop through pastel-rt ({backend} backend): {n} rollouts per spec from seeded \
         initial states (seed {seed}), specs {names}"
    );
    println!();
    println!(
        "| | satisfied, % | mean ρ | invariant broken, % | outside the state bounds, % | \
         proposals outside the actuator box, % of steps | mean ‖Δu‖ | shield changed, % of \
         steps | latency per step, µs |"
    );
    println!("|---|---|---|---|---|---|---|---|---|");
    for row in rows {
        let k = specs.len();
        let satisfied = cells(records, row, k, |r| {
            percent(r.iter().filter(|r| r.satisfied).count(), r.len())
        });
        let rho = cells(records, row, k, |r| {
            format!(
                "{:.3}",
                r.iter().map(|r| r.robustness).sum::<f64>() / r.len().max(1) as f64
            )
        });
        let hits = cells(records, row, k, |r| {
            percent(r.iter().filter(|r| r.invariant_violated).count(), r.len())
        });
        let bounds = cells(records, row, k, |r| {
            percent(r.iter().filter(|r| r.outside_bounds > 0).count(), r.len())
        });
        let steps = |r: &[&Record]| r.iter().map(|r| r.actions.len()).sum::<usize>();
        let outside = cells(records, row, k, |r| {
            percent(r.iter().map(|r| r.proposals_outside_box).sum(), steps(r))
        });
        let smooth = cells(records, row, k, |r| {
            format!(
                "{:.3}",
                r.iter().map(|r| r.smoothness).sum::<f64>() / r.len().max(1) as f64
            )
        });
        let changed = if row.mode == Mode::Off {
            "–".to_owned()
        } else {
            cells(records, row, k, |r| {
                percent(r.iter().map(|r| r.shield_changed).sum(), steps(r))
            })
        };
        let latency = cells(records, row, k, |r| {
            format!(
                "{:.0}",
                r.iter().map(|r| r.latency_us).sum::<f64>() / r.len().max(1) as f64
            )
        });
        println!(
            "| {} | {satisfied} | {rho} | {hits} | {bounds} | {outside} | {smooth} | {changed} | \
             {latency} |",
            label(row, guidance)
        );
    }
    if rows.iter().any(|r| r.mode == Mode::Guided) {
        println!();
        println!(
            "The guided row is not a single rollout: each tick imagines up to {} completions \
             (the model's action and {} Gaussian perturbations, σ = {}) to the horizon and \
             executes the best; its latency says what that costs.",
            guidance.candidates,
            guidance.candidates.saturating_sub(1),
            guidance.sigma
        );
    }
    if specs == ["phi1", "phi2", "phi3"] {
        println!();
        println!("The paper's Table 2 (PyTorch, satisfied over 100 rollouts, %):");
        println!();
        println!("| | φ1 | φ2 | φ3 |");
        println!("|---|---|---|---|");
        for (name, [a, b, c]) in PAPER {
            println!("| {name} (paper) | {a} | {b} | {c} |");
        }
    }
}
