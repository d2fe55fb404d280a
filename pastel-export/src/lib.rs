//! PASTEL's companion crate (std): scenarios and the expert-trajectory generator.
//!
//! - [`scenario`]: the scenario file (`scenarios/paper.toml`), its specs and initial states.
//! - [`micp`]: any spec of the STL dialect with a bounded horizon compiled to a mixed-integer
//!   program over the trajectory, with binaries only at the leaves.
//! - [`expert`]: solve (behind the [`expert::Solver`] trait; `microlp` by default), smooth with
//!   the binaries fixed ([`qp`], `clarabel`), re-simulate, verify with `pastel-stl`; from the
//!   start ([`expert::trajectory`]) or from the middle, with a fixed past
//!   ([`expert::continue_from`], what a DAgger loop calls).
//! - [`dataset`]: expert and recovery records, sharded and resumable, the same bytes on any
//!   machine.
//! - [`model`], [`train`], [`dagger`], [`evaluate`]: PASTEL and PACT in burn, trained, and judged
//!   in closed loop.
//! - [`export`]: the decode step with its fixed-size KV cache and the spec encoder as ONNX, and
//!   the native weight file of `pastel-rt`.
//!
//! ```
//! use pastel_export::{expert, scenario::Scenario};
//! let scenario = Scenario::from_toml(include_str!("../../scenarios/paper.toml")).unwrap();
//! let phi = scenario.formula("phi3").unwrap();
//! let solver = expert::Microlp::from_scenario(&scenario).unwrap();
//! let t = expert::trajectory(&scenario, &phi, [0.5, 0.5, 0.0, 0.0], &solver).unwrap().unwrap();
//! assert!(t.robustness >= 0.25 - 1e-6);
//! ```

#![deny(missing_docs)]

pub mod batch;
pub mod dagger;
pub mod dataset;
pub mod evaluate;
pub mod expert;
pub mod export;
pub mod micp;
pub mod model;
pub mod qp;
pub mod scenario;
pub mod train;

use std::fmt;
use std::path::PathBuf;

/// An error of the dataset pipeline.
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
    /// A malformed or inconsistent scenario: the message names the field and the rule.
    Scenario(String),
    /// Run settings (trajectories per spec, threads, shard size, output file) out of range.
    Config(String),
    /// The model: a checkpoint that does not load, a tensor that cannot be read, a loss that is
    /// not finite.
    Model(String),
    /// A spec that does not parse, rendered with a caret.
    Spec {
        /// The spec's name.
        name: String,
        /// The parse error against the spec's text.
        rendered: String,
    },
    /// A formula the MICP compiler cannot encode: the message names the construct and why.
    Unsupported(String),
    /// A program past the compiler's size limits ([`micp::MAX_VARIABLES`],
    /// [`micp::MAX_NONZEROS`]).
    TooLarge(String),
    /// The solver failed (not infeasibility or a node cap, which are [`expert::Failure`]s).
    Solver(String),
    /// The wall-clock safety net (`expert.time_limit_s`) fired: the run stops here instead of
    /// writing something that depends on the machine's speed. The message names the stage,
    /// and, from the dataset generator, the trajectory.
    TimeLimit(String),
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

impl fmt::Display for Error {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Error::Io { path, source } => write!(f, "cannot read {}: {source}", path.display()),
            Error::Write { path, source } => {
                write!(f, "cannot write {}: {source}", path.display())
            }
            Error::Scenario(m) => write!(f, "scenario: {m}"),
            Error::Config(m) => write!(f, "{m}"),
            Error::Model(m) => write!(f, "model: {m}"),
            Error::Spec { name, rendered } => write!(f, "spec {name}: {rendered}"),
            Error::Unsupported(m) => write!(f, "unsupported: {m}"),
            Error::TooLarge(m) => write!(f, "too large: {m}"),
            Error::Solver(m) => write!(f, "solver: {m}"),
            Error::TimeLimit(m) => write!(f, "time limit: {m}"),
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
            Error::Toml(e) => Some(e),
            Error::Dynamics(e) => Some(e),
            Error::Tokens(e) => Some(e),
            Error::Eval(e) => Some(e),
            Error::Judge { source, .. } => Some(source),
            Error::Weights(e) => Some(e),
            Error::Json { source, .. } => Some(source),
            _ => None,
        }
    }
}
