//! The paper's evaluation through the runtime that would fly: the committed PACT and PASTEL
//! in closed loop on each spec from 100 seeded initial states, bare, through the safety
//! shield, and guided inside it; one table, and the paper's Table 2 under it when the run is
//! the paper's evaluation (its layout and specs).
//!
//! ```sh
//! cargo run --release --example rollout                       # the default: all four rows
//! cargo run --release --features onnx --example rollout -- --n 20 --shield safety --backend tract
//! cargo run --release --example rollout -- --json runs/rollouts.json --plot runs/plots
//! cargo run --release --example rollout -- --spec-file examples/data/phi2.stl
//! ```
//!
//! Initial states are `pastel-export evaluate`'s draws (`--seed`, rollout i): positions
//! uniform in the workspace outside every region, at rest. Every number is measured in this
//! run; satisfaction is ρ(φ, 0) > 0 on the executed trajectory, by `pastel-stl`.

mod expert;
mod plot;
mod report;
mod run;
mod suite;

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use clap::Parser;
use indicatif::{ProgressBar, ProgressStyle};
use pastel_export::data::scenario::draw_start;
use pastel_export::data::scenario::{
    FORMULA_CAPACITY, Region, Scenario, ScenarioSpec, region_lets,
};
use pastel_rt::KvCache;
use pastel_rt::dynamics::DoubleIntegrator;
use pastel_rt::policy::{Native, Planner, SpecTokens};
use pastel_rt::repair::{Budget, Receding, Warm};
use pastel_rt::weights::{AlignedBytes, Weights};
use pastel_stl::monitor::DEFAULT_BUFFER;
use pastel_stl::{Monitor, MonitorError};
use rayon::prelude::*;

use run::{Guidance, LookAhead, Mode, Model, Noise, Record, RunError, Task};

/// Largest `--n`.
const MAX_N: usize = 100_000;
/// Largest spec file read.
const MAX_SPEC_BYTES: u64 = 1 << 20;
/// Most gradient steps repair may take per tick (a bound on a tick's work).
const MAX_REPAIR_ITERATIONS: usize = 100_000;

