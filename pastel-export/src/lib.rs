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
        }
    }
}

impl std::error::Error for Error {}
