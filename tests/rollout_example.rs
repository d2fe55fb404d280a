//! The `rollout` example (the main job), run as a process on a few initial states: the numbers
//! it prints agree with an independent re-check of its JSON trajectories by `pastel-stl` and
//! the scenario's dynamics; its options fail with clear errors.

mod common;

use std::path::PathBuf;
use std::process::{Command, Output};

use pastel_export::data::scenario::Scenario;
use pastel_stl::{Trace, robustness};

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn run(args: &[&str]) -> Output {
    Command::new(common::example("rollout"))
        .args(args)
        .current_dir(root())
        .output()
        .unwrap()
}

/// The table's cells of the row labelled `label`: each column's " / "-separated numbers.
fn row(stdout: &str, label: &str) -> Vec<Vec<f64>> {
    let line = stdout
        .lines()
        .find(|l| l.starts_with(&format!("| {label} |")))
        .unwrap_or_else(|| panic!("no row {label} in\n{stdout}"));
    line.trim_matches('|')
        .split('|')
        .skip(1)
        .map(|cell| {
            cell.split('/')
                .filter_map(|v| v.trim().parse::<f64>().ok())
                .collect()
        })
        .collect()
}

#[derive(serde::Deserialize)]
struct Record {
    model: String,
    #[serde(default)]
    case: Option<String>,
    #[serde(default)]
    expert: Option<String>,
    shield: bool,
    shield_mode: Option<String>,
    spec: usize,
    states: Vec<[f64; 4]>,
    actions: Vec<[f64; 2]>,
    robustness: f64,
    satisfied: bool,
    invariant_violated: bool,
    violations: Vec<Violation>,
    outside_bounds: usize,
    shield_changed: usize,
}

#[derive(serde::Deserialize)]
struct Violation {
    invariant: String,
    first: usize,
    samples: usize,
    obligation: bool,
}