#[derive(Parser, Debug)]
#[command(
    about = "The paper's closed-loop evaluation through pastel-rt: PACT, PASTEL, PASTEL \
                   through the safety shield and guided inside it (the paper's Table 2 beside it on the \
                   paper's layout and specs)"
)]
struct Args {
    /// Seed of the initial states (the same draws as `pastel-export evaluate --seed`)
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Rollouts per spec and row, 1..=100000
    #[arg(long, default_value_t = 100)]
    n: usize,
    /// The scenario: dynamics, regions, specs, initial states
    #[arg(long, default_value = DEFAULT_SCENARIO)]
    scenario: PathBuf,
    /// Run every scenario (`*.toml`) of DIR, all its specs, and print one table: each case
    /// and overall, with the MILP expert's plan as the reference of what is satisfiable
    #[arg(long, value_name = "DIR", conflicts_with_all = ["scenario", "spec_file", "plot"])]
    suite: Option<PathBuf>,
    /// One spec in the STL dialect instead of the scenario's (its regions may be named: the
    /// scenario's boxes are defined before it)
    #[arg(long, value_name = "FILE")]
    spec_file: Option<PathBuf>,
    /// Where the models are: NAME.pstw (native), NAME.onnx and pastel-spec.onnx (tract, ort)
    #[arg(long, default_value = DEFAULT_MODELS)]
    models: PathBuf,
    /// PASTEL's weight file for the native backend, instead of MODELS/pastel.pstw (another
    /// checkpoint exported with `pastel-export export`)
    #[arg(long, value_name = "FILE")]
    pastel_weights: Option<PathBuf>,
    /// The runtime that decodes
    #[arg(long, value_enum, default_value_t = BackendKind::Native)]
    backend: BackendKind,
    /// Which rows: all four (the default; with --suite, every wrapping, the zero-action repair
    /// and the expert), or both models with one wrapping
    #[arg(long, value_enum)]
    shield: Option<Mode>,
    /// Guidance's candidates per tick (the model's action and K − 1 perturbations), 1..=64
    #[arg(long, default_value_t = 2)]
    candidates: usize,
    /// Guidance ends a tick's search once a candidate's imagined completion satisfies the
    /// spec by this much (inf: every candidate, every tick)
    #[arg(long, default_value_t = 0.25)]
    enough: f64,
    /// Guidance's perturbation (standard deviation, the actions' units), 0..=10
    #[arg(long, default_value_t = 0.2)]
    sigma: f64,
    /// Repair's gradient steps at the first tick, for each warm start (the model's
    /// completion, zero actions)
    #[arg(long, default_value_t = 200)]
    repair_first: usize,
    /// Repair's gradient steps at every later tick
    #[arg(long, default_value_t = 20)]
    repair_tick: usize,
    /// Gaussian noise (standard deviation, the actions' units) added to every executed
    /// action, seeded by --seed, the same draws for every row; 0..=1
    #[arg(long, default_value_t = 0.0)]
    noise: f64,
    /// The shield's bound on each executed action component's deviation from its choice: it
    /// keeps the invariants one step ahead whatever the deviation within it (default: 3 × the
    /// noise's σ)
    #[arg(long)]
    disturbance: Option<f64>,
    /// Repair's margin: a tick stops climbing once its plan satisfies the spec by this much
    /// (more keeps plans further from every edge, for more iterations)
    #[arg(long, default_value_t = 0.25)]
    repair_margin: f64,
    /// Repair imagines the model's completion again at a tick whose plan is lost (up to the
    /// rest of the episode in decoder ticks)
    #[arg(long)]
    reimagine: bool,
    /// Write one JSON record per trajectory to FILE
    #[arg(long, value_name = "FILE")]
    json: Option<PathBuf>,
    /// Write SVG pictures into DIR (trajectories, the online monitor's bounds)
    #[arg(long, value_name = "DIR")]
    plot: Option<PathBuf>,
    /// Worker threads for the native backend, 1..=1024 [default: the number of cores]
    #[arg(long)]
    threads: Option<usize>,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
enum BackendKind {
    /// pastel-rt's no_std decoder over the weight file
    Native,
    /// tract over the ONNX files
    Tract,
    /// ONNX Runtime over the ONNX files (its library from .ort/ or ORT_DYLIB_PATH)
    Ort,
}

impl BackendKind {
    fn name(self) -> &'static str {
        match self {
            BackendKind::Native => "native",
            BackendKind::Tract => "tract",
            BackendKind::Ort => "ort",
        }
    }
}

/// A row of the table.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Row {
    pub model: Model,
    pub mode: Mode,
}

fn main() -> ExitCode {
    let mut args = Args::parse();
    // The defaults are the repository's files, wherever the tool is run from.
    args.scenario = from_the_repository(args.scenario, DEFAULT_SCENARIO);
    args.models = from_the_repository(args.models, DEFAULT_MODELS);
    match evaluate(args) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("rollout: {e}");
            ExitCode::FAILURE
        }
    }
}

/// `--scenario`'s default, relative to the repository's root.
const DEFAULT_SCENARIO: &str = "scenarios/paper.toml";
/// `--models`' default, relative to the repository's root.
const DEFAULT_MODELS: &str = "models";

/// `path`, or, when it is the flag's `default` and not found from here, the repository's own
/// (this example is built from it, so its root is known).
fn from_the_repository(path: PathBuf, default: &str) -> PathBuf {
    if path == Path::new(default) && !path.exists() {
        Path::new(env!("CARGO_MANIFEST_DIR")).join(default)
    } else {
        path
    }
}

