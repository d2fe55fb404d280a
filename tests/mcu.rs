//! `pastel-stl` on a real 32-bit microcontroller: builds `mcu-check/` for the LM3S6965
//! (Cortex-M3, 64 KiB RAM, no FPU) with Debian's Rust toolchain, runs it in QEMU under a
//! timeout, and compares everything it prints with the same computation here: every monitor
//! verdict (bounds and robustness), every offline value, f32 bit for bit, and the outcome of
//! the deep-nesting parses. It also checks the stack the firmware measured for each call.
//! A second firmware (`mcu-check/src/bin/shielded.rs`) flies two planners inside the shield in
//! `f32`, the guided one and the repaired one, and must execute exactly the host's `f32`
//! actions.
//!
//! Needs `rustc-web rust-web-src cargo-web lld qemu-system-arm` (Debian); `.ci/run` installs
//! them. Without them this test fails and says what to install.

#[path = "../mcu-check/src/cases.rs"]
mod cases;

use std::collections::BTreeMap;
use std::fs::File;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use cases::{
    CHANNELS, GUIDANCE, Guard, MAX_LEN, NESTING_TEXT, NESTINGS, REPAIR_SCRATCH, ROLLOUT_START,
    ROLLOUT_STEPS, SHIELD_BUFFER, SHIELD_NODES, SPECS, ShieldedLine, TRAJECTORIES, WIDTH, fly,
    receding,
};
use pastel_rt::dynamics::DoubleIntegrator;
use pastel_rt::guidance::Guided;
use pastel_rt::policy::{Native, Planner, Policy};
use pastel_rt::repair::Repaired;
use pastel_rt::spec::Spec;
use pastel_rt::weights::{
    AlignedBytes, Encoding, Header, ModelKind, Normalization, SpecEncoder, Weights, write,
};
use pastel_stl::{Formula, Monitor, ParseErrorKind, Trace, robustness};

const INSTALL: &str = "apt-get update && apt-get install -y rustc-web rust-web-src cargo-web \
                       lld qemu-system-arm";
/// Debian's toolchain: `rustc` and `cargo` with the standard library's source, which
/// `-Zbuild-std=core` compiles for `thumbv7m-none-eabi` (rustup has no such target here).
const CARGO: &str = "/usr/bin/cargo";
const RUSTC: &str = "/usr/bin/rustc";
const QEMU: &str = "/usr/bin/qemu-system-arm";
/// A hang guard, not a performance bound: a run takes under a second, but a firmware stuck in
/// a loop (a fault handler's, or a core locked up on real hardware) never exits.
const TIMEOUT: Duration = Duration::from_secs(60);

/// Stack budget per call, in bytes, for what the firmware measured. Today's numbers are in the
/// comments and the README ("On a microcontroller").
fn budget(call: &str) -> usize {
    match call.split_once('-').expect("`CALL-WHAT`") {
        // The paper's specs into a static `Formula` (128 nodes): 4,344–4,576.
        ("parse", what) if what.starts_with("phi") => 6 * 1024,
        // Nesting to the parser's limit, into a static `Formula<64>`: 17,632 at 64 parentheses
        // (about 225 per level; 40,128 before the parser climbed precedence in one function),
        // 9,952 at 64 `!` or `G`, 10,976 at 64 `->`.
        ("parse", _) => 20 * 1024,
        // `Monitor::<f32>::load` into a static: 136 (`new` by value took 60,180).
        ("load", _) => 512,
        // `push`: 200; offline `evaluate` (the scratch is the caller's): 704.
        ("push", _) => 512,
        ("evaluate", _) => 1024,
        // The runtime, tiny PASTEL: loading a spec into a static `Spec<64>` (parse, split,
        // tokens, in place: 5,792–6,016), `reset` (the on-board spec encoder into the static
        // cache), one `act` (three decode steps), a whole rollout.
        ("spec", _) => 8 * 1024,
        ("reset", _) | ("act", _) | ("rollout", _) => 4 * 1024,
        // The shielded firmware, tiny PASTEL inside guidance (K = 2) inside the shield, all
        // in f32: one tick 1,552, a whole rollout 2,152 (the shield itself, 24 KB, lives in
        // the caller's frame: see its `size` line).
        ("guided", _) => 4 * 1024,
        // The same with repair in place of guidance: one tick 2,360, a whole rollout 2,704
        // (the planner, 21 KB, and the shield around it, 12.5 KB, live in the caller's frame).
        ("repaired", _) => 4 * 1024,
        _ => panic!("unknown call in the firmware's stack report: {call}"),
    }
}

