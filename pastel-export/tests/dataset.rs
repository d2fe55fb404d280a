//! `dataset::generate` writes a valid file whose every record satisfies its spec, re-checked
//! here independently of the generator (recoveries and their masks included); runs are
//! reproducible byte for byte (threads, interruptions, a loaded machine) and resume after
//! interruption; the committed file's records regenerate bit for bit on this machine.

use std::panic::AssertUnwindSafe;
use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use pastel_export::data::dataset::{self, Config, Dataset, Precision, Record};
use pastel_export::data::scenario::{CHANNELS, Scenario};
use pastel_stl::{Formula, Trace, robustness};

fn scenario_text() -> String {
    include_str!("../../scenarios/paper.toml").to_owned()
}

fn config(threads: usize) -> Config {
    Config {
        shard_size: 2,
        threads,
        recoveries: 1,
        ..Config::new(2, 11)
    }
}

fn committed() -> &'static Path {
    Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../data/paper-300.safetensors"
    ))
}

/// Checks every record of a dataset file against its own metadata: dynamics, bounds, start
/// state, ρ(φ, 0) recomputed from the spec text the file carries, and for recoveries the
/// shared prefix, the perturbed step and the mask.
fn verify_file(path: &Path, text: &str, seed: u64, per_spec: usize) -> Dataset {
    verify_named(path, text, seed, per_spec, &["phi1", "phi2", "phi3"])
}

fn verify_named(path: &Path, text: &str, seed: u64, per_spec: usize, expected: &[&str]) -> Dataset {
    let data = dataset::read_file(path).unwrap();
    assert_eq!(data.scenario, text);
    assert_eq!(data.seed, seed);
    let names: Vec<&str> = data.specs.iter().map(|(n, _)| n.as_str()).collect();
    assert_eq!(names, expected);
    let per_expert = 1 + data.recoveries;
    assert_eq!(data.records.len(), expected.len() * per_spec * per_expert);
    let s = Scenario::from_toml(text).unwrap();
    let d = &s.dynamics;
    // Exact in f64; in f32 each value is rounded once (2^-24 relative, ≤ 6e-7 at |10|), so a
    // step recomputed from rounded values is off by a few of those, and ρ by about as much.
    let tol = match data.precision {
        Precision::F64 => 0.0,
        Precision::F32 => 1e-5,
    };
    for (k, r) in data.records.iter().enumerate() {
        assert_eq!(
            (r.spec, r.index, r.recovery),
            (
                k / (per_spec * per_expert),
                k / per_expert % per_spec,
                k % per_expert
            ),
            "record order (spec, index, recovery)"
        );
        let t = &r.trajectory;
        for ([_, _, vx, vy], [ux, uy]) in t.states.iter().zip(&t.actions) {
            let tol = 1e-6;
            assert!(vx.abs() <= d.max_speed + tol && vy.abs() <= d.max_speed + tol);
            assert!(ux.abs() <= d.max_accel + tol && uy.abs() <= d.max_accel + tol);
        }
        for step in 0..t.states.len() - 1 {
            let [x, y, vx, vy] = t.states[step];
            let [ux, uy] = t.actions[step];
            let next = [x + vx, y + vy, vx + ux, vy + uy];
            for (a, b) in t.states[step + 1].iter().zip(next) {
                assert!((a - b).abs() <= tol, "record {k}, step {step}: {a} vs {b}");
            }
        }
        // The record's spec text, rebuilt from the file's own metadata and boxes, parsed afresh.
        let own_text = data.spec_text(r);
        if !s.random_layout() {
            assert_eq!(own_text, data.specs[r.spec].1);
        }
        let phi: Formula<256> = Formula::parse(&own_text, &CHANNELS).unwrap();
        let signal = t.signal();
        let rho = robustness::evaluate_vec(&phi, &Trace::new(&signal, 6).unwrap()).unwrap();
        let margin = if r.recovery == 0 {
            s.expert.min_robustness
        } else {
            s.recovery.min_robustness
        };
        assert!(rho[0] >= margin - 1e-6 - tol, "record {k}: ρ = {}", rho[0]);
        assert!((rho[0] - t.robustness).abs() <= tol, "record {k}");
        let [x0, y0, vx0, vy0] = t.states[0];
        assert!(!r.regions.iter().any(|b| b.contains(x0, y0)) && (vx0, vy0) == (0.0, 0.0));
        let mask = r.mask();
        match r.perturbed {
            None => {
                assert_eq!(r.recovery, 0);
                assert!(mask.iter().all(|&m| m), "an expert record is all labels");
            }
            Some(p) => {
                assert!(r.recovery > 0);
                assert!((0..=d.horizon as usize - 2).contains(&p), "step {p}");
                // Its expert is the record `recovery` places before it: the same prefix up to
                // the perturbed step, bit for bit, then its own.
                let e = &data.records[k - r.recovery].trajectory;
                assert_eq!(t.states[..=p], e.states[..=p], "record {k}");
                assert_eq!(t.actions[..p], e.actions[..p], "record {k}");
                assert_eq!(r.regions, data.records[k - r.recovery].regions);
                assert_eq!(r.text, data.records[k - r.recovery].text);
                let expected: Vec<bool> = (0..t.actions.len()).map(|s| s > p).collect();
                assert_eq!(mask, expected, "record {k}: labels are the steps after {p}");
            }
        }
    }
    data
}

