//! `cargo +nightly fuzz run parse`: parse, print, re-parse, compare (see `../check.rs`).

#![no_main]

#[path = "../check.rs"]
mod check;

libfuzzer_sys::fuzz_target!(|data: &[u8]| check::parse_round_trip(data));
