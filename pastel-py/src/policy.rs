//! The policies `pastel.Planner` and `pastel.rollout` run, assembled as the rollout example
//! assembles them (`examples/rollout/main.rs`, `run.rs`), with its defaults: the bare planner,
//! the safety shield around it, guidance (an acting and an imagining planner) inside the
//! shield, or repair (the same two planners) inside the shield.

use pastel_export::data::scenario::{FORMULA_CAPACITY, ScenarioSpec};
use pastel_rt::KvCache;
use pastel_rt::dynamics::DoubleIntegrator;
use pastel_rt::guidance::{self, Guided};
use pastel_rt::policy::{Native, Planner, Policy};
use pastel_rt::repair::{self, Budget, DEFAULT_SCRATCH, Receding, Repaired, Warm};
use pastel_rt::shield::{Shield, Tick};
use pastel_rt::spec::Spec;
use pastel_rt::weights::Weights;
use pastel_stl::monitor::DEFAULT_BUFFER;
use pastel_stl::{Caret, Monitor, MonitorError};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;

use crate::errors::{Place, spec_error};

/// What wraps the model: `shield=` of the planner and the rollout.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Mode {
    /// The model alone (the closed loop clamps its actions to the actuators).
    Off,
    /// The safety shield: the spec's invariants that braking can keep, and the state bounds.
    Safety,
    /// Mission guidance by imagined completions, inside the safety shield.
    Guided,
    /// Receding-horizon repair warm-started by the model, inside the safety shield.
    Repair,
}

impl Mode {
    const NAMES: [(&'static str, Mode); 4] = [
        ("off", Mode::Off),
        ("safety", Mode::Safety),
        ("guided", Mode::Guided),
        ("repair", Mode::Repair),
    ];

    fn parse(name: &str) -> PyResult<Mode> {
        Self::NAMES
            .iter()
            .find(|(n, _)| *n == name)
            .map(|&(_, mode)| mode)
            .ok_or_else(|| {
                PyValueError::new_err(format!(
                    "shield {name:?}: one of \"off\", \"safety\", \"guided\", \"repair\""
                ))
            })
    }

    pub fn name(self) -> &'static str {
        Self::NAMES
            .iter()
            .find(|(_, m)| *m == self)
            .map_or("off", |(n, _)| n)
    }
}

/// The wrappings' settings: the rollout example's flags, with its defaults and ranges.
#[derive(Clone, Copy, Debug)]
pub struct Settings {
    pub mode: Mode,
    /// Guidance: candidates per tick, their spread, the seed, the score that ends a search.
    pub candidates: usize,
    pub sigma: f64,
    pub seed: u64,
    pub enough: f64,
    /// Repair's budgets and warm starts.
    pub receding: Receding,
    /// The shield's bound on each executed action component's deviation from its choice.
    pub disturbance: f64,
}

/// Most gradient steps repair may take per tick (the example's bound on a tick's work).
const MAX_REPAIR_ITERATIONS: usize = 100_000;