/// The evaluated specs: their names, the users' texts, the specs as the runtime reads them,
/// and the regions each forbids (for the pictures).
struct Specs {
    names: Vec<String>,
    texts: Vec<String>,
    specs: Vec<ScenarioSpec>,
    obstacles: Vec<Vec<Region>>,
    /// Bytes of the region definitions put before each text.
    prefix: usize,
}

fn load_specs(scenario: &Scenario, file: Option<&Path>) -> Result<Specs, String> {
    let texts: Vec<(String, String)> = match file {
        Some(path) => {
            let size = std::fs::metadata(path)
                .map_err(|e| format!("--spec-file {}: {e}", path.display()))?
                .len();
            if size > MAX_SPEC_BYTES {
                return Err(format!(
                    "--spec-file {}: {size} bytes, at most {MAX_SPEC_BYTES}",
                    path.display()
                ));
            }
            let text = std::fs::read_to_string(path)
                .map_err(|e| format!("--spec-file {}: {e}", path.display()))?;
            let name = path
                .file_stem()
                .map_or_else(|| "spec".into(), |s| s.to_string_lossy().into_owned());
            vec![(name, text)]
        }
        None => scenario
            .specs
            .iter()
            .map(|(name, text)| (name.clone(), text.clone()))
            .collect(),
    };
    let mut specs = Specs {
        names: vec![],
        texts: vec![],
        specs: vec![],
        obstacles: vec![],
        prefix: region_lets(&scenario.regions).len(),
    };
    for (name, text) in texts {
        // Errors are located in the user's own text, not in the region definitions.
        let spec = scenario
            .spec_of(&name, &text, &scenario.regions)
            .map_err(|e| e.to_string())?;
        // A region is forbidden if a state in its middle breaks one of the spec's invariants.
        let obstacles = scenario
            .regions
            .values()
            .filter(|r| {
                let centre = [(r.x0 + r.x1) / 2.0, (r.y0 + r.y1) / 2.0, 0.0, 0.0, 0.0, 0.0];
                spec.split()
                    .invariants()
                    .filter(|c| {
                        matches!(
                            c,
                            pastel_rt::spec::Conjunct::Invariant {
                                reads_actions: false,
                                ..
                            }
                        )
                    })
                    .any(|c| spec.condition(c, &centre).is_some_and(|v| v <= 0.0))
            })
            .copied()
            .collect();
        specs.names.push(name);
        specs.texts.push(text);
        specs.specs.push(spec);
        specs.obstacles.push(obstacles);
    }
    Ok(specs)
}

/// Guidance runs the spec's online monitor: an unbounded operator is an error, located in the
/// user's text, with what to write instead.
fn check_bounded(task: &Task<'_>) -> Result<(), String> {
    match Monitor::<f64, FORMULA_CAPACITY, DEFAULT_BUFFER>::required_len(task.spec.formula()) {
        Err(MonitorError::Unbounded { operator, offset }) => Err(format!(
            "spec {}: guidance (--shield guided) needs bounded operators: `{operator}` at {} has \
             no interval; write `{operator}[0,{}]` (the episode's steps) or a shorter one",
            task.name,
            task.position(offset),
            task.spec.steps()
        )),
        Err(e) => Err(format!(
            "spec {}: guidance cannot monitor it: {e}",
            task.name
        )),
        Ok(_) => Ok(()),
    }
}

