//! ONNX Runtime's library where it is not: a clear error naming the path, not a panic. Its own
//! test binary, because a process loads ONNX Runtime once (`tests/backends.rs` loads the real
//! one).

use std::path::Path;

#[test]
fn a_missing_onnx_runtime_library_is_an_error_naming_the_path() {
    for path in ["/nonexistent/libonnxruntime.so", "", "Cargo.toml"] {
        let err = pastel_rt::policy::ort::environment(Path::new(path)).unwrap_err();
        let text = err.to_string();
        assert!(text.contains("ONNX Runtime from"), "{text}");
        assert!(text.contains(path), "{path}: {text}");
    }
}