#[test]
fn the_board_computes_exactly_what_the_host_computes() {
    preflight();
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("mcu-check");
    let started = Instant::now();
    let firmware = build(&dir, M3_ELF);
    let built = started.elapsed();
    let output = run_in_qemu(&firmware, &M3);
    println!(
        "mcu-check: built in {:.1} s, ran in {:.2} s",
        built.as_secs_f64(),
        (started.elapsed() - built).as_secs_f64()
    );

    // What the board measured: sizes (32-bit) and stack per call.
    let stacks = stacks_within_budget(&output);

    // The closed-loop rollouts: every executed action within 1e-4 of the host's.
    let board: Vec<&str> = output
        .lines()
        .filter(|l| l.starts_with("rollout "))
        .collect();
    let host = host_rollouts();
    assert_eq!(board.len(), host.len(), "rollout lines: board, host");
    let action = |line: &str| -> [f64; 2] {
        let f: Vec<&str> = line.split(' ').collect();
        let bits = |i: usize| f64::from_bits(u64::from_str_radix(f[i], 16).expect("hex bits"));
        [bits(3), bits(4)]
    };
    let mut worst = 0.0_f64;
    for (b, h) in board.iter().zip(&host) {
        assert_eq!(
            b.split(' ').take(3).collect::<Vec<_>>(),
            h.split(' ').take(3).collect::<Vec<_>>()
        );
        let (x, y) = (action(b), action(h));
        worst = worst.max((x[0] - y[0]).abs()).max((x[1] - y[1]).abs());
    }
    let same = board.iter().zip(&host).filter(|(b, h)| b == h).count();
    println!(
        "mcu-check: {} executed actions, {same} bit for bit as on the host, largest |Δ| {worst:e}",
        board.len()
    );
    assert!(
        worst <= 1e-4,
        "the board's rollouts leave the host's by {worst:e}"
    );
    // The tiny model moves the robot: not every action is zero.
    assert!(host.iter().any(|l| action(l) != [0.0, 0.0]));

    // Values: the board's lines, in order, against the host's.
    let board: Vec<&str> = output
        .lines()
        .filter(|l| l.starts_with("nest ") || l.starts_with("push ") || l.starts_with("offline "))
        .collect();
    let host = host_lines();
    for (i, (b, h)) in board.iter().zip(&host).enumerate() {
        assert_eq!(
            b, h,
            "line {i} of the results differs (board, then host); f32 are bit patterns"
        );
    }
    assert_eq!(
        board.len(),
        host.len(),
        "the board printed {} result lines, the host computed {}",
        board.len(),
        host.len()
    );
    // Every spec, monitor and evaluator ran: 3 specs × (31 + 31 + 3 × 48) verdicts.
    assert_eq!(
        stacks.keys().filter(|k| k.starts_with("load-")).count(),
        SPECS.len()
    );
    assert_eq!(
        host.iter().filter(|l| l.starts_with("push ")).count(),
        3 * 206
    );
}

/// The stack each call measured (`stack CALL BYTES`), checked against [`budget`], after the
/// `size` and `stack` lines are printed.
fn stacks_within_budget(output: &str) -> BTreeMap<String, usize> {
    let mut stacks = BTreeMap::new();
    for line in output.lines() {
        if line.starts_with("size ") || line.starts_with("stack ") {
            println!("mcu-check: {line}");
        }
        if let Some(rest) = line.strip_prefix("stack ") {
            let (call, bytes) = rest.split_once(' ').expect("`stack CALL BYTES`");
            let bytes: usize = bytes.parse().expect("a byte count");
            stacks.insert(call.to_string(), bytes);
        }
    }
    assert!(
        !output.contains("overflow"),
        "the firmware's stack overflowed:\n{output}"
    );
    stacks
        .remove("available")
        .expect("the free stack is reported");
    let over: Vec<_> = stacks
        .iter()
        .filter(|&(call, &bytes)| bytes > budget(call))
        .collect();
    assert!(
        over.is_empty(),
        "stack over budget (bytes used; see `budget` in tests/mcu.rs): {over:?}"
    );
    stacks
}

