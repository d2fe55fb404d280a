//! The printed table: one row per model and wrapping, each cell the specs' values side by side.

use std::collections::HashSet;

use crate::expert::Answer;
use crate::run::{Guidance, Mode, Record};
use crate::{Row, Settings};

/// The paper's Table 2 (satisfaction over 100 rollouts, %): PACT, then PASTEL.
const PAPER: [(&str, [u32; 3]); 2] = [("PACT", [14, 41, 46]), ("PASTEL", [26, 75, 71])];

fn label(row: &Row, guidance: Guidance) -> String {
    let model = row.model.title();
    match row.mode {
        Mode::Off => model.to_owned(),
        Mode::Safety => format!("{model} + shield (safety)"),
        Mode::Guided => format!("{model} + shield (guided, K = {})", guidance.candidates),
        Mode::Repair => format!("{model} + shield (repair)"),
        Mode::RepairZero => "zero actions + shield (repair)".to_owned(),
        Mode::Expert => "MILP expert (open loop)".to_owned(),
    }
}

/// `f` of each spec's records of `row`, joined with " / ".
fn cells(records: &[Record], row: &Row, specs: usize, f: impl Fn(&[&Record]) -> String) -> String {
    (0..specs)
        .map(|s| {
            let mine: Vec<&Record> = records
                .iter()
                .filter(|r| of_row(r, row) && r.spec == s)
                .collect();
            f(&mine)
        })
        .collect::<Vec<_>>()
        .join(" / ")
}

/// Which start of which case a record is.
fn key(r: &Record) -> (&str, usize, usize) {
    (r.case.as_deref().unwrap_or(""), r.spec, r.start_index)
}

/// Whether `r` is a rollout of `row`.
fn of_row(r: &Record, row: &Row) -> bool {
    r.model == row.model && r.shield_mode.unwrap_or(Mode::Off) == row.mode
}

/// `part / whole` in %, to one decimal: what the suite's overall lines print.
fn percent1(part: usize, whole: usize) -> String {
    format!("{:.1}", 100.0 * part as f64 / whole.max(1) as f64)
}

fn percent(part: usize, whole: usize) -> String {
    format!("{:.0}", 100.0 * part as f64 / whole.max(1) as f64)
}

