//! Malformed scenarios, arguments and API inputs: each ends in an error that names the field
//! (or flag) and the rule; none panics, aborts, hangs or is silently accepted.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

use pastel_export::Error;
use pastel_export::data::dataset::{self, Config, Discards};
use pastel_export::data::expert::{self, Cost, Microlp, Solver};
use pastel_export::data::micp;
use pastel_export::data::scenario::{Region, Scenario};
use rand::SeedableRng;

const PAPER: &str = include_str!("../../scenarios/paper.toml");

/// An edit of the paper scenario: replace `from` by `to` (or append `to` when `from` is
/// empty).
fn edit(from: &str, to: &str) -> String {
    if from.is_empty() {
        return format!("{PAPER}\n{to}\n");
    }
    let text = PAPER.replacen(from, to, 1);
    assert_ne!(text, PAPER, "`{from}` is not in the paper scenario");
    text
}

const PHI3: &str = "phi3 = \"F[0,15] (R1 & F[0,15] R2)\"";
const SPECS: &str = "phi1 = \"(F[0,10] R1 | F[10,20] R2) & F[20,30] R3 & G[0,30] !O1\"
phi2 = \"F[0,15] G[0,10] R1 & G[0,30] !O1\"
phi3 = \"F[0,15] (R1 & F[0,15] R2)\"";
const O1: &str = "O1 = [4.0, 6.0, 4.0, 6.0]";
const LAYOUT: &str = "[layout]\nrandom = true\nside = [1.5, 2.5]\ngap = 0.5";

