//! What a tick costs on a Cortex-M7 (QEMU's `mps2-an500`, instructions counted by `-icount`):
//! the tiny PASTEL and the committed PASTEL, each with f32 and with int8 matrices, plan the
//! paper's φ1 from the rollout cases' start for 30 steps through the double integrator. Each
//! `act` (the tokens of one tick, the spec encoded at reset) is timed by SysTick, whose count
//! in instructions the firmware calibrates on a block of `nop`s.
//!
//! Output, one item per line: `calibration NOPS COUNTS`, then per model `model NAME ENCODING
//! BYTES`, its `rollout ...` lines (`cases::RolloutLine`, for `tests/mcu.rs` to compare with the
//! host) and `cost NAME T INSTRUCTIONS`; last a Markdown table and `done`. The exit status is 0
//! unless a call failed (`error ...`) or the firmware panicked (`panic ...`).

#![no_std]
#![no_main]

use cortex_m::peripheral::SYST;
use cortex_m::peripheral::syst::SystClkSource;
use cortex_m_rt::entry;
use cortex_m_semihosting::hprintln;
use pastel_rt::dynamics::DoubleIntegrator;
use pastel_rt::policy::{Native, Planner, Policy};
use pastel_rt::spec::Spec;
use pastel_rt::weights::{Encoding, Weights};

// The panic and fault handlers, and the tiny model in flash.
#[allow(dead_code)]
#[path = "../../mcu-check/src/board.rs"]
mod board;
#[allow(dead_code)]
#[path = "../../mcu-check/src/cases.rs"]
mod cases;

use board::Aligned;
use cases::{ROLLOUT_START, ROLLOUT_STEPS, RolloutLine, SPECS};

/// The tiny PASTEL with int8 matrices (`weights::convert` of `board::TINY`; `tests/mcu.rs`
/// checks that it is).
static TINY_INT8: &Aligned<[u8]> = &Aligned(*include_bytes!("../tiny-rollout-int8.pstw"));
/// The committed PASTEL in int8, in the flash.
static PASTEL_INT8: &Aligned<[u8]> = &Aligned(*include_bytes!("../../models/pastel-int8.pstw"));

const PASTEL_F32_LEN: usize = include_bytes!("../../models/pastel.pstw").len();
/// The committed PASTEL in f32: 5.3 MB, more than the flash, so in the PSRAM.
#[unsafe(link_section = ".psram")]
static PASTEL_F32: Aligned<[u8; PASTEL_F32_LEN]> =
    Aligned(*include_bytes!("../../models/pastel.pstw"));

/// `KvCache::required_len` of the committed PASTEL, the largest model here.
const CACHE_LEN: usize = 123_613;
/// `nop`s of the calibration block.
const NOPS: u32 = 20_000;

/// A policy whose every `act` is timed in SysTick counts.
struct Counted<P> {
    inner: P,
    counts: [u32; ROLLOUT_STEPS],
    ticks: usize,
}

impl<P: Policy> Policy for Counted<P> {
    type Error = P::Error;

    fn reset<const N: usize>(&mut self, spec: &Spec<N>) -> Result<(), Self::Error> {
        self.ticks = 0;
        self.inner.reset(spec)
    }

    fn act(&mut self, state: [f32; 4]) -> Result<[f32; 2], Self::Error> {
        let start = SYST::get_current();
        let action = self.inner.act(state);
        let end = SYST::get_current();
        if let Some(c) = self.counts.get_mut(self.ticks) {
            // SysTick counts down from 2^24 − 1 and wraps: at most once in a tick here.
            *c = start.wrapping_sub(end) & 0x00FF_FFFF;
        }
        self.ticks += 1;
        action
    }

    fn executed(&mut self, action: [f32; 2]) -> Result<(), Self::Error> {
        self.inner.executed(action)
    }
}

/// SysTick counts of `NOPS` instructions.
#[inline(never)]
fn calibrate() -> u32 {
    let start = SYST::get_current();
    // SAFETY: `nop`s only: no memory, no registers, no flags.
    unsafe { core::arch::asm!(".rept 20000", "nop", ".endr", options(nomem, nostack)) };
    let end = SYST::get_current();
    start.wrapping_sub(end) & 0x00FF_FFFF
}