/// Prints the table of `records`, and the paper's Table 2 under it when the run is the paper's
/// evaluation (`paper`: its robot, layout and specs).
pub fn table(
    rows: &[Row],
    specs: &[String],
    records: &[Record],
    backend: &str,
    (n, seed): (usize, u64),
    guidance: Guidance,
    paper: bool,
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
    lost(rows, records, guidance);
    if paper {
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

/// Prints the suite's table: each case's satisfaction under every row, then every row over
/// the whole suite (and over the starts the expert found a plan from: the satisfiable ones).
pub fn suite(
    rows: &[Row],
    cases: &[(String, Vec<String>)],
    records: &[Record],
    (n, seed): (usize, u64),
    settings: Settings,
) {
    let guidance = settings.guidance;
    // (case, spec, start) of every start the expert found a plan from.
    let satisfiable: HashSet<(&str, usize, usize)> = records
        .iter()
        .filter(|r| r.expert == Some(Answer::Found))
        .map(key)
        .collect();
    let expert = records.iter().any(|r| r.expert.is_some());
    println!(
        "The suite: {} cases nobody trained on, {n} rollouts each from seeded initial states \
         (seed {seed}), noise σ = {} on every executed action, the shield told it deviates by \
         at most {} (satisfied, %)",
        cases.iter().map(|c| c.1.len()).sum::<usize>(),
        settings.noise.sigma,
        settings.noise.bound
    );
    println!();
    let labels: Vec<String> = rows.iter().map(|r| label(r, guidance)).collect();
    println!("| case | {} |", labels.join(" | "));
    println!("|---|{}", "---|".repeat(rows.len()));
    for (case, specs) in cases {
        for (s, spec) in specs.iter().enumerate() {
            let cells: Vec<String> = rows
                .iter()
                .map(|row| {
                    let mine: Vec<&Record> = records
                        .iter()
                        .filter(|r| {
                            of_row(r, row) && r.case.as_deref() == Some(case) && r.spec == s
                        })
                        .collect();
                    percent(mine.iter().filter(|r| r.satisfied).count(), mine.len())
                })
                .collect();
            let name = if specs.len() == 1 {
                case.clone()
            } else {
                format!("{case} / {spec}")
            };
            println!("| {name} | {} |", cells.join(" | "));
        }
    }
    let overall = |filter: &dyn Fn(&Record) -> bool| -> Vec<String> {
        rows.iter()
            .map(|row| {
                let mine: Vec<&Record> = records
                    .iter()
                    .filter(|r| of_row(r, row) && filter(r))
                    .collect();
                percent1(mine.iter().filter(|r| r.satisfied).count(), mine.len())
            })
            .collect()
    };
    println!("| **overall** | {} |", overall(&|_| true).join(" | "));
    if expert {
        let cells = overall(&|r| satisfiable.contains(&key(r)));
        println!("| **the satisfiable starts** | {} |", cells.join(" | "));
    }
    println!();
    println!(
        "| | satisfied, % | of the satisfiable, % | mean ρ (finite) | invariant broken, % | \
         outside the state bounds, % | per tick after the first, µs | first tick, µs |"
    );
    println!("|---|---|---|---|---|---|---|---|");
    for (row, label) in rows.iter().zip(&labels) {
        let mine: Vec<&Record> = records.iter().filter(|r| of_row(r, row)).collect();
        let count = |f: &dyn Fn(&Record) -> bool| mine.iter().filter(|r| f(r)).count();
        let of_satisfiable = if expert {
            let feasible: Vec<&&Record> = mine
                .iter()
                .filter(|r| satisfiable.contains(&key(r)))
                .collect();
            percent1(
                feasible.iter().filter(|r| r.satisfied).count(),
                feasible.len(),
            )
        } else {
            "–".to_owned()
        };
        let finite: Vec<f64> = mine
            .iter()
            .map(|r| r.robustness)
            .filter(|v| v.is_finite())
            .collect();
        let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len().max(1) as f64;
        let later: Vec<f64> = mine
            .iter()
            .filter(|r| r.actions.len() > 1)
            .map(|r| {
                let ticks = r.actions.len() as f64;
                (r.latency_us * ticks - r.first_tick_us) / (ticks - 1.0)
            })
            .collect();
        let first: Vec<f64> = mine.iter().map(|r| r.first_tick_us).collect();
        let (later, first) = if row.mode == Mode::Expert {
            (
                "–".to_owned(),
                format!("{:.0} (the whole plan)", mean(&first)),
            )
        } else {
            (
                format!("{:.0}", mean(&later)),
                format!("{:.0}", mean(&first)),
            )
        };
        println!(
            "| {label} | {} | {of_satisfiable} | {:.3} | {} | {} | {later} | {first} |",
            percent1(count(&|r| r.satisfied), mine.len()),
            mean(&finite),
            percent(count(&|r| r.invariant_violated), mine.len()),
            percent(count(&|r| r.outside_bounds > 0), mine.len()),
        );
    }
    lost(rows, records, guidance);
    if expert {
        let answers = |a: Answer| records.iter().filter(|r| r.expert == Some(a)).count();
        println!();
        println!(
            "The expert (the MILP that made the training data, planning the whole episode from \
             the start with margin {}, open loop, no noise) found a plan from {} starts, proved \
             {} infeasible and stopped at its node cap on {} ({} rejected).",
            crate::expert::MARGIN,
            answers(Answer::Found),
            answers(Answer::Infeasible),
            answers(Answer::Capped),
            answers(Answer::Rejected)
        );
    }
}

/// Says, for each repair row, which rollouts it knew it had lost: no plan it found at any tick
/// satisfied the spec. It reports the best ρ it planned, and whether the shield still kept
/// the enforced invariants there.
fn lost(rows: &[Row], records: &[Record], guidance: Guidance) {
    for row in rows {
        let lost: Vec<&Record> = records
            .iter()
            .filter(|r| of_row(r, row) && r.planned_rho.is_some_and(|rho| rho <= 0.0))
            .collect();
        let Some(best) = lost.iter().filter_map(|r| r.planned_rho).reduce(f64::max) else {
            continue;
        };
        let of = records.iter().filter(|r| of_row(r, row)).count();
        // A start inside a forbidden box breaks that invariant at its first sample, whatever
        // the planner does; a break at a later sample is the planner's and the shield's.
        let safety = |r: &&&Record| r.violations.iter().any(|v| !v.obligation && v.first == 0);
        let at_start = lost.iter().filter(safety).count();
        let later = lost
            .iter()
            .filter(|r| r.violations.iter().any(|v| !v.obligation && v.first > 0))
            .count();
        println!();
        println!(
            "{}: lost {} of {of} rollouts, no plan found at any tick satisfied the spec (the best \
             planned ρ {best:.3}); of them, {at_start} started where an invariant already \
             failed and {later} broke one later.",
            label(row, guidance),
            lost.len(),
        );
    }
}