/// The rows to run: `--shield`'s, or the default's (the paper's four; with `--suite`, every
/// wrapping of PASTEL, repair from PACT and from zero actions, and the expert).
fn rows(shield: Option<Mode>, backend: BackendKind, suite: bool) -> Result<Vec<Row>, String> {
    let row = |model, mode| Row { model, mode };
    let native = backend == BackendKind::Native;
    let looks_ahead = |mode| matches!(mode, Mode::Guided | Mode::Repair | Mode::RepairZero);
    Ok(match shield {
        Some(mode) if looks_ahead(mode) && !native => {
            let name = match mode {
                Mode::Guided => "guided",
                Mode::Repair => "repair",
                _ => "repair-zero",
            };
            return Err(format!(
                "--shield {name} imagines on copies of the KV cache: it needs --backend native"
            ));
        }
        Some(mode @ (Mode::RepairZero | Mode::Expert)) => vec![row(Model::Blind, mode)],
        Some(mode) => vec![row(Model::Pact, mode), row(Model::Pastel, mode)],
        None => {
            let mut rows = if suite {
                vec![row(Model::Pastel, Mode::Off)]
            } else {
                vec![row(Model::Pact, Mode::Off), row(Model::Pastel, Mode::Off)]
            };
            rows.push(row(Model::Pastel, Mode::Safety));
            let mut ahead = vec![row(Model::Pastel, Mode::Guided)];
            if suite {
                ahead.extend([
                    row(Model::Pastel, Mode::Repair),
                    row(Model::Pact, Mode::Repair),
                    row(Model::Blind, Mode::RepairZero),
                ]);
            }
            if native {
                rows.extend(ahead);
            } else {
                eprintln!("rollout: the guided and repaired rows need --backend native; left out");
            }
            if suite {
                rows.push(row(Model::Blind, Mode::Expert));
            }
            rows
        }
    })
}

fn read(path: &Path) -> Result<Vec<u8>, String> {
    std::fs::read(path).map_err(|e| format!("{}: {e}", path.display()))
}

/// What every rollout of a run shares besides its scenario: the wrappings' settings and the
/// disturbance.
#[derive(Clone, Copy, Debug)]
pub struct Settings {
    pub guidance: Guidance,
    pub receding: Receding,
    pub noise: Noise,
}

/// The flags checked, and the run's settings.
fn settings(args: &Args) -> Result<Settings, String> {
    if !cfg!(feature = "onnx") && args.backend != BackendKind::Native {
        return Err(format!(
            "--backend {}: this build has no ONNX backends; build it with them: cargo run \
             --release --features onnx --example rollout -- ...",
            args.backend.name()
        ));
    }
    if !(1..=MAX_N).contains(&args.n) {
        return Err(format!("--n {}: must be in 1..={MAX_N}", args.n));
    }
    if !(1..=pastel_rt::guidance::MAX_CANDIDATES).contains(&args.candidates) {
        return Err(format!(
            "--candidates {}: must be in 1..={}",
            args.candidates,
            pastel_rt::guidance::MAX_CANDIDATES
        ));
    }
    if args.enough.is_nan() {
        return Err("--enough NaN: a number, or inf for every candidate".into());
    }
    if !(0.0..=1.0).contains(&args.noise) {
        return Err(format!("--noise {}: must be in 0..=1", args.noise));
    }
    if let Some(d) = args.disturbance
        && !(0.0..=1.0).contains(&d)
    {
        return Err(format!("--disturbance {d}: must be in 0..=1"));
    }
    if !(0.0..=10.0).contains(&args.sigma) {
        return Err(format!("--sigma {}: must be in 0..=10", args.sigma));
    }
    if let Some(t) = args.threads
        && !(1..=1024).contains(&t)
    {
        return Err(format!("--threads {t}: must be in 1..=1024"));
    }
    for (flag, value) in [
        ("--repair-first", args.repair_first),
        ("--repair-tick", args.repair_tick),
    ] {
        if value > MAX_REPAIR_ITERATIONS {
            return Err(format!(
                "{flag} {value}: must be in 0..={MAX_REPAIR_ITERATIONS}"
            ));
        }
    }
    if !(0.0..=10.0).contains(&args.repair_margin) {
        return Err(format!(
            "--repair-margin {}: must be in 0..=10",
            args.repair_margin
        ));
    }
    let defaults = Receding::default();
    Ok(Settings {
        guidance: Guidance {
            candidates: args.candidates,
            sigma: args.sigma,
            seed: args.seed,
            enough: args.enough,
        },
        receding: Receding {
            first: Budget {
                iterations: args.repair_first,
                enough: args.repair_margin,
                ..defaults.first
            },
            tick: Budget {
                iterations: args.repair_tick,
                enough: args.repair_margin,
                ..defaults.tick
            },
            warm: Warm::Model,
            reimagine: args.reimagine,
        },
        noise: Noise {
            sigma: args.noise,
            seed: args.seed,
            bound: args.disturbance.unwrap_or(3.0 * args.noise),
        },
    })
}

