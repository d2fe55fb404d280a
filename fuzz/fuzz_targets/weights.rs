//! `cargo +nightly fuzz run weights`: read arbitrary bytes as a weight file (see
//! `../weights_check.rs`).

#![no_main]

#[path = "../weights_check.rs"]
mod check;

libfuzzer_sys::fuzz_target!(|data: &[u8]| check::parse(data));