impl Settings {
    /// The settings from the keyword arguments, checked as the example checks its flags.
    ///
    /// # Errors
    /// ValueError naming the argument and its range.
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        shield: &str,
        candidates: usize,
        sigma: f64,
        enough: f64,
        seed: u64,
        (repair_first, repair_tick, repair_margin): (usize, usize, f64),
        reimagine: bool,
        disturbance: f64,
    ) -> PyResult<Settings> {
        let mode = Mode::parse(shield)?;
        let bad = |message: String| Err(PyValueError::new_err(message));
        if !(1..=guidance::MAX_CANDIDATES).contains(&candidates) {
            return bad(format!(
                "candidates {candidates}: must be in 1..={}",
                guidance::MAX_CANDIDATES
            ));
        }
        if !(0.0..=10.0).contains(&sigma) {
            return bad(format!("sigma {sigma}: must be in 0..=10"));
        }
        if enough.is_nan() {
            return bad("enough nan: a number, or inf for every candidate".into());
        }
        for (name, value) in [("repair_first", repair_first), ("repair_tick", repair_tick)] {
            if value > MAX_REPAIR_ITERATIONS {
                return bad(format!(
                    "{name} {value}: must be in 0..={MAX_REPAIR_ITERATIONS}"
                ));
            }
        }
        if !(0.0..=10.0).contains(&repair_margin) {
            return bad(format!("repair_margin {repair_margin}: must be in 0..=10"));
        }
        if !(0.0..=1.0).contains(&disturbance) {
            return bad(format!("disturbance {disturbance}: must be in 0..=1"));
        }
        let defaults = Receding::default();
        Ok(Settings {
            mode,
            candidates,
            sigma,
            seed,
            enough,
            receding: Receding {
                first: Budget {
                    iterations: repair_first,
                    enough: repair_margin,
                    ..defaults.first
                },
                tick: Budget {
                    iterations: repair_tick,
                    enough: repair_margin,
                    ..defaults.tick
                },
                warm: Warm::Model,
                reimagine,
            },
            disturbance,
        })
    }

    /// What the wrapping needs of a spec beyond what the runtime checks, as errors located
    /// in the user's `text` (the spec's formula was parsed with `prefix` bytes of region
    /// definitions before it): guidance runs the spec's online monitor, so every operator
    /// needs an interval; repair plans at most `repair::MAX_SAMPLES` samples.
    ///
    /// # Errors
    /// SpecError (located) or ValueError.
    pub fn check(
        &self,
        py: Python<'_>,
        spec: &ScenarioSpec,
        text: &str,
        prefix: usize,
    ) -> PyResult<()> {
        match self.mode {
            Mode::Guided => {
                match Monitor::<f64, FORMULA_CAPACITY, DEFAULT_BUFFER>::required_len(spec.formula())
                {
                    Err(MonitorError::Unbounded { operator, offset }) => {
                        let offset = offset.saturating_sub(prefix);
                        Err(spec_error(
                            py,
                            format!(
                                "guidance needs bounded operators: `{operator}` has no interval; \
                                 write `{operator}[0,{}]` (the episode's steps) or a shorter one {}",
                                spec.steps(),
                                Caret::new(text, offset, 1)
                            ),
                            Some(Place::of(text, offset)),
                        ))
                    }
                    Err(e) => Err(PyValueError::new_err(format!(
                        "guidance cannot monitor the spec: {e}"
                    ))),
                    Ok(_) => Ok(()),
                }
            }
            Mode::Repair if spec.samples() > repair::MAX_SAMPLES => {
                Err(PyValueError::new_err(format!(
                    "repair plans at most {} samples, the episode has {}",
                    repair::MAX_SAMPLES,
                    spec.samples()
                )))
            }
            _ => Ok(()),
        }
    }
}

/// The model over its cache.
pub type Model<'a> = Planner<Native<'a, 'a>>;

/// The shield the example runs, with room for every spec a scenario holds.
pub type Shielded<P> = Shield<P, FORMULA_CAPACITY, DEFAULT_BUFFER>;

/// A boxed policy (repair is large: keep it on the heap, as the example does).
pub struct Boxed<P>(pub Box<P>);

impl<P: Policy> Policy for Boxed<P> {
    type Error = P::Error;

    fn reset<const N: usize>(&mut self, spec: &Spec<N>) -> Result<(), Self::Error> {
        self.0.reset(spec)
    }

    fn act(&mut self, state: [f32; 4]) -> Result<[f32; 2], Self::Error> {
        self.0.act(state)
    }

    fn executed(&mut self, action: [f32; 2]) -> Result<(), Self::Error> {
        self.0.executed(action)
    }
}

/// One of the four assemblies over a model borrowed for `'a` (its weights and caches).
pub enum Wrapped<'a> {
    Off(Box<Model<'a>>),
    Safety(Box<Shielded<Model<'a>>>),
    Guided(Box<Shielded<Guided<Native<'a, 'a>, FORMULA_CAPACITY>>>),
    Repair(Box<Shielded<Boxed<Repaired<Native<'a, 'a>, FORMULA_CAPACITY, DEFAULT_SCRATCH>>>>),
}

/// Why an assembly refused a call: its message (the four error types differ).
#[derive(Debug)]
pub struct Refusal(pub String);

impl core::fmt::Display for Refusal {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(&self.0)
    }
}

fn refused(e: impl core::fmt::Display) -> Refusal {
    Refusal(e.to_string())
}

