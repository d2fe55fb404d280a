//! `pastel-export`: the companion's command line.
//!
//! ```text
//! pastel-export dataset --scenario scenarios/paper.toml --per-spec N --seed S --out FILE
//!                       [--threads T] [--shard-size K] [--recoveries R] [--dtype f64|f32]
//! ```
//! Generates N verified expert trajectories per spec, each with R recovery records, into FILE
//! (safetensors), on all cores by default, with a progress bar. The file is the same byte for
//! byte for a given scenario, seed, shard size, R and dtype, whatever the machine and threads. Interrupted runs resume from `FILE.shards/`. Every value is
//! range-checked before anything runs; `--help` lists the ranges. Errors exit with status 2.

use std::ffi::OsStr;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

use clap::{Parser, Subcommand};
use indicatif::{ProgressBar, ProgressStyle};
use pastel_export::dataset::{
    self, Config, MAX_PER_SPEC, MAX_RECOVERIES, MAX_SHARD_SIZE, MAX_THREADS, Precision,
};
use pastel_export::scenario::Scenario;

#[derive(Parser, Debug)]
#[command(
    name = "pastel-export",
    version,
    about = "PASTEL's companion: verified expert datasets from a scenario file"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Generate N verified expert trajectories per spec into FILE (safetensors), resumably
    Dataset(DatasetArgs),
}

#[derive(clap::Args, Debug)]
// So that `--per-spec -3` is reported as a bad value, not as an unknown flag.
#[command(allow_negative_numbers = true)]
struct DatasetArgs {
    /// The scenario file (TOML, at most 1 MiB)
    #[arg(long, value_name = "FILE", value_parser = path)]
    scenario: PathBuf,
    /// Trajectories per spec, 1..=1000000 (and a file of at most 1 GiB)
    #[arg(long, value_name = "N", value_parser = count(MAX_PER_SPEC))]
    per_spec: usize,
    /// Seed of every draw (0..=2^64-1)
    #[arg(long, value_name = "S")]
    seed: u64,
    /// The dataset file to write (an existing file is replaced only if it is a dataset)
    #[arg(long, value_name = "FILE", value_parser = path)]
    out: PathBuf,
    /// Worker threads, 1..=1024 [default: the number of cores]
    #[arg(long, value_name = "T", value_parser = count(MAX_THREADS))]
    threads: Option<usize>,
    /// Trajectories per shard file (the unit of resumption), 1..=1000000
    #[arg(long, value_name = "K", default_value_t = 50, value_parser = count(MAX_SHARD_SIZE))]
    shard_size: usize,
    /// Recovery records per expert trajectory (perturbed step, re-solved rest), 0..=64
    #[arg(long, value_name = "R", default_value_t = 0, value_parser = count_from_zero(MAX_RECOVERIES))]
    recoveries: usize,
    /// Floating-point type of states, actions and robustness in the file
    #[arg(long, value_name = "TYPE", default_value = "f64", value_parser = ["f64", "f32"])]
    dtype: String,
}

/// A parser of integers in `0..=max`.
fn count_from_zero(
    max: usize,
) -> impl Fn(&str) -> Result<usize, String> + Clone + Send + Sync + 'static {
    move |text| match text.trim().parse::<u64>() {
        Ok(v) if v <= max as u64 => Ok(v as usize),
        _ => Err(format!("`{text}` is not an integer in 0..={max}")),
    }
}

/// A parser of integers in `1..=max` (a `usize`: every bound fits in 32 bits).
fn count(max: usize) -> impl Fn(&str) -> Result<usize, String> + Clone + Send + Sync + 'static {
    move |text| match text.trim().parse::<u64>() {
        Ok(v) if (1..=max as u64).contains(&v) => Ok(v as usize),
        _ => Err(format!("`{text}` is not an integer in 1..={max}")),
    }
}

/// A non-empty path.
fn path(text: &str) -> Result<PathBuf, String> {
    if OsStr::new(text).is_empty() {
        Err("the path is empty".into())
    } else {
        Ok(PathBuf::from(text))
    }
}

fn run(args: &DatasetArgs) -> Result<(), pastel_export::Error> {
    let text = Scenario::read_text(&args.scenario)?;
    let scenario = Scenario::from_toml(&text)?;
    // The default only is capped; a --threads past the range was refused by the parser.
    let threads = args
        .threads
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()))
        .min(MAX_THREADS);
    let config = Config {
        per_spec: args.per_spec,
        seed: args.seed,
        shard_size: args.shard_size,
        threads,
        recoveries: args.recoveries,
        precision: if args.dtype == "f32" {
            Precision::F32
        } else {
            Precision::F64
        },
    };
    config.validate(&scenario)?;
    // Bounded by MAX_SPECS × MAX_PER_SPEC.
    let total = (scenario.specs.len() * config.per_spec) as u64;
    let records = total * (1 + config.recoveries as u64);
    let bar = ProgressBar::new(total).with_style(
        ProgressStyle::with_template(
            "{elapsed_precise} [{bar:40}] {pos}/{len} expert trajectories (with their recoveries), eta {eta}",
        )
        .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    let started = Instant::now();
    let summary = dataset::generate(&scenario, &text, &config, &args.out, |done, _| {
        bar.set_position(done as u64)
    })?;
    bar.finish();
    let secs = started.elapsed().as_secs_f64();
    let (e, r) = (summary.expert, summary.recovery);
    let per = |work: u64, count: u64| work as f64 / count.max(1) as f64;
    let recoveries = total * config.recoveries as u64;
    eprintln!(
        "{records} records ({total} expert, {recoveries} recoveries) in {secs:.1} s ({:.1}/min \
         on {} threads) -> {}\n  expert: redrawn {} infeasible, {} capped, {} failed \
         verification; {:.0} nodes and {:.0} LP iterations per trajectory, {} solves stopped \
         at the node cap\n  recoveries: retried {} infeasible, {} capped, {} failed \
         verification; {:.0} nodes and {:.0} LP iterations per record",
        records as f64 / secs * 60.0,
        config.threads,
        args.out.display(),
        e.infeasible,
        e.capped,
        e.rejected,
        per(summary.expert_cost.nodes, total),
        per(summary.expert_cost.lp_iterations, total),
        summary.expert_cost.node_capped,
        r.infeasible,
        r.capped,
        r.rejected,
        per(summary.recovery_cost.nodes, recoveries),
        per(summary.recovery_cost.lp_iterations, recoveries),
    );
    Ok(())
}

fn main() -> ExitCode {
    // Usage errors print clap's message and exit with status 2; --help and --version with 0.
    let Cli {
        command: Command::Dataset(args),
    } = Cli::parse();
    match run(&args) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::from(2)
        }
    }
}