#[test]
fn the_shielded_planners_in_f32_fly_exactly_as_on_the_host() {
    preflight();
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("mcu-check");
    let firmware = build(&dir, M3_ELF).with_file_name("shielded");
    let output = run_in_qemu(&firmware, &M3);
    let stacks = stacks_within_budget(&output);
    for planner in ["guided", "repaired"] {
        let ticks = format!("{planner}-tick-");
        assert_eq!(
            stacks.keys().filter(|k| k.starts_with(&ticks)).count(),
            SPECS.len(),
            "a stack line per spec for the {planner} planner"
        );
    }
    let board: Vec<&str> = output
        .lines()
        .filter(|l| l.starts_with("shielded "))
        .collect();
    let host = host_shielded();
    let scratch = SPECS
        .iter()
        .map(|(_, text)| {
            let spec: Spec<SHIELD_NODES> = Spec::parse(text, ROLLOUT_STEPS).unwrap();
            pastel_stl::gradient::scratch_len(spec.formula(), spec.samples())
        })
        .max();
    println!("mcu-check: repair's scratch, {scratch:?} values of {REPAIR_SCRATCH} at most");
    assert!(scratch.is_some_and(|s| s <= REPAIR_SCRATCH));
    assert_eq!(board.len(), 2 * SPECS.len() * ROLLOUT_STEPS);
    for (i, (b, h)) in board.iter().zip(&host).enumerate() {
        assert_eq!(
            b, h,
            "tick {i} (board, then host): f64 bit patterns of the actions"
        );
    }
    assert_eq!(board.len(), host.len());
    for planner in ["guided", "repaired"] {
        let lines: Vec<_> = host
            .iter()
            .filter(|l| l.split(' ').nth(1) == Some(planner))
            .collect();
        // The shield had work to do for guidance: the tiny model's deterministic weights
        // steer badly.
        let changed = lines.iter().filter(|l| l.ends_with(" 1")).count();
        println!(
            "mcu-check: {planner} in the shield, in f32: {} ticks equal to the host's bit for \
             bit, the shield changed {changed}",
            lines.len()
        );
        assert_eq!(lines.len(), SPECS.len() * ROLLOUT_STEPS);
        if planner == "guided" {
            assert!(changed > 0);
        }
    }
}

/// The tiny model's two planners (one follows the episode, one imagines) over fresh caches.
fn tiny_planners<'w, 'c>(
    weights: Weights<'w>,
    robot: &DoubleIntegrator,
    (a, b): (&'c mut [f32], &'c mut [f32]),
) -> (Planner<Native<'w, 'c>>, Planner<Native<'w, 'c>>) {
    let main = Planner::new(Native::new(weights, a).unwrap(), robot, 30).unwrap();
    let imagine = Planner::new(Native::new(weights, b).unwrap(), robot, 30).unwrap();
    (main, imagine)
}

/// The shielded firmware's lines, computed here: the same model, specs, start, capacities,
/// guidance and repair settings, in `f32`.
fn host_shielded() -> Vec<String> {
    let file = AlignedBytes::new(&tiny_model());
    let weights = Weights::parse(file.as_bytes()).expect("the tiny model parses");
    let n = pastel_rt::KvCache::required_len(weights.header());
    let (mut a, mut b) = (vec![0.0_f32; n], vec![0.0_f32; n]);
    let robot = DoubleIntegrator::double_integrator([0.0, 10.0, 0.0, 10.0], 1.0, 0.5).unwrap();
    let (main, imagine) = tiny_planners(weights, &robot, (&mut a, &mut b));
    let guided: Guided<_, SHIELD_NODES, SHIELD_BUFFER, f32> =
        Guided::with_capacity(main, imagine, robot, GUIDANCE).unwrap();
    let mut lines = every_spec("guided", &mut Guard::with_capacity(guided, robot), &robot);
    let (main, imagine) = tiny_planners(weights, &robot, (&mut a, &mut b));
    let repaired: Repaired<_, SHIELD_NODES, REPAIR_SCRATCH, f32> =
        Repaired::new(main, imagine, robot, receding());
    let mut guard = Guard::with_capacity(repaired, robot);
    lines.extend(every_spec("repaired", &mut guard, &robot));
    lines
}

