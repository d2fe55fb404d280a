//! `pastel-export tokens`: the files it writes are all a Python caller needs to drive the
//! committed ONNX graphs in closed loop (the same trajectory as the native runtime, within
//! 1e-4), the decode steps refuse a token kind outside theirs, and bad arguments are clear
//! errors.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use pastel_export::data::scenario::Scenario;
use pastel_rt::KvCache;
use pastel_rt::policy::{Native, Planner};
use pastel_rt::rollout::rollout;
use pastel_rt::weights::{AlignedBytes, Weights};

/// A spec and a layout use the paper's regions in a way no training spec did.
const SPEC: &str = "F[0,20] (x >= 7 & y >= 7) & G[0,30] !O1";
const START: [f64; 4] = [1.5, 1.0, 0.0, 0.0];

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn tokens(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_pastel-export"))
        .arg("tokens")
        .args(args)
        .output()
        .expect("pastel-export runs")
}

fn text(out: &Output) -> String {
    format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    )
}

/// The native runtime's executed states for `SPEC` from `START`.
fn native_states() -> Vec<[f64; 4]> {
    let scenario = Scenario::load(&root().join("scenarios/paper.toml")).unwrap();
    let spec = scenario.spec_of("spec", SPEC, &scenario.regions).unwrap();
    let robot = scenario.dynamics.system().unwrap();
    let bytes = AlignedBytes::new(&std::fs::read(root().join("models/pastel.pstw")).unwrap());
    let weights = Weights::parse(bytes.as_bytes()).unwrap();
    let mut cache = vec![0.0; KvCache::required_len(weights.header())];
    let backend = Native::new(weights, &mut cache).unwrap();
    let mut planner = Planner::new(backend, &robot, scenario.dynamics.horizon).unwrap();
    let mut states = vec![[0.0; 4]; spec.steps() + 1];
    let mut actions = vec![[0.0; 2]; spec.steps()];
    rollout(
        &mut planner,
        &robot,
        &spec,
        START,
        &mut states,
        &mut actions,
    )
    .unwrap();
    states
}

