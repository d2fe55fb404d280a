//! The firmware loop of the README, run on the host: the committed PASTEL read in place from the
//! bytes a firmware keeps in flash, the spec parsed and tokenized in place into memory the
//! caller owns, and each control tick one call, the measured state in and an action out that
//! keeps the spec's invariants. Repair plans the spec at every tick, warm-started by the model;
//! the shield around it keeps what can be guaranteed. On a board the buffers are `static`s in
//! `.bss` (`mcu-check/src/bin/shielded.rs` flies this loop on an emulated Cortex-M3); here a
//! simulated robot stands in for the sensors and the actuators.
//!
//! ```sh
//! cargo run --release --example firmware                      # two obstacles nobody trained on
//! cargo run --release --example firmware -- "F[0,20] (x >= 7 & y >= 7)"
//! ```

use std::process::ExitCode;
use std::time::Instant;

use pastel_rt::KvCache;
use pastel_rt::dynamics::DoubleIntegrator;
use pastel_rt::judge;
use pastel_rt::policy::{Native, Planner, Policy};
use pastel_rt::repair::{Receding, Repaired};
use pastel_rt::shield::Shield;
use pastel_rt::spec::{Spec, SpecError};
use pastel_rt::weights::Weights;

/// Two obstacles between the start and the goal: a layout and a spec nobody trained on.
const SPEC: &str = "let O1 = x >= 4 & x <= 6 & y >= 4 & y <= 6;
                    let O2 = x >= 6.5 & x <= 8 & y >= 3.5 & y <= 5;
                    F[0,25] (x >= 8 & y >= 8) & G[0,30] (!O1 & !O2)";

/// Ticks of an episode (the committed models plan 30).
const STEPS: u32 = 30;

#[repr(C, align(64))] // the tensors are read in place, as &[f32]
struct Aligned<T: ?Sized>(T);
static MODEL: &Aligned<[u8]> = &Aligned(*include_bytes!("../models/pastel.pstw"));

/// The firmware: the spec loaded, then one shielded, repaired tick per control period.
fn fly(text: &str, robot: &mut Robot) -> Result<Flight, Box<dyn std::error::Error>> {
    let weights = Weights::parse(&MODEL.0)?;
    let len = KvCache::required_len(weights.header()); // 123,613 values: 483 KiB each
    let (mut cache, mut imagined) = (vec![0.0_f32; len], vec![0.0_f32; len]);
    let mut spec: Box<Spec<64>> = Box::new(Spec::empty()); // formula, split, tokens
    spec.load(text, STEPS as usize)?; // parsed and tokenized in place
    let dynamics = DoubleIntegrator::double_integrator([0.0, 10.0, 0.0, 10.0], 1.0, 0.5)?;
    let main = Planner::new(Native::new(weights, &mut cache)?, &dynamics, STEPS)?;
    let imagine = Planner::new(Native::new(weights, &mut imagined)?, &dynamics, STEPS)?;
    let mut repaired: Box<Repaired<_, 64>> =
        Box::new(Repaired::new(main, imagine, dynamics, Receding::default()));
    let mut shield: Shield<_, 64> = Shield::with_capacity(&mut *repaired, dynamics);
    shield.reset(&*spec)?; // the spec encoded on board, its invariants derived
    let started = Instant::now();
    for _tick in 0..spec.steps() {
        let state = robot.read_sensors(); // [x, y, vx, vy]
        let action = shield.act(state).unwrap_or([0.0; 2]); // finite, in the actuator box, safe
        robot.actuate(action);
    }
    Ok(Flight {
        spec,
        dynamics,
        interventions: shield.interventions(),
        tick_us: started.elapsed().as_secs_f64() * 1e6 / f64::from(STEPS),
    })
}

/// What a flight leaves for the report.
struct Flight {
    spec: Box<Spec<64>>,
    dynamics: DoubleIntegrator,
    interventions: usize,
    tick_us: f64,
}

/// The simulated robot: a double integrator with the firmware's sensors and actuators, which
/// records what it executed for the judge.
struct Robot {
    dynamics: DoubleIntegrator,
    states: Vec<[f64; 4]>,
    actions: Vec<[f64; 2]>,
}

impl Robot {
    /// At rest at `start`.
    fn new(start: [f64; 4]) -> Result<Self, Box<dyn std::error::Error>> {
        Ok(Robot {
            dynamics: DoubleIntegrator::double_integrator([0.0, 10.0, 0.0, 10.0], 1.0, 0.5)?,
            states: vec![start],
            actions: Vec::new(),
        })
    }

    /// `[x, y, vx, vy]`, as `f32`.
    fn read_sensors(&self) -> [f32; 4] {
        self.state().map(|v| v as f32)
    }

    /// The action clamped into the actuator box (a non-finite one holds still) and executed.
    fn actuate(&mut self, action: [f32; 2]) {
        let u = self
            .dynamics
            .clamp_action(&action.map(f64::from))
            .unwrap_or([0.0; 2]);
        let next = self.dynamics.step(&self.state(), &u);
        self.actions.push(u);
        self.states.push(next);
    }

    fn state(&self) -> [f64; 4] {
        self.states[self.states.len() - 1]
    }
}

fn main() -> ExitCode {
    let text = std::env::args().nth(1).unwrap_or_else(|| SPEC.to_owned());
    match run(&text) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            // A spec that does not parse is shown with a caret under the offending text.
            match e.downcast_ref::<SpecError>() {
                Some(SpecError::Parse(p)) => eprintln!("firmware: {}", p.with_source(&text)),
                _ => eprintln!("firmware: {e}"),
            }
            ExitCode::from(2)
        }
    }
}

fn run(text: &str) -> Result<(), Box<dyn std::error::Error>> {
    let start = [1.0, 1.0, 0.0, 0.0];
    let mut robot = Robot::new(start)?;
    let flight = fly(text, &mut robot)?;
    let mut scratch = vec![0.0; judge::scratch_len(&flight.spec)];
    let verdict = judge::judge(
        &flight.spec,
        &flight.dynamics,
        &robot.states,
        &robot.actions,
        &mut scratch,
    )?;
    let end = robot.state();
    println!(
        "spec: {}",
        text.split_whitespace().collect::<Vec<_>>().join(" ")
    );
    println!(
        "{STEPS} ticks from {start:?}: the shield changed {} actions; {:.0} µs per tick",
        flight.interventions, flight.tick_us
    );
    println!(
        "satisfied: {} (ρ = {:.3}); an invariant broken: {}; ended at ({:.2}, {:.2})",
        verdict.satisfied,
        verdict.robustness,
        verdict.invariant_violated(),
        end[0],
        end[1]
    );
    Ok(())
}
