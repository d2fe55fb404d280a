//! PASTEL's companion crate (std): the data the models learn from, the learning, and the files
//! the runtime flies. Two folders, one concern each, and data flows from the first to the second:
//!
//! - [`data`]: the scenario file ([`data::scenario`]), any spec of the STL dialect compiled to a
//!   mixed-integer program ([`data::micp`]), the verified expert that solves it and smooths its
//!   plan ([`data::expert`], [`data::qp`]), and the dataset of expert and recovery records,
//!   sharded, resumable and the same bytes on any machine ([`data::dataset`]).
//! - `learn` (feature `train`, on by default): PASTEL and PACT in burn (`learn::model`), their
//!   batches (`learn::batch`), the training loop (`learn::train`), DAgger (`learn::dagger`) and
//!   the closed-loop evaluation (`learn::evaluate`).
//! - `export` (feature `train`): the decode step with its fixed-size KV cache and the spec
//!   encoder as ONNX, and the native weight file of `pastel-rt`.
//! - `tokens` (feature `tokens`, on by default): a spec as the spec encoder reads it, written
//!   as JSON and NumPy files for callers that drive the ONNX graphs outside Rust.
//!
//! With `default-features = false` the crate is [`data`] alone (the scenario file, the expert,
//! the dataset) and builds without burn, tract or npyz: what a tool that reads scenarios needs.
//!
//! ```
//! use pastel_export::data::{expert, scenario::Scenario};
//! let scenario = Scenario::from_toml(include_str!("../../scenarios/paper.toml")).unwrap();
//! let phi = scenario.formula("phi3").unwrap();
//! let solver = expert::Microlp::from_scenario(&scenario).unwrap();
//! let t = expert::trajectory(&scenario, &phi, [0.5, 0.5, 0.0, 0.0], &solver).unwrap().unwrap();
//! assert!(t.robustness >= 0.25 - 1e-6);
//! ```

#![deny(missing_docs)]

/// The snippets of `docs/dataset.md`, compiled and run with the doctests.
#[cfg(doctest)]
#[doc = include_str!("../../docs/dataset.md")]
pub struct DatasetDocs;

/// The snippet of this crate's README, compiled and run with the doctests.
#[cfg(doctest)]
#[doc = include_str!("../README.md")]
pub struct ReadmeDocs;

pub mod data;
#[cfg(feature = "train")]
pub mod export;
#[cfg(feature = "train")]
pub mod learn;
#[cfg(feature = "tokens")]
pub mod tokens;

use std::fmt;
use std::path::PathBuf;
use std::time::Duration;

use data::{dataset, micp};