/// A model's row of the table: its encoding and its ticks' instructions.
#[derive(Clone, Copy)]
struct Cost {
    encoding: Encoding,
    median: u64,
    min: u64,
    max: u64,
}

/// One model's rollout: the executed actions and each tick's instructions, printed; returns
/// its row of the table.
fn fly(
    name: &str,
    file: &'static [u8],
    cache: &mut [f32],
    spec: &Spec<64>,
    per_count: (u32, u32),
) -> Result<Cost, &'static str> {
    let weights = Weights::parse(file).map_err(|_| "weights")?;
    let header = *weights.header();
    let len = pastel_rt::KvCache::required_len(&header);
    let cache = cache.get_mut(..len).ok_or("CACHE_LEN is too small")?;
    hprintln!("model {} {} {}", name, header.weights, file.len());
    let robot = DoubleIntegrator::double_integrator([0.0, 10.0, 0.0, 10.0], 1.0, 0.5)
        .map_err(|_| "dynamics")?;
    let native = Native::new(weights, cache).map_err(|_| "cache")?;
    let planner = Planner::new(native, &robot, 30).map_err(|_| "planner")?;
    let mut policy = Counted {
        inner: planner,
        counts: [0; ROLLOUT_STEPS],
        ticks: 0,
    };
    let mut states = [[0.0; 4]; ROLLOUT_STEPS + 1];
    let mut actions = [[0.0; 2]; ROLLOUT_STEPS];
    pastel_rt::rollout::rollout(
        &mut policy,
        &robot,
        spec,
        ROLLOUT_START,
        &mut states,
        &mut actions,
    )
    .map_err(|_| "rollout")?;
    for (t, &action) in actions.iter().enumerate() {
        hprintln!("{}", RolloutLine { spec: 0, t, action });
    }
    let (nops, counts) = per_count;
    let mut instructions = [0_u64; ROLLOUT_STEPS];
    for (t, (i, &c)) in instructions.iter_mut().zip(&policy.counts).enumerate() {
        *i = u64::from(c) * u64::from(nops) / u64::from(counts.max(1));
        hprintln!("cost {} {} {}", name, t, i);
    }
    instructions.sort_unstable();
    Ok(Cost {
        encoding: header.weights,
        median: instructions[ROLLOUT_STEPS / 2],
        min: instructions[0],
        max: instructions[ROLLOUT_STEPS - 1],
    })
}

#[entry]
fn main() -> ! {
    static mut CACHE: [f32; CACHE_LEN] = [0.0; CACHE_LEN];
    static mut SPEC: Spec<64> = Spec::empty();

    board::finish(run(CACHE, SPEC))
}

fn run(cache: &mut [f32; CACHE_LEN], spec: &mut Spec<64>) -> Result<(), &'static str> {
    let mut core = cortex_m::Peripherals::take().ok_or("peripherals")?;
    core.SYST.set_clock_source(SystClkSource::Core);
    core.SYST.set_reload(0x00FF_FFFF);
    core.SYST.clear_current();
    core.SYST.enable_counter();
    let counts = calibrate();
    hprintln!("calibration {} {}", NOPS, counts);
    spec.load(SPECS[0].1, ROLLOUT_STEPS).map_err(|_| "spec")?;
    let models: [(&str, &'static [u8]); 4] = [
        ("tiny", &board::TINY.0),
        ("tiny", &TINY_INT8.0),
        ("pastel", &PASTEL_F32.0),
        ("pastel", &PASTEL_INT8.0),
    ];
    let mut rows = [Cost {
        encoding: Encoding::F32,
        median: 0,
        min: 0,
        max: 0,
    }; 4];
    for (row, (name, file)) in rows.iter_mut().zip(models) {
        *row = fly(name, file, cache, spec, (NOPS, counts))?;
    }
    hprintln!("| model | weights | file bytes | instructions per tick, median | min | max |");
    hprintln!("|---|---|---|---|---|---|");
    for ((name, file), c) in models.iter().zip(rows) {
        hprintln!(
            "| {} | {} | {} | {} | {} | {} |",
            name,
            c.encoding,
            file.len(),
            c.median,
            c.min,
            c.max
        );
    }
    Ok(())
}
