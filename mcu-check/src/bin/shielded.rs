//! The runtime as firmware would fly it, on a Cortex-M3 (the LM3S6965 in QEMU, no FPU), with
//! each of two planners inside the safety shield: the tiny PASTEL inside mission guidance
//! (K = 2), and the receding-horizon repair warm-started by the same model. Every part computes
//! in `f32` (the shield's dynamics and checks, guidance's monitors, repair's gradient); each of
//! the paper's specs is loaded on board into a static and planned for 30 steps through the
//! double integrator.
//!
//! Output, one item per line: `size TYPE BYTES` (the RAM each shielded planner takes),
//! `stack CALL BYTES` (one tick, a whole rollout), `shielded ...` (`cases::ShieldedLine`), then
//! `done`, for `tests/mcu.rs` to compare with the host's `f32` run. The exit status is 0
//! unless a call failed (`error ...`) or the firmware panicked (`panic ...`).

#![no_std]
#![no_main]

use core::mem::size_of;

use cortex_m_rt::entry;
use cortex_m_semihosting::hprintln;
use pastel_rt::dynamics::DoubleIntegrator;
use pastel_rt::guidance::Guided;
use pastel_rt::policy::{Native, Planner, Policy};
use pastel_rt::repair::Repaired;
use pastel_rt::spec::Spec;
use pastel_rt::weights::Weights;

#[path = "../board.rs"]
mod board;
// Shared with the other firmware and the host test: this one uses the rollout cases.
#[allow(dead_code)]
#[path = "../cases.rs"]
mod cases;

use board::{CACHE_LEN, TINY, measure, stack_available};
use cases::{
    GUIDANCE, Guard, REPAIR_SCRATCH, ROLLOUT_START, ROLLOUT_STEPS, SHIELD_BUFFER, SHIELD_NODES,
    SPECS, ShieldedLine, fly, receding,
};

/// Guidance over the tiny PASTEL, its monitors in `f32`.
type Guide<'w, 'c> = Guided<Native<'w, 'c>, SHIELD_NODES, SHIELD_BUFFER, f32>;
/// Repair warm-started by the tiny PASTEL, its gradient in `f32`.
type Repair<'w, 'c> = Repaired<Native<'w, 'c>, SHIELD_NODES, REPAIR_SCRATCH, f32>;

/// What both planners fly with besides the model's caches: the spec's static and the
/// rollout's buffers.
struct Flight {
    spec: &'static mut Spec<SHIELD_NODES>,
    states: &'static mut [[f64; 4]; ROLLOUT_STEPS + 1],
    actions: &'static mut [[f64; 2]; ROLLOUT_STEPS],
}

/// The model's two caches (one follows the episode, one imagines).
type Caches = (&'static mut [f32; CACHE_LEN], &'static mut [f32; CACHE_LEN]);

#[entry]
fn main() -> ! {
    // cortex-m-rt turns these into `&'static mut`s, in .bss.
    static mut SPEC: Spec<SHIELD_NODES> = Spec::empty();
    static mut CACHE: [f32; CACHE_LEN] = [0.0; CACHE_LEN];
    static mut IMAGINED: [f32; CACHE_LEN] = [0.0; CACHE_LEN];
    static mut STATES: [[f64; 4]; ROLLOUT_STEPS + 1] = [[0.0; 4]; ROLLOUT_STEPS + 1];
    static mut ACTIONS: [[f64; 2]; ROLLOUT_STEPS] = [[0.0; 2]; ROLLOUT_STEPS];

    hprintln!("size Spec<32> {}", size_of::<Spec<SHIELD_NODES>>());
    hprintln!("size Guided {}", size_of::<Guide<'_, '_>>());
    hprintln!("size Repaired {}", size_of::<Repair<'_, '_>>());
    hprintln!(
        "size Shield<&mut _> {}",
        size_of::<Guard<&mut Repair<'_, '_>>>()
    );
    hprintln!("size caches {}", 2 * CACHE_LEN * size_of::<f32>());
    hprintln!("stack available {}", stack_available());
    let mut flight = Flight {
        spec: SPEC,
        states: STATES,
        actions: ACTIONS,
    };
    let mut caches: Caches = (CACHE, IMAGINED);
    // One planner after the other, each in a frame of its own: the stack holds one at a time.
    let flown = guided(&mut flight, &mut caches).and_then(|()| repaired(&mut flight, &mut caches));
    board::finish(flown)
}