/// `stored` is `exact` with every real rounded once to the nearest f32 (an `--dtype f32` file).
fn assert_rounded(exact: &Record, stored: &Record) {
    let rounded = |v: f64| f64::from(v as f32).to_bits();
    let (x, y) = (&exact.trajectory, &stored.trajectory);
    let xs = x.states.iter().flatten().chain(x.actions.iter().flatten());
    let ys = y.states.iter().flatten().chain(y.actions.iter().flatten());
    assert!(xs.zip(ys).all(|(u, v)| rounded(*u) == v.to_bits()));
    assert_eq!(rounded(x.robustness), y.robustness.to_bits());
    assert_eq!(
        (
            exact.spec,
            exact.index,
            exact.recovery,
            exact.perturbed,
            exact.cost
        ),
        (
            stored.spec,
            stored.index,
            stored.recovery,
            stored.perturbed,
            stored.cost
        )
    );
}

/// Bit-exact equality of records (`==` on f64 would let −0.0 equal 0.0).
fn same_bits(a: &Record, b: &Record) -> bool {
    let bits = |r: &Record| -> Vec<u64> {
        let t = &r.trajectory;
        t.states
            .iter()
            .flatten()
            .chain(t.actions.iter().flatten())
            .chain([&t.robustness])
            .map(|v| v.to_bits())
            .collect()
    };
    a == b && bits(a) == bits(b)
}

#[test]
fn generated_file_is_valid_reproducible_and_resumable() {
    let text = scenario_text();
    let s = Scenario::from_toml(&text).unwrap();
    let dir = tempfile::tempdir().unwrap();

    let one = dir.path().join("one-thread.safetensors");
    dataset::generate(&s, &text, &config(1), &one, |_, _| {}).unwrap();
    let data = verify_file(&one, &text, 11, 2);
    assert_eq!(data.recoveries, 1);
    assert!(
        !dir.path().join("one-thread.safetensors.shards").exists(),
        "shards are cleaned up"
    );

    // Interrupt a run after 3 expert trajectories (the progress callback panics) ...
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
    // ... and finish it on two threads: the same bytes as the uninterrupted run.
    dataset::generate(&s, &text, &config(2), &resumed, |_, _| {}).unwrap();
    assert!(
        std::fs::read(&one).unwrap() == std::fs::read(&resumed).unwrap(),
        "the resumed file differs from the uninterrupted one"
    );
}