#[test]
fn python_drives_the_committed_graphs_from_the_tokens_files_alone() {
    let ort_dir = root().join(".ort");
    assert!(
        ort_dir.join("onnxruntime").is_dir() && ort_dir.join("numpy").is_dir(),
        "run `pip install --no-deps --target .ort onnxruntime==1.31.1 numpy==2.4.6` in the \
         repository root (what .ci/run does)"
    );
    let dir = tempfile::tempdir().unwrap();
    let spec = dir.path().join("spec.stl");
    std::fs::write(&spec, SPEC).unwrap();
    let out = dir.path().join("tokens");
    let scenario = root().join("scenarios/paper.toml");
    let run = tokens(&[
        "--spec",
        spec.to_str().unwrap(),
        "--scenario",
        scenario.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(run.status.success(), "{}", text(&run));
    for name in [
        "spec.json",
        "spec_tokens.npy",
        "spec_padding.npy",
        "spec_adjacency.npy",
    ] {
        assert!(out.join(name).is_file(), "{name} missing:\n{}", text(&run));
    }

    let states_file = dir.path().join("states.npy");
    let start: Vec<String> = START.iter().map(f64::to_string).collect();
    let python = Command::new("python3")
        .arg(root().join("pastel-export/tests/python/drive_from_tokens.py"))
        .arg(root().join("models"))
        .arg(&out)
        .args(&start)
        .arg(&states_file)
        .env("PYTHONPATH", &ort_dir)
        .output()
        .expect("python3 runs");
    assert!(python.status.success(), "{}", text(&python));

    let bytes = std::fs::read(&states_file).unwrap();
    let npy = npyz::NpyFile::new(&bytes[..]).unwrap();
    let python_states: Vec<f64> = npy.into_vec().unwrap();
    let native = native_states();
    assert_eq!(python_states.len(), native.len() * 4);
    let worst = python_states
        .iter()
        .zip(native.iter().flatten())
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f64::max);
    assert!(
        worst < 1e-4,
        "Python and the native runtime differ by {worst}"
    );
}

/// The ```` ```python ```` block of docs/export.md, as printed.
fn export_md_python() -> String {
    let page = std::fs::read_to_string(root().join("docs/export.md")).unwrap();
    let start = page
        .find("```python\n")
        .expect("docs/export.md has a Python block")
        + 10;
    let end = start + page[start..].find("```").unwrap();
    page[start..end].to_owned()
}

#[test]
fn the_python_loop_of_docs_export_md_runs_as_printed() {
    let ort_dir = root().join(".ort");
    assert!(ort_dir.join("onnxruntime").is_dir(), "see the test above");
    // The snippet's world: `models/` and `tokens/` in the working directory.
    let dir = tempfile::tempdir().unwrap();
    std::os::unix::fs::symlink(root().join("models"), dir.path().join("models")).unwrap();
    let spec = dir.path().join("spec.stl");
    std::fs::write(&spec, SPEC).unwrap();
    let scenario = root().join("scenarios/paper.toml");
    let out = dir.path().join("tokens");
    let run = tokens(&[
        "--spec",
        spec.to_str().unwrap(),
        "--scenario",
        scenario.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(run.status.success(), "{}", text(&run));
    let script = dir.path().join("snippet.py");
    let check = "\nassert position == 89, position\nprint(*state)\n";
    std::fs::write(&script, export_md_python() + check).unwrap();
    let python = Command::new("python3")
        .arg(&script)
        .current_dir(dir.path())
        .env("PYTHONPATH", &ort_dir)
        .output()
        .expect("python3 runs");
    assert!(python.status.success(), "{}", text(&python));
    let end: Vec<f64> = String::from_utf8_lossy(&python.stdout)
        .split_whitespace()
        .map(|v| v.parse().unwrap())
        .collect();
    assert_eq!(end.len(), 4, "{}", text(&python));
    assert!(end.iter().all(|v| v.is_finite()), "{end:?}");
}

#[test]
fn bad_arguments_are_clear_errors() {
    let dir = tempfile::tempdir().unwrap();
    let scenario = root().join("scenarios/paper.toml");
    let scenario = scenario.to_str().unwrap();
    let out = dir.path().join("out");
    let out = out.to_str().unwrap();
    let write = |name: &str, body: &str| {
        let p = dir.path().join(name);
        std::fs::write(&p, body).unwrap();
        p.to_str().unwrap().to_owned()
    };
    let typo = write("typo.stl", "F[0,20] R9");
    let long = write("long.stl", "G[0,50] !O1");
    let fine = write("fine.stl", "F[0,20] R1");
    let cases: [(Vec<&str>, &str); 6] = [
        (
            vec!["--spec", &typo, "--scenario", scenario, "--out", out],
            "R9",
        ),
        (
            vec!["--spec", &long, "--scenario", scenario, "--out", out],
            "50",
        ),
        (
            vec![
                "--spec",
                "/no/such.stl",
                "--scenario",
                scenario,
                "--out",
                out,
            ],
            "/no/such.stl",
        ),
        (
            vec![
                "--spec",
                &fine,
                "--scenario",
                scenario,
                "--out",
                out,
                "--rows",
                "0",
            ],
            "--rows",
        ),
        (
            vec![
                "--spec",
                &fine,
                "--scenario",
                scenario,
                "--out",
                out,
                "--rows",
                "3",
            ],
            "rows: 3",
        ),
        (
            vec!["--spec", &fine, "--scenario", scenario, "--out", ""],
            "empty",
        ),
    ];
    for (args, expected) in cases {
        let run = tokens(&args);
        let said = text(&run);
        assert_eq!(run.status.code(), Some(2), "{args:?}: {said}");
        assert!(said.contains(expected), "{args:?}: {said}");
        assert!(!said.contains("panicked"), "{args:?}: {said}");
    }
}
