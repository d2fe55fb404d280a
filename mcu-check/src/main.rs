//! `pastel-stl` on a Cortex-M3 (the LM3S6965 in QEMU): parse the paper's specs, run the online
//! monitor and the offline evaluator in `f32` on fixed trajectories, measure the stack of each
//! call, and print it all over semihosting for `tests/mcu.rs` to compare with the host.
//!
//! Output, one item per line: `size TYPE BYTES`, `stack CALL BYTES`, `nest ...`, `push ...`,
//! `offline ...` (formats in `cases.rs`), then `done`. The exit status is 0 unless a call
//! failed (`error ...`) or the firmware panicked (`panic ...`).

#![no_std]
#![no_main]

use core::mem::size_of;

use cortex_m_rt::entry;
use cortex_m_semihosting::hprintln;
use pastel_stl::{
    Bounds, EvalError, Formula, Monitor, MonitorError, ParseError, Trace, Verdict, robustness,
};

mod board;
// Shared with the shielded firmware and the host test: the shielded cases are not this one's.
#[allow(dead_code)]
mod cases;

use cases::{
    CHANNELS, MAX_LEN, NESTING_TEXT, NESTINGS, ROLLOUT_START, ROLLOUT_STEPS, SPECS, TRAJECTORIES,
    WIDTH,
};
use pastel_rt::dynamics::DoubleIntegrator;
use pastel_rt::policy::{Native, Planner, Policy};
use pastel_rt::spec::Spec;
use pastel_rt::weights::Weights;

/// The library's defaults: `Formula` (128 nodes) and `Monitor<f32>` (128 nodes, 512 scalars),
/// both in statics, filled in place by `load` (nothing large is built on the stack).
type Phi = Formula;
type Mon = Monitor<f32>;
/// The deep-nesting inputs: 63 operators and a predicate are 64 nodes.
type Deep = Formula<64>;

/// Scratch for the offline evaluator: a row per node (the paper's specs have at most 32) and
/// three more, over the longest trajectory.
const SCRATCH: usize = (32 + 3) * MAX_LEN;

use board::{CACHE_LEN, TINY, measure, stack_available};