/// An error of the dataset pipeline, the trainer and the exporter.
///
/// Each variant carries what failed as data (the field, file, spec, trajectory or stage), so
/// a caller can match on it; [`Error::In`] adds the place an error happened (a spec, a
/// trajectory, a DAgger rollout) around another, and [`Error::root`] looks through it. Wrapped
/// errors are exposed through [`std::error::Error::source`].
#[derive(Debug)]
#[non_exhaustive]
pub enum Error {
    /// A file could not be read.
    Io {
        /// The file.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// A file could not be written.
    Write {
        /// The file.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// A scenario field breaks its rule (see [`data::scenario`]'s module docs): the scenario
    /// text loaded but says something impossible, or a field changed after loading (they are
    /// public) fails a later check. Fix the field in the scenario file.
    Scenario {
        /// The field as written in the TOML (`dynamics.horizon`, `regions.O1`, `specs.phi1`,
        /// `layout`); empty when the rule is about the whole text (its size).
        field: String,
        /// The field's value as the error shows it (`0`, `[3.0, 1.0, 7.0, 9.0]`), when the
        /// rule is about its value.
        value: Option<String>,
        /// The rule it breaks, in words.
        rule: String,
    },
    /// A run setting (a [`dataset::Config`] field, a field of `learn`'s `train::Settings`,
    /// `model::Config`, `dagger::Dagger` or `evaluate::Options`, or the command-line flag it
    /// comes from) is out of range, or an output path would destroy something. Change the setting.
    Setting {
        /// The setting (`per_spec`, `threads`, `out`, `dagger.rounds`, `evaluate.n`,
        /// `model.d_model`).
        field: String,
        /// Its value as the error shows it, when the rule is about its value.
        value: Option<String>,
        /// The rule it breaks, in words.
        rule: String,
    },
    /// A value passed to a library function breaks that function's rule: an initial state or
    /// a trajectory prefix outside the bounds or off the dynamics, batch indices out of
    /// range, a record of the wrong length, normalisation statistics that are not finite.
    /// A caller's bug, or data changed after loading.
    Input {
        /// What was passed (`initial state`, `prefix`, `prefix action at t = 3`, `batch`,
        /// `record 7`, `normalization`).
        what: String,
        /// The rule it breaks, in words (with the offending value).
        rule: String,
    },
    /// A file is not what it claims to be: a dataset whose tensors disagree or that is of an
    /// older format, a mask of the wrong shape, a checkpoint folder of another format, a
    /// shard made with another seed, a scenario file past its size limit.
    File {
        /// The file (or folder).
        path: PathBuf,
        /// What is wrong with it, in words.
        problem: String,
    },
    /// A burn record (a checkpoint's `model.bpk` or `optim.bpk`) could not be saved, read or
    /// applied to the model (a file that is not a record, weights whose shapes do not match
    /// the checkpoint's configuration).
    #[cfg(feature = "train")]
    Record {
        /// The record file.
        path: PathBuf,
        /// Why, as burn says.
        source: burn::store::RecordError,
    },
    /// A tensor could not be read back from the backend (a loss, the model's actions).
    #[cfg(feature = "train")]
    TensorRead {
        /// What was being read.
        what: String,
        /// Why, as burn says.
        source: burn::tensor::TensorReadError,
    },
    /// A tensor passed to the model has the wrong shape (batch, steps, tokens, features), or
    /// a spec has more tokens than the encoder reads.
    Shape {
        /// The tensor (`spec tokens`, `states and actions`, `mask`).
        what: String,
        /// The shapes found and the rule they break.
        rule: String,
    },
    /// A training step's loss is not finite: the step is dropped (go back to the last
    /// checkpoint); lower the learning rate or check the data.
    NonFiniteLoss {
        /// The optimiser step.
        step: u64,
        /// The loss.
        loss: f64,
    },
    /// A training step's gradient norm is not finite (as [`Error::NonFiniteLoss`]).
    NonFiniteGradient {
        /// The optimiser step.
        step: u64,
        /// The global gradient norm.
        norm: f64,
    },
    /// A model tensor cannot be exported: it holds a NaN or infinity, or a graph reads a
    /// tensor the model does not hold.
    Weight {
        /// The tensor's name (`action_head.bias`).
        tensor: String,
        /// What is wrong, in words.
        problem: String,
    },
    /// A spec that does not parse, rendered with a caret.
    Spec {
        /// The spec's name.
        name: String,
        /// The parse error against the spec's text.
        rendered: String,
    },
    /// A formula the MICP compiler cannot encode: a predicate whose range over the channel
    /// bounds is not finite or too wide for a big-M row, or a constraint with a non-finite
    /// coefficient. Rewrite the predicate (scale it) or tighten the bounds.
    Unsupported {
        /// The construct (`the predicate`, `a constraint`).
        construct: String,
        /// Its byte offset in the spec's text, when known.
        at: Option<usize>,
        /// Why it cannot be encoded.
        reason: String,
        /// Its place in the spec's text (line, column, and the line with a caret under it),
        /// when the compiler has the text.
        caret: Option<String>,
    },
    /// A program past one of the compiler's size limits ([`micp::MAX_VARIABLES`],
    /// [`micp::MAX_NONZEROS`]): shorten the horizon or the spec's windows.
    TooLarge {
        /// The limit passed.
        limit: micp::Limit,
        /// Its value.
        max: usize,
        /// The trajectory's samples (`horizon + 1`).
        samples: usize,
    },
    /// No expert trajectory of a spec verified from any of the initial states drawn for it
    /// (each was proved infeasible, hit the node cap or failed verification): the spec may be
    /// unsatisfiable from most states with `expert.min_robustness`, or need a larger
    /// `expert.node_limit`.
    NoExpert {
        /// The spec's name.
        spec: String,
        /// The trajectory's index within the spec.
        trajectory: usize,
        /// The initial states tried ([`dataset::MAX_ATTEMPTS`]).
        attempts: u64,
        /// Why each was discarded.
        discards: dataset::Discards,
    },
    /// No recovery of an expert trajectory verified in `recovery.attempts` perturbations:
    /// lower `recovery.scale` or `recovery.min_robustness`, or raise `recovery.attempts`.
    NoRecovery {
        /// The spec's name.
        spec: String,
        /// The expert trajectory's index within the spec.
        trajectory: usize,
        /// The recovery (1-based).
        recovery: usize,
        /// The perturbations tried (`recovery.attempts`).
        attempts: u64,
        /// Why each was discarded.
        discards: dataset::Discards,
    },
    /// The solver failed (not infeasibility or a node cap, which are [`data::expert::Failure`]s).
    Solver {
        /// The solver's error.
        source: Box<dyn std::error::Error + Send + Sync>,
    },
    /// The wall-clock safety net (`expert.time_limit_s`) fired: the run stops here instead of
    /// writing something that depends on the machine's speed. The machine is much slower or
    /// busier than the cap allows for, or the program far larger than usual.
    TimeLimit {
        /// The solver's stage (`feasibility`, `L1`).
        stage: String,
        /// The cap it passed.
        limit: Duration,
    },
    /// The worker threads could not be started.
    ThreadPool {
        /// The threads asked for.
        threads: usize,
        /// Why, as rayon says.
        source: rayon::ThreadPoolBuildError,
    },
    /// Another error, with the place it happened: a spec of the scenario (`specs.phi3`), a
    /// trajectory of the dataset generator (`spec phi1, trajectory 4, attempt 0`), a DAgger
    /// rollout. [`Error::root`] is the error inside.
    In {
        /// Where.
        place: String,
        /// What happened there.
        source: Box<Error>,
    },
    /// The scenario text is not TOML of the scenario's shape (an unknown key, a wrong type),
    /// with the line and column.
    Toml(toml::de::Error),
    /// The scenario's dynamics are not a valid double integrator.
    Dynamics(pastel_rt::dynamics::DynamicsError),
    /// The model cannot read a spec's tokens (too many, a channel out of range, a number that
    /// overflows when scaled).
    Tokens(pastel_stl::tokens::TokenError),
    /// A trajectory's robustness could not be computed (a non-finite value).
    Eval(pastel_stl::EvalError),
    /// The runtime's judge refused a rollout of spec `name`.
    Judge {
        /// The spec's name.
        name: String,
        /// Why.
        source: pastel_rt::judge::JudgeError,
    },
    /// The native weight file could not be written.
    Weights(pastel_rt::weights::WeightsError),
    /// A JSON file of a run (a checkpoint's metadata) could not be written or read.
    Json {
        /// The file read, if it is one.
        path: Option<PathBuf>,
        /// Why.
        source: serde_json::Error,
    },
}

// Errors cross rayon's threads and go into `Box<dyn Error + Send + Sync>`.
const _: () = {
    const fn send_sync<T: Send + Sync + 'static>() {}
    send_sync::<Error>();
};

impl Error {
    /// The error inside any [`Error::In`] wrappers: what failed, without where.
    pub fn root(&self) -> &Error {
        let mut e = self;
        while let Error::In { source, .. } = e {
            e = source;
        }
        e
    }

    /// This error, happened at `place` ([`Error::In`]).
    pub fn within(self, place: impl Into<String>) -> Error {
        Error::In {
            place: place.into(),
            source: Box::new(self),
        }
    }

    /// [`Error::Scenario`] about a field, not its value.
    pub(crate) fn scenario(field: impl Into<String>, rule: impl Into<String>) -> Error {
        Error::Scenario {
            field: field.into(),
            value: None,
            rule: rule.into(),
        }
    }

    /// [`Error::Scenario`] about a field's value.
    pub(crate) fn scenario_value(
        field: impl Into<String>,
        value: impl fmt::Display,
        rule: impl Into<String>,
    ) -> Error {
        Error::Scenario {
            field: field.into(),
            value: Some(value.to_string()),
            rule: rule.into(),
        }
    }

    /// [`Error::Setting`] about a setting, not its value.
    pub(crate) fn setting(field: impl Into<String>, rule: impl Into<String>) -> Error {
        Error::Setting {
            field: field.into(),
            value: None,
            rule: rule.into(),
        }
    }

    /// [`Error::Setting`] about a setting's value.
    pub(crate) fn setting_value(
        field: impl Into<String>,
        value: impl fmt::Display,
        rule: impl Into<String>,
    ) -> Error {
        Error::Setting {
            field: field.into(),
            value: Some(value.to_string()),
            rule: rule.into(),
        }
    }

    /// [`Error::Input`].
    pub(crate) fn input(what: impl Into<String>, rule: impl Into<String>) -> Error {
        Error::Input {
            what: what.into(),
            rule: rule.into(),
        }
    }

    /// [`Error::File`].
    pub(crate) fn file(path: impl Into<PathBuf>, problem: impl Into<String>) -> Error {
        Error::File {
            path: path.into(),
            problem: problem.into(),
        }
    }

    /// [`Error::Shape`].
    #[cfg(feature = "train")]
    pub(crate) fn shape(what: impl Into<String>, rule: impl Into<String>) -> Error {
        Error::Shape {
            what: what.into(),
            rule: rule.into(),
        }
    }
}

/// `field = value: rule`, `field: rule` or `rule`.
fn field_rule(
    f: &mut fmt::Formatter<'_>,
    field: &str,
    value: Option<&String>,
    rule: &str,
) -> fmt::Result {
    match (field.is_empty(), value) {
        (true, _) => write!(f, "{rule}"),
        (false, Some(value)) => write!(f, "{field} = {value}: {rule}"),
        (false, None) => write!(f, "{field}: {rule}"),
    }
}

impl fmt::Display for Error {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Error::Io { path, source } => write!(f, "cannot read {}: {source}", path.display()),
            Error::Write { path, source } => {
                write!(f, "cannot write {}: {source}", path.display())
            }
            Error::Scenario { field, value, rule } => {
                f.write_str("scenario: ")?;
                field_rule(f, field, value.as_ref(), rule)
            }
            Error::Setting { field, value, rule } => field_rule(f, field, value.as_ref(), rule),
            Error::Input { what, rule } => write!(f, "{what}: {rule}"),
            Error::File { path, problem } => write!(f, "{}: {problem}", path.display()),
            #[cfg(feature = "train")]
            Error::Record { path, source } => {
                write!(f, "checkpoint: {}: {source}", path.display())
            }
            #[cfg(feature = "train")]
            Error::TensorRead { what, source } => {
                // The backend's message may span lines (a backtrace): one line here.
                let source = source.to_string().replace('\n', " ");
                write!(f, "model: reading {what}: {source}")
            }
            Error::Shape { what, rule } => write!(f, "model: {what}: {rule}"),
            Error::NonFiniteLoss { step, loss } => write!(
                f,
                "model: step {step}: the loss is {loss}; lower --lr or check the data"
            ),
            Error::NonFiniteGradient { step, norm } => write!(
                f,
                "model: step {step}: the gradient norm is {norm}; lower --lr or check the data"
            ),
            Error::Weight { tensor, problem } => {
                write!(f, "model: tensor `{tensor}` {problem}")
            }
            Error::Spec { name, rendered } => write!(f, "spec {name}: {rendered}"),
            Error::Unsupported {
                construct,
                at,
                reason,
                caret,
            } => {
                write!(f, "unsupported: {construct}")?;
                if let Some(at) = at {
                    write!(f, " at byte {at}")?;
                }
                write!(f, " {reason}")?;
                if let Some(caret) = caret {
                    write!(f, " {caret}")?;
                }
                Ok(())
            }
            Error::TooLarge {
                limit,
                max,
                samples,
            } => write!(
                f,
                "too large: the program needs more than {max} {limit} over {samples} samples: \
                 shorten the horizon or the spec's windows"
            ),
            Error::NoExpert {
                spec,
                trajectory,
                attempts,
                discards: d,
            } => write!(
                f,
                "solver: spec {spec}, trajectory {trajectory}: no verified trajectory from \
                 {attempts} initial states ({} proved infeasible, {} hit the node cap, {} failed \
                 verification): the spec may be unsatisfiable from most states with \
                 expert.min_robustness, or need a larger expert.node_limit",
                d.infeasible, d.capped, d.rejected
            ),
            Error::NoRecovery {
                spec,
                trajectory,
                recovery,
                attempts,
                discards: d,
            } => write!(
                f,
                "solver: spec {spec}, trajectory {trajectory}, recovery {recovery}: no verified \
                 recovery in {attempts} perturbations ({} proved infeasible, {} hit the node \
                 cap, {} failed verification): lower recovery.scale or recovery.min_robustness, \
                 or raise recovery.attempts",
                d.infeasible, d.capped, d.rejected
            ),
            Error::Solver { source } => write!(f, "solver: {source}"),
            Error::TimeLimit { stage, limit } => write!(
                f,
                "time limit: the {stage} stage passed the time cap of {limit:?} \
                 (expert.time_limit_s, a safety net: the node cap decides what is capped, so \
                 nothing machine-dependent is written); this machine is much slower or busier \
                 than the cap allows for, or the program is far larger than usual"
            ),
            Error::ThreadPool { threads, source } => {
                write!(f, "threads = {threads}: cannot start them: {source}")
            }
            Error::In { place, source } => write!(f, "{place}: {source}"),
            Error::Toml(e) => write!(f, "scenario: {e}"),
            Error::Dynamics(e) => write!(f, "scenario: dynamics: {e}"),
            Error::Tokens(e) => write!(f, "spec tokens: {e}"),
            Error::Eval(e) => write!(f, "solver: {e}"),
            Error::Judge { name, source } => write!(f, "model: {name}: {source}"),
            Error::Weights(e) => write!(f, "model: {e}"),
            Error::Json { path: None, source } => write!(f, "model: json: {source}"),
            Error::Json {
                path: Some(path),
                source,
            } => write!(f, "{}: {source}", path.display()),
        }
    }
}