/// The guarantee of the README: for a given scenario, seed and shard layout the file is the
/// same byte for byte, however fast the machine runs. The second run is on one thread while
/// busy threads (twice the cores) compete for every core, so each solve takes several times
/// longer; the bytes must not change.
#[test]
fn the_file_does_not_depend_on_the_machines_load_or_threads() {
    let text = scenario_text();
    let s = Scenario::from_toml(&text).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let config = Config {
        per_spec: 1,
        ..config(2)
    };
    let calm = dir.path().join("calm.safetensors");
    dataset::generate(&s, &text, &config, &calm, |_, _| {}).unwrap();

    let stop = Arc::new(AtomicBool::new(false));
    let cores = std::thread::available_parallelism().map_or(2, |n| n.get());
    let hogs: Vec<_> = (0..2 * cores)
        .map(|i| {
            let stop = Arc::clone(&stop);
            std::thread::spawn(move || {
                let mut x = 1.0f64 + i as f64;
                while !stop.load(Ordering::Relaxed) {
                    for _ in 0..10_000 {
                        x = (x * 1.000_001).sqrt() + 1e-9;
                    }
                }
                x
            })
        })
        .collect();
    let busy = dir.path().join("busy.safetensors");
    let result = dataset::generate(
        &s,
        &text,
        &Config {
            threads: 1,
            ..config.clone()
        },
        &busy,
        |_, _| {},
    );
    stop.store(true, Ordering::Relaxed);
    for hog in hogs {
        std::hint::black_box(hog.join().unwrap());
    }
    result.unwrap();
    let (a, b) = (std::fs::read(&calm).unwrap(), std::fs::read(&busy).unwrap());
    assert!(a == b, "the loaded run wrote other bytes");
    verify_file(&busy, &text, 11, 1);
}

/// The cross-machine check: records of the committed file, regenerated here from the seed and
/// the scenario the file carries, are identical bit for bit (whatever machine made the file).
#[test]
fn committed_records_regenerate_bit_for_bit() {
    let data = dataset::read_file(committed()).unwrap();
    let s = Scenario::from_toml(&data.scenario).unwrap();
    let per_spec = data.records.len() / s.specs.len() / (1 + data.recoveries);
    let config = Config {
        recoveries: data.recoveries,
        ..Config::new(per_spec, data.seed)
    };
    for (spec, index) in [(0, 0), (0, 41), (1, 0), (1, 77), (2, 0), (2, 58)] {
        let fresh = dataset::regenerate(&s, &config, spec, index).unwrap();
        let at = (spec * per_spec + index) * (1 + data.recoveries);
        let stored = &data.records[at..at + fresh.len()];
        for (a, b) in fresh.iter().zip(stored) {
            assert!(
                same_bits(a, b),
                "spec {spec}, trajectory {index}, recovery {}: regenerated {a:?}\nfile {b:?}",
                a.recovery
            );
        }
    }
}

/// The dataset committed for tests and default training (regenerated by the command in the
/// README) satisfies everything its format promises, its recoveries and masks included.
#[test]
fn committed_dataset_is_valid() {
    let text = include_str!("../../scenarios/paper.toml");
    let data = verify_file(committed(), text, 0, 100);
    assert_eq!(data.recoveries, 1);
    assert_eq!(data.precision, Precision::F64);
    let recoveries = data.records.iter().filter(|r| r.recovery > 0).count();
    assert_eq!(recoveries, 300);
    // The totals in the metadata are the records' own.
    let nodes: u64 = data.records.iter().map(|r| r.cost.nodes).sum();
    let summary = data.summary;
    assert_eq!(
        nodes,
        summary.expert_cost.nodes + summary.recovery_cost.nodes
    );
}

/// `--dtype f32`: the same records, each value rounded once to the nearest f32.
#[test]
fn an_f32_file_holds_the_f64_values_rounded() {
    let text = scenario_text();
    let s = Scenario::from_toml(&text).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let config = Config {
        per_spec: 1,
        ..config(2)
    };
    let wide = dir.path().join("f64.safetensors");
    let narrow = dir.path().join("f32.safetensors");
    dataset::generate(&s, &text, &config, &wide, |_, _| {}).unwrap();
    let f32_config = Config {
        precision: Precision::F32,
        ..config
    };
    dataset::generate(&s, &text, &f32_config, &narrow, |_, _| {}).unwrap();
    let data = verify_file(&narrow, &text, 11, 1);
    assert_eq!(data.precision, Precision::F32);
    let exact = dataset::read_file(&wide).unwrap();
    for (a, b) in exact.records.iter().zip(&data.records) {
        assert_rounded(a, b);
    }
    let (big, small) = (
        std::fs::metadata(&wide).unwrap().len(),
        std::fs::metadata(&narrow).unwrap().len(),
    );
    // Half of every value of states, actions and robustness: 4 × (31 × 6 + 1) bytes a record
    // (the header differs by its dtype strings only, and is padded to 8 bytes).
    let saved = (data.records.len() * 4 * (31 * 6 + 1)) as u64;
    assert!(
        big - small >= saved && big - small < saved + 16,
        "{small} vs {big} bytes"
    );
}