/// A call that returned an error, with the spec's name.
enum Failure {
    Parse(&'static str, ParseError),
    Monitor(&'static str, MonitorError),
    Eval(&'static str, EvalError),
    Rollout(&'static str),
}

impl core::fmt::Display for Failure {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            Failure::Parse(spec, e) => write!(f, "{spec}: parse: {e}"),
            Failure::Monitor(spec, e) => write!(f, "{spec}: monitor: {e}"),
            Failure::Eval(spec, e) => write!(f, "{spec}: evaluate: {e}"),
            Failure::Rollout(what) => write!(f, "rollout: {what}"),
        }
    }
}

#[entry]
fn main() -> ! {
    // cortex-m-rt turns these into `&'static mut`s, in .bss: the formula and the monitor are
    // filled in place, so the stack holds only the calls' own frames.
    static mut TEXT: [u8; NESTING_TEXT] = [0; NESTING_TEXT];
    static mut PHI: Phi = Formula::empty();
    static mut MONITOR: Mon = Monitor::empty();
    static mut DEEP: Deep = Formula::empty();
    static mut CACHE: [f32; CACHE_LEN] = [0.0; CACHE_LEN];
    static mut SPEC: Spec<64> = Spec::empty();
    static mut STATES: [[f64; 4]; ROLLOUT_STEPS + 1] = [[0.0; 4]; ROLLOUT_STEPS + 1];
    static mut ACTIONS: [[f64; 2]; ROLLOUT_STEPS] = [[0.0; 2]; ROLLOUT_STEPS];

    hprintln!("size Formula<64> {}", size_of::<Deep>());
    hprintln!("size Formula<128> {}", size_of::<Formula>());
    hprintln!("size Monitor<f32,128,512> {}", size_of::<Monitor<f32>>());
    hprintln!("size Spec<64> {}", size_of::<Spec<64>>());
    hprintln!("stack available {}", stack_available());

    let mut result = Ok(());
    for s in 0..SPECS.len() {
        result = check_spec(s, PHI, MONITOR);
        if result.is_err() {
            break;
        }
    }
    if result.is_ok() {
        nestings(TEXT, DEEP);
        result = rollouts(SPEC, CACHE, STATES, ACTIONS);
    }
    board::finish(result)
}

/// Each spec planned by the tiny PASTEL through the double integrator, the spec and the KV
/// cache in statics: prints every executed action and the stack of loading the spec (parse,
/// split, tokens), of `reset` (the on-board spec encoder) and of the deepest `act`.
#[inline(never)]
fn rollouts(
    spec: &mut Spec<64>,
    cache: &mut [f32; CACHE_LEN],
    states: &mut [[f64; 4]; ROLLOUT_STEPS + 1],
    actions: &mut [[f64; 2]; ROLLOUT_STEPS],
) -> Result<(), Failure> {
    let weights = Weights::parse(&TINY.0).map_err(|_| Failure::Rollout("weights"))?;
    if pastel_rt::KvCache::required_len(weights.header()) != CACHE_LEN {
        return Err(Failure::Rollout(
            "CACHE_LEN is not the model's required_len",
        ));
    }
    let robot = DoubleIntegrator::double_integrator([0.0, 10.0, 0.0, 10.0], 1.0, 0.5)
        .map_err(|_| Failure::Rollout("dynamics"))?;
    let native = Native::new(weights, cache).map_err(|_| Failure::Rollout("cache"))?;
    let mut policy = Planner::new(native, &robot, 30).map_err(|_| Failure::Rollout("planner"))?;
    hprintln!(
        "size Planner<Native> {}",
        size_of::<Planner<Native<'_, '_>>>()
    );
    for (s, (name, text)) in SPECS.iter().enumerate() {
        let (loaded, used) = measure(|| spec.load(text, ROLLOUT_STEPS));
        loaded.map_err(|_| Failure::Rollout("spec"))?;
        let spec = &*spec;
        hprintln!("stack spec-{} {}", name, used);
        let (reset, used) = measure(|| policy.reset(spec));
        reset.map_err(|_| Failure::Rollout("reset"))?;
        hprintln!("stack reset-{} {}", name, used);
        // One tick alone, for its stack; then the whole rollout from the same start.
        policy.reset(spec).map_err(|_| Failure::Rollout("reset"))?;
        let x0 = ROLLOUT_START.map(|v| v as f32);
        let (act, used) = measure(|| policy.act(x0));
        act.map_err(|_| Failure::Rollout("act"))?;
        hprintln!("stack act-{} {}", name, used);
        let (done, used) = measure(|| {
            pastel_rt::rollout::rollout(&mut policy, &robot, spec, ROLLOUT_START, states, actions)
        });
        done.map_err(|_| Failure::Rollout("rollout"))?;
        hprintln!("stack rollout-{} {}", name, used);
        for (t, &action) in actions.iter().enumerate() {
            hprintln!("{}", cases::RolloutLine { spec: s, t, action });
        }
    }
    Ok(())
}

/// Deep nesting: the deepest accepted, one more, far more: an error, never a crash.
#[inline(never)]
fn nestings(text: &mut [u8], deep: &mut Deep) {
    for (i, (name, _, _)) in NESTINGS.iter().enumerate() {
        for depth in cases::depths(i) {
            let src = cases::nesting(text, i, depth);
            let (parsed, used) = measure(|| deep.load(src, &CHANNELS));
            hprintln!("stack parse-{}-{} {}", name, depth, used);
            let line = cases::NestLine {
                nesting: i,
                depth,
                outcome: parsed.as_ref().map(|()| deep.len()),
            };
            hprintln!("{}", line);
        }
    }
}

/// Spec `s` on every trajectory, online and offline. Prints the deepest stack of each call.
#[inline(never)]
fn check_spec(s: usize, phi: &mut Phi, monitor: &mut Mon) -> Result<(), Failure> {
    let (name, spec) = SPECS[s];
    let mut samples = [0.0_f32; MAX_LEN * WIDTH];
    let mut verdicts = [Verdict {
        step: 0,
        robustness: None,
        bounds: Bounds { lo: 0.0, hi: 0.0 },
    }; MAX_LEN];
    let mut scratch = [0.0_f32; SCRATCH];
    // Parsed in place, into the static.
    let (parsed, used) = measure(|| phi.load(spec, &CHANNELS));
    parsed.map_err(|e| Failure::Parse(name, e))?;
    let phi = &*phi;
    hprintln!("stack parse-{} {}", name, used);
    let mut deepest = [0; 3];
    for k in 0..TRAJECTORIES {
        let used = check_trajectory(
            s,
            k,
            phi,
            monitor,
            &mut samples,
            &mut verdicts,
            &mut scratch,
        )?;
        for (d, u) in deepest.iter_mut().zip(used) {
            *d = (*d).max(u);
        }
    }
    hprintln!("stack load-{} {}", name, deepest[0]);
    hprintln!("stack push-{} {}", name, deepest[1]);
    hprintln!("stack evaluate-{} {}", name, deepest[2]);
    Ok(())
}

/// Spec `s` on trajectory `k`: prints every verdict and offline value, returns the stack used
/// by `Monitor::load`, by the deepest `push` and by `evaluate`.
#[inline(never)]
fn check_trajectory(
    s: usize,
    k: usize,
    phi: &Phi,
    monitor: &mut Mon,
    samples: &mut [f32; MAX_LEN * WIDTH],
    verdicts: &mut [Verdict<f32>; MAX_LEN],
    scratch: &mut [f32],
) -> Result<[usize; 3], Failure> {
    let name = SPECS[s].0;
    let n = cases::trajectory(k, samples);
    let samples = &samples[..n * WIDTH];

    // Loaded in place, into the static.
    let (loaded, new) = measure(|| monitor.load(phi));
    loaded.map_err(|e| Failure::Monitor(name, e))?;
    // Every push of the trajectory under one painting: the deepest of them.
    let (pushed, push) = measure(|| {
        for (v, sample) in verdicts.iter_mut().zip(samples.chunks_exact(WIDTH)) {
            *v = monitor.push(sample)?;
        }
        Ok(())
    });
    pushed.map_err(|e| Failure::Monitor(name, e))?;
    for &verdict in &verdicts[..n] {
        let line = cases::PushLine {
            spec: s,
            trajectory: k,
            verdict,
        };
        hprintln!("{}", line);
    }

    let trace = Trace::new(samples, WIDTH).map_err(|e| Failure::Eval(name, e))?;
    let (rho, evaluate) = measure(|| robustness::evaluate(phi, &trace, scratch));
    let rho = rho.map_err(|e| Failure::Eval(name, e))?;
    for (t, &rho) in rho.iter().enumerate() {
        let line = cases::OfflineLine {
            spec: s,
            trajectory: k,
            t,
            rho,
        };
        hprintln!("{}", line);
    }
    Ok([new, push, evaluate])
}
