//! `pastel-export`: the companion's command line.
//!
//! ```text
//! pastel-export dataset --scenario scenarios/paper.toml --per-spec N --seed S --out FILE
//!                       [--threads T] [--shard-size K]
//! ```
//! Generates N verified expert trajectories per spec into FILE (safetensors), on all cores by
//! default, with a progress bar. Interrupted runs resume from `FILE.shards/`.

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

use indicatif::{ProgressBar, ProgressStyle};
use pastel_export::dataset::{self, Config};
use pastel_export::scenario::Scenario;

const USAGE: &str = "usage: pastel-export dataset --scenario FILE --per-spec N --seed S --out FILE [--threads T] [--shard-size K]";

struct Args {
    scenario: PathBuf,
    out: PathBuf,
    config: Config,
}

fn parse_args() -> Result<Args, String> {
    let mut args = std::env::args().skip(1);
    if args.next().as_deref() != Some("dataset") {
        return Err(USAGE.into());
    }
    let threads = std::thread::available_parallelism().map_or(1, |n| n.get());
    let (mut scenario, mut out, mut per_spec, mut seed) = (None, None, None, None);
    let (mut threads, mut shard_size) = (threads, 50);
    while let Some(flag) = args.next() {
        let value = args
            .next()
            .ok_or_else(|| format!("{flag} needs a value\n{USAGE}"))?;
        let number = |v: &str| {
            v.parse::<u64>()
                .map_err(|_| format!("{flag}: `{v}` is not a non-negative integer"))
        };
        match flag.as_str() {
            "--scenario" => scenario = Some(PathBuf::from(value)),
            "--out" => out = Some(PathBuf::from(value)),
            "--per-spec" => per_spec = Some(number(&value)? as usize),
            "--seed" => seed = Some(number(&value)?),
            "--threads" => threads = number(&value)?.max(1) as usize,
            "--shard-size" => shard_size = number(&value)?.max(1) as usize,
            _ => return Err(format!("unknown argument {flag}\n{USAGE}")),
        }
    }
    match (scenario, out, per_spec, seed) {
        (Some(scenario), Some(out), Some(per_spec), Some(seed)) => Ok(Args {
            scenario,
            out,
            config: Config {
                per_spec,
                seed,
                shard_size,
                threads,
            },
        }),
        _ => Err(USAGE.into()),
    }
}

fn run(args: &Args) -> Result<(), pastel_export::Error> {
    let text =
        std::fs::read_to_string(&args.scenario).map_err(|source| pastel_export::Error::Io {
            path: args.scenario.clone(),
            source,
        })?;
    let scenario = Scenario::from_toml(&text)?;
    let total = (scenario.specs.len() * args.config.per_spec) as u64;
    let bar = ProgressBar::new(total).with_style(
        ProgressStyle::with_template(
            "{elapsed_precise} [{bar:40}] {pos}/{len} trajectories, eta {eta}",
        )
        .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    let started = Instant::now();
    let discards = dataset::generate(&scenario, &text, &args.config, &args.out, |done, _| {
        bar.set_position(done as u64)
    })?;
    bar.finish();
    let secs = started.elapsed().as_secs_f64();
    eprintln!(
        "{total} trajectories in {secs:.1} s ({:.1}/min on {} threads) -> {}; redrawn: {} infeasible, {} capped, {} failed verification",
        total as f64 / secs * 60.0,
        args.config.threads,
        args.out.display(),
        discards.infeasible,
        discards.timed_out,
        discards.rejected,
    );
    Ok(())
}

fn main() -> ExitCode {
    let args = match parse_args() {
        Ok(args) => args,
        Err(message) => {
            eprintln!("{message}");
            return ExitCode::from(2);
        }
    };
    match run(&args) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::from(2)
        }
    }
}