/// With `[layout] random = true` each trajectory has its own boxes, and satisfies the spec
/// written with them; its recoveries keep them.
#[test]
fn random_layouts_give_each_trajectory_its_own_verified_spec() {
    let text = scenario_text() + "\n[layout]\nrandom = true\nside = [1.5, 2.5]\ngap = 0.5\n";
    let s = Scenario::from_toml(&text).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("random.safetensors");
    dataset::generate(&s, &text, &config(2), &out, |_, _| {}).unwrap();
    let data = verify_file(&out, &text, 11, 2);
    let experts: Vec<&Record> = data.records.iter().filter(|r| r.recovery == 0).collect();
    let first = &experts[0].regions;
    assert!(
        experts.iter().skip(1).all(|r| &r.regions != first),
        "layouts repeat"
    );
    assert_ne!(*first, s.regions.values().copied().collect::<Vec<_>>());
}

fn families_text() -> String {
    include_str!("../../scenarios/families.toml").to_owned()
}

const TRAINED_FAMILIES: [&str; 8] = [
    "reach",
    "reach-avoid",
    "sequence",
    "either-or",
    "reach-and-stay",
    "geofence-reach",
    "speed-limited-reach",
    "until",
];

/// With `[families]` every record carries its own spec text (boxes and formula), which it
/// satisfies; its recoveries keep it; no two experts share one; the held-out family is absent.
#[test]
fn task_families_give_each_record_its_own_verified_spec_text() {
    let text = families_text();
    let s = Scenario::from_toml(&text).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("families.safetensors");
    dataset::generate(&s, &text, &config(2), &out, |_, _| {}).unwrap();
    let data = verify_named(&out, &text, 11, 2, &TRAINED_FAMILIES);
    let texts: Vec<&str> = data
        .records
        .iter()
        .filter(|r| r.recovery == 0)
        .map(|r| r.text.as_deref().expect("a family record has its text"))
        .collect();
    for (i, t) in texts.iter().enumerate() {
        assert!(!texts[..i].contains(t), "two experts share {t}");
        assert!(t.starts_with("let G1 = "), "{t}");
    }
    assert!(!texts.iter().any(|t| t.contains("F[0,30] G1 & F[0,30] G2")));
    // The file says which format it is, and only the family format has a text per record.
    let paper = dir.path().join("paper.safetensors");
    let p = scenario_text();
    let one = Config {
        recoveries: 0,
        ..Config::new(1, 1)
    };
    dataset::generate(
        &Scenario::from_toml(&p).unwrap(),
        &p,
        &one,
        &paper,
        |_, _| {},
    )
    .unwrap();
    let read = dataset::read_file(&paper).unwrap();
    assert!(read.records.iter().all(|r| r.text.is_none()));
}

/// `generate_shards` of pieces of the range, on different thread counts, then `merge`, give
/// the file of one `generate`, byte for byte; a merge with a shard missing names it and writes
/// nothing; a range past the last shard is refused.
#[test]
fn shards_made_apart_merge_into_the_one_machine_file() {
    let text = families_text();
    let s = Scenario::from_toml(&text).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let (one, apart) = (
        dir.path().join("one.safetensors"),
        dir.path().join("apart.safetensors"),
    );
    let config = Config {
        shard_size: 3,
        ..config(2)
    };
    dataset::generate(&s, &text, &config, &one, |_, _| {}).unwrap();
    let count = dataset::shard_count(&s, &config).unwrap();
    assert_eq!(count, 6, "16 experts in shards of 3");
    let single = Config {
        threads: 1,
        ..config.clone()
    };
    dataset::generate_shards(&s, &text, &single, &apart, 0..2, |_, _| {}).unwrap();
    dataset::generate_shards(&s, &text, &config, &apart, 3..count, |_, _| {}).unwrap();
    let e = dataset::merge(&s, &text, &config, &apart)
        .unwrap_err()
        .to_string();
    assert!(e.contains("1 of its 6 shards are missing (2)"), "{e}");
    assert!(!apart.exists());
    let e = dataset::generate_shards(&s, &text, &config, &apart, 5..7, |_, _| {})
        .unwrap_err()
        .to_string();
    assert!(e.contains("within 0..6"), "{e}");
    dataset::generate_shards(&s, &text, &config, &apart, 2..3, |_, _| {}).unwrap();
    // A shard copied in under another number, or merged with other settings, is refused.
    let shards = dir.path().join("apart.safetensors.shards");
    let (three, four) = (
        shards.join("shard-00003.safetensors"),
        shards.join("shard-00004.safetensors"),
    );
    let kept = std::fs::read(&four).unwrap();
    std::fs::copy(&three, &four).unwrap();
    let e = dataset::merge(&s, &text, &config, &apart)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("which is not shard 4's") && e.contains("--shards 4..5"),
        "{e}"
    );
    std::fs::write(&four, kept).unwrap();
    let other = Config {
        seed: 12,
        ..config.clone()
    };
    let e = dataset::merge(&s, &text, &other, &apart)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("give merge the settings the shards were made with"),
        "{e}"
    );
    assert!(!apart.exists());
    dataset::merge(&s, &text, &config, &apart).unwrap();
    assert_eq!(std::fs::read(&one).unwrap(), std::fs::read(&apart).unwrap());
}