/// (edit, what the error must contain).
fn scenario_table() -> Vec<(String, &'static str)> {
    // 4 regions in the file and 61 more: one past MAX_REGIONS (= pastel_stl::MAX_LETS = 64).
    let many_regions: String = (0..61)
        .map(|i| format!("\nQ{i} = [0.0, 0.1, 0.0, 0.1]"))
        .collect();
    vec![
        // Unknown keys, at every level.
        (
            edit("node_limit = 2000", "node_limt = 2000"),
            "unknown field `node_limt`",
        ),
        (
            edit("", "[expertt]\nsmooth = true"),
            "unknown field `expertt`",
        ),
        (
            edit(
                "velocity = [0.0, 0.0]",
                "velocity = [0.0, 0.0]\nspeed = 1.0",
            ),
            "unknown field `speed`",
        ),
        (
            edit("max_accel = 0.5", "max_accel = 0.5\ndt = 1.0"),
            "unknown field `dt`",
        ),
        (
            edit("", &LAYOUT.replace("random", "rnadom")),
            "unknown field `rnadom`",
        ),
        // Missing, mistyped and duplicated keys.
        (edit("horizon = 30", ""), "missing field `horizon`"),
        (String::new(), "missing field `dynamics`"),
        (edit("horizon = 30", "horizon = 30.5"), "invalid type"),
        (edit("horizon = 30", "horizon = -1"), "invalid value"),
        (
            edit("horizon = 30", "horizon = 30\nhorizon = 31"),
            "duplicate key",
        ),
        (edit("smooth = true", "smooth = \"yes\""), "invalid type"),
        (
            edit("node_limit = 2000", "node_limit = -5"),
            "invalid value",
        ),
        (
            edit(
                "workspace = [0.0, 10.0, 0.0, 10.0]",
                "workspace = [0.0, 10.0, 0.0]",
            ),
            "invalid length 3",
        ),
        (
            edit("velocity = [0.0, 0.0]", "velocity = [0.0]"),
            "invalid length 1",
        ),
        // Dynamics.
        (
            edit("horizon = 30", "horizon = 0"),
            "dynamics.horizon = 0: must be in 1..=1000",
        ),
        (
            edit("horizon = 30", "horizon = 4000000000"),
            "dynamics.horizon = 4000000000: must be in 1..=1000",
        ),
        (
            edit("horizon = 30", "horizon = 20"),
            "specs.phi1: horizon 30 > 20 (dynamics.horizon)",
        ),
        (
            edit("max_speed = 1.0", "max_speed = inf"),
            "dynamics.max_speed = inf: must be finite, positive",
        ),
        (
            edit("max_speed = 1.0", "max_speed = nan"),
            "dynamics.max_speed = NaN: must be finite",
        ),
        (
            edit("max_speed = 1.0", "max_speed = 0"),
            "dynamics.max_speed = 0.0: must be finite, positive",
        ),
        (
            edit("max_speed = 1.0", "max_speed = 1e9"),
            "dynamics.max_speed = 1000000000.0: must be finite, positive and at most 1e6",
        ),
        (
            edit("max_accel = 0.5", "max_accel = -0.5"),
            "dynamics.max_accel = -0.5: must be finite, positive",
        ),
        (
            edit(
                "workspace = [0.0, 10.0, 0.0, 10.0]",
                "workspace = [-1e308, 1e308, -1e308, 1e308]",
            ),
            "dynamics.workspace = [-1e308, 1e308, -1e308, 1e308]: every edge must be finite and within ±1e6",
        ),
        (
            edit(
                "workspace = [0.0, 10.0, 0.0, 10.0]",
                "workspace = [0.0, 10.0, 0.0, nan]",
            ),
            "dynamics.workspace = [0.0, 10.0, 0.0, NaN]: every edge must be finite",
        ),
        (
            edit(
                "workspace = [0.0, 10.0, 0.0, 10.0]",
                "workspace = [10.0, 0.0, 0.0, 10.0]",
            ),
            "dynamics.workspace = [10.0, 0.0, 0.0, 10.0]: the box is empty: need x0 < x1 and y0 < y1",
        ),
        // Regions.
        (
            edit("R1 = [1.0, 3.0, 7.0, 9.0]", "R1 = [3.0, 1.0, 7.0, 9.0]"),
            "regions.R1 = [3.0, 1.0, 7.0, 9.0]: the box is empty",
        ),
        (
            edit("R1 = [1.0, 3.0, 7.0, 9.0]", "R1 = [1.0, 3.0, 7.0, 19.0]"),
            "regions.R1 = [1.0, 3.0, 7.0, 19.0]: leaves the workspace",
        ),
        (
            edit("R1 = [1.0, 3.0, 7.0, 9.0]", "R1 = [nan, 3.0, 7.0, 9.0]"),
            "regions.R1 = [NaN, 3.0, 7.0, 9.0]: every edge must be finite",
        ),
        (
            edit(O1, "O1 = [0.0, 10.0, 0.0, 10.0]"),
            "regions cover 100.00% of the workspace",
        ),
        (
            edit(
                O1,
                &format!(
                    "{O1}\nA = [0.0, 5.0, 0.0, 5.0]\nB = [5.0, 10.0, 0.0, 5.0]\nC = [0.0, 5.0, 5.0, 10.0]\nD = [5.0, 10.0, 5.0, 10.0]"
                ),
            ),
            "regions cover 100.00% of the workspace",
        ),
        (
            edit(O1, &format!("{O1}\nG = [0.0, 1.0, 0.0, 1.0]")),
            "regions.\"G\": a name must be an identifier",
        ),
        (
            edit(O1, &format!("{O1}\nx = [0.0, 1.0, 0.0, 1.0]")),
            "regions.\"x\": a name must be an identifier",
        ),
        (
            edit(O1, &format!("{O1}\n\"bad-name\" = [0.0, 1.0, 0.0, 1.0]")),
            "regions.\"bad-name\": a name must be an identifier",
        ),
        (
            edit(O1, &format!("{O1}{many_regions}")),
            "regions: 65 regions, at most 64",
        ),
        // Initial states.
        (
            edit("velocity = [0.0, 0.0]", "velocity = [2.0, 0.0]"),
            "initial.velocity = [2.0, 0.0]: each component must be finite and within ±dynamics.max_speed",
        ),
        (
            edit("velocity = [0.0, 0.0]", "velocity = [nan, 0.0]"),
            "initial.velocity = [NaN, 0.0]",
        ),
        // Expert settings.
        (
            edit("min_robustness = 0.25", "min_robustness = -1"),
            "expert.min_robustness = -1.0: must be finite and in [0, 1e6]",
        ),
        (
            edit("min_robustness = 0.25", "min_robustness = inf"),
            "expert.min_robustness = inf",
        ),
        (
            edit("min_robustness = 0.25", "min_robustness = 20"),
            "specs.phi1: no trajectory within the bounds can satisfy it",
        ),
        (
            edit("mip_gap = 0.01", "mip_gap = -0.1"),
            "expert.mip_gap = -0.1: must be a relative gap in [0, 1]",
        ),
        (
            edit("mip_gap = 0.01", "mip_gap = 2"),
            "expert.mip_gap = 2.0: must be a relative gap in [0, 1]",
        ),
        (
            edit("mip_gap = 0.01", "mip_gap = nan"),
            "expert.mip_gap = NaN",
        ),
        (
            edit("node_limit = 2000", "node_limit = 0"),
            "expert.node_limit = 0: must be at least 1",
        ),
        (
            edit("time_limit_s = 120.0", "time_limit_s = 1e300"),
            "expert.time_limit_s = 1e300: must be in [0.001, 86400] seconds",
        ),
        (
            edit("time_limit_s = 120.0", "time_limit_s = 0"),
            "expert.time_limit_s = 0.0: must be in [0.001, 86400] seconds",
        ),
        (
            edit("time_limit_s = 120.0", "time_limit_s = -1.0"),
            "expert.time_limit_s = -1.0",
        ),
        (
            edit("time_limit_s = 120.0", "time_limit_s = nan"),
            "expert.time_limit_s = NaN",
        ),
        (
            edit("time_limit_s = 120.0", "time_limit_s = inf"),
            "expert.time_limit_s = inf",
        ),
        (
            edit("time_limit_s = 120.0", "time_limit_s = 1e-300"),
            "expert.time_limit_s = 1e-300: must be in [0.001, 86400] seconds",
        ),
        // Recovery settings.
        (
            edit("scale = 0.5", "scale = 0"),
            "recovery.scale = 0.0: must be finite and in (0, 2]",
        ),
        (edit("scale = 0.5", "scale = 2.5"), "recovery.scale = 2.5"),
        (edit("scale = 0.5", "scale = nan"), "recovery.scale = NaN"),
        (
            edit("min_robustness = 0.1", "min_robustness = -0.1"),
            "recovery.min_robustness = -0.1: must be finite and in [0, 1e6]",
        ),
        (
            edit("attempts = 20", "attempts = 0"),
            "recovery.attempts = 0: must be in 1..=1000",
        ),
        (
            edit("attempts = 20", "attempts = 20\nsigma = 1"),
            "unknown field `sigma`",
        ),
        // Specs.
        (edit(SPECS, ""), "specs: the table is empty"),
        (
            edit(PHI3, "phi3 = \"F[0,15] (R1 & R9)\""),
            "spec phi3: unknown name",
        ),
        (edit(PHI3, "phi3 = \"F[0,15] (R1 &\""), "spec phi3: "),
        (edit(PHI3, "phi3 = \"F[5,2] R1\""), "spec phi3:"),
        (
            edit(PHI3, "\"my spec\" = \"F[0,15] R1\""),
            "specs.\"my spec\": a name must be an identifier",
        ),
        (
            edit(PHI3, "phi3 = \"false\""),
            "specs.phi3: no trajectory within the bounds can satisfy it",
        ),
        (
            edit(PHI3, "phi3 = \"F[0,10] (x > 100)\""),
            "specs.phi3: no trajectory within the bounds can satisfy it",
        ),
        (
            edit(PHI3, "phi3 = \"F[0,10] (1e12 * x > 1)\""),
            "specs.phi3: unsupported: the predicate at byte 185 ranges over",
        ),
        (
            edit(PHI3, "phi3 = \"F[0,10] (1e12 * x > 1)\""),
            "wider than 1e9: its big-M row would swamp the solver's tolerances (line 5, column 10)",
        ),
        (
            edit(PHI3, "phi3 = \"G[0,10] (1e308 * x + 1e308 * y > 0)\""),
            "not finite, so it has no big-M",
        ),
        (
            edit("horizon = 30", "horizon = 1000")
                .replace(PHI3, "phi3 = \"G[0,500] (x > 5 U[0,500] y > 5)\""),
            "specs.phi3: too large: the program needs more than 2000000 constraint coefficients",
        ),
        // Layouts.
        (
            edit("", &LAYOUT.replace("[1.5, 2.5]", "[0.0, 1.0]")),
            "layout.side = [0.0, 1.0]: need 0 < side[0] <= side[1] < 10",
        ),
        (
            edit("", &LAYOUT.replace("[1.5, 2.5]", "[3.0, 2.0]")),
            "layout.side = [3.0, 2.0]: need 0 < side[0] <= side[1]",
        ),
        (
            edit("", &LAYOUT.replace("[1.5, 2.5]", "[1.0, 20.0]")),
            "layout.side = [1.0, 20.0]",
        ),
        (
            edit("", &LAYOUT.replace("[1.5, 2.5]", "[nan, 2.0]")),
            "layout.side = [NaN, 2.0]",
        ),
        (
            edit("", &LAYOUT.replace("[1.5, 2.5]", "[5.0, 5.0]")),
            "layout.side = [5.0, 5.0]: 4 boxes of side up to 5.0 may cover more than 99.9% of the workspace",
        ),
        (
            edit("", &LAYOUT.replace("gap = 0.5", "gap = -1")),
            "layout.gap = -1.0: must be finite and in [0, 1e6]",
        ),
        (
            edit("", &LAYOUT.replace("gap = 0.5", "gap = inf")),
            "layout.gap = inf",
        ),
        // Text that is not a scenario at all.
        (
            format!("x = {}{}", "[".repeat(100_000), "]".repeat(100_000)),
            "TOML parse error",
        ),
        ("a".repeat(2 << 20), "larger than 1048576 bytes"),
    ]
}

