//! PASTEL: plans robot trajectories with an STL-conditioned causal transformer.
//!
//! This facade re-exports the workspace's crates and holds the `std` glue its command-line
//! tools share: reading signals from CSV and turning errors into messages.
//!
//! - [`stl`]: the `no_std` STL parser and exact robustness (`pastel-stl`).
//! - [`signal`]: CSV signals whose header names the channels.
//!
//! ```
//! let signal = pastel::signal::Signal::from_csv_str("x,y\n0,1\n2,3\n").unwrap();
//! let rho = pastel::offline_robustness("F[0,1] x > 1", &signal).unwrap();
//! assert_eq!(rho, vec![1.0]);
//! ```

#![deny(missing_docs)]

pub mod error;
pub mod signal;

pub use error::Error;
pub use pastel_stl as stl;

use signal::Signal;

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
