//! PASTEL: plans robot trajectories with an STL-conditioned causal transformer.
//!
//! This facade re-exports the workspace's crates and holds the `std` glue its command-line
//! tools share: reading signals from CSV and turning errors into messages.
//!
//! - [`stl`]: the `no_std` STL parser and exact robustness (`pastel-stl`).
//! - [`rt`]: the `no_std` runtime: weights, decoder, policy backends, dynamics, rollout
//!   (`pastel-rt`).
//! - [`signal`]: CSV signals whose header names the channels.
//! - [`timed`]: a policy wrapper that times each call, for the tools' and benches' latencies.
//! - [`episode`]: one closed-loop episode, timed and observed as the tools report it.
//!
//! ```
//! let signal = pastel::signal::Signal::from_csv_str("x,y\n0,1\n2,3\n").unwrap();
//! let rho = pastel::offline_robustness("F[0,1] x > 1", &signal).unwrap();
//! assert_eq!(rho, vec![1.0]);
//! ```

#![deny(missing_docs)]

/// The snippets of the README, compiled and run with the doctests (the firmware loop is
/// `examples/firmware.rs`, which `tests/snippets.rs` holds it to).
#[cfg(doctest)]
#[doc = include_str!("../README.md")]
pub struct ReadmeDocs;

pub mod episode;
pub mod error;
pub mod signal;
pub mod timed;

pub use error::Error;
pub use pastel_rt as rt;
pub use pastel_stl as stl;

use signal::Signal;

/// Node capacity of the formulas the std-side tools parse: specs of several thousand nodes
/// (a conjunction of 4,000 predicates), where the `no_std` default is 128.
pub const TOOL_CAPACITY: usize = 8192;

/// A formula of [`TOOL_CAPACITY`] nodes (about 450 KiB: keep it boxed).
pub type ToolFormula = stl::Formula<TOOL_CAPACITY>;

/// Parses `spec` against the signal's channels and returns ρ(φ, t) for every t where it is
/// defined (t = 0 .. n − hor(φ)).
///
/// # Errors
/// [`Error::Spec`] with the byte offset for a malformed spec, [`Error::Eval`] if evaluation
/// fails (for instance a predicate overflowing into NaN).
pub fn offline_robustness(spec: &str, signal: &Signal) -> Result<Vec<f64>, Error> {
    let formula = signal.parse_spec(spec)?;
    Ok(stl::robustness::evaluate_vec(&formula, &signal.trace())?)
}

/// Buffer capacity (scalars) of the monitor behind [`online_robustness`]: windows up to
/// about 30,000 samples wide.
pub const ONLINE_BUFFER: usize = 1 << 16;

/// The same values as [`offline_robustness`], produced by pushing the samples one by one
/// through a [`stl::Monitor`]: one value per t determined by the end of the signal.
///
/// # Errors
/// As [`offline_robustness`], and [`Error::Monitor`] for an unbounded operator or a spec
/// needing more than [`ONLINE_BUFFER`] values.
pub fn online_robustness(spec: &str, signal: &Signal) -> Result<Vec<f64>, Error> {
    type Online = stl::Monitor<f64, TOOL_CAPACITY, ONLINE_BUFFER>;
    let formula = signal.parse_spec(spec)?;
    let monitor_error = |error| Error::monitor(error, spec);
    // About 1.4 MiB of state: built in place on the heap (the std-side convenience; the core
    // never allocates). `empty()` is a constant, so no monitor is built on the stack.
    let mut monitor = Box::new(Online::empty());
    monitor.load(&formula).map_err(monitor_error)?;
    let trace = signal.trace();
    let mut out = Vec::with_capacity(signal.len());
    for t in 0..trace.len() {
        if let Some((_, rho)) = monitor
            .push(trace.sample(t))
            .map_err(monitor_error)?
            .robustness
        {
            out.push(rho);
        }
    }
    Ok(out)
}