/// A scenario file of one fixed layout, and its robot.
fn load_scenario(path: &Path) -> Result<(Scenario, DoubleIntegrator), String> {
    let scenario = Scenario::load(path).map_err(|e| format!("{}: {e}", path.display()))?;
    if scenario.random_layout() {
        return Err(format!(
            "{}: draws a layout per rollout; this evaluation runs one fixed layout \
             (use `pastel-export evaluate` for random layouts)",
            path.display()
        ));
    }
    let robot = scenario
        .dynamics
        .system()
        .map_err(|e| format!("{}: {e}", path.display()))?;
    Ok((scenario, robot))
}

/// The paper's evaluation: its robot, its four boxes and its three specs, word for word. Only
/// then is the paper's Table 2 a comparison.
fn is_the_papers(scenario: &Scenario, specs: &Specs) -> bool {
    let Ok(paper) = Scenario::from_toml(include_str!("../../scenarios/paper.toml")) else {
        return false;
    };
    let texts: Vec<&String> = paper.specs.values().collect();
    scenario.dynamics == paper.dynamics
        && scenario.regions == paper.regions
        && specs.names.iter().eq(paper.specs.keys())
        && specs.texts.iter().eq(texts)
}

fn evaluate(args: Args) -> Result<(), String> {
    let settings = settings(&args)?;
    if let Some(threads) = args.threads {
        // Only the first call configures the pool; main calls it once.
        let _ = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build_global();
    }
    if let Some(dir) = &args.suite {
        return suite::run(&args, dir, settings);
    }
    let (scenario, robot) = load_scenario(&args.scenario).map_err(|e| format!("--scenario {e}"))?;
    let specs = load_specs(&scenario, args.spec_file.as_deref())?;
    let rows = rows(args.shield, args.backend, false)?;
    let bar = progress((rows.len() * specs.names.len() * args.n) as u64)?;
    let records = run_rows(&args, settings, (&scenario, &robot), &specs, &rows, &bar)?;
    bar.finish_and_clear();
    let guidance = settings.guidance;

    let backend = format!("{:?}", args.backend).to_lowercase();
    report::table(
        &rows,
        &specs.names,
        &records,
        &backend,
        (args.n, args.seed),
        guidance,
        is_the_papers(&scenario, &specs),
    );
    if let Some(path) = &args.pastel_weights {
        println!("\n(PASTEL's rows: the weights of {})", path.display());
    }
    if let Some(path) = &args.json {
        write_json(path, &records)?;
    }
    if let Some(dir) = &args.plot {
        std::fs::create_dir_all(dir).map_err(|e| format!("--plot {}: {e}", dir.display()))?;
        let mut written = plot::all(dir, &scenario, &specs.names, &specs.obstacles, &records)
            .map_err(|e| format!("--plot {}: {e}", dir.display()))?;
        // Where PASTEL looks, on its first bare rollout of each spec.
        for (s, name) in specs.names.iter().enumerate() {
            let Some(r) = records
                .iter()
                .find(|r| r.model == Model::Pastel && !r.shield && r.spec == s)
            else {
                continue;
            };
            let path = weight_file(&args, Model::Pastel);
            let (kinds, rows) = attention(&path, &scenario, specs.specs[s].tokens(), r)?;
            let file = format!("attention-{name}.svg");
            let title = format!("{name}, PASTEL, start {}", r.start_index);
            let (on_spec, share) = plot::attention(&dir.join(&file), &title, &kinds, &rows)
                .map_err(|e| format!("--plot {}: {e}", dir.display()))?;
            println!(
                "attention, {name}: state tokens put {:.1} % of their last-block attention on spec \
                 tokens, which are {:.1} % of the tokens they see",
                100.0 * on_spec,
                100.0 * share
            );
            written.push(file);
        }
        println!("\npictures: {}", written.join(", "));
    }
    Ok(())
}