/// The specs of the issue that used to panic (a repeated operand) or be refused (a negated
/// until, an implication of untils) go through the whole pipeline to a verified file.
#[test]
fn repeated_operands_and_negated_until_give_a_verified_dataset() {
    let specs = "[specs]
phi1 = \"(F[0,10] R1 | F[10,20] R2) & F[20,30] R3 & G[0,30] !O1\"
phi2 = \"F[0,15] G[0,10] R1 & G[0,30] !O1\"
phi3 = \"F[0,15] (R1 & F[0,15] R2)\"";
    let text = scenario_text().replace(
        specs,
        "[specs]
negated_until = \"!(O1 U[0,10] R2) & F[0,30] R3\"
repeated = \"F[0,20] (R2 | R2) & G[0,30] !(O1 & O1)\"
until_implies = \"(F[0,10] R1) -> (!O1 U[0,25] R3)\"",
    );
    assert_ne!(text, scenario_text());
    let s = Scenario::from_toml(&text).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("issue.safetensors");
    dataset::generate(&s, &text, &config(2), &out, |_, _| {}).unwrap();
    verify_named(
        &out,
        &text,
        11,
        2,
        &["negated_until", "repeated", "until_implies"],
    );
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
    for other in [
        Config {
            seed: 12,
            ..config(1)
        },
        Config {
            recoveries: 2,
            ..config(1)
        },
    ] {
        let err = dataset::generate(&s, &text, &other, &out, |_, _| {}).unwrap_err();
        assert!(
            err.to_string()
                .contains("another scenario, seed or shard layout"),
            "{err}"
        );
    }
}

#[test]
fn a_file_that_is_not_a_dataset_is_rejected() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("junk.safetensors");
    std::fs::write(&path, b"not safetensors at all").unwrap();
    assert!(dataset::read_file(&path).is_err());
    assert!(dataset::read_file(&dir.path().join("missing")).is_err());
}

/// The committed training set (`data/paper-20k.safetensors`, f32): every record keeps every
/// promise of the format, and records from each spec, the last ones included, regenerate from
/// the seed and scenario it carries to the stored values rounded to f32.
#[test]
fn committed_training_set_is_valid_and_regenerates() {
    let path = Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../data/paper-20k.safetensors"
    ));
    let text = include_str!("../../scenarios/paper.toml");
    let data = verify_file(path, text, 0, 6667);
    assert_eq!((data.recoveries, data.precision), (1, Precision::F32));
    let s = Scenario::from_toml(&data.scenario).unwrap();
    let config = Config {
        recoveries: 1,
        precision: Precision::F32,
        ..Config::new(6667, 0)
    };
    for (spec, index) in [(0, 6666), (1, 3333), (2, 5000)] {
        let fresh = dataset::regenerate(&s, &config, spec, index).unwrap();
        let at = (spec * 6667 + index) * 2;
        for (a, b) in fresh.iter().zip(&data.records[at..at + 2]) {
            assert_rounded(a, b);
        }
    }
}