impl std::error::Error for Error {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            Error::Io { source, .. } | Error::Write { source, .. } => Some(source),
            #[cfg(feature = "train")]
            Error::Record { source, .. } => Some(source),
            #[cfg(feature = "train")]
            Error::TensorRead { source, .. } => Some(source),
            Error::Solver { source } => Some(&**source),
            Error::ThreadPool { source, .. } => Some(source),
            Error::In { source, .. } => Some(&**source),
            Error::Toml(e) => Some(e),
            Error::Dynamics(e) => Some(e),
            Error::Tokens(e) => Some(e),
            Error::Eval(e) => Some(e),
            Error::Judge { source, .. } => Some(source),
            Error::Weights(e) => Some(e),
            Error::Json { source, .. } => Some(source),
            Error::Scenario { .. }
            | Error::Setting { .. }
            | Error::Input { .. }
            | Error::File { .. }
            | Error::Shape { .. }
            | Error::NonFiniteLoss { .. }
            | Error::NonFiniteGradient { .. }
            | Error::Weight { .. }
            | Error::Spec { .. }
            | Error::Unsupported { .. }
            | Error::TooLarge { .. }
            | Error::NoExpert { .. }
            | Error::NoRecovery { .. }
            | Error::TimeLimit { .. } => None,
        }
    }
}
