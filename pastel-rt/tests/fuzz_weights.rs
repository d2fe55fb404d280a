//! Replays the committed `cargo fuzz` corpus of the `weights` target through the same check
//! the fuzzer runs (`fuzz/weights_check.rs`), so that CI exercises it without nightly.

#[path = "../../fuzz/weights_check.rs"]
mod check;

#[test]
fn committed_weights_corpus_passes_the_fuzz_check() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../fuzz/corpus/weights");
    let (mut count, mut valid) = (0, 0);
    for entry in std::fs::read_dir(&dir).expect("fuzz/corpus/weights exists") {
        let path = entry.unwrap().path();
        let data = std::fs::read(&path).unwrap();
        let result = std::panic::catch_unwind(|| check::parse(&data));
        assert!(result.is_ok(), "corpus file {} fails", path.display());
        count += 1;
        // Copied to aligned memory: the committed seeds of every model kind must read.
        let mut words = vec![0_u64; data.len().div_ceil(8)];
        bytemuck::cast_slice_mut::<u64, u8>(&mut words)[..data.len()].copy_from_slice(&data);
        let bytes = &bytemuck::cast_slice::<u64, u8>(&words)[..data.len()];
        valid += usize::from(pastel_rt::weights::Weights::parse(bytes).is_ok());
    }
    assert!(count >= 10, "corpus has only {count} files");
    assert!(
        valid >= 8,
        "only {valid} corpus files are valid weight files"
    );
}