/// Every spec flown by `guard` from the firmware's start, as the firmware's lines.
fn every_spec<P: Policy>(
    planner: &'static str,
    guard: &mut Guard<P>,
    robot: &DoubleIntegrator,
) -> Vec<String> {
    let mut lines = Vec::new();
    for (s, (_, text)) in SPECS.iter().enumerate() {
        let spec: Spec<SHIELD_NODES> = Spec::parse(text, ROLLOUT_STEPS).unwrap();
        let (mut states, mut actions) = ([[0.0; 4]; ROLLOUT_STEPS + 1], [[0.0; 2]; ROLLOUT_STEPS]);
        let changed = fly(guard, robot, &spec, &mut states, &mut actions)
            .unwrap_or_else(|e| panic!("{planner} on {}: {e}", SPECS[s].0));
        let mut scratch = vec![0.0; pastel_rt::judge::scratch_len(&spec)];
        let verdict =
            pastel_rt::judge::judge(&spec, robot, &states, &actions, &mut scratch).unwrap();
        println!(
            "mcu-check: {planner} on {}, host: ρ = {:.3}, invariant broken: {}",
            SPECS[s].0,
            verdict.robustness,
            verdict.invariant_violated()
        );
        assert!(!verdict.invariant_violated(), "{planner} on {}", SPECS[s].0);
        // Repair needs no good model: it satisfies every spec from the tiny one's start.
        if planner == "repaired" {
            assert!(verdict.satisfied, "repaired on {}", SPECS[s].0);
        }
        for (t, (&action, &changed)) in actions.iter().zip(&changed).enumerate() {
            let line = ShieldedLine {
                planner,
                spec: s,
                t,
                action,
                changed,
            };
            lines.push(line.to_string());
        }
    }
    lines
}

/// Fails, saying what to install, unless Debian's toolchain and QEMU are here.
fn preflight() {
    let mut missing = Vec::new();
    for (path, package) in [
        (CARGO, "cargo-web"),
        (RUSTC, "rustc-web"),
        (
            "/usr/lib/rustlib/src/rust/library/core/Cargo.toml",
            "rust-web-src",
        ),
        ("/usr/bin/ld.lld", "lld"),
        (QEMU, "qemu-system-arm"),
    ] {
        if !Path::new(path).exists() {
            missing.push(format!("{path} ({package})"));
        }
    }
    assert!(
        missing.is_empty(),
        "the microcontroller check needs Debian's Rust toolchain, lld and QEMU; missing: {}.\n\
         Install them (as root): {INSTALL}\n\
         or run `.ci/run`, which does.",
        missing.join(", ")
    );
}

/// The firmware's ELF under `mcu-check/`.
const M3_ELF: &str = "target/thumbv7m-none-eabi/release/pastel-mcu-check";
/// The LM3S6965 board (Cortex-M3, no FPU) that `mcu-check/` flies on.
const M3: [&str; 4] = ["-cpu", "cortex-m3", "-machine", "lm3s6965evb"];
/// The MPS2 AN500 board (Cortex-M7 with an FPU) that `mcu-cost/` counts instructions on: one
/// instruction per nanosecond of virtual time, none while idle.
const M7: [&str; 6] = [
    "-cpu",
    "cortex-m7",
    "-machine",
    "mps2-an500",
    "-icount",
    "shift=0,sleep=off",
];

/// Builds the firmware in `dir` with Debian's cargo and returns its ELF (`elf`, relative to
/// `dir`).
fn build(dir: &Path, elf: &str) -> PathBuf {
    let build = Command::new(CARGO)
        .args(["build", "--release", "--quiet"])
        .current_dir(dir)
        // Its own target folder, target and rustflags (from its `.cargo/config.toml`), and
        // Debian's compiler rather than the rustup toolchain running this test.
        .env_remove("CARGO_TARGET_DIR")
        .env_remove("CARGO_BUILD_TARGET")
        .env_remove("RUSTFLAGS")
        .env_remove("CARGO_ENCODED_RUSTFLAGS")
        .env_remove("RUSTC_WRAPPER")
        .env_remove("RUSTC_WORKSPACE_WRAPPER")
        .env_remove("RUSTUP_TOOLCHAIN")
        .env("RUSTC", RUSTC)
        // `-Zbuild-std` (in its config) on a stable toolchain.
        .env("RUSTC_BOOTSTRAP", "1")
        .output()
        .expect("Debian's cargo runs");
    assert!(
        build.status.success(),
        "the firmware's build failed:\n{}",
        String::from_utf8_lossy(&build.stderr)
    );
    dir.join(elf)
}

