//! PASTEL's on-board runtime: what a controller links to plan with a trained model, in memory
//! the caller owns, without `std` or a heap.
//!
//! - [`weights`]: the native weight file, a flat little-endian blob with a versioned,
//!   checksummed header, every tensor 64-byte aligned, read in place as `&[f32]`
//!   (`include_bytes!` into an aligned static works) and validated to the last byte.
//! - [`Decoder`] and [`KvCache`]: one decoding step of PASTEL or PACT over the borrowed
//!   weights, the sequence's keys and values in a buffer the caller owns, no allocation, O(t)
//!   work for the token at position t.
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
//! - `alloc`: [`weights::write`], which returns the file as a `Vec<u8>`.
//! - `std` (default): implies `alloc`. The reader never needs it.
//!
//! Minimum Rust version: 1.95.

#![cfg_attr(not(feature = "std"), no_std)]
#![deny(missing_docs)]
#![forbid(unsafe_code)]

#[cfg(feature = "alloc")]
extern crate alloc;

pub mod decoder;
mod kernels;
pub mod kv_cache;
pub mod spec_encoder;
pub mod weights;

pub use decoder::{DecodeError, Decoder, Prediction, Token};
pub use kv_cache::{CacheError, KvCache};