impl Wrapped<'_> {
    /// The shield's report of the last tick (none for the bare model).
    pub fn last_tick(&self) -> Option<Tick> {
        match self {
            Wrapped::Off(_) => None,
            Wrapped::Safety(s) => s.last_tick(),
            Wrapped::Guided(s) => s.last_tick(),
            Wrapped::Repair(s) => s.last_tick(),
        }
    }

    /// Repair's exact ρ of the plan it follows after the last tick.
    pub fn planned_rho(&self) -> Option<f64> {
        match self {
            Wrapped::Repair(s) => s.policy().0.last_replan().map(|r| r.rho),
            _ => None,
        }
    }
}

impl Policy for Wrapped<'_> {
    type Error = Refusal;

    fn reset<const N: usize>(&mut self, spec: &Spec<N>) -> Result<(), Refusal> {
        match self {
            Wrapped::Off(p) => p.reset(spec).map_err(refused),
            Wrapped::Safety(p) => p.reset(spec).map_err(refused),
            Wrapped::Guided(p) => p.reset(spec).map_err(refused),
            Wrapped::Repair(p) => p.reset(spec).map_err(refused),
        }
    }

    fn act(&mut self, state: [f32; 4]) -> Result<[f32; 2], Refusal> {
        match self {
            Wrapped::Off(p) => p.act(state).map_err(refused),
            Wrapped::Safety(p) => p.act(state).map_err(refused),
            Wrapped::Guided(p) => p.act(state).map_err(refused),
            Wrapped::Repair(p) => p.act(state).map_err(refused),
        }
    }

    fn executed(&mut self, action: [f32; 2]) -> Result<(), Refusal> {
        match self {
            Wrapped::Off(p) => p.executed(action).map_err(refused),
            Wrapped::Safety(p) => p.executed(action).map_err(refused),
            Wrapped::Guided(p) => p.executed(action).map_err(refused),
            Wrapped::Repair(p) => p.executed(action).map_err(refused),
        }
    }
}

/// The assembly of `settings` over the checked weight file `file`, its caches in `main` and
/// `imagine` (sized here; `imagine` stays empty for the bare model and the shield alone), for
/// `robot` over episodes of `steps` ticks.
///
/// # Errors
/// A refusal of the runtime (not expected for a file that was checked).
pub fn build<'a>(
    file: &'a [u8],
    (main, imagine): (&'a mut Vec<f32>, &'a mut Vec<f32>),
    robot: &DoubleIntegrator,
    steps: u32,
    settings: &Settings,
) -> Result<Wrapped<'a>, Refusal> {
    let weights = Weights::parse(file).map_err(refused)?;
    let len = KvCache::required_len(weights.header());
    let planner = |buf: &'a mut Vec<f32>| -> Result<Model<'a>, Refusal> {
        buf.resize(len, 0.0);
        let native = Native::new(weights, buf.as_mut_slice()).map_err(refused)?;
        Planner::new(native, robot, steps).map_err(refused)
    };
    let bound = settings.disturbance;
    Ok(match settings.mode {
        Mode::Off => Wrapped::Off(Box::new(planner(main)?)),
        Mode::Safety => Wrapped::Safety(shielded(planner(main)?, robot, bound)?),
        Mode::Guided => {
            let mut guided: Guided<_, FORMULA_CAPACITY> = Guided::with_capacity(
                planner(main)?,
                planner(imagine)?,
                *robot,
                (settings.candidates, settings.sigma, settings.seed),
            )
            .map_err(refused)?;
            guided.set_enough(settings.enough);
            Wrapped::Guided(shielded(guided, robot, bound)?)
        }
        Mode::Repair => {
            let repaired: Box<Repaired<_, FORMULA_CAPACITY, DEFAULT_SCRATCH>> = Box::new(
                Repaired::new(planner(main)?, planner(imagine)?, *robot, settings.receding),
            );
            Wrapped::Repair(shielded(Boxed(repaired), robot, bound)?)
        }
    })
}

/// The example's shield around `policy`, told the disturbance bound.
fn shielded<P: Policy>(
    policy: P,
    robot: &DoubleIntegrator,
    disturbance: f64,
) -> Result<Box<Shielded<P>>, Refusal> {
    let mut shield: Box<Shielded<P>> = Box::new(Shield::with_capacity(policy, *robot));
    shield.set_disturbance(disturbance).map_err(refused)?;
    Ok(shield)
}