/// Runs the firmware on the emulated `board` and returns what it printed over semihosting;
/// fails on a non-zero exit or after [`TIMEOUT`].
fn run_in_qemu(firmware: &Path, board: &[&str]) -> String {
    let out = tempfile::NamedTempFile::new().expect("a temporary file");
    let err = tempfile::NamedTempFile::new().expect("a temporary file");
    let mut child = Command::new(QEMU)
        .args(board)
        .arg("-nographic")
        .args(["-semihosting-config", "enable=on,target=native", "-kernel"])
        .arg(firmware)
        .stdin(Stdio::null())
        .stdout(File::create(out.path()).expect("stdout file"))
        .stderr(File::create(err.path()).expect("stderr file"))
        .spawn()
        .expect("qemu-system-arm starts");
    let started = Instant::now();
    let status = loop {
        if let Some(status) = child.try_wait().expect("qemu can be waited for") {
            break Some(status);
        }
        if started.elapsed() > TIMEOUT {
            // The child is ours: kill it by its handle, then reap it.
            child.kill().expect("qemu can be killed");
            child.wait().expect("qemu is reaped");
            break None;
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    let stdout = std::fs::read_to_string(out.path()).expect("qemu's output");
    let stderr = std::fs::read_to_string(err.path()).expect("qemu's errors");
    let tail: Vec<&str> = stdout.lines().rev().take(20).collect();
    let tail: Vec<&str> = tail.into_iter().rev().collect();
    match status {
        None => panic!(
            "the firmware did not exit within {TIMEOUT:?} (a fault loop or a lockup?); its \
             last lines:\n{}\nqemu: {stderr}",
            tail.join("\n")
        ),
        Some(status) => assert!(
            status.success() && stdout.ends_with("done\n"),
            "the firmware failed ({status}); its last lines:\n{}\nqemu: {stderr}",
            tail.join("\n")
        ),
    }
    stdout
}

/// The firmware's tiny PASTEL: d = 4, one block, two heads, a one-block spec encoder, 31
/// steps and 32 spec tokens (the paper's specs take 27, 15 and 13), deterministic small weights. The
/// committed `mcu-check/tiny-rollout.pstw` must be exactly this.
fn tiny_model() -> Vec<u8> {
    let header = Header {
        kind: ModelKind::Pastel,
        encoder: SpecEncoder::Transformer,
        d_model: 4,
        n_layers: 1,
        n_heads: 2,
        encoder_layers: 1,
        max_steps: 31,
        max_spec_tokens: 32,
        spec_features: pastel_rt::spec_encoder::features_per_token(6) as u32,
        state_dim: 4,
        action_dim: 2,
        tokenizer_version: u32::from(pastel_stl::tokens::VERSION),
        token_kinds: pastel_stl::tokens::KINDS as u32,
        channels: 6,
        layer_norm_eps: 1e-5,
        norm: Normalization {
            state_mean: [5.0, 5.0, 0.0, 0.0],
            state_scale: [3.0, 3.0, 0.5, 0.5],
            action_mean: [0.0, 0.0],
            action_scale: [0.3, 0.3],
        },
        memory: false,
        spec_token: true,
        action_modes: 1,
        weights: Encoding::F32,
    };
    let owned: Vec<(String, Vec<f32>)> = header
        .layout()
        .enumerate()
        .map(|(k, t)| {
            let v = (0..t.len())
                .map(|i| ((k as u64 * 7 + i * 3) % 17) as f32 * 0.04 - 0.32)
                .collect();
            (t.name.to_string(), v)
        })
        .collect();
    let refs: Vec<(&str, &[f32])> = owned.iter().map(|(n, v)| (n.as_str(), &v[..])).collect();
    write(&header, &refs).expect("a valid tiny model")
}

/// The models `mcu-cost/` flies, as it names them: the tiny PASTEL and the committed one, each
/// in f32 and in int8.
fn cost_models() -> Vec<(&'static str, Vec<u8>)> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let read = |p: &str| std::fs::read(root.join(p)).unwrap_or_else(|e| panic!("{p}: {e}"));
    vec![
        ("tiny", tiny_model()),
        ("tiny", read("mcu-cost/tiny-rollout-int8.pstw")),
        ("pastel", read("models/pastel.pstw")),
        ("pastel", read("models/pastel-int8.pstw")),
    ]
}

#[test]
fn the_committed_tiny_int8_model_is_the_tiny_model_converted() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("mcu-cost/tiny-rollout-int8.pstw");
    let tiny = AlignedBytes::new(&tiny_model());
    let converted =
        pastel_rt::weights::convert(&Weights::parse(tiny.as_bytes()).unwrap(), Encoding::Int8)
            .unwrap();
    if std::env::var_os("PASTEL_WRITE_TINY").is_some() {
        std::fs::write(&path, &converted).expect("writes the tiny int8 model");
    }
    assert!(
        std::fs::read(&path).expect("mcu-cost/tiny-rollout-int8.pstw") == converted,
        "mcu-cost/tiny-rollout-int8.pstw is not the tiny model in int8; regenerate it with \
         PASTEL_WRITE_TINY=1 cargo test --release --test mcu the_committed_tiny"
    );
}

/// On a Cortex-M7 with an FPU (`mcu-cost/`), the tiny and the committed PASTEL, in f32 (the
/// committed one from external RAM) and in int8 (from 2 MiB of flash), plan φ1 bit for bit as
/// on the host, and every tick has an instruction count. The counts themselves are the
/// firmware's table (docs/mcu.md), not asserted here.
#[test]
fn a_cortex_m7_plans_with_f32_and_int8_weights_exactly_as_the_host() {
    preflight();
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("mcu-cost");
    let firmware = build(&dir, "target/thumbv7em-none-eabihf/release/pastel-mcu-cost");
    let output = run_in_qemu(&firmware, &M7);
    let calibration: Vec<u64> = output
        .lines()
        .find_map(|l| l.strip_prefix("calibration "))
        .expect("a calibration line")
        .split(' ')
        .map(|v| v.parse().unwrap())
        .collect();
    assert!(
        calibration[1] > 0 && calibration[0].is_multiple_of(calibration[1]),
        "whole instructions per SysTick count under -icount: {calibration:?}"
    );
    let mut sections = output.split("model ").skip(1);
    for (name, bytes) in cost_models() {
        let section = sections.next().expect("a section per model");
        assert!(section.starts_with(&format!("{name} ")), "{section}");
        let file = AlignedBytes::new(&bytes);
        let encoding = Weights::parse(file.as_bytes()).unwrap().header().weights;
        let host = host_rollouts_of(&bytes, 0..1);
        let board: Vec<&str> = section
            .lines()
            .filter(|l| l.starts_with("rollout "))
            .collect();
        assert_eq!(
            board, host,
            "{name} ({encoding}): the board's actions are the host's"
        );
        let costs = section.lines().filter(|l| l.starts_with("cost ")).count();
        assert_eq!(costs, ROLLOUT_STEPS, "{name} ({encoding}): a cost per tick");
    }
}

#[test]
fn the_committed_tiny_model_is_the_generated_one() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("mcu-check/tiny-rollout.pstw");
    let generated = tiny_model();
    if std::env::var_os("PASTEL_WRITE_TINY").is_some() {
        std::fs::write(&path, &generated).expect("writes the tiny model");
    }
    let committed = std::fs::read(&path).expect("mcu-check/tiny-rollout.pstw");
    assert!(
        committed == generated,
        "mcu-check/tiny-rollout.pstw is not tiny_model(); regenerate it with          PASTEL_WRITE_TINY=1 cargo test --release --test mcu the_committed_tiny_model"
    );
}