/// The tiny model's two planners (one follows the episode, one imagines) over the caches.
fn planners<'w, 'c>(
    weights: Weights<'w>,
    robot: &DoubleIntegrator,
    cache: &'c mut [f32; CACHE_LEN],
    imagined: &'c mut [f32; CACHE_LEN],
) -> Result<(Planner<Native<'w, 'c>>, Planner<Native<'w, 'c>>), &'static str> {
    let main = Native::new(weights, cache).map_err(|_| "cache")?;
    let main = Planner::new(main, robot, 30).map_err(|_| "planner")?;
    let imagine = Native::new(weights, imagined).map_err(|_| "cache")?;
    let imagine = Planner::new(imagine, robot, 30).map_err(|_| "planner")?;
    Ok((main, imagine))
}

/// The paper's robot.
fn robot() -> Result<DoubleIntegrator, &'static str> {
    DoubleIntegrator::double_integrator([0.0, 10.0, 0.0, 10.0], 1.0, 0.5).map_err(|_| "dynamics")
}

/// The guided planner in the shield, over every spec.
#[inline(never)]
fn guided(flight: &mut Flight, (cache, imagined): &mut Caches) -> Result<(), &'static str> {
    let weights = Weights::parse(&TINY.0).map_err(|_| "weights")?;
    let robot = robot()?;
    let (main, imagine) = planners(weights, &robot, cache, imagined)?;
    let mut guided: Guide<'_, '_> =
        Guided::with_capacity(main, imagine, robot, GUIDANCE).map_err(|_| "guidance")?;
    // The shield borrows the planner: one copy of each on the stack.
    let mut guard = Guard::with_capacity(&mut guided, robot);
    every_spec("guided", &mut guard, &robot, flight)
}

/// The repaired planner in the shield, over every spec.
#[inline(never)]
fn repaired(flight: &mut Flight, (cache, imagined): &mut Caches) -> Result<(), &'static str> {
    let weights = Weights::parse(&TINY.0).map_err(|_| "weights")?;
    let robot = robot()?;
    let (main, imagine) = planners(weights, &robot, cache, imagined)?;
    let mut repaired: Repair<'_, '_> = Repaired::new(main, imagine, robot, receding());
    let mut guard = Guard::with_capacity(&mut repaired, robot);
    every_spec("repaired", &mut guard, &robot, flight)
}

/// Each spec, loaded in place, flown by `guard`: prints the stack of one tick and of a whole
/// rollout (`stack PLANNER-tick-SPEC`, `stack PLANNER-rollout-SPEC`), and every executed
/// action. In a frame of its own, below the planner's.
#[inline(never)]
fn every_spec<P: Policy>(
    planner: &'static str,
    guard: &mut Guard<P>,
    robot: &DoubleIntegrator,
    flight: &mut Flight,
) -> Result<(), &'static str> {
    for (s, (name, text)) in SPECS.iter().enumerate() {
        flight.spec.load(text, ROLLOUT_STEPS).map_err(|_| "spec")?;
        let spec = &*flight.spec;
        // One tick alone, for its stack; then the whole rollout from the same start.
        guard.reset(spec).map_err(|_| "reset")?;
        let x0 = ROLLOUT_START.map(|v| v as f32);
        let (tick, used) = measure(|| guard.act(x0));
        tick.map_err(|_| "act")?;
        hprintln!("stack {}-tick-{} {}", planner, name, used);
        let (changed, used) = measure(|| fly(guard, robot, spec, flight.states, flight.actions));
        let changed = changed?;
        hprintln!("stack {}-rollout-{} {}", planner, name, used);
        for (t, (&action, &changed)) in flight.actions.iter().zip(&changed).enumerate() {
            let line = ShieldedLine {
                planner,
                spec: s,
                t,
                action,
                changed,
            };
            hprintln!("{}", line);
        }
    }
    Ok(())
}
