//! PASTEL: plans robot trajectories with an STL-conditioned causal transformer.
//!
//! This facade re-exports the workspace's crates; see [`stl`].

#![deny(missing_docs)]

pub use pastel_stl as stl;
