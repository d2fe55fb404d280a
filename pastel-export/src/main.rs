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
//!
//! ```text
//! pastel-export train --data FILE... --model pastel|pact --out DIR [--epochs N] [--minutes M] [--dagger R]
//!                     [--seed S] [...]
//! pastel-export train --out DIR --resume [--minutes M]
//! pastel-export evaluate --checkpoint DIR [--n 100] [--seed S] [--layout fixed|random]
//! ```
//! `train` trains PASTEL or the PACT baseline with a checkpoint per epoch (resumable) and a CSV
//! log; `evaluate` rolls a checkpoint out in closed loop and prints satisfaction per spec.

use std::ffi::OsStr;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

use clap::{Parser, Subcommand};
use indicatif::{ProgressBar, ProgressStyle};
use pastel_export::data::dataset::{
    self, Config, MAX_PER_SPEC, MAX_RECOVERIES, MAX_SHARD_SIZE, MAX_THREADS, Precision,
};
use pastel_export::data::scenario::Scenario;

#[derive(Parser, Debug)]
#[command(
    name = "pastel-export",
    version,
    about = "PASTEL's companion: verified expert datasets, training and closed-loop evaluation"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Generate N verified expert trajectories per spec into FILE (safetensors), resumably
    Dataset(DatasetArgs),
    /// Train PASTEL or the PACT baseline on dataset files (checkpoint per epoch, resumable)
    Train(TrainArgs),
    /// Roll a checkpoint out in closed loop and print satisfaction per spec
    Evaluate(EvaluateArgs),
    /// Export a checkpoint: the decode step and spec encoder as ONNX, and the native weight file
    Export(ExportArgs),
    /// Write a spec's model tokens and the spec encoder's inputs (JSON and .npy) for the ONNX graphs
    Tokens(TokensArgs),
}

#[derive(clap::Args, Debug)]
struct TokensArgs {
    /// The spec's text (may name the scenario's regions; at most 1 MiB)
    #[arg(long, value_name = "FILE", value_parser = path)]
    spec: PathBuf,
    /// The scenario whose regions, dynamics and horizon the spec is read and scaled with
    #[arg(long, value_name = "FILE", value_parser = path)]
    scenario: PathBuf,
    /// Rows the inputs are padded to: the model's max_spec_tokens (64 for the committed ones)
    #[arg(long, value_name = "N", default_value_t = 64, value_parser = count(pastel_export::tokens::MAX_ROWS))]
    rows: usize,
    /// Folder of spec.json, spec_tokens.npy, spec_padding.npy and spec_adjacency.npy
    #[arg(long, value_name = "DIR", value_parser = path)]
    out: PathBuf,
}

#[derive(clap::Args, Debug)]
struct ExportArgs {
    /// A checkpoint folder, or a run folder (its latest checkpoint)
    #[arg(long, value_name = "DIR", value_parser = path)]
    checkpoint: PathBuf,
    /// Path prefix of the files: PREFIX.onnx, PREFIX-spec.onnx (PASTEL) and PREFIX.pstw
    #[arg(long, value_name = "PREFIX", value_parser = path)]
    out: PathBuf,
    /// How PREFIX.pstw stores the matrices: f32 as trained; f16 (half the bytes) or int8 (a
    /// quarter, a scale per output column) write PREFIX.pstw alone, since the ONNX graphs are
    /// f32 and the same as the f32 export's
    #[arg(long, value_name = "ENCODING", default_value = "f32", value_parser = encoding)]
    weights: pastel_rt::weights::Encoding,
}

/// `--weights`: f32, f16 or int8.
fn encoding(s: &str) -> Result<pastel_rt::weights::Encoding, String> {
    use pastel_rt::weights::Encoding;
    Encoding::ALL
        .into_iter()
        .find(|e| e.to_string() == s)
        .ok_or_else(|| format!("`{s}` is not an encoding: f32, f16 or int8"))
}