#[test]
fn the_printed_table_agrees_with_a_recheck_of_the_json_trajectories() {
    let dir = tempfile::tempdir().unwrap();
    let json = dir.path().join("rollouts.json");
    let plots = dir.path().join("plots");
    let out = run(&[
        "--n",
        "4",
        "--seed",
        "3",
        "--json",
        json.to_str().unwrap(),
        "--plot",
        plots.to_str().unwrap(),
    ]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let records: Vec<Record> = serde_json::from_slice(&std::fs::read(&json).unwrap()).unwrap();
    assert_eq!(records.len(), 4 * 3 * 4, "4 rows × 3 specs × 4 starts");

    let s = Scenario::load(&root().join("scenarios/paper.toml")).unwrap();
    let robot = s.dynamics.system().unwrap();
    let names = ["phi1", "phi2", "phi3"];
    let formulas: Vec<_> = names.iter().map(|n| s.formula(n).unwrap()).collect();
    for r in &records {
        // The trajectory is the dynamics' own, with actions the actuators can do.
        assert_eq!((r.states.len(), r.actions.len()), (31, 30));
        for (k, u) in r.actions.iter().enumerate() {
            assert!(robot.action_within(u), "{u:?}");
            let next = robot.step(&r.states[k], u);
            assert_eq!(next, r.states[k + 1], "step {k}");
        }
        // Its robustness, re-checked offline.
        let mut flat = vec![];
        for (t, x) in r.states.iter().enumerate() {
            let u = r.actions.get(t).copied().unwrap_or([0.0; 2]);
            flat.extend_from_slice(&[x[0], x[1], x[2], x[3], u[0], u[1]]);
        }
        let trace = Trace::new(&flat, 6).unwrap();
        let rho = robustness::evaluate_vec(&formulas[r.spec], &trace).unwrap()[0];
        assert_eq!(rho, r.robustness);
        assert_eq!(r.satisfied, rho > 0.0);
        assert_eq!(r.shield, r.shield_mode.is_some());
        // The judge's obstacle (`G[0,30] !O1` of φ1 and φ2) is the box, entered or not.
        let inside = r
            .states
            .iter()
            .filter(|x| s.regions["O1"].contains(x[0], x[1]))
            .count();
        if r.spec < 2 {
            assert_eq!(r.invariant_violated, inside > 0);
            if let Some(v) = r.violations.first() {
                assert_eq!(v.samples, inside);
                assert!(s.regions["O1"].contains(r.states[v.first][0], r.states[v.first][1]));
                assert!(v.invariant.starts_with("line 1, column"), "{}", v.invariant);
            }
        } else {
            assert!(!r.invariant_violated && r.violations.is_empty());
        }
        // Shielded rollouts never break an invariant nor leave the bounds.
        if r.shield {
            assert!(!r.invariant_violated && r.outside_bounds == 0);
        } else {
            assert_eq!(r.shield_changed, 0);
        }
    }
    // The printed satisfaction and mean robustness are the records'.
    for (label, model, mode) in [
        ("PACT", "pact", None),
        ("PASTEL", "pastel", None),
        ("PASTEL + shield (safety)", "pastel", Some("safety")),
        ("PASTEL + shield (guided, K = 2)", "pastel", Some("guided")),
    ] {
        let cells = row(&stdout, label);
        assert_eq!((cells[0].len(), cells[1].len()), (3, 3), "{label}");
        for (spec, (&printed_sat, &printed_rho)) in cells[0].iter().zip(&cells[1]).enumerate() {
            let mine: Vec<&Record> = records
                .iter()
                .filter(|r| r.model == model && r.shield_mode.as_deref() == mode && r.spec == spec)
                .collect();
            assert_eq!(mine.len(), 4);
            let satisfied = 100.0 * mine.iter().filter(|r| r.satisfied).count() as f64 / 4.0;
            assert_eq!(printed_sat, satisfied.round(), "{label} spec {spec}");
            let mean = mine.iter().map(|r| r.robustness).sum::<f64>() / 4.0;
            assert!((printed_rho - mean).abs() <= 5e-4, "{label} spec {spec}");
        }
    }
    assert!(stdout.contains("PASTEL (paper) | 26 | 75 | 71"));
    for name in names {
        for kind in ["trajectories", "bounds"] {
            let svg = std::fs::read_to_string(plots.join(format!("{kind}-{name}.svg"))).unwrap();
            assert!(svg.starts_with("<svg") && svg.trim_end().ends_with("</svg>"));
        }
    }
}

#[test]
fn a_spec_file_runs_in_place_of_the_scenarios_specs() {
    let dir = tempfile::tempdir().unwrap();
    let spec = dir.path().join("edited.stl");
    // A moved goal and a second forbidden box, over the scenario's named regions.
    std::fs::write(
        &spec,
        "F[0,25] (x >= 8 & y >= 8) & G[0,30] !O1 & G[0,30] !R1",
    )
    .unwrap();
    let out = run(&[
        "--n",
        "3",
        "--shield",
        "safety",
        "--spec-file",
        spec.to_str().unwrap(),
    ]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(stdout.contains("specs edited"), "{stdout}");
    // Both regions the spec negates count as obstacles, and the shield keeps out of both.
    assert_eq!(row(&stdout, "PASTEL + shield (safety)")[2], vec![0.0]);
    assert!(!stdout.contains("(paper)"));
}

#[test]
fn the_papers_table_is_shown_only_for_the_papers_layout_and_specs() {
    for (scenario, paper) in [
        ("scenarios/paper.toml", true),
        ("scenarios/moved.toml", false),
    ] {
        let out = run(&["--n", "1", "--shield", "off", "--scenario", scenario]);
        let stdout = String::from_utf8_lossy(&out.stdout);
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        // moved.toml keeps the spec names phi1..phi3 over moved boxes: not the paper's run.
        assert_eq!(stdout.contains("(paper)"), paper, "{scenario}: {stdout}");
    }
}

/// The example's records for a spec file holding `spec`, on `n` starts, under `--shield`.
fn records_for(spec: &str, n: usize, shield: &str) -> Vec<Record> {
    let dir = tempfile::tempdir().unwrap();
    let (file, json) = (dir.path().join("spec.stl"), dir.path().join("records.json"));
    std::fs::write(&file, spec).unwrap();
    let n = n.to_string();
    let (file, json_arg) = (file.to_str().unwrap(), json.to_str().unwrap());
    let out = run(&[
        "--n",
        &n,
        "--shield",
        shield,
        "--spec-file",
        file,
        "--json",
        json_arg,
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&std::fs::read(&json).unwrap()).unwrap()
}

#[test]
fn reach_and_stay_moves_under_the_shield() {
    // Reach R3 and stay there for the last six samples, never in the obstacle.
    let records = records_for("G[25,30] R3 & G[0,30] !O1", 10, "safety");
    assert_eq!(records.len(), 20);
    let s = Scenario::load(&root().join("scenarios/paper.toml")).unwrap();
    let r3 = s.regions["R3"];
    for r in &records {
        // The robot moves: the reach-and-stay is a mission obligation, not braked for.
        assert_ne!(r.states[0], r.states[30]);
        assert!(!r.invariant_violated, "the obstacle is kept");
        // Missed, it is the mission's failure, reported as an obligation.
        let missed = r.states[25..].iter().any(|x| !r3.contains(x[0], x[1]));
        assert_eq!(missed, r.violations.iter().any(|v| v.obligation));
        assert_eq!(r.satisfied, !missed && !r.invariant_violated);
    }
    let changed: usize = records.iter().map(|r| r.shield_changed).sum();
    assert!(
        changed * 10 < records.len() * 30,
        "the shield changed {changed} of {} ticks",
        records.len() * 30
    );
}

#[test]
fn repair_plans_for_a_spec_the_model_never_saw() {
    // Visit R2 then R3, through a gap between two boxes nobody trained on, under a speed
    // limit: the model's completion is only a warm start.
    let spec = "let A = x >= 3 & x <= 5 & y >= 0 & y <= 6;
                let B = x >= 3 & x <= 5 & y >= 7 & y <= 10;
                F[0,15] R2 & F[15,30] R3 & G[0,30] (!A & !B & vx <= 0.8 & vx >= -0.8)";
    let records = records_for(spec, 6, "repair");
    assert_eq!(records.len(), 12, "PACT and PASTEL, 6 starts each");
    let in_a_box = |x: &[f64; 4]| {
        (3.0..=5.0).contains(&x[0]) && ((0.0..=6.0).contains(&x[1]) || (7.0..=10.0).contains(&x[1]))
    };
    let (mut feasible, mut satisfied) = (0, 0);
    for r in &records {
        assert_eq!(r.shield_mode.as_deref(), Some("repair"));
        assert!(r.actions.iter().flatten().all(|v| v.abs() <= 0.5));
        assert_eq!(r.outside_bounds, 0);
        if in_a_box(&r.states[0]) {
            // Drawn inside a forbidden box (the scenario's starts avoid only its own
            // regions): lost at the first sample, and left.
            assert!(r.violations.iter().all(|v| v.first == 0));
        } else {
            assert!(!r.invariant_violated);
            feasible += 1;
            satisfied += usize::from(r.satisfied);
        }
    }
    assert!(feasible >= 8, "{feasible} starts outside the boxes");
    assert_eq!(satisfied, feasible, "every feasible start satisfied");
}

#[test]
fn noise_disturbs_the_executed_actions_the_same_way_every_run() {
    let dir = tempfile::tempdir().unwrap();
    let s = Scenario::load(&root().join("scenarios/paper.toml")).unwrap();
    let robot = s.dynamics.system().unwrap();
    let records = |noise: &str, name: &str| -> Vec<Record> {
        let json = dir.path().join(name);
        let args = ["--n", "3", "--shield", "safety", "--noise", noise, "--json"];
        let out = run(&[&args[..], &[json.to_str().unwrap()]].concat());
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        serde_json::from_slice(&std::fs::read(&json).unwrap()).unwrap()
    };
    let (calm, noisy, again) = (
        records("0", "calm.json"),
        records("0.05", "noisy.json"),
        records("0.05", "again.json"),
    );
    for ((c, n), a) in calm.iter().zip(&noisy).zip(&again) {
        assert_eq!(n.actions, a.actions, "seeded: the same draws every run");
        assert_ne!(c.actions, n.actions, "the noise changes what is executed");
        // What is recorded is what was executed: the dynamics' own states, in the box.
        for (k, u) in n.actions.iter().enumerate() {
            assert!(robot.action_within(u));
            assert_eq!(robot.step(&n.states[k], u), n.states[k + 1]);
        }
    }
}

#[test]
fn a_suite_runs_every_case_under_every_row_with_the_expert_as_reference() {
    let dir = tempfile::tempdir().unwrap();
    let suite = dir.path().join("suite");
    std::fs::create_dir(&suite).unwrap();
    for case in ["two-obstacles", "until"] {
        let from = root().join(format!("scenarios/suite/{case}.toml"));
        std::fs::copy(from, suite.join(format!("{case}.toml"))).unwrap();
    }
    std::fs::write(suite.join("notes.txt"), "not a scenario").unwrap();
    let json = dir.path().join("suite.json");
    let out = run(&[
        "--suite",
        suite.to_str().unwrap(),
        "--n",
        "2",
        "--json",
        json.to_str().unwrap(),
    ]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    for line in [
        "| two-obstacles |",
        "| until |",
        "| **overall** |",
        "| **the satisfiable starts** |",
    ] {
        assert!(stdout.contains(line), "{line}\n{stdout}");
    }
    let records: Vec<Record> = serde_json::from_slice(&std::fs::read(&json).unwrap()).unwrap();
    // Seven rows (PASTEL bare, shielded, guided, repaired; PACT repaired; repair from zero
    // actions; the expert) × two cases × two starts.
    assert_eq!(records.len(), 7 * 2 * 2);
    for r in &records {
        let case = r.case.as_deref().unwrap();
        assert!(case == "two-obstacles" || case == "until", "{case}");
        match r.expert.as_deref() {
            Some("found") => assert!(r.satisfied, "the expert's plan satisfies the spec"),
            Some(answer) => assert!(!r.satisfied && r.states.len() == 1, "{answer}"),
            None => assert_ne!(r.shield_mode.as_deref(), Some("expert")),
        }
    }
    let modes: std::collections::BTreeSet<_> = records
        .iter()
        .map(|r| (r.model.as_str(), r.shield_mode.as_deref()))
        .collect();
    assert!(modes.contains(&("none", Some("repair-zero"))));
    assert!(modes.contains(&("none", Some("expert"))));
    assert!(modes.contains(&("pact", Some("repair"))));
}

#[test]
fn a_suite_that_cannot_run_says_why() {
    let dir = tempfile::tempdir().unwrap();
    fails_with(&["--suite", "/nonexistent/suite"], "/nonexistent/suite");
    fails_with(
        &["--suite", dir.path().to_str().unwrap()],
        "no scenario file",
    );
    std::fs::write(
        dir.path().join("broken.toml"),
        "[dynamics]\nhorizon = 'soon'\n",
    )
    .unwrap();
    fails_with(&["--suite", dir.path().to_str().unwrap()], "broken.toml");
    fails_with(
        &[
            "--suite",
            dir.path().to_str().unwrap(),
            "--spec-file",
            "x.stl",
        ],
        "cannot be used with",
    );
}

#[test]
fn an_inline_box_is_an_invariant_judged_by_where_the_robot_was() {
    // A box in the way to R1, written inline, and the same box through De Morgan.
    let spec = "F[0,30] R1 & G[0,30] !(x >= 1 & x <= 3 & y >= 4 & y <= 6) & \
                !F[0,30] (x >= 1 & x <= 3 & y >= 4 & y <= 6)";
    for shield in ["off", "safety"] {
        let inside = |x: &[f64; 4]| (1.0..=3.0).contains(&x[0]) && (4.0..=6.0).contains(&x[1]);
        for r in &records_for(spec, 6, shield) {
            let hits = r.states.iter().filter(|x| inside(x)).count();
            assert_eq!(r.invariant_violated, hits > 0, "{shield}");
            // Both spellings of the box count the same samples.
            if hits > 0 {
                assert_eq!(r.violations.len(), 2);
                assert!(
                    r.violations
                        .iter()
                        .all(|v| v.samples == hits && !v.obligation)
                );
            }
            if shield == "safety" {
                assert_eq!(hits, 0);
            }
        }
    }
}

#[test]
fn spec_errors_are_located_in_the_users_file_and_say_what_to_write() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("user.stl");
    let spec = |text: &str| {
        std::fs::write(&file, text).unwrap();
        file.to_str().unwrap().to_owned()
    };
    // A misplaced token on line 1 of the user's file, not of the text with the regions.
    fails_with(
        &["--spec-file", &spec("G[0,30] !O1 & & F[0,20] R2")],
        "(line 1, column 15)",
    );
    fails_with(
        &["--spec-file", &spec("G[0,30] !O1\n  & F[0,20] R2 &")],
        "line 2, column 17",
    );
    // A horizon past the episode, both numbers named.
    fails_with(
        &["--spec-file", &spec("F[0,50] R1")],
        "looks 50 steps ahead but an episode has 30",
    );
    // An unbounded operator where guidance needs a bounded one: where, and what to write.
    fails_with(
        &[
            "--n",
            "1",
            "--shield",
            "guided",
            "--spec-file",
            &spec("F[0,20] R2 & G !O1"),
        ],
        "`G` at line 1, column 14 has no interval; write `G[0,30]`",
    );
    // The safety shield needs no monitor: the same spec runs.
    let out = run(&[
        "--n",
        "1",
        "--shield",
        "safety",
        "--spec-file",
        &spec("F[0,20] R2 & G !O1"),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

fn fails_with(args: &[&str], needle: &str) {
    let out = run(args);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{args:?} succeeded");
    assert!(stderr.contains(needle), "{args:?}: {stderr}");
}

#[test]
fn bad_options_end_in_clear_errors() {
    fails_with(&["--n", "0"], "--n 0");
    fails_with(&["--n", "-3"], "-3");
    fails_with(&["--n", "1e9"], "--n");
    fails_with(&["--candidates", "65"], "--candidates 65");
    fails_with(&["--sigma", "NaN"], "--sigma");
    fails_with(&["--sigma", "inf"], "--sigma");
    fails_with(&["--threads", "0"], "--threads 0");
    fails_with(&["--threads", "100000"], "--threads 100000");
    fails_with(&["--backend", "cuda"], "cuda");
    fails_with(&["--shield", "maybe"], "maybe");
    fails_with(&["--scenario", "no/such.toml"], "no/such.toml");
    fails_with(&["--spec-file", "no/such.stl"], "no/such.stl");
    fails_with(&["--models", "/nonexistent", "--n", "1"], "/nonexistent");
    fails_with(
        &["--shield", "guided", "--backend", "tract"],
        "needs --backend native",
    );
    fails_with(
        &["--shield", "repair", "--backend", "ort"],
        "needs --backend native",
    );
    fails_with(&["--repair-tick", "1000000"], "--repair-tick 1000000");
    fails_with(&["--repair-first", "-1"], "-1");
    fails_with(
        &["--shield", "repair-zero", "--backend", "tract"],
        "needs --backend native",
    );
    fails_with(&["--noise", "2"], "--noise 2");
    fails_with(&["--repair-margin", "NaN"], "--repair-margin NaN");
    fails_with(&["--repair-margin", "11"], "--repair-margin 11");
    fails_with(&["--noise", "NaN"], "--noise NaN");
    fails_with(&["--noise=-0.1"], "--noise -0.1");
    let dir = tempfile::tempdir().unwrap();
    let bad = dir.path().join("bad.stl");
    std::fs::write(&bad, "F[0,10] (x >= ").unwrap();
    fails_with(&["--spec-file", bad.to_str().unwrap()], "spec bad");
    std::fs::write(&bad, "F[0,10] Q7").unwrap();
    fails_with(&["--spec-file", bad.to_str().unwrap()], "Q7");
    let huge = dir.path().join("huge.stl");
    std::fs::write(&huge, vec![b' '; (1 << 20) + 1]).unwrap();
    fails_with(&["--spec-file", huge.to_str().unwrap()], "at most");
    fails_with(
        &["--n", "1", "--json", "/nonexistent/dir/out.json"],
        "--json /nonexistent/dir/out.json",
    );
}
