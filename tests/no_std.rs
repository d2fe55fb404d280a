//! The no_std core stays no_std: builds `nostd-check/` (a `#![no_std] #![no_main]` binary with
//! its own panic handler and no allocator) and runs it. The build fails with E0152 if `std`
//! leaks into `pastel-stl` or `pastel-rt`, and with "no global memory allocator found" if `alloc` does.

use std::path::Path;
use std::process::Command;

#[test]
fn core_builds_and_runs_without_std_or_an_allocator() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("nostd-check");
    let build = Command::new(env!("CARGO"))
        .args(["build", "--release", "--quiet"])
        .current_dir(&dir)
        // Its own target folder, profile and rustflags (from its `.cargo/config.toml`).
        .env_remove("CARGO_TARGET_DIR")
        .env_remove("RUSTFLAGS")
        .env_remove("CARGO_ENCODED_RUSTFLAGS")
        .output()
        .expect("cargo runs");
    assert!(
        build.status.success(),
        "no_std build failed:\n{}",
        String::from_utf8_lossy(&build.stderr)
    );
    let status = Command::new(dir.join("target/release/pastel-nostd-check"))
        .status()
        .expect("the no_std binary runs");
    assert_eq!(
        status.code(),
        Some(0),
        "the no_std binary found a wrong value"
    );
}
