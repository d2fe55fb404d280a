//! Signal Temporal Logic for robots: an exact parser and robustness that need neither `std`
//! nor a heap.
//!
//! Text in the dialect of the project's `STL.md` is parsed into a [`Formula`], a fixed-capacity
//! arena of nodes (`N` nodes, default [`DEFAULT_CAPACITY`]). Parsing allocates nothing and
//! rejects bad input with a positioned [`ParseError`], never a panic or a stack overflow.
//! [`robustness::evaluate`] computes ρ(φ, t) at every t where it is defined, in O(n) per
//! operator independent of interval widths, into a buffer the caller owns.
//!
//! # Example
//! ```
//! use pastel_stl::{parse, robustness, Trace};
//!
//! let channels = ["x", "y"];
//! let spec = "let goal = x >= 7 & x <= 9 & y >= 7 & y <= 9;
//!             F[0,3] goal & G[0,3] y >= 0";
//! let phi = parse(spec, &channels).unwrap();
//!
//! // Four samples of (x, y), row-major.
//! let samples = [2.0, 2.0, 5.0, 5.0, 8.0, 8.0, 8.5, 8.0];
//! let trace = Trace::new(&samples, channels.len()).unwrap();
//! let mut scratch = [0.0_f64; 64];
//! let rho = robustness::evaluate(&phi, &trace, &mut scratch).unwrap();
//! assert_eq!(rho, &[1.0]); // defined at t = 0 only: hor(φ) = 3
//! assert!(robustness::satisfied(&phi, &trace, &mut scratch).unwrap());
//! ```
//!
//! # Scalars
//! Evaluation is generic over [`Real`] (`f32` and `f64`). The on-board runtime uses `f32`; the
//! dataset generator and the tests use `f64`.
//!
//! # Features
//! - `alloc`: [`robustness::evaluate_vec`], which returns an owned `Vec`.
//! - `std` (default): implies `alloc`. The core never needs it.
//!
//! Minimum Rust version: 1.95.

#![cfg_attr(not(feature = "std"), no_std)]
#![deny(missing_docs)]
#![forbid(unsafe_code)]

#[cfg(feature = "alloc")]
extern crate alloc;

/// The snippets of `docs/stl.md`, compiled and run with the doctests.
#[cfg(doctest)]
#[doc = include_str!("../../docs/stl.md")]
pub struct StlDocs;

/// The snippet of this crate's README, compiled and run with the doctests.
#[cfg(doctest)]
#[doc = include_str!("../README.md")]
pub struct ReadmeDocs;

mod ast;
mod error;
pub mod gradient;
mod lex;
pub mod monitor;
mod parse;
mod print;
mod real;
pub mod robustness;
pub mod tokens;
mod trace;
mod window;

pub use ast::{Comparison, DEFAULT_CAPACITY, Formula, Interval, Node, NodeId, Predicate, Term};
pub use error::{Caret, EvalError, ParseError, ParseErrorKind, WithSource};
pub use monitor::{Bounds, Monitor, MonitorError, Verdict};
pub use parse::{MAX_LETS, MAX_NESTING, parse};
pub use print::Display;
pub use real::Real;
pub use trace::Trace;