/// One JSON record per trajectory into `path`.
fn write_json(path: &Path, records: &[Record]) -> Result<(), String> {
    let file =
        std::fs::File::create(path).map_err(|e| format!("--json {}: {e}", path.display()))?;
    serde_json::to_writer(std::io::BufWriter::new(file), records)
        .map_err(|e| format!("--json {}: {e}", path.display()))?;
    println!(
        "\n{} trajectories written to {}",
        records.len(),
        path.display()
    );
    Ok(())
}

/// A progress bar over `total` rollouts.
fn progress(total: u64) -> Result<ProgressBar, String> {
    let style =
        ProgressStyle::with_template("{bar:40} {pos}/{len} rollouts, {elapsed} (eta {eta}) {msg}")
            .map_err(|e| e.to_string())?;
    Ok(ProgressBar::new(total).with_style(style))
}

/// Every row's rollouts of every spec of one scenario, from its `--n` seeded starts.
fn run_rows(
    args: &Args,
    settings: Settings,
    (scenario, robot): (&Scenario, &DoubleIntegrator),
    specs: &Specs,
    rows: &[Row],
    bar: &ProgressBar,
) -> Result<Vec<Record>, String> {
    let starts: Vec<[f64; 4]> = (0..args.n)
        .map(|i| draw_start(scenario, args.seed, i).map(|(_, x0)| x0))
        .collect::<Result<_, _>>()
        .map_err(|e| e.to_string())?;
    let mut records = Vec::with_capacity(rows.len() * specs.names.len() * starts.len());
    for row in rows {
        bar.set_message(format!("{} {:?}", row.model.title(), row.mode));
        for s in 0..specs.names.len() {
            let task = Task {
                index: s,
                name: &specs.names[s],
                spec: &specs.specs[s],
                text: &specs.texts[s],
                prefix: specs.prefix,
                noise: settings.noise,
            };
            if row.mode == Mode::Guided {
                check_bounded(&task)?;
            }
            let samples = task.spec.samples();
            if matches!(row.mode, Mode::Repair | Mode::RepairZero)
                && samples > pastel_rt::repair::MAX_SAMPLES
            {
                return Err(format!(
                    "spec {}: repair plans at most {} samples, the episode has {samples}",
                    task.name,
                    pastel_rt::repair::MAX_SAMPLES,
                ));
            }
            let batch = if row.mode == Mode::Expert {
                starts
                    .par_iter()
                    .enumerate()
                    .map(|(i, &x0)| {
                        let record = expert::rollout(scenario, robot, &task, (i, x0));
                        bar.inc(1);
                        record
                    })
                    .collect::<Result<Vec<_>, _>>()
                    .map_err(|e| format!("the expert on {}: {e}", task.name))?
            } else {
                match args.backend {
                    BackendKind::Native => {
                        let weights = weight_file(args, row.model);
                        let wrappings = (settings.guidance, settings.receding);
                        native(&weights, *row, wrappings, robot, &task, &starts, bar)?
                    }
                    #[cfg(feature = "onnx")]
                    BackendKind::Tract | BackendKind::Ort => {
                        onnx(args, *row, robot, &task, &starts, bar)?
                    }
                    // Refused by `settings`.
                    #[cfg(not(feature = "onnx"))]
                    BackendKind::Tract | BackendKind::Ort => {
                        return Err("this build has no ONNX backends (--features onnx)".into());
                    }
                }
            };
            records.extend(batch);
        }
    }
    Ok(records)
}

