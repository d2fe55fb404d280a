//! The runtime as firmware would fly it, on a Cortex-M3 (the LM3S6965 in QEMU, no FPU): the
//! tiny PASTEL inside mission guidance (K = 2) inside the safety shield, every part of it in
//! `f32` (the shield's dynamics and checks, guidance's monitors), each of the paper's specs
//! loaded on board into a static and planned for 30 steps through the double integrator.
//!
//! Output, one item per line: `size TYPE BYTES` (the RAM the shielded planner takes),
//! `stack CALL BYTES` (one tick, a whole rollout), `shielded ...` (`cases::ShieldedLine`), then
//! `done`, for `tests/mcu.rs` to compare with the host's `f32` run. The exit status is 0
//! unless a call failed (`error ...`) or the firmware panicked (`panic ...`).

#![no_std]
#![no_main]

use core::mem::size_of;
use core::ops::ControlFlow;

use cortex_m_rt::entry;
use cortex_m_semihosting::{debug, hprintln};
use pastel_rt::dynamics::DoubleIntegrator;
use pastel_rt::guidance::Guided;
use pastel_rt::policy::{Native, Planner, Policy};
use pastel_rt::rollout::rollout_with;
use pastel_rt::shield::Shield;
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
    GUIDANCE, ROLLOUT_START, ROLLOUT_STEPS, SHIELD_BUFFER, SHIELD_NODES, SPECS, ShieldedLine,
};

/// Guidance over the tiny PASTEL, its monitors in `f32`.
type Guide<'w, 'c> = Guided<Native<'w, 'c>, SHIELD_NODES, SHIELD_BUFFER, f32>;
/// The shield around it, in `f32`.
type Guard<'w, 'c> = Shield<Guide<'w, 'c>, SHIELD_NODES, SHIELD_BUFFER, f32>;

#[entry]
fn main() -> ! {
    // cortex-m-rt turns these into `&'static mut`s, in .bss.
    static mut SPEC: Spec<SHIELD_NODES> = Spec::empty();
    static mut CACHE: [f32; CACHE_LEN] = [0.0; CACHE_LEN];
    static mut IMAGINED: [f32; CACHE_LEN] = [0.0; CACHE_LEN];
    static mut STATES: [[f64; 4]; ROLLOUT_STEPS + 1] = [[0.0; 4]; ROLLOUT_STEPS + 1];
    static mut ACTIONS: [[f64; 2]; ROLLOUT_STEPS] = [[0.0; 2]; ROLLOUT_STEPS];

    hprintln!("size Spec<32> {}", size_of::<Spec<SHIELD_NODES>>());
    hprintln!("size Shield<Guided> {}", size_of::<Guard<'_, '_>>());
    hprintln!("size caches {}", 2 * CACHE_LEN * size_of::<f32>());
    hprintln!("stack available {}", stack_available());
    let code = match shielded(SPEC, CACHE, IMAGINED, STATES, ACTIONS) {
        Ok(()) => debug::EXIT_SUCCESS,
        Err(what) => {
            hprintln!("error {}", what);
            debug::EXIT_FAILURE
        }
    };
    hprintln!("done");
    debug::exit(code);
    loop {}
}

/// Each spec, loaded in place, planned by the shielded and guided tiny PASTEL: prints the
/// stack of one tick and of a whole rollout, and every executed action.
#[inline(never)]
fn shielded(
    spec: &mut Spec<SHIELD_NODES>,
    cache: &mut [f32; CACHE_LEN],
    imagined: &mut [f32; CACHE_LEN],
    states: &mut [[f64; 4]; ROLLOUT_STEPS + 1],
    actions: &mut [[f64; 2]; ROLLOUT_STEPS],
) -> Result<(), &'static str> {
    let weights = Weights::parse(&TINY.0).map_err(|_| "weights")?;
    let robot = DoubleIntegrator::double_integrator([0.0, 10.0, 0.0, 10.0], 1.0, 0.5)
        .map_err(|_| "dynamics")?;
    let main = Native::new(weights, cache).map_err(|_| "cache")?;
    let main = Planner::new(main, &robot, 30).map_err(|_| "planner")?;
    let imagine = Native::new(weights, imagined).map_err(|_| "cache")?;
    let imagine = Planner::new(imagine, &robot, 30).map_err(|_| "planner")?;
    let guided: Guide<'_, '_> =
        Guided::with_capacity(main, imagine, robot, GUIDANCE).map_err(|_| "guidance")?;
    let mut guard: Guard<'_, '_> = Shield::with_capacity(guided, robot);
    for (s, (name, text)) in SPECS.iter().enumerate() {
        spec.load(text, ROLLOUT_STEPS).map_err(|_| "spec")?;
        let spec = &*spec;
        // One tick alone, for its stack; then the whole rollout from the same start.
        guard.reset(spec).map_err(|_| "reset")?;
        let x0 = ROLLOUT_START.map(|v| v as f32);
        let (tick, used) = measure(|| guard.act(x0));
        tick.map_err(|_| "act")?;
        hprintln!("stack shielded-tick-{} {}", name, used);
        let mut changed = [false; ROLLOUT_STEPS];
        let (done, used) = measure(|| {
            rollout_with(
                &mut guard,
                &robot,
                spec,
                ROLLOUT_START,
                (&mut states[..], &mut actions[..]),
                |step, guard| {
                    if let (Some(c), Some(tick)) = (changed.get_mut(step.t), guard.last_tick()) {
                        *c = step.proposed.is_some() && tick.intervention.is_some();
                    }
                    ControlFlow::Continue(())
                },
            )
        });
        done.map_err(|_| "rollout")?;
        hprintln!("stack shielded-rollout-{} {}", name, used);
        for (t, (&action, &changed)) in actions.iter().zip(&changed).enumerate() {
            hprintln!(
                "{}",
                ShieldedLine {
                    spec: s,
                    t,
                    action,
                    changed
                }
            );
        }
    }
    Ok(())
}
