//! The `robustness` example, run as a process: agrees with the brute-force oracle on random
//! formulas and signals, and rejects malformed input with a positioned error and status 2.

mod common;
#[path = "../pastel-stl/tests/support/mod.rs"]
mod support;

use std::path::Path;
use std::process::{Command, Output};

use proptest::prelude::*;
use support::{CHANNELS, bounded_case, case, oracle, signal};

fn run(spec: &str, csv: &str) -> Output {
    run_mode(spec, csv, &[])
}

fn run_mode(spec: &str, csv: &str, extra: &[&str]) -> Output {
    let dir = tempfile::tempdir().unwrap();
    let (spec_path, csv_path) = (dir.path().join("spec.stl"), dir.path().join("signal.csv"));
    std::fs::write(&spec_path, spec).unwrap();
    std::fs::write(&csv_path, csv).unwrap();
    run_files(&spec_path, &csv_path, extra)
}

fn run_files(spec: &Path, csv: &Path, extra: &[&str]) -> Output {
    Command::new(common::example("robustness"))
        .arg("--spec")
        .arg(spec)
        .arg("--signal")
        .arg(csv)
        .args(extra)
        .output()
        .unwrap()
}

fn csv(signal: &[[f64; 3]]) -> String {
    let mut s = CHANNELS.join(",") + "\n";
    for row in signal {
        s.push_str(&format!("{},{},{}\n", row[0], row[1], row[2]));
    }
    s
}

fn table(out: &Output) -> Vec<f64> {
    let text = String::from_utf8(out.stdout.clone()).unwrap();
    let mut lines = text.lines();
    assert_eq!(lines.next(), Some("t,robustness"));
    lines
        .enumerate()
        .map(|(i, line)| {
            let (t, r) = line.split_once(',').unwrap();
            assert_eq!(t.parse::<usize>().unwrap(), i);
            r.parse().unwrap()
        })
        .collect()
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(10_000))]

    #[test]
    fn example_agrees_with_oracle(case in case(), signal in signal(40)) {
        let out = run(&case.text, &csv(&signal));
        prop_assert!(out.status.success(), "{}\n{}", case.text, String::from_utf8_lossy(&out.stderr));
        prop_assert_eq!(table(&out), oracle(&case.expr, &signal), "formula: {}", case.text);
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(10_000))]

    /// `--online` prints the same rows, pushed sample by sample through the monitor.
    #[test]
    fn online_example_agrees_with_oracle(case in bounded_case(), signal in signal(40)) {
        let out = run_mode(&case.text, &csv(&signal), &["--online"]);
        prop_assert!(out.status.success(), "{}\n{}", case.text, String::from_utf8_lossy(&out.stderr));
        prop_assert_eq!(table(&out), oracle(&case.expr, &signal), "formula: {}", case.text);
    }
}

#[test]
fn online_rejects_unbounded_operators_with_their_byte() {
    let out = run_mode("x > 0 & F[2,inf] y > 1", "x,y\n0,0\n", &["--online"]);
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("unbounded `F` at byte 8"), "{err}");
    assert!(err.contains("        ^"), "{err}");
}

#[test]
fn malformed_specs_exit_2_with_the_byte_offset() {
    let signal = "x,y,vx\n0,0,0\n1,1,1\n";
    for (spec, offset) in [
        ("G[0,5] (x > 0 & speed < 1)", 16),
        ("F[3,1] x > 0", 1),
        ("x * y > 0", 2),
        ("(x > 0", 6),
        ("", 0),
        ("G[0,1] x > 1e999", 11),
    ] {
        let out = run(spec, signal);
        assert_eq!(out.status.code(), Some(2), "{spec}");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains(&format!("at byte {offset}")), "{spec}: {err}");
        assert!(out.stdout.is_empty(), "{spec}");
    }
}

#[test]
fn malformed_signals_and_arguments_exit_2() {
    for (csv, needle) in [
        ("x,y\n1,2\n3,abc\n", "line 3"),
        ("x,y\n1,NaN\n", "sample 0, channel `y`"),
        ("x,y\n1,2,3\n", "line 2"),
    ] {
        let out = run("x > 0", csv);
        assert_eq!(out.status.code(), Some(2), "{csv}");
        assert!(
            String::from_utf8_lossy(&out.stderr).contains(needle),
            "{csv}"
        );
    }
    let missing = run_files(
        Path::new("/nonexistent/spec.stl"),
        Path::new("/nonexistent.csv"),
        &[],
    );
    assert_eq!(missing.status.code(), Some(2));
    let no_args = Command::new(common::example("robustness"))
        .output()
        .unwrap();
    assert_eq!(no_args.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&no_args.stderr).contains("usage"));
}

#[test]
fn short_signal_prints_only_the_header() {
    let out = run("F[0,5] x > 0", "x,y,vx\n0,0,0\n");
    assert!(out.status.success());
    assert_eq!(table(&out), Vec::<f64>::new());
}

/// A spec of more than 4,096 nodes (a conjunction of 2,200 distinct predicates inside `G`)
/// gives the same values offline and online as the fold it means.
#[test]
fn specs_of_more_than_4096_nodes_run_offline_and_online() {
    let conjunction = (0..1100)
        .map(|i| format!("x > {} & y < {}", i as f64 / 8.0, i as f64 / 8.0))
        .collect::<Vec<_>>()
        .join(" & ");
    let spec = format!("G[0,2] ({conjunction})");
    let signal = [
        [300.0, -1.0, 0.0],
        [140.0, 0.5, 0.0],
        [200.0, -2.0, 0.0],
        [150.0, 1.0, 0.0],
    ];
    // min over the window of min(x − 137.375, −y).
    let expected = "t,robustness\n0,-0.5\n1,-1\n";
    for mode in [&[][..], &["--online"][..]] {
        let out = run_mode(&spec, &csv(&signal), mode);
        assert!(
            out.status.success(),
            "{mode:?}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        assert_eq!(String::from_utf8_lossy(&out.stdout), expected, "{mode:?}");
    }
}