/// The native weight file of `model`.
///
/// Repair from zero actions never asks a model, but its planners are built over one: PASTEL's.
fn weight_file(args: &Args, model: Model) -> PathBuf {
    match (model, &args.pastel_weights) {
        (Model::Pastel | Model::Blind, Some(path)) => path.clone(),
        (Model::Blind, None) => args.models.join("pastel.pstw"),
        _ => args.models.join(format!("{}.pstw", model.name())),
    }
}

/// The native backend's rollouts of one row and spec, on all cores.
fn native(
    path: &Path,
    row: Row,
    (guidance, receding): (Guidance, Receding),
    robot: &DoubleIntegrator,
    spec: &Task<'_>,
    starts: &[[f64; 4]],
    bar: &ProgressBar,
) -> Result<Vec<Record>, String> {
    let file = AlignedBytes::new(&read(path)?);
    let weights =
        Weights::parse(file.as_bytes()).map_err(|e| format!("{}: {e}", path.display()))?;
    let len = KvCache::required_len(weights.header());
    let horizon = spec.spec.steps() as u32;
    fn planner<'w, 'c>(
        weights: Weights<'w>,
        buf: &'c mut [f32],
        robot: &DoubleIntegrator,
        horizon: u32,
    ) -> Result<Planner<Native<'w, 'c>>, RunError> {
        let native = Native::new(weights, buf).map_err(|e| RunError(e.to_string()))?;
        Planner::new(native, robot, horizon).map_err(|e| RunError(e.to_string()))
    }
    starts
        .par_iter()
        .enumerate()
        .map_init(
            || (vec![0.0_f32; len], vec![0.0_f32; len]),
            |(a, b), (i, &x0)| {
                let record = match row.mode {
                    Mode::Guided | Mode::Repair | Mode::RepairZero => {
                        let pair = (
                            planner(weights, a, robot, horizon)?,
                            planner(weights, b, robot, horizon)?,
                        );
                        let wrapper = match row.mode {
                            Mode::Guided => LookAhead::Guided(guidance),
                            Mode::Repair => LookAhead::Repair(receding),
                            _ => LookAhead::Repair(Receding {
                                warm: Warm::Zero,
                                ..receding
                            }),
                        };
                        run::imagining_rollout(pair, row.model, wrapper, robot, spec, (i, x0))
                    }
                    mode => {
                        let main = planner(weights, a, robot, horizon)?;
                        run::rollout(main, row.model, mode, robot, spec, (i, x0))
                            .map(|(record, _)| record)
                    }
                };
                bar.inc(1);
                record
            },
        )
        .collect::<Result<Vec<_>, RunError>>()
        .map_err(|e| format!("{} on {}: {e}", row.model.title(), spec.name))
}

/// The ONNX backends' rollouts of one row and spec, one after another on one planner.
#[cfg(feature = "onnx")]
fn onnx(
    args: &Args,
    row: Row,
    robot: &DoubleIntegrator,
    spec: &Task<'_>,
    starts: &[[f64; 4]],
    bar: &ProgressBar,
) -> Result<Vec<Record>, String> {
    let decode = read(&args.models.join(format!("{}.onnx", row.model.name())))?;
    let encoder = match row.model {
        Model::Pastel => Some(read(&args.models.join("pastel-spec.onnx"))?),
        Model::Pact => None,
        Model::Blind => return Err("the ONNX backends run a model; this row has none".into()),
    };
    let fail = |e: &dyn std::fmt::Display| format!("{} on {}: {e}", row.model.title(), spec.name);
    match args.backend {
        BackendKind::Tract => {
            let backend = pastel_rt::policy::tract::Tract::new(&decode, encoder.as_deref())
                .map_err(|e| fail(&e))?;
            one_by_one(backend, row, robot, spec, starts, bar).map_err(|e| fail(&e))
        }
        _ => {
            let lib = std::env::var_os("ORT_DYLIB_PATH").map_or_else(
                || PathBuf::from(".ort/onnxruntime/capi/libonnxruntime.so.1.31.1"),
                PathBuf::from,
            );
            let env = pastel_rt::policy::ort::environment(&lib).map_err(|e| {
                format!(
                    "ONNX Runtime at {}: {e} (install it with `pip install --no-deps --target .ort \
                     onnxruntime==1.31.1`, or set ORT_DYLIB_PATH)",
                    lib.display()
                )
            })?;
            let backend = pastel_rt::policy::ort::Ort::new(env, &decode, encoder.as_deref())
                .map_err(|e| fail(&e))?;
            one_by_one(backend, row, robot, spec, starts, bar).map_err(|e| fail(&e))
        }
    }
}