/// The firmware's rollout lines, computed here with the same model, specs and start.
fn host_rollouts() -> Vec<String> {
    let tiny = AlignedBytes::new(&tiny_model());
    let header = *Weights::parse(tiny.as_bytes()).unwrap().header();
    assert_eq!(
        pastel_rt::KvCache::required_len(&header),
        1_721,
        "the firmware's CACHE_LEN"
    );
    host_rollouts_of(&tiny_model(), 0..SPECS.len())
}

/// The host's closed-loop rollouts of `model` from the cases' start, one per spec of `specs`
/// (indices into `SPECS`), as `cases::RolloutLine`s.
fn host_rollouts_of(model: &[u8], specs: std::ops::Range<usize>) -> Vec<String> {
    let file = AlignedBytes::new(model);
    let weights = Weights::parse(file.as_bytes()).expect("the model parses");
    let mut storage = vec![0.0_f32; pastel_rt::KvCache::required_len(weights.header())];
    let robot = DoubleIntegrator::double_integrator([0.0, 10.0, 0.0, 10.0], 1.0, 0.5).unwrap();
    let native = Native::new(weights, &mut storage).unwrap();
    let mut policy = Planner::new(native, &robot, 30).unwrap();
    let mut lines = Vec::new();
    for s in specs {
        let spec: Spec<64> = Spec::parse(SPECS[s].1, ROLLOUT_STEPS).unwrap();
        let mut states = [[0.0; 4]; ROLLOUT_STEPS + 1];
        let mut actions = [[0.0; 2]; ROLLOUT_STEPS];
        pastel_rt::rollout::rollout(
            &mut policy,
            &robot,
            &spec,
            ROLLOUT_START,
            &mut states,
            &mut actions,
        )
        .unwrap();
        for (t, &action) in actions.iter().enumerate() {
            lines.push(cases::RolloutLine { spec: s, t, action }.to_string());
        }
    }
    lines
}

