//! Replays the committed `cargo fuzz` corpus of the `scenario` target through the same check
//! the fuzzer runs (`fuzz/scenario_check.rs`), so that CI exercises it without nightly.

#[path = "../../fuzz/scenario_check.rs"]
mod check;

#[test]
fn committed_scenario_corpus_passes_the_fuzz_check() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../fuzz/corpus/scenario");
    let mut count = 0;
    for entry in std::fs::read_dir(&dir).expect("fuzz/corpus/scenario exists") {
        let path = entry.unwrap().path();
        let data = std::fs::read(&path).unwrap();
        let result = std::panic::catch_unwind(|| check::load(&data));
        assert!(result.is_ok(), "corpus file {} fails", path.display());
        count += 1;
    }
    assert!(count >= 20, "corpus has only {count} files");
}
