//! The robot a scenario describes and the signal its specs are written over: the six
//! channels, the boxes (the workspace and the regions), and the `[dynamics]` table. Below
//! [`scenario`](super::scenario) and [`micp`](super::micp), which both build on it: the
//! compiler needs the robot, not the scenario file.

use std::fmt;

use pastel_rt::dynamics::{DoubleIntegrator, linear_step};
use pastel_stl::Formula;
use serde::Deserialize;

use crate::Error;

/// The signal every spec is written over: state, then action, one sample per time step.
pub const CHANNELS: [&str; 6] = ["x", "y", "vx", "vy", "ux", "uy"];

/// Node capacity of the formulas a scenario compiles.
pub const FORMULA_CAPACITY: usize = 256;

/// A formula parsed against [`CHANNELS`].
pub type SpecFormula = Formula<FORMULA_CAPACITY>;

/// Largest `dynamics.horizon`: trajectories of at most 1,001 samples (far past what the MILP
/// solver can handle; it keeps every size computed from it small, even with a 32-bit `usize`).
pub const MAX_HORIZON: u32 = 1000;

/// Largest magnitude of a coordinate, speed, acceleration, gap or margin. Big-M constants are
/// computed from these bounds; beyond this they would swamp the solver's tolerances.
pub const MAX_MAGNITUDE: f64 = 1e6;

/// An axis-aligned box `[x0, x1] × [y0, y1]`.
#[derive(Clone, Copy, Debug, PartialEq, Deserialize)]
#[serde(from = "[f64; 4]")]
pub struct Region {
    /// Left edge.
    pub x0: f64,
    /// Right edge.
    pub x1: f64,
    /// Bottom edge.
    pub y0: f64,
    /// Top edge.
    pub y1: f64,
}

impl From<[f64; 4]> for Region {
    fn from([x0, x1, y0, y1]: [f64; 4]) -> Self {
        Region { x0, x1, y0, y1 }
    }
}

impl fmt::Display for Region {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "[{:?}, {:?}, {:?}, {:?}]",
            self.x0, self.x1, self.y0, self.y1
        )
    }
}

impl Region {
    /// Whether `(x, y)` lies in the closed box.
    pub fn contains(&self, x: f64, y: f64) -> bool {
        (self.x0..=self.x1).contains(&x) && (self.y0..=self.y1).contains(&y)
    }

    /// The box as an STL formula over `x` and `y`: four inequalities.
    pub fn formula(&self) -> String {
        format!(
            "x >= {} & x <= {} & y >= {} & y <= {}",
            self.x0, self.x1, self.y0, self.y1
        )
    }

    /// `field = [..]`: every edge finite and at most [`MAX_MAGNITUDE`], `x0 < x1`, `y0 < y1`.
    pub(crate) fn validate(&self, field: &str) -> Result<(), Error> {
        let edges = [self.x0, self.x1, self.y0, self.y1];
        if !edges
            .iter()
            .all(|e| e.is_finite() && e.abs() <= MAX_MAGNITUDE)
        {
            return Err(Error::scenario_value(
                field,
                self,
                format!("every edge must be finite and within ±{MAX_MAGNITUDE:e}"),
            ));
        }
        if !(self.x0 < self.x1 && self.y0 < self.y1) {
            return Err(Error::scenario_value(
                field,
                self,
                "the box is empty: need x0 < x1 and y0 < y1 ([x0, x1, y0, y1])",
            ));
        }
        Ok(())
    }

    pub(crate) fn area(&self) -> f64 {
        (self.x1 - self.x0) * (self.y1 - self.y0)
    }
}

/// The planar double integrator and its bounds.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Dynamics {
    /// Last time step: trajectories have `horizon + 1` samples (1..=[`MAX_HORIZON`]).
    pub horizon: u32,
    /// Bound on |vx| and |vy| (positive, at most [`MAX_MAGNITUDE`]).
    pub max_speed: f64,
    /// Bound on |ux| and |uy| (positive, at most [`MAX_MAGNITUDE`]).
    pub max_accel: f64,
    /// The workspace box.
    pub workspace: Region,
}

impl Dynamics {
    /// `[lo, hi]` of each channel of [`CHANNELS`].
    pub fn channel_bounds(&self) -> [(f64, f64); 6] {
        let w = self.workspace;
        let (v, u) = (self.max_speed, self.max_accel);
        [
            (w.x0, w.x1),
            (w.y0, w.y1),
            (-v, v),
            (-v, v),
            (-u, u),
            (-u, u),
        ]
    }

    /// One step, `p ← p + v`, `v ← v + u`: the runtime's `A·x + B·u`
    /// ([`pastel_rt::dynamics`], the one definition) with the double integrator's matrices.
    pub fn step(&self, state: [f64; 4], action: [f64; 2]) -> [f64; 4] {
        let (a, b) = DoubleIntegrator::double_integrator_matrices();
        linear_step(&a, &b, &state, &action)
    }

    /// The dynamics as rows over one sample's six channels `(x, y, vx, vy, ux, uy)`: each is
    /// `(i, terms)` with `state(t + 1)[i] = Σ coefficient · channel(t)` over the
    /// `(channel, coefficient)` terms, nonzero coefficients only, from the runtime's `A` and
    /// `B`. The MILP and the QP write their equality rows from these, in this order: per axis
    /// the position, then the velocity (x, vx, y, vy), the order the committed datasets were
    /// generated with; a solver's path depends on the order of its rows, so it is fixed.
    pub fn rows(&self) -> [(usize, Vec<(usize, f64)>); 4] {
        let (a, b) = DoubleIntegrator::double_integrator_matrices();
        [0, 2, 1, 3].map(|i| {
            let state = (0..4).map(|j| (j, a[(i, j)]));
            let action = (0..2).map(|k| (4 + k, b[(i, k)]));
            (i, state.chain(action).filter(|&(_, c)| c != 0.0).collect())
        })
    }

    /// The robot these fields describe, as the runtime's linear system (for rollouts through
    /// `pastel-rt`).
    ///
    /// # Errors
    /// [`Error::Scenario`] for fields [`Dynamics::validate`] refuses.
    pub fn system(&self) -> Result<DoubleIntegrator, Error> {
        self.validate()?;
        let w = self.workspace;
        DoubleIntegrator::double_integrator(
            [w.x0, w.x1, w.y0, w.y1],
            self.max_speed,
            self.max_accel,
        )
        .map_err(Error::Dynamics)
    }

    /// Checks the rules of each field (see the field docs).
    ///
    /// # Errors
    /// [`Error::Scenario`] naming the first field that breaks its rule.
    pub fn validate(&self) -> Result<(), Error> {
        if !(1..=MAX_HORIZON).contains(&self.horizon) {
            return Err(Error::scenario_value(
                "dynamics.horizon",
                self.horizon,
                format!("must be in 1..={MAX_HORIZON}"),
            ));
        }
        for (field, value) in [("max_speed", self.max_speed), ("max_accel", self.max_accel)] {
            if !(value.is_finite() && value > 0.0 && value <= MAX_MAGNITUDE) {
                return Err(Error::scenario_value(
                    format!("dynamics.{field}"),
                    format!("{value:?}"),
                    format!("must be finite, positive and at most {MAX_MAGNITUDE:e}"),
                ));
            }
        }
        self.workspace.validate("dynamics.workspace")
    }
}
