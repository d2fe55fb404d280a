//! What the tests that run an example as a process share.

use std::path::PathBuf;

/// The example binary `name` that `cargo test` builds beside the tests
/// (`target/<profile>/examples`).
pub fn example(name: &str) -> PathBuf {
    let deps = std::env::current_exe().unwrap();
    let bin = deps
        .parent()
        .unwrap()
        .parent()
        .unwrap()
        .join("examples")
        .join(name);
    assert!(
        bin.exists(),
        "{} is missing: run the whole suite (`cargo test --release --workspace \
         --all-features`), which builds the examples",
        bin.display()
    );
    bin
}