/// `dataset`: generate (every shard and the file, or `--shards I..J` of them); `dataset merge`:
/// assemble the file from shards made anywhere.
#[derive(clap::Args, Debug)]
// So that `--per-spec -3` is reported as a bad value, not as an unknown flag.
#[command(allow_negative_numbers = true)]
struct DatasetArgs {
    /// `merge`: assemble FILE from every shard in FILE.shards/ (made with --shards, here or on
    /// other machines, then copied in), the bytes a one-machine run writes; give the settings
    /// the shards were made with
    #[arg(value_name = "STEP", value_parser = ["merge"])]
    step: Option<String>,
    #[command(flatten)]
    settings: DatasetSettings,
    /// Worker threads, 1..=1024 [default: the number of cores]
    #[arg(long, value_name = "T", value_parser = count(MAX_THREADS))]
    threads: Option<usize>,
    /// Make only shards I..J (of the count the run prints) into FILE.shards/, for a batch
    /// scheduler's array; then `dataset merge` with the same settings
    #[arg(long, value_name = "I..J", value_parser = shard_range, allow_hyphen_values = true)]
    shards: Option<std::ops::Range<usize>>,
}

/// What fixes a dataset's bytes (with the scenario file's text).
#[derive(clap::Args, Debug)]
struct DatasetSettings {
    /// The scenario file (TOML, at most 1 MiB)
    #[arg(long, value_name = "FILE", value_parser = path)]
    scenario: PathBuf,
    /// Trajectories per spec (or per task family), 1..=1000000 (and a file of at most 1 GiB)
    #[arg(long, value_name = "N", value_parser = count(MAX_PER_SPEC))]
    per_spec: usize,
    /// Seed of every draw (0..=2^64-1)
    #[arg(long, value_name = "S")]
    seed: u64,
    /// The dataset file to write (an existing file is replaced only if it is a dataset)
    #[arg(long, value_name = "FILE", value_parser = path)]
    out: PathBuf,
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

/// `I..J` with `I < J`: a half-open range of shard numbers.
fn shard_range(text: &str) -> Result<std::ops::Range<usize>, String> {
    let bad = || format!("`{text}` is not a range I..J of shard numbers with I < J (J excluded)");
    let (i, j) = text.trim().split_once("..").ok_or_else(bad)?;
    let number = |t: &str| t.parse::<usize>().map_err(|_| bad());
    let (i, j) = (number(i)?, number(j)?);
    if i < j { Ok(i..j) } else { Err(bad()) }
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

#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
enum ModelKind {
    /// Spec token, spec encoder, cross-attention and spec loss
    Pastel,
    /// The same decoder without any of them
    Pact,
}

#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
enum EncoderKind {
    /// Bidirectional transformer blocks over the spec's tokens
    Transformer,
    /// Graph convolutions over the formula's syntax graph
    Gcn,
}

#[derive(clap::Args, Debug)]
#[command(allow_negative_numbers = true)]
// The settings of a new run: --resume reads the saved ones and refuses these.
#[command(group(clap::ArgGroup::new("fresh").multiple(true)))]
struct TrainArgs {
    /// Dataset files of one robot: the first's scenario is the run's; a later one may add records of its specs or specs of its own; with --resume, the run's own
    #[arg(long, value_name = "FILE", num_args = 1.., value_parser = path, required_unless_present = "resume", group = "fresh")]
    data: Vec<PathBuf>,
    /// The model
    #[arg(long, value_enum, default_value_t = ModelKind::Pastel, group = "fresh")]
    model: ModelKind,
    /// The run folder (settings, log.csv, checkpoints)
    #[arg(long, value_name = "DIR", value_parser = path)]
    out: PathBuf,
    /// Continue the run in --out with its saved settings
    #[arg(long, conflicts_with = "fresh")]
    resume: bool,
    /// Epochs (the learning-rate schedule spans them), 1..=1000000
    #[arg(long, value_name = "N", default_value_t = 200, value_parser = count(1_000_000), group = "fresh")]
    epochs: usize,
    /// Stop after M minutes of this session (a checkpoint is written; --resume continues)
    #[arg(long, value_name = "M", value_parser = minutes)]
    minutes: Option<f64>,
    /// Seed of the split, weights, batch order and dropout
    #[arg(long, value_name = "S", default_value_t = 0, group = "fresh")]
    seed: u64,
    /// Trajectories per step, 1..=65536
    #[arg(long, value_name = "B", default_value_t = 64, value_parser = count(65_536), group = "fresh")]
    batch: usize,
    /// Peak learning rate
    #[arg(long, value_name = "LR", default_value_t = 5e-4, group = "fresh")]
    lr: f64,
    /// Width d, 1..=4096
    #[arg(long, value_name = "D", default_value_t = 128, value_parser = count(4096), group = "fresh")]
    d_model: usize,
    /// Decoder blocks, 1..=64
    #[arg(long, value_name = "L", default_value_t = 4, value_parser = count(64), group = "fresh")]
    layers: usize,
    /// Attention heads (divides d), 1..=64
    #[arg(long, value_name = "H", default_value_t = 4, value_parser = count(64), group = "fresh")]
    heads: usize,
    /// The spec encoder (PASTEL)
    #[arg(long, value_enum, default_value_t = EncoderKind::Transformer, group = "fresh")]
    encoder: EncoderKind,
    /// Spec-encoder layers (blocks or graph convolutions), 0..=64
    #[arg(long, value_name = "L", default_value_t = 2, group = "fresh")]
    encoder_layers: usize,
    /// PASTEL: every decoder block also attends to the spec encoder's token outputs (the spec
    /// memory), not only to the pooled spec token
    #[arg(long, group = "fresh")]
    memory: bool,
    /// PASTEL: no spec token in every timestep (a tick is [s_t, a_t]); the spec reaches the
    /// decoder through the memory (--memory) and the cross-attention
    #[arg(long, group = "fresh")]
    no_spec_token: bool,
    /// Candidate actions the head proposes at every step, each with a score (the model acts on
    /// the best-scored): more than one lets it commit to one way where the expert goes either
    /// way, 1..=16
    #[arg(long, value_name = "K", default_value_t = 1, value_parser = count(16), group = "fresh")]
    action_modes: usize,
    /// Dropout in training, [0, 1)
    #[arg(long, value_name = "P", default_value_t = 0.1, group = "fresh")]
    dropout: f64,
    /// Weight of the spec-relevance loss (PASTEL)
    #[arg(long, value_name = "W", default_value_t = 0.1, group = "fresh")]
    spec_weight: f32,
    /// Closed-loop rollouts per spec at each evaluated epoch (0: none)
    #[arg(long, value_name = "N", default_value_t = 10, group = "fresh")]
    eval_n: usize,
    /// Evaluate every E epochs (and after the last), 1..=1000000
    #[arg(long, value_name = "E", default_value_t = 1, value_parser = count(1_000_000), group = "fresh")]
    eval_every: usize,
    /// Train on the first N expert trajectories per spec of the files (with their recoveries)
    #[arg(long, value_name = "N", group = "fresh")]
    per_spec: Option<usize>,
    /// DAgger rounds: roll the policy out, label its states with the expert, train on them too
    #[arg(long, value_name = "ROUNDS", default_value_t = 0, group = "fresh")]
    dagger: usize,
    /// The first DAgger round follows this epoch (then one every --dagger-every epochs)
    #[arg(long, value_name = "E", default_value_t = 1, group = "fresh")]
    dagger_start: usize,
    /// Epochs between DAgger rounds
    #[arg(long, value_name = "E", default_value_t = 1, group = "fresh")]
    dagger_every: usize,
    /// Rollouts per spec in a DAgger round
    #[arg(long, value_name = "N", default_value_t = 200, group = "fresh")]
    dagger_rollouts: usize,
    /// Labelled steps per DAgger rollout
    #[arg(long, value_name = "K", default_value_t = 2, group = "fresh")]
    dagger_labels: usize,
}

#[derive(clap::Args, Debug)]
#[command(allow_negative_numbers = true)]
struct EvaluateArgs {
    /// A checkpoint folder, or a run folder (its latest checkpoint)
    #[arg(long, value_name = "DIR", value_parser = path)]
    checkpoint: PathBuf,
    /// Rollouts per spec, 1..=1000000
    #[arg(long, value_name = "N", default_value_t = 100, value_parser = count(1_000_000))]
    n: usize,
    /// Seed of the initial states (and layouts)
    #[arg(long, value_name = "S", default_value_t = 0)]
    seed: u64,
    /// The boxes: the scenario's [regions], or a layout drawn per rollout [default: what the
    /// checkpoint's scenario says]
    #[arg(long, value_enum)]
    layout: Option<LayoutKind>,
}

#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
enum LayoutKind {
    /// The scenario's [regions] boxes (the paper layout), also for a randomised-layout scenario
    Fixed,
    /// Boxes drawn per rollout (the scenario's [layout], or sides 1.5..2.5 at least 0.5 apart)
    Random,
}

/// A positive, finite number of minutes.
fn minutes(text: &str) -> Result<f64, String> {
    match text.trim().parse::<f64>() {
        Ok(m) if m.is_finite() && m > 0.0 => Ok(m),
        _ => Err(format!("`{text}` is not a positive number of minutes")),
    }
}

fn train(args: &TrainArgs) -> Result<(), pastel_export::Error> {
    use pastel_export::learn::dagger::Dagger;
    use pastel_export::learn::model::{Config, Encoder};
    use pastel_export::learn::train::{self, Session, Settings};
    let base = if args.model == ModelKind::Pastel {
        Config::default()
    } else {
        Config::pact()
    };
    let settings = Settings {
        data: args.data.clone(),
        model: Config {
            d_model: args.d_model,
            n_layers: args.layers,
            n_heads: args.heads,
            encoder_layers: args.encoder_layers,
            encoder: match args.encoder {
                EncoderKind::Transformer => Encoder::Transformer,
                EncoderKind::Gcn => Encoder::Gcn,
            },
            dropout: args.dropout,
            memory: args.memory,
            spec_token: !args.no_spec_token,
            action_modes: args.action_modes,
            ..base
        },
        seed: args.seed,
        epochs: args.epochs,
        batch: args.batch,
        lr: args.lr,
        spec_weight: args.spec_weight,
        eval_n: args.eval_n,
        eval_every: args.eval_every,
        per_spec: args.per_spec,
        dagger: Dagger {
            rounds: args.dagger,
            start: args.dagger_start,
            every: args.dagger_every,
            rollouts: args.dagger_rollouts,
            labels: args.dagger_labels,
        },
        ..Settings::default()
    };
    let session = Session {
        resume: args.resume,
        minutes: args.minutes,
        max_steps: None,
        progress: true,
    };
    let summary = train::run(&settings, &args.out, &session)?;
    let m = &summary.meta;
    eprintln!(
        "{} after {} steps ({} epochs, {:.0} s in all); this session {} steps at {:.2} steps/s -> {}",
        if summary.finished {
            "finished"
        } else {
            "stopped (resume with --resume)"
        },
        m.step,
        m.epoch,
        m.seconds,
        summary.session_steps,
        summary.session_steps as f64 / summary.session_step_seconds.max(1e-9),
        args.out.display()
    );
    if let Some(report) = &summary.report {
        eprint!("{report}");
    }
    Ok(())
}

fn evaluate(args: &EvaluateArgs) -> Result<(), pastel_export::Error> {
    use pastel_export::learn::evaluate::{self, Layouts, Options};
    let device = burn::tensor::Device::flex();
    let (model, meta, scenario) =
        pastel_export::learn::train::load_checkpoint(&args.checkpoint, &device)?;
    let layout = match args.layout {
        None => Layouts::Scenario,
        Some(LayoutKind::Fixed) => Layouts::Fixed,
        Some(LayoutKind::Random) => Layouts::Random,
    };
    let random = match layout {
        Layouts::Scenario => scenario.random_layout(),
        other => other == Layouts::Random,
    };
    let options = Options {
        n: args.n,
        seed: args.seed,
        layout,
        ..Options::default()
    };
    let started = Instant::now();
    let names = scenario.with_held_out(&meta.spec_names);
    let report = evaluate::evaluate(&model, &scenario, &names, &options)?;
    println!(
        "{} at step {} (epoch {}), {} rollouts per spec, seed {}, {} layout, {:.1} s",
        if meta.model.spec { "PASTEL" } else { "PACT" },
        meta.step,
        meta.epoch,
        args.n,
        args.seed,
        if random { "random" } else { "fixed" },
        started.elapsed().as_secs_f64()
    );
    print!("{report}");
    Ok(())
}

/// The scenario (file text and value) and the settings of a dataset run.
fn dataset_config(
    settings: &DatasetSettings,
    threads: usize,
) -> Result<(String, Scenario, Config), pastel_export::Error> {
    let text = Scenario::read_text(&settings.scenario)?;
    let scenario = Scenario::from_toml(&text)?;
    let config = Config {
        per_spec: settings.per_spec,
        seed: settings.seed,
        shard_size: settings.shard_size,
        threads,
        recoveries: settings.recoveries,
        precision: if settings.dtype == "f32" {
            Precision::F32
        } else {
            Precision::F64
        },
    };
    config.validate(&scenario)?;
    Ok((text, scenario, config))
}

fn merge(args: &DatasetArgs) -> Result<(), pastel_export::Error> {
    if args.shards.is_some() || args.threads.is_some() {
        return Err(pastel_export::Error::Setting {
            field: "merge".into(),
            value: None,
            rule: "assembles the shards already made: it takes no --shards or --threads".into(),
        });
    }
    let settings = &args.settings;
    let (text, scenario, config) = dataset_config(settings, 1)?;
    let started = Instant::now();
    dataset::merge(&scenario, &text, &config, &settings.out)?;
    let records = summary_records(&scenario, &config);
    eprintln!(
        "{records} records from {} shards in {:.1} s -> {}",
        dataset::shard_count(&scenario, &config)?,
        started.elapsed().as_secs_f64(),
        settings.out.display()
    );
    Ok(())
}

/// Records of the whole dataset (bounded by MAX_SPECS × MAX_PER_SPEC × (1 + MAX_RECOVERIES)).
fn summary_records(scenario: &Scenario, config: &Config) -> u64 {
    (scenario.task_names().len() * config.per_spec) as u64 * (1 + config.recoveries as u64)
}

fn run(args: &DatasetArgs) -> Result<(), pastel_export::Error> {
    // The default only is capped; a --threads past the range was refused by the parser.
    let threads = args
        .threads
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()))
        .min(MAX_THREADS);
    let (text, scenario, config) = dataset_config(&args.settings, threads)?;
    let out = &args.settings.out;
    // Bounded by MAX_SPECS × MAX_PER_SPEC.
    let total = (scenario.task_names().len() * config.per_spec) as u64;
    let records = summary_records(&scenario, &config);
    let bar = |len: usize| {
        ProgressBar::new(len as u64).with_style(
            ProgressStyle::with_template(
                "{elapsed_precise} [{bar:40}] {pos}/{len} expert trajectories (with their recoveries), eta {eta}",
            )
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
        )
    };
    let count = dataset::shard_count(&scenario, &config)?;
    eprintln!(
        "{records} records in {count} shards of {} expert trajectories -> {}.shards/",
        config.shard_size,
        out.display()
    );
    // A resumed run reuses the shards already made: its time is not the file's.
    let resumed = {
        let mut dir = out.as_os_str().to_owned();
        dir.push(".shards");
        std::path::Path::new(&dir).is_dir()
    };
    let started = Instant::now();
    if let Some(shards) = &args.shards {
        let progress = bar(0);
        dataset::generate_shards(
            &scenario,
            &text,
            &config,
            out,
            shards.clone(),
            |done, len| {
                progress.set_length(len as u64);
                progress.set_position(done as u64);
            },
        )?;
        progress.finish();
        eprintln!(
            "shards {}..{} of {count} in {:.1} s -> {}.shards/; when all {count} are there: \
             pastel-export dataset merge with the same settings",
            shards.start,
            shards.end,
            started.elapsed().as_secs_f64(),
            out.display()
        );
        return Ok(());
    }
    let bar = bar(total as usize);
    let summary = dataset::generate(&scenario, &text, &config, out, |done, _| {
        bar.set_position(done as u64)
    })?;
    bar.finish();
    let secs = started.elapsed().as_secs_f64();
    let (e, r) = (summary.expert, summary.recovery);
    let per = |work: u64, count: u64| work as f64 / count.max(1) as f64;
    let recoveries = total * config.recoveries as u64;
    let rate = if resumed {
        format!(
            "this run's time: it resumed, reusing the shards an earlier run made, on {} threads",
            config.threads
        )
    } else {
        format!(
            "{:.1}/min on {} threads",
            records as f64 / secs * 60.0,
            config.threads
        )
    };
    eprintln!(
        "{records} records ({total} expert, {recoveries} recoveries) in {secs:.1} s ({rate}) \
         -> {}\n  expert: redrawn {} infeasible, {} capped, {} failed \
         verification; {:.0} nodes and {:.0} LP iterations per trajectory, {} solves stopped \
         at the node cap\n  recoveries: retried {} infeasible, {} capped, {} failed \
         verification; {:.0} nodes and {:.0} LP iterations per record",
        out.display(),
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

fn export(args: &ExportArgs) -> Result<(), pastel_export::Error> {
    let files = pastel_export::export::export(&args.checkpoint, &args.out, args.weights)?;
    let size = |p: &std::path::Path| std::fs::metadata(p).map_or(0, |m| m.len());
    for path in files
        .decode
        .iter()
        .chain(&files.spec)
        .chain(std::iter::once(&files.weights))
    {
        eprintln!("{} ({} bytes)", path.display(), size(path));
    }
    if files.decode.is_none() {
        eprintln!(
            "{} weights: the ONNX graphs are f32, written by an export without --weights",
            args.weights
        );
    }
    Ok(())
}

fn tokens(args: &TokensArgs) -> Result<(), pastel_export::Error> {
    use pastel_export::tokens::{self, SpecInput};
    let scenario = Scenario::load(&args.scenario)?;
    let text = tokens::read_spec(&args.spec)?;
    let name = args.spec.display().to_string();
    let input = SpecInput::new(&scenario, &name, &text, args.rows)?;
    let files = input.write(&args.out)?;
    // Best effort: the files are written; a closed stderr loses only the summary.
    let _ = tokens::report(&input, &files, &mut std::io::stderr());
    Ok(())
}

fn main() -> ExitCode {
    // Usage errors print clap's message and exit with status 2; --help and --version with 0.
    let command = Cli::parse().command;
    // burn's many large tensors: before the first of them (learn::heap).
    if matches!(command, Command::Train(_) | Command::Evaluate(_)) {
        pastel_export::learn::heap::keep_freed_blocks();
    }
    let result = match command {
        Command::Dataset(args) if args.step.is_some() => merge(&args),
        Command::Dataset(args) => run(&args),
        Command::Train(args) => train(&args),
        Command::Evaluate(args) => evaluate(&args),
        Command::Export(args) => export(&args),
        Command::Tokens(args) => tokens(&args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::from(2)
        }
    }
}