#[test]
fn malformed_scenarios_are_refused_naming_the_field_and_the_rule() {
    let table = scenario_table();
    for (text, needle) in &table {
        let shown = match Scenario::from_toml(text) {
            Ok(_) => panic!("accepted, but should fail with `{needle}`:\n{text:.300}"),
            Err(e) => e.to_string(),
        };
        assert!(
            shown.contains(needle),
            "expected `{needle}`, got:\n{shown:.2000}"
        );
    }
    assert!(table.len() >= 60);
}

/// A `[families]` scenario is refused at load for a misspelt family, one named twice, an
/// empty `train`, a `[specs]` or `[regions]` beside it, or a robot no family can draw a task
/// for; the message names the field.
#[test]
fn malformed_family_scenarios_are_refused_naming_the_field() {
    let good = include_str!("../../scenarios/families.toml");
    Scenario::from_toml(good).unwrap();
    let edit = |from: &str, to: &str| {
        assert!(good.contains(from), "{from}");
        good.replacen(from, to, 1)
    };
    for (text, needle) in [
        (
            edit("\"until\",", "\"untill\","),
            "untill: is not a task family (one of reach, reach-avoid",
        ),
        (
            edit("held_out = [\"any-order\"]", "held_out = [\"reach\"]"),
            "families: reach is named twice (each family once, in train or in held_out)",
        ),
        (
            edit("train = [", "train = []\nold = ["),
            "unknown field `old`, expected `train` or `held_out`",
        ),
        (
            format!("{good}\n[specs]\nphi = \"F[0,3] x > 1\"\n"),
            "a scenario with [families] has no [specs] or [regions]",
        ),
        (
            format!("{good}\n[regions]\nA = [1.0, 2.0, 1.0, 2.0]\n"),
            "a scenario with [families] has no [specs] or [regions]",
        ),
        (
            edit("horizon = 30 ", "horizon = 4 "),
            "families.reach: scenario: dynamics.horizon = 4: task families need a horizon of \
             at least 6 steps",
        ),
        (
            edit("side = [1.5, 2.5]", "side = [4.5, 5.2]"),
            "4 boxes of side up to 5.2 may cover more than",
        ),
        (
            edit("side = [1.5, 2.5]", "side = [4.5, 4.9]"),
            "families.reach-avoid: scenario: layout: no layout of 3 boxes",
        ),
        (
            edit(
                "[layout]\nrandom = true\nside = [1.5, 2.5]\ngap = 0.5\n",
                "",
            )
            .replace(
                "workspace = [0.0, 10.0, 0.0, 10.0]",
                "workspace = [0.0, 2.0, 0.0, 2.0]",
            ),
            "the default of a scenario with [families] and no [layout] table",
        ),
        (
            edit("min_robustness = 0.5", "min_robustness = 20.0"),
            "families.reach: its tasks cannot be satisfied with robustness >= \
             expert.min_robustness = 20",
        ),
    ] {
        let e = Scenario::from_toml(&text).err().map(|e| e.to_string());
        let e = e.unwrap_or_else(|| panic!("accepted, but should fail with `{needle}`"));
        assert!(e.contains(needle), "expected `{needle}`, got:\n{e}");
    }
    let train = edit("\"until\",\n]", "]");
    let names = Scenario::from_toml(&train).unwrap().task_names();
    assert_eq!(names.len(), 7, "{names:?}");
}

