//! The `train` and `evaluate` subcommands, end to end on a tiny model.

use std::process::Command;

fn cli() -> Command {
    Command::new(env!("CARGO_BIN_EXE_pastel-export"))
}

#[test]
fn train_resume_and_evaluate_from_the_command_line() {
    let data = concat!(env!("CARGO_MANIFEST_DIR"), "/../data/paper-300.safetensors");
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("run");
    let tiny = [
        "--d-model",
        "16",
        "--layers",
        "1",
        "--heads",
        "2",
        "--eval-n",
        "1",
    ];
    let train = cli()
        .args([
            "train", "--data", data, "--model", "pact", "--epochs", "2", "--out",
        ])
        .arg(&out)
        .args(tiny)
        .output()
        .unwrap();
    assert!(
        train.status.success(),
        "{}",
        String::from_utf8_lossy(&train.stderr)
    );
    let log = std::fs::read_to_string(out.join("log.csv")).unwrap();
    assert_eq!(log.lines().count(), 3, "{log}");
    assert!(log.starts_with("epoch,step,lr,train_loss"), "{log}");
    // A finished run resumes to nothing; run settings cannot be changed on resume.
    let again = cli()
        .args(["train", "--resume", "--out"])
        .arg(&out)
        .output()
        .unwrap();
    assert!(again.status.success());
    let changed = cli()
        .args(["train", "--resume", "--epochs", "5", "--out"])
        .arg(&out)
        .output()
        .unwrap();
    assert_eq!(changed.status.code(), Some(2));
    let eval = cli()
        .args(["evaluate", "--n", "2", "--seed", "1", "--checkpoint"])
        .arg(&out)
        .output()
        .unwrap();
    assert!(
        eval.status.success(),
        "{}",
        String::from_utf8_lossy(&eval.stderr)
    );
    let table = String::from_utf8_lossy(&eval.stdout);
    for spec in ["phi1", "phi2", "phi3"] {
        assert!(table.contains(spec), "{table}");
    }
    // Bad values are refused before anything runs.
    for args in [
        &["evaluate", "--n", "0", "--checkpoint", "x"][..],
        &["train", "--data", data, "--out", "y", "--minutes", "-1"],
        &["train", "--data", data, "--out", "y", "--heads", "0"],
    ] {
        let o = cli().args(args).output().unwrap();
        assert_eq!(o.status.code(), Some(2), "{args:?}");
    }
    let missing = cli()
        .args(["evaluate", "--checkpoint"])
        .arg(dir.path().join("nothing"))
        .output()
        .unwrap();
    assert_eq!(missing.status.code(), Some(2));
}
