//! PASTEL's on-board runtime: what a controller links to plan with a trained model, in memory
//! the caller owns, without `std` or a heap.
//!
//! Data flows one way: a spec's text → a [`spec::Spec`] (its formula, its split into what a
//! shield may enforce and the mission, its tokens) → the [`spec_encoder`] → the [`Decoder`]
//! with its [`KvCache`] → a [`policy::Policy`] (inside a [`shield::Shield`], guided by
//! [`guidance`]) → the one closed loop, [`rollout`], through the [`dynamics`] → the
//! [`judge`]'s verdict.
//!
//! - [`signal`]: the one definition of the sampled signal (the last sample's action
//!   channels read zero), shared by every part that judges or checks a trajectory.
//! - [`spec`]: the [`spec::Spec`] every policy is reset with.
//! - [`weights`]: the native weight file, a flat little-endian blob with a versioned,
//!   checksummed header, every tensor 64-byte aligned, read in place as `&[f32]`
//!   (`include_bytes!` into an aligned static works) and validated to the last byte.
//! - [`Decoder`] and [`KvCache`]: one decoding step of PASTEL or PACT over the borrowed
//!   weights, the sequence's keys and values in a buffer the caller owns, no allocation, O(t)
//!   work for the token at position t; [`Decoder::load_spec`] encodes a new spec on board.
//! - [`policy`]: the [`policy::Policy`] trait a controller calls each tick, and the
//!   [`policy::Planner`] of a model over three backends: [`policy::Native`] (this crate's
//!   decoder), `policy::tract::Tract` and `policy::ort::Ort` (the exported ONNX files).
//! - [`dynamics`]: the robot as `x' = A·x + B·u` with state and actuator boxes, the one
//!   definition the dataset generator uses too.
//! - [`rollout`]: the closed loop, the executed states fed back to the policy, with the one
//!   rule for the actuators (clamping, a non-finite action).
//! - [`shield`]: the spec's invariants that braking can keep, kept around any policy.
//! - [`guidance`]: mission guidance by imagined completions.
//! - [`repair`]: the remaining actions improved by gradient ascent on the spec's robustness
//!   through the dynamics.
//! - [`judge`]: satisfaction, ρ and every invariant's violations of an executed trajectory.
//!
//! # Example
//! ```
//! use pastel_rt::weights::Weights;
//!
//! // Anything that is not a weight file is refused with a reason, never a panic.
//! let err = Weights::parse(&[0_u8; 256]).unwrap_err();
//! assert_eq!(err.to_string(), "not a PASTEL weight file (the first 8 bytes are not \"PASTELW\\0\")");
//! ```
//!
//! # Features
//! - `alloc`: [`weights::write`], which returns the file as a `Vec<u8>`, and
//!   [`weights::AlignedBytes`] for files read from disk.
//! - `std` (default): implies `alloc`. Nothing else needs it.
//! - `tract`: the `policy::tract::Tract` backend over the exported ONNX files (implies `std`).
//! - `ort`: the `policy::ort::Ort` backend, ONNX Runtime loaded at run time from a shared
//!   library you point it to (implies `std`).
//!
//! Minimum Rust version: 1.95.

#![cfg_attr(not(feature = "std"), no_std)]
#![deny(missing_docs)]
// No unsafe code of ours. (With `std`, the AVX-512 / AVX2 dispatch of the dense kernel is made by
// the `multiversion` macro, whose expansion holds its own unsafe calls; without `std` there is
// none.)
#![forbid(unsafe_code)]

#[cfg(feature = "alloc")]
extern crate alloc;

/// The snippets of `docs/repair.md`, compiled and run with the doctests.
#[cfg(doctest)]
#[doc = include_str!("../../docs/repair.md")]
pub struct RepairDocs;

/// The snippets of `docs/shield.md`, compiled and run with the doctests.
#[cfg(doctest)]
#[doc = include_str!("../../docs/shield.md")]
pub struct ShieldDocs;

/// The snippets of `docs/runtime.md`, compiled and run with the doctests.
#[cfg(doctest)]
#[doc = include_str!("../../docs/runtime.md")]
pub struct RuntimeDocs;

/// The snippets of `docs/export.md`, compiled and run with the doctests.
#[cfg(doctest)]
#[doc = include_str!("../../docs/export.md")]
pub struct ExportDocs;

/// The snippet of this crate's README, compiled and run with the doctests.
#[cfg(doctest)]
#[doc = include_str!("../README.md")]
pub struct ReadmeDocs;

pub mod decoder;
pub mod dynamics;
pub mod guidance;
pub mod judge;
mod kernels;
pub mod kv_cache;
pub mod policy;
pub mod repair;
pub mod rollout;
pub mod shield;
pub mod signal;
pub mod spec;
pub mod spec_encoder;
pub mod weights;

pub use decoder::{DecodeError, Decoder, LoadSpecError, Prediction, Token};
pub use kv_cache::{CacheError, KvCache};