#[test]
fn legitimate_edits_still_load() {
    for text in [
        PAPER.to_owned(),
        // Integers where floats are expected, defaults left out, an unbounded eventually, a
        // negated until, an implication of temporal formulas, repeated operands.
        edit("max_speed = 1.0", "max_speed = 1"),
        edit("node_limit = 2000\n", ""),
        edit("smooth = true", ""),
        edit(PHI3, "phi3 = \"F (R2 | R2)\""),
        edit(PHI3, "phi3 = \"!(O1 U[0,10] R2)\""),
        edit(PHI3, "phi3 = \"F[0,10] R1 -> (!O1 U[0,20] R3)\""),
        edit("", LAYOUT),
        // The box fits one way only, but the rules cannot know that: drawing says so.
        edit("", &LAYOUT.replace("[1.5, 2.5]", "[4.9, 4.9]")),
    ] {
        if let Err(e) = Scenario::from_toml(&text) {
            panic!("refused: {e}\n{text}");
        }
    }
}

fn exe() -> &'static str {
    env!("CARGO_BIN_EXE_pastel-export")
}

fn paper_path() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenarios/paper.toml")
}

/// Runs the command line; returns (status, stderr).
fn cli(args: &[&str]) -> (Option<i32>, String) {
    let out = Command::new(exe()).args(args).output().unwrap();
    (
        out.status.code(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn malformed_arguments_exit_with_status_2_and_say_why() {
    let dir = tempfile::tempdir().unwrap();
    let paper = paper_path();
    let paper = paper.to_str().unwrap();
    let out = dir.path().join("out.safetensors");
    let out = out.to_str().unwrap();
    let typo = dir.path().join("typo.toml");
    std::fs::write(&typo, edit("node_limit = 2000", "node_limt = 2000")).unwrap();
    let not_utf8 = dir.path().join("latin1.toml");
    std::fs::write(&not_utf8, b"[dynamics]\nhorizon = 30 # \xe9\n").unwrap();
    let precious = dir.path().join("precious.txt");
    std::fs::write(&precious, "not a dataset").unwrap();
    let (typo, not_utf8, precious) = (
        typo.to_str().unwrap(),
        not_utf8.to_str().unwrap(),
        precious.to_str().unwrap(),
    );
    let tmp = dir.path().to_str().unwrap();
    // Everything valid; each case changes one flag.
    let base = |flag: &str, value: &str| -> Vec<String> {
        let mut args: Vec<String> = ["dataset", "--scenario", paper, "--per-spec", "1"]
            .iter()
            .chain(&["--seed", "0", "--out", out])
            .map(|s| (*s).to_owned())
            .collect();
        match args.iter().position(|a| a == flag) {
            Some(i) => args[i + 1] = value.to_owned(),
            None => args.extend([flag.to_owned(), value.to_owned()]),
        }
        args
    };
    let owned = |args: &[&str]| args.iter().map(|s| (*s).to_owned()).collect::<Vec<_>>();
    let table: Vec<(Vec<String>, &str)> = vec![
        (vec![], "Usage: pastel-export <COMMAND>"),
        (
            owned(&["dataset"]),
            "the following required arguments were not provided",
        ),
        (owned(&["datset"]), "unrecognized subcommand 'datset'"),
        (
            base("--per-spec", "0"),
            "invalid value '0' for '--per-spec <N>': `0` is not an integer in 1..=1000000",
        ),
        (
            base("--per-spec", "-3"),
            "invalid value '-3' for '--per-spec <N>'",
        ),
        (
            base("--per-spec", "1e3"),
            "invalid value '1e3' for '--per-spec <N>'",
        ),
        (
            base("--per-spec", "1000001"),
            "invalid value '1000001' for '--per-spec <N>'",
        ),
        (
            base("--per-spec", "99999999999999999999999"),
            "invalid value '99999999999999999999999'",
        ),
        (
            base("--per-spec", ""),
            "invalid value '' for '--per-spec <N>'",
        ),
        (
            base("--per-spec", "lots"),
            "invalid value 'lots' for '--per-spec <N>'",
        ),
        (base("--per-spec", "1000000"), "make a file of about"),
        (
            base("--threads", "0"),
            "invalid value '0' for '--threads <T>': `0` is not an integer in 1..=1024",
        ),
        (
            base("--threads", "1025"),
            "invalid value '1025' for '--threads <T>'",
        ),
        (
            base("--threads", "-1"),
            "invalid value '-1' for '--threads <T>'",
        ),
        (
            base("--shard-size", "0"),
            "invalid value '0' for '--shard-size <K>'",
        ),
        (
            base("--recoveries", "65"),
            "invalid value '65' for '--recoveries <R>': `65` is not an integer in 0..=64",
        ),
        (
            base("--recoveries", "-1"),
            "invalid value '-1' for '--recoveries <R>'",
        ),
        (
            base("--dtype", "f16"),
            "invalid value 'f16' for '--dtype <TYPE>'",
        ),
        (base("--seed", "-1"), "invalid value '-1' for '--seed <S>'"),
        (
            base("--seed", "18446744073709551616"),
            "invalid value '18446744073709551616' for '--seed <S>'",
        ),
        (
            base("--seed", "nan"),
            "invalid value 'nan' for '--seed <S>'",
        ),
        (
            base("--scenario", ""),
            "invalid value '' for '--scenario <FILE>': the path is empty",
        ),
        (
            base("--out", ""),
            "invalid value '' for '--out <FILE>': the path is empty",
        ),
        (
            base("--frobnicate", "1"),
            "unexpected argument '--frobnicate'",
        ),
        (
            base("--threds", "1"),
            "a similar argument exists: '--threads'",
        ),
        (
            base("--node-limit", "5"),
            "unexpected argument '--node-limit'",
        ),
        (
            [base("--seed", "1"), owned(&["--seed", "2"])].concat(),
            "the argument '--seed <S>' cannot be used multiple times",
        ),
        (
            base("--scenario", "/definitely/not/here.toml"),
            "error: cannot read /definitely/not/here.toml",
        ),
        (base("--scenario", tmp), "error: cannot read"),
        (
            base("--scenario", not_utf8),
            "not UTF-8 text: invalid utf-8 sequence",
        ),
        (base("--scenario", typo), "unknown field `node_limt`"),
        (
            base("--out", precious),
            "exists and is not a pastel-dataset file; refusing to overwrite it",
        ),
        (
            base("--out", tmp),
            "exists and is not a pastel-dataset file",
        ),
        (
            base("--shards", "3..3"),
            "invalid value '3..3' for '--shards <I..J>': `3..3` is not a range I..J",
        ),
        (
            base("--shards", "0..99999999999999999999999"),
            "invalid value '0..99999999999999999999999' for '--shards <I..J>'",
        ),
        (base("--shards", "-1..2"), "invalid value '-1..2'"),
        (
            base("--shards", "2"),
            "invalid value '2' for '--shards <I..J>'",
        ),
        (
            base("--shards", "1..2"),
            "shards = 1..2: must be a non-empty range within 0..1",
        ),
        (
            [
                owned(&["dataset", "merge"]),
                base("--threads", "2")[1..].to_vec(),
            ]
            .concat(),
            "merge: assembles the shards already made: it takes no --shards or --threads",
        ),
        (
            [
                owned(&["dataset", "merge"]),
                base("--seed", "0")[1..].to_vec(),
            ]
            .concat(),
            "1 of its 1 shards are missing (0); make them with `--shards`",
        ),
        (
            [
                owned(&["dataset", "mrge"]),
                base("--seed", "0")[1..].to_vec(),
            ]
            .concat(),
            "invalid value 'mrge' for '[STEP]'",
        ),
    ];
    let mut table = table;
    if Path::new("/dev/zero").exists() {
        // An endless file: read up to the limit, then refused (no hang, no unbounded memory).
        table.push((base("--scenario", "/dev/zero"), "larger than 1048576 bytes"));
    }
    for (args, needle) in &table {
        let args: Vec<&str> = args.iter().map(String::as_str).collect();
        let (status, stderr) = cli(&args);
        assert_eq!(status, Some(2), "{args:?}: status {status:?}\n{stderr}");
        assert!(
            stderr.contains(needle),
            "{args:?}: expected `{needle}` in\n{stderr}"
        );
    }
    assert_eq!(std::fs::read_to_string(precious).unwrap(), "not a dataset");
    assert!(!Path::new(out).exists(), "nothing was generated");
}

#[test]
fn help_lists_the_ranges() {
    let out = Command::new(exe())
        .args(["dataset", "--help"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(0));
    let help = String::from_utf8_lossy(&out.stdout);
    for needle in [
        "--per-spec <N>",
        "1..=1000000",
        "1..=1024",
        "--shard-size <K>",
        "[default: 50]",
    ] {
        assert!(help.contains(needle), "{needle} not in\n{help}");
    }
}

/// The library's entry points re-check what a caller may have changed after loading (every
/// field is public): errors, never panics or hangs.
#[test]
fn api_inputs_changed_after_loading_are_refused() {
    let good = Scenario::from_toml(PAPER).unwrap();
    let phi = good.formula("phi1").unwrap();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
    let error = |r: Result<(), Error>| r.unwrap_err().to_string();

    // Regions that cover the workspace: sampling gives up after a bounded number of draws.
    let mut covered = good.clone();
    covered
        .regions
        .insert("Z".into(), Region::from([0.0, 10.0, 0.0, 10.0]));
    let e = error(covered.sample_initial(&mut rng).map(drop));
    assert!(
        e.contains("no position outside every region in 100000"),
        "{e}"
    );
    assert!(error(covered.validate()).contains("regions cover 100.00%"));

    // Layout sides that rand would panic on.
    let mut sides = Scenario::from_toml(&edit("", LAYOUT)).unwrap();
    if let Some(l) = sides.layout.as_mut() {
        l.side = [f64::NAN, 2.0];
    }
    let e = error(sides.draw_layout(&mut rng).map(drop));
    assert!(e.contains("layout.side: cannot draw uniformly"), "{e}");
    let mut huge = good.clone();
    huge.dynamics.workspace = Region::from([-f64::MAX, f64::MAX, 0.0, 10.0]);
    let e = error(huge.sample_initial(&mut rng).map(drop));
    assert!(e.contains("cannot draw uniformly"), "{e}");

    // Solver settings.
    let mut slow = good.clone();
    slow.expert.time_limit_s = 1e300;
    let e = error(Microlp::from_scenario(&slow).map(drop));
    assert!(e.contains("expert.time_limit_s = 1e300"), "{e}");
    let forever = Microlp {
        mip_gap: 0.01,
        node_limit: None,
        time_limit: Duration::MAX,
    };
    let encoding = micp::encode(&phi, &good.dynamics, [0.5, 0.5, 0.0, 0.0], 0.25).unwrap();
    let e = error(forever.solve(&encoding, &mut Cost::default()).map(drop));
    assert!(e.contains("past what the clock can represent"), "{e}");
    let gap = Microlp {
        mip_gap: f64::NAN,
        ..forever
    };
    assert!(
        error(gap.solve(&encoding, &mut Cost::default()).map(drop))
            .contains("expert.mip_gap = NaN")
    );

    // The compiler's inputs.
    let bad_start = |x0: [f64; 4]| error(micp::encode(&phi, &good.dynamics, x0, 0.25).map(drop));
    assert!(bad_start([f64::NAN, 0.5, 0.0, 0.0]).contains("initial state: x = NaN"));
    assert!(bad_start([0.5, -3.0, 0.0, 0.0]).contains("initial state: y = -3.0"));
    assert!(bad_start([0.5, 0.5, 7.0, 0.0]).contains("initial state: vx = 7.0"));
    let mut d = good.dynamics.clone();
    d.horizon = u32::MAX;
    assert!(error(micp::encode(&phi, &d, [0.5; 4], 0.25).map(drop)).contains("dynamics.horizon"));
    d.horizon = 10;
    assert!(
        error(micp::encode(&phi, &d, [0.5, 0.5, 0.0, 0.0], 0.25).map(drop))
            .contains("horizon 30 > dynamics.horizon = 10")
    );
    d = good.dynamics.clone();
    d.max_speed = f64::INFINITY;
    assert!(
        error(micp::encode(&phi, &d, [0.5, 0.5, 0.0, 0.0], 0.25).map(drop))
            .contains("dynamics.max_speed = inf")
    );
    let e = error(micp::encode(&phi, &good.dynamics, [0.5, 0.5, 0.0, 0.0], f64::NAN).map(drop));
    assert!(e.contains("min_robustness: NaN is not finite"), "{e}");
    let mut trajectory_of = good.clone();
    trajectory_of.dynamics.max_accel = -1.0;
    let e =
        error(expert::trajectory(&trajectory_of, &phi, [0.5, 0.5, 0.0, 0.0], &forever).map(drop));
    assert!(e.contains("dynamics.max_accel = -1.0"), "{e}");

    // Prefixes for continue_from: lengths, bounds, non-finite values, broken dynamics.
    let x0 = [0.5, 0.5, 0.0, 0.0];
    let x1 = good.dynamics.step(x0, [0.5, 0.0]);
    let prefix = |states: &[[f64; 4]], actions: &[[f64; 2]]| {
        let got = expert::continue_from(
            &good,
            &phi,
            states,
            actions,
            0.25,
            &forever,
            &mut Cost::default(),
        );
        error(got.map(drop))
    };
    assert!(prefix(&[], &[]).contains("prefix: no state"));
    assert!(prefix(&[x0, x1], &[]).contains("prefix: 2 states and 0 actions"));
    assert!(prefix(&[x0], &[[0.5, 0.0]]).contains("prefix: 1 states and 1 actions"));
    let long = vec![x0; 32];
    assert!(prefix(&long, &[[0.0; 2]; 31]).contains("k <= dynamics.horizon = 30"));
    let e = prefix(&[x0, x1], &[[0.7, 0.0]]);
    assert!(e.contains("prefix action at t = 0: ux = 0.7"), "{e}");
    let e = prefix(&[x0, x1], &[[f64::NAN, 0.0]]);
    assert!(e.contains("prefix action at t = 0: ux = NaN"), "{e}");
    let e = prefix(&[x0, [0.5, 0.5, 0.5, f64::INFINITY]], &[[0.5, 0.0]]);
    assert!(e.contains("prefix state at t = 1: vy = inf"), "{e}");
    let e = prefix(&[x0, [0.6, 0.5, 0.5, 0.0]], &[[0.5, 0.0]]);
    assert!(
        e.contains("prefix state at t = 1: x = 0.6, but the dynamics give 0.5"),
        "{e}"
    );

    // Run settings.
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("d.safetensors");
    let config = Config {
        shard_size: 1,
        ..Config::new(1, 0)
    };
    for (config, needle) in [
        (
            Config {
                per_spec: 0,
                ..config.clone()
            },
            "per_spec = 0: must be in 1..=1000000",
        ),
        (
            Config {
                threads: 0,
                ..config.clone()
            },
            "threads = 0: must be in 1..=1024",
        ),
        (
            Config {
                threads: 100_000,
                ..config.clone()
            },
            "threads = 100000",
        ),
        (
            Config {
                shard_size: 0,
                ..config.clone()
            },
            "shard_size = 0: must be in 1..=1000000",
        ),
        (
            Config {
                per_spec: 1_000_000,
                ..config.clone()
            },
            "more than 1073741824",
        ),
        (
            Config {
                recoveries: 65,
                ..config.clone()
            },
            "recoveries = 65: must be in 0..=64",
        ),
    ] {
        let e = error(dataset::generate(&good, PAPER, &config, &out, |_, _| {}).map(drop));
        assert!(e.contains(needle), "{needle}: {e}");
    }
    let e = error(dataset::generate(&covered, PAPER, &config, &out, |_, _| {}).map(drop));
    assert!(e.contains("regions cover 100.00%"), "{e}");
    // A recovery perturbs a step k - 1 with 1 <= k <= H - 1: none exists at horizon 1.
    let short = edit(SPECS, "phi = \"F[0,1] x > 1\"").replace("horizon = 30", "horizon = 1");
    let short = Scenario::from_toml(&short).unwrap();
    let recovering = Config {
        recoveries: 1,
        ..config.clone()
    };
    let e = error(dataset::generate(&short, PAPER, &recovering, &out, |_, _| {}).map(drop));
    assert!(e.contains("needs dynamics.horizon >= 2 (it is 1)"), "{e}");
    assert!(!out.exists());
}

/// Settings that pass every static rule but cannot work end in an error that says why, after
/// a bounded number of tries, never in a hang.
#[test]
fn runs_that_cannot_succeed_fail_with_the_reason() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("d.safetensors");
    let config = Config {
        shard_size: 1,
        ..Config::new(1, 0)
    };
    // Four 4.9-wide boxes do not fit 0.5 apart in a 10 × 10 workspace.
    let text = edit("", &LAYOUT.replace("[1.5, 2.5]", "[4.9, 4.9]"));
    let s = Scenario::from_toml(&text).unwrap();
    let e = dataset::generate(&s, &text, &config, &out, |_, _| {}).unwrap_err();
    assert!(
        matches!(e, Error::Scenario { ref field, value: None, .. } if field == "layout"),
        "{e:?}"
    );
    assert!(
        e.to_string().contains("layout: no layout of 4 boxes"),
        "{e}"
    );
    // A box narrower than twice the margin: every state is infeasible, though no single
    // predicate is decided by the bounds.
    let text = edit(PHI3, "phi3 = \"F[0,2] (x > 9 & x < 9.2)\"");
    let s = Scenario::from_toml(&text).unwrap();
    let e = dataset::generate(&s, &text, &config, &out, |_, _| {}).unwrap_err();
    let all_infeasible = |n| Discards {
        infeasible: n,
        capped: 0,
        rejected: 0,
    };
    assert!(
        matches!(
            e,
            Error::NoExpert { ref spec, trajectory: 0, attempts: dataset::MAX_ATTEMPTS, discards }
                if spec == "phi3" && discards == all_infeasible(dataset::MAX_ATTEMPTS)
        ),
        "{e:?}"
    );
    let e = e.to_string();
    assert!(
        e.contains("spec phi3, trajectory 0: no verified trajectory from 50 initial states (50 proved infeasible"),
        "{e}"
    );
    // A recovery margin no box can hold: every perturbation is infeasible, then the run stops
    // with the counts.
    let text = edit("min_robustness = 0.1", "min_robustness = 5.0");
    let s = Scenario::from_toml(&text).unwrap();
    let recovering = Config {
        recoveries: 1,
        ..config.clone()
    };
    let fresh = dir.path().join("recovering.safetensors");
    let e = dataset::generate(&s, &text, &recovering, &fresh, |_, _| {}).unwrap_err();
    assert!(
        matches!(
            e,
            Error::NoRecovery { ref spec, trajectory: 0, recovery: 1, attempts: 20, discards }
                if spec == "phi1" && discards == all_infeasible(20)
        ),
        "{e:?}"
    );
    let e = e.to_string();
    assert!(
        e.contains("spec phi1, trajectory 0, recovery 1: no verified recovery in 20 perturbations (20 proved infeasible"),
        "{e}"
    );
}

/// The time cap is a safety net: when it fires the run stops with an error that names the
/// trajectory; it never redraws the state or keeps an early incumbent (which would make the
/// file depend on the machine's speed). A millisecond is far below any solve of φ1 (the
/// feasibility stage alone takes 10-40 ms, the whole solve about half a second).
#[test]
fn the_time_cap_stops_the_run_and_names_the_trajectory() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("d.safetensors");
    let text = edit("time_limit_s = 120.0", "time_limit_s = 0.001");
    let s = Scenario::from_toml(&text).unwrap();
    let config = Config {
        shard_size: 1,
        ..Config::new(1, 0)
    };
    let e = dataset::generate(&s, &text, &config, &out, |_, _| {}).unwrap_err();
    // The time cap's error, in a wrapper that names the trajectory.
    match &e {
        Error::In { place, source } => {
            assert_eq!(place, "spec phi1, trajectory 0, attempt 0");
            assert!(
                matches!(**source, Error::TimeLimit { ref stage, limit }
                    if (stage == "feasibility" || stage == "L1") && limit == Duration::from_millis(1)),
                "{source:?}"
            );
        }
        other => panic!("not located: {other:?}"),
    }
    let e = e.to_string();
    assert!(
        e.contains("spec phi1, trajectory 0, attempt 0: time limit: the"),
        "{e}"
    );
    assert!(e.contains("stage passed the time cap of 1ms"), "{e}");
    assert!(!out.exists(), "nothing was written");
}

/// Errors carry what failed as data: a caller matches the field, the construct or the place,
/// not the text.
#[test]
fn errors_name_what_failed_as_data() {
    use std::error::Error as _;
    // A scenario field that breaks its rule: the field as the TOML writes it, and its value.
    let e = Scenario::from_toml(&edit("horizon = 30", "horizon = 0")).unwrap_err();
    assert!(
        matches!(e, Error::Scenario { ref field, value: Some(ref v), ref rule }
            if field == "dynamics.horizon" && v == "0" && rule == "must be in 1..=1000"),
        "{e:?}"
    );
    assert!(e.source().is_none());
    let e = Scenario::from_toml(&edit(O1, &format!("{O1}\nG = [0.0, 1.0, 0.0, 1.0]"))).unwrap_err();
    assert!(
        matches!(e, Error::Scenario { ref field, value: None, .. } if field == "regions.\"G\""),
        "{e:?}"
    );

    // A run setting out of range: the setting's name and value.
    let good = Scenario::from_toml(PAPER).unwrap();
    let config = Config {
        per_spec: 0,
        ..Config::new(1, 0)
    };
    let e = config.validate(&good).unwrap_err();
    assert!(
        matches!(e, Error::Setting { ref field, value: Some(ref v), .. }
            if field == "per_spec" && v == "0"),
        "{e:?}"
    );
    #[cfg(feature = "train")]
    {
        let model = pastel_export::learn::model::Config {
            n_heads: 3,
            ..Default::default()
        };
        let e = model.validate().unwrap_err();
        assert!(
            matches!(e, Error::Setting { ref field, .. } if field == "model.n_heads"),
            "{e:?}"
        );
    }

    // A predicate the compiler cannot encode, in the spec that holds it: `In` names the spec,
    // its source() is the compiler's error, which has the construct, its byte offset and the
    // caret; root() looks through the wrapper.
    let e = Scenario::from_toml(&edit(PHI3, "phi3 = \"F[0,10] (1e12 * x > 1)\"")).unwrap_err();
    let Error::In { ref place, .. } = e else {
        panic!("not located: {e:?}");
    };
    assert_eq!(place, "specs.phi3");
    let inner = e
        .source()
        .and_then(|s| s.downcast_ref::<Error>())
        .expect("the source is the compiler's error");
    assert!(std::ptr::eq(inner, e.root()));
    assert!(
        matches!(inner, Error::Unsupported { construct, at: Some(185), reason, caret: Some(caret) }
            if construct == "the predicate"
                && reason.contains("wider than 1e9")
                && caret.starts_with("(line 5, column 10)")
                && caret.ends_with('^')),
        "{inner:?}"
    );
    // A program past a size limit: which limit, and over how many samples.
    let e = Scenario::from_toml(
        &edit("horizon = 30", "horizon = 1000")
            .replace(PHI3, "phi3 = \"G[0,500] (x > 5 U[0,500] y > 5)\""),
    )
    .unwrap_err();
    assert!(
        matches!(e, Error::In { ref place, .. } if place == "specs.phi3"),
        "{e:?}"
    );
    assert!(
        matches!(
            e.root(),
            Error::TooLarge {
                limit: micp::Limit::Nonzeros,
                max: micp::MAX_NONZEROS,
                samples: 1001
            }
        ),
        "{e:?}"
    );

    // A prefix off the dynamics: which state, typed as a caller's input.
    let phi = good.formula("phi1").unwrap();
    let x0 = [0.5, 0.5, 0.0, 0.0];
    let e = expert::continue_from(
        &good,
        &phi,
        &[x0, [0.6, 0.5, 0.5, 0.0]],
        &[[0.5, 0.0]],
        0.25,
        &Microlp::from_scenario(&good).unwrap(),
        &mut Cost::default(),
    )
    .map(drop)
    .unwrap_err();
    assert!(
        matches!(e, Error::Input { ref what, .. } if what == "prefix state at t = 1"),
        "{e:?}"
    );
}
