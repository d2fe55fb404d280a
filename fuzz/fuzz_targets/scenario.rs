//! `cargo +nightly fuzz run scenario`: load arbitrary scenario text (see `../scenario_check.rs`).

#![no_main]

#[path = "../scenario_check.rs"]
mod check;

libfuzzer_sys::fuzz_target!(|data: &[u8]| check::load(data));