/// Every start's rollout on one planner over `backend`, one after another.
#[cfg(feature = "onnx")]
fn one_by_one<B: pastel_rt::policy::Backend>(
    backend: B,
    row: Row,
    robot: &DoubleIntegrator,
    spec: &Task<'_>,
    starts: &[[f64; 4]],
    bar: &ProgressBar,
) -> Result<Vec<Record>, RunError>
where
    B::Error: std::fmt::Display,
{
    let mut planner = Planner::new(backend, robot, spec.spec.steps() as u32)
        .map_err(|e| RunError(e.to_string()))?;
    let mut records = Vec::with_capacity(starts.len());
    for (i, &x0) in starts.iter().enumerate() {
        let (record, back) = run::rollout(planner, row.model, row.mode, robot, spec, (i, x0))?;
        planner = back;
        records.push(record);
        bar.inc(1);
    }
    Ok(records)
}

/// PASTEL's last-block self-attention at every token of the executed rollout `r`, decoded
/// again on a fresh cache (the same tokens the planner decoded: per tick the executed action,
/// the spec token if the model has one, the state).
fn attention(
    path: &Path,
    scenario: &Scenario,
    tokens: &SpecTokens,
    r: &Record,
) -> Result<(Vec<plot::Kind>, Vec<Vec<f32>>), String> {
    use pastel_rt::{Decoder, Token};
    let file = AlignedBytes::new(&read(path)?);
    let weights =
        Weights::parse(file.as_bytes()).map_err(|e| format!("{}: {e}", path.display()))?;
    let decoder = Decoder::new(weights);
    let mut buf = vec![0.0_f32; KvCache::required_len(weights.header())];
    let mut cache = KvCache::new(weights.header(), &mut buf).map_err(|e| e.to_string())?;
    let bounds = scenario.dynamics.channel_bounds();
    let scale = pastel_stl::tokens::Scale::new(
        scenario.dynamics.horizon,
        bounds.map(|b| b.0),
        bounds.map(|b| b.1),
    )
    .map_err(|e| format!("{e:?}"))?;
    decoder
        .load_spec(&mut cache, tokens, &scale)
        .map_err(|e| e.to_string())?;
    let mut sequence = vec![];
    for (t, x) in r.states.iter().take(r.actions.len()).enumerate() {
        if t > 0 {
            let u = r.actions[t - 1].map(|v| v as f32);
            sequence.push((plot::Kind::Action, Token::Action(u)));
        }
        if weights.header().spec_token {
            sequence.push((plot::Kind::Spec, Token::Spec));
        }
        sequence.push((plot::Kind::State, Token::State(x.map(|v| v as f32))));
    }
    let mut weights_at = vec![0.0_f32; cache.capacity()];
    let mut rows = vec![];
    for (_, token) in &sequence {
        decoder
            .step_observed(&mut cache, *token, &mut weights_at)
            .map_err(|e| e.to_string())?;
        rows.push(weights_at[..cache.position()].to_vec());
    }
    Ok((sequence.iter().map(|(k, _)| *k).collect(), rows))
}