/// The lines the firmware prints for its results, computed here (x86-64, the same `f32`).
fn host_lines() -> Vec<String> {
    let mut lines = Vec::new();
    let mut samples = [0.0_f32; MAX_LEN * WIDTH];
    let mut scratch = vec![0.0_f32; 64 * MAX_LEN];
    for (s, (name, spec)) in SPECS.iter().enumerate() {
        let phi: Formula<32> = Formula::parse(spec, &CHANNELS).expect("the paper's spec parses");
        for k in 0..TRAJECTORIES {
            let n = cases::trajectory(k, &mut samples);
            let samples = &samples[..n * WIDTH];
            let mut monitor: Monitor<f32, 32, 256> = Monitor::new(&phi).expect("fits");
            for sample in samples.chunks_exact(WIDTH) {
                let verdict = monitor.push(sample).expect("finite samples");
                lines.push(
                    cases::PushLine {
                        spec: s,
                        trajectory: k,
                        verdict,
                    }
                    .to_string(),
                );
            }
            let trace = Trace::new(samples, WIDTH).unwrap();
            let rho = robustness::evaluate(&phi, &trace, &mut scratch).expect("evaluates");
            // The tour through R1, R2 and R3 satisfies all three specs; the shipped example, φ2.
            if k == 1 || (k == 0 && *name == "phi2") {
                assert!(rho[0] > 0.0, "{name} on trajectory {k}: {}", rho[0]);
            }
            for (t, &rho) in rho.iter().enumerate() {
                lines.push(
                    cases::OfflineLine {
                        spec: s,
                        trajectory: k,
                        t,
                        rho,
                    }
                    .to_string(),
                );
            }
        }
    }

    let mut text = vec![0u8; NESTING_TEXT];
    for (i, (name, _, _)) in NESTINGS.iter().enumerate() {
        let depths = cases::depths(i);
        for depth in depths {
            let src = cases::nesting(&mut text, i, depth);
            let parsed = Formula::<64>::parse(src, &CHANNELS);
            // The deepest accepted parses; one more and far more are errors, not crashes.
            match &parsed {
                Ok(_) => assert!(depth <= depths[1], "{name} at {depth} parsed"),
                Err(e) => assert!(
                    depth > depths[1] && e.kind == ParseErrorKind::TooDeep,
                    "{name} at {depth}: {e}"
                ),
            }
            let outcome = parsed.as_ref().map(|f| f.len());
            lines.push(
                cases::NestLine {
                    nesting: i,
                    depth,
                    outcome,
                }
                .to_string(),
            );
        }
    }
    lines
}
