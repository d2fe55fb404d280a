//! `dataset::generate` writes a valid file whose every trajectory satisfies its spec, re-checked
//! here independently of the generator; runs are deterministic and resume after interruption.

use std::panic::AssertUnwindSafe;
use std::path::Path;

use pastel_export::dataset::{self, Config};
use pastel_export::scenario::{CHANNELS, Scenario};
use pastel_stl::{Formula, Trace, robustness};

/// The paper scenario with a time cap that never binds, so that only the (deterministic)
/// node cap can redraw a state.
fn scenario_text() -> String {
    include_str!("../../scenarios/paper.toml").replace("time_limit_s = 1.0", "time_limit_s = 60.0")
}

fn config(threads: usize) -> Config {
    Config {
        per_spec: 2,
        seed: 11,
        shard_size: 2,
        threads,
    }
}

fn verify_file(path: &Path, text: &str) {
    let data = dataset::read_file(path).unwrap();
    assert_eq!(data.scenario, text);
    assert_eq!(data.seed, 11);
    let names: Vec<&str> = data.specs.iter().map(|(n, _)| n.as_str()).collect();
    assert_eq!(names, ["phi1", "phi2", "phi3"]);
    assert_eq!(data.records.len(), 6);
    let s = Scenario::from_toml(text).unwrap();
    for (k, r) in data.records.iter().enumerate() {
        assert_eq!((r.spec, r.index), (k / 2, k % 2), "spec-major order");
        let t = &r.trajectory;
        for step in 0..t.states.len() - 1 {
            let [x, y, vx, vy] = t.states[step];
            let [ux, uy] = t.actions[step];
            assert_eq!(t.states[step + 1], [x + vx, y + vy, vx + ux, vy + uy]);
        }
        // The spec text from the file's own metadata, parsed afresh.
        let phi: Formula<256> = Formula::parse(&data.specs[r.spec].1, &CHANNELS).unwrap();
        let signal = t.signal();
        let rho = robustness::evaluate_vec(&phi, &Trace::new(&signal, 6).unwrap()).unwrap();
        assert!(
            rho[0] >= s.expert.min_robustness - 1e-6,
            "record {k}: ρ = {}",
            rho[0]
        );
        assert_eq!(rho[0], t.robustness);
        let [x0, y0, vx0, vy0] = t.states[0];
        assert!(!s.regions.values().any(|b| b.contains(x0, y0)) && (vx0, vy0) == (0.0, 0.0));
    }
}

#[test]
fn generated_file_is_valid_deterministic_and_resumable() {
    let text = scenario_text();
    let s = Scenario::from_toml(&text).unwrap();
    let dir = tempfile::tempdir().unwrap();

    let one = dir.path().join("one-thread.safetensors");
    dataset::generate(&s, &text, &config(1), &one, |_, _| {}).unwrap();
    verify_file(&one, &text);
    assert!(
        !dir.path().join("one-thread.safetensors.shards").exists(),
        "shards are cleaned up"
    );

    // Interrupt a run after 3 trajectories (the progress callback panics) ...
    let resumed = dir.path().join("resumed.safetensors");
    let interrupted = std::panic::catch_unwind(AssertUnwindSafe(|| {
        dataset::generate(&s, &text, &config(1), &resumed, |done, _| {
            assert!(done < 3, "stop")
        })
    }));
    assert!(interrupted.is_err());
    let shards = dir.path().join("resumed.safetensors.shards");
    let kept = std::fs::read_dir(&shards).unwrap().count();
    assert!(kept >= 1, "a finished shard survives the interruption");
    // ... and finish it on two threads: the same data as the uninterrupted run. (Not the same
    // bytes: safetensors writes its metadata map in no fixed order.)
    dataset::generate(&s, &text, &config(2), &resumed, |_, _| {}).unwrap();
    let (a, b) = (
        dataset::read_file(&one).unwrap(),
        dataset::read_file(&resumed).unwrap(),
    );
    assert!(a.records == b.records, "records differ between the runs");
    assert_eq!((a.discards, a.specs, a.seed), (b.discards, b.specs, b.seed));
}

#[test]
fn stale_shards_from_another_run_are_refused() {
    let text = scenario_text();
    let s = Scenario::from_toml(&text).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("d.safetensors");
    let interrupted = std::panic::catch_unwind(AssertUnwindSafe(|| {
        // Shard 0 (trajectories 0 and 1) is finished when the third one stops the run.
        dataset::generate(&s, &text, &config(1), &out, |done, _| {
            assert!(done < 3, "stop")
        })
    }));
    assert!(interrupted.is_err());
    let mut other = config(1);
    other.seed = 12;
    let err = dataset::generate(&s, &text, &other, &out, |_, _| {}).unwrap_err();
    assert!(
        err.to_string()
            .contains("another scenario, seed or shard layout"),
        "{err}"
    );
}

#[test]
fn a_file_that_is_not_a_dataset_is_rejected() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("junk.safetensors");
    std::fs::write(&path, b"not safetensors at all").unwrap();
    assert!(dataset::read_file(&path).is_err());
    assert!(dataset::read_file(&dir.path().join("missing")).is_err());
}
