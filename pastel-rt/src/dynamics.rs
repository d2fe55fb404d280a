//! The robot: a discrete linear system `x' = A·x + B·u` with a box on the state and on the
//! actuators, in `nalgebra` fixed-size matrices (no_std, no heap).
//!
//! This is the one definition of the dynamics: the dataset generator integrates its expert's
//! actions with [`LinearDynamics::step`] and writes its MILP's and QP's dynamics rows from
//! [`LinearDynamics::a`] and [`LinearDynamics::b`]; the rollout executes the planner's actions
//! with the same `step`. The paper's planar double integrator is one instance
//! ([`LinearDynamics::double_integrator`]); any other linear robot plugs in with
//! [`LinearDynamics::new`].
//!
//! ```
//! use pastel_rt::dynamics::LinearDynamics;
//!
//! // The paper's robot: p ← p + v, v ← v + u, |v| ≤ 1, |u| ≤ 0.5 in a 10 × 10 workspace.
//! let robot = LinearDynamics::double_integrator([0.0, 10.0, 0.0, 10.0], 1.0, 0.5).unwrap();
//! let next = robot.step(&[1.0, 2.0, 0.5, 0.0], &[0.25, -0.5]);
//! assert_eq!(next, [1.5, 2.0, 0.75, -0.5]);
//! // What the actuators can do: a request past their box is clamped, NaN refused.
//! assert_eq!(robot.clamp_action(&[0.9, -0.1]), Some([0.5, -0.1]));
//! assert_eq!(robot.clamp_action(&[f64::NAN, 0.0]), None);
//! ```

use nalgebra::{SMatrix, SVector};

/// A closed interval `[lo, hi]` of one state or actuator channel.
pub type Bound = (f64, f64);

/// Why a system was refused.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[non_exhaustive]
pub enum DynamicsError {
    /// An entry of `A` or `B` is NaN or infinite.
    NonFiniteMatrix,
    /// A bound is NaN or infinite, or has `lo > hi`: the channel's index (states first, then
    /// actuators).
    BadBound {
        /// State channels are `0..N`, actuator channels `N..N + M`.
        channel: usize,
    },
}

impl core::fmt::Display for DynamicsError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            DynamicsError::NonFiniteMatrix => f.write_str("an entry of A or B is not finite"),
            DynamicsError::BadBound { channel } => write!(
                f,
                "the bound of channel {channel} (states first, then actuators) must be finite \
                 with lo <= hi"
            ),
        }
    }
}

impl core::error::Error for DynamicsError {}

/// `x' = A·x + B·u`, `N` states, `M` actuators, with a box on each.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LinearDynamics<const N: usize, const M: usize> {
    a: SMatrix<f64, N, N>,
    b: SMatrix<f64, N, M>,
    state_bounds: [Bound; N],
    action_bounds: [Bound; M],
}

/// The paper's robot: state `(x, y, vx, vy)`, action `(ux, uy)`.
pub type DoubleIntegrator = LinearDynamics<4, 2>;

impl<const N: usize, const M: usize> LinearDynamics<N, M> {
    /// The system `x' = A·x + B·u`; `state_bounds` is the safe set a trajectory must stay in,
    /// `action_bounds` what the actuators can do.
    ///
    /// # Errors
    /// [`DynamicsError`] for a non-finite matrix entry or bound, or a bound with `lo > hi`.
    pub fn new(
        a: SMatrix<f64, N, N>,
        b: SMatrix<f64, N, M>,
        state_bounds: [Bound; N],
        action_bounds: [Bound; M],
    ) -> Result<Self, DynamicsError> {
        if !(a.iter().all(|v| v.is_finite()) && b.iter().all(|v| v.is_finite())) {
            return Err(DynamicsError::NonFiniteMatrix);
        }
        let sound = |&(lo, hi): &Bound| lo.is_finite() && hi.is_finite() && lo <= hi;
        if let Some(channel) = state_bounds
            .iter()
            .chain(&action_bounds)
            .position(|b| !sound(b))
        {
            return Err(DynamicsError::BadBound { channel });
        }
        Ok(LinearDynamics {
            a,
            b,
            state_bounds,
            action_bounds,
        })
    }

    /// `A`.
    pub fn a(&self) -> &SMatrix<f64, N, N> {
        &self.a
    }

    /// `B`.
    pub fn b(&self) -> &SMatrix<f64, N, M> {
        &self.b
    }

    /// `[lo, hi]` of each state channel.
    pub fn state_bounds(&self) -> &[Bound; N] {
        &self.state_bounds
    }

    /// `[lo, hi]` of each actuator channel.
    pub fn action_bounds(&self) -> &[Bound; M] {
        &self.action_bounds
    }

    /// One step, `A·x + B·u` ([`linear_step`]), for any values (NaN in, NaN out: the caller
    /// checks).
    pub fn step(&self, state: &[f64; N], action: &[f64; M]) -> [f64; N] {
        linear_step(&self.a, &self.b, state, action)
    }

    /// `action` clamped into the actuator box, or `None` if a component is NaN or infinite
    /// (there is no sensible action to execute then; the caller decides).
    pub fn clamp_action(&self, action: &[f64; M]) -> Option<[f64; M]> {
        if !action.iter().all(|v| v.is_finite()) {
            return None;
        }
        let mut out = *action;
        for (v, &(lo, hi)) in out.iter_mut().zip(&self.action_bounds) {
            *v = v.clamp(lo, hi);
        }
        Some(out)
    }

    /// Whether every component of `state` is finite and within its bound.
    pub fn state_within(&self, state: &[f64; N]) -> bool {
        within(state, &self.state_bounds)
    }

    /// Whether every component of `action` is finite and within its bound.
    pub fn action_within(&self, action: &[f64; M]) -> bool {
        within(action, &self.action_bounds)
    }
}

/// `A·x + B·u`: the one definition of a step, which [`LinearDynamics::step`] and the dataset
/// generator (whose scenario fields need no bounds to step) both call.
pub fn linear_step<const N: usize, const M: usize>(
    a: &SMatrix<f64, N, N>,
    b: &SMatrix<f64, N, M>,
    state: &[f64; N],
    action: &[f64; M],
) -> [f64; N] {
    let next = a * SVector::from(*state) + b * SVector::from(*action);
    next.into()
}

fn within(values: &[f64], bounds: &[Bound]) -> bool {
    values
        .iter()
        .zip(bounds)
        .all(|(v, &(lo, hi))| v.is_finite() && (lo..=hi).contains(v))
}

impl DoubleIntegrator {
    /// The planar double integrator with `dt = 1`: `p ← p + v`, `v ← v + u`, positions in
    /// `workspace = [x0, x1, y0, y1]`, `|vx|, |vy| ≤ max_speed`, `|ux|, |uy| ≤ max_accel`.
    ///
    /// # Errors
    /// [`DynamicsError::BadBound`] for a non-finite or empty workspace edge pair or a negative
    /// or non-finite speed or acceleration bound.
    pub fn double_integrator(
        workspace: [f64; 4],
        max_speed: f64,
        max_accel: f64,
    ) -> Result<Self, DynamicsError> {
        let (a, b) = Self::double_integrator_matrices();
        let [x0, x1, y0, y1] = workspace;
        let (v, u) = (max_speed, max_accel);
        Self::new(
            a,
            b,
            [(x0, x1), (y0, y1), (-v, v), (-v, v)],
            [(-u, u), (-u, u)],
        )
    }

    /// `A` and `B` of the planar double integrator with `dt = 1` (state `(x, y, vx, vy)`,
    /// action `(ux, uy)`): what the generator's MILP and QP write as their dynamics rows.
    pub fn double_integrator_matrices() -> (SMatrix<f64, 4, 4>, SMatrix<f64, 4, 2>) {
        #[rustfmt::skip]
        let a = SMatrix::<f64, 4, 4>::new(
            1.0, 0.0, 1.0, 0.0,
            0.0, 1.0, 0.0, 1.0,
            0.0, 0.0, 1.0, 0.0,
            0.0, 0.0, 0.0, 1.0,
        );
        #[rustfmt::skip]
        let b = SMatrix::<f64, 4, 2>::new(
            0.0, 0.0,
            0.0, 0.0,
            1.0, 0.0,
            0.0, 1.0,
        );
        (a, b)
    }

    /// The six channels the spec's predicates read, `(x, y, vx, vy, ux, uy)`, with their
    /// bounds: what the spec tokenizer's [`Scale`](pastel_stl::tokens::Scale) normalises by.
    pub fn channel_bounds(&self) -> [Bound; 6] {
        let (s, u) = (self.state_bounds, self.action_bounds);
        [s[0], s[1], s[2], s[3], u[0], u[1]]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn paper() -> DoubleIntegrator {
        LinearDynamics::double_integrator([0.0, 10.0, 0.0, 10.0], 1.0, 0.5).unwrap()
    }

    #[test]
    fn the_double_integrator_steps_exactly_as_p_plus_v_and_v_plus_u() {
        let robot = paper();
        // Values whose sums round: the matrix product adds the same two terms in f64.
        for (s, u) in [
            ([0.1, 0.2, 0.3, -0.7], [0.123_456_789, -0.5]),
            ([9.999, 1e-9, -1.0, 1.0], [0.5, 0.5]),
            ([3.0, 7.0, 0.0, 0.0], [0.0, 0.0]),
        ] {
            let expected = [s[0] + s[2], s[1] + s[3], s[2] + u[0], s[3] + u[1]];
            assert_eq!(robot.step(&s, &u), expected);
        }
        assert_eq!(
            robot.channel_bounds(),
            [
                (0.0, 10.0),
                (0.0, 10.0),
                (-1.0, 1.0),
                (-1.0, 1.0),
                (-0.5, 0.5),
                (-0.5, 0.5)
            ]
        );
    }

    #[test]
    fn bad_systems_are_refused_naming_the_channel() {
        assert_eq!(
            LinearDynamics::double_integrator([0.0, f64::NAN, 0.0, 1.0], 1.0, 0.5),
            Err(DynamicsError::BadBound { channel: 0 })
        );
        assert_eq!(
            LinearDynamics::double_integrator([0.0, 1.0, 0.0, 1.0], -1.0, 0.5),
            Err(DynamicsError::BadBound { channel: 2 })
        );
        assert_eq!(
            LinearDynamics::double_integrator([0.0, 1.0, 0.0, 1.0], 1.0, f64::INFINITY),
            Err(DynamicsError::BadBound { channel: 4 })
        );
        let mut a = SMatrix::<f64, 1, 1>::identity();
        a[(0, 0)] = f64::NAN;
        let b = SMatrix::<f64, 1, 1>::identity();
        assert_eq!(
            LinearDynamics::new(a, b, [(0.0, 1.0)], [(0.0, 1.0)]),
            Err(DynamicsError::NonFiniteMatrix)
        );
        assert!(
            !DynamicsError::BadBound { channel: 3 }
                .to_string()
                .is_empty()
        );
    }

    #[test]
    fn actions_are_clamped_and_states_checked() {
        let robot = paper();
        assert_eq!(robot.clamp_action(&[-7.0, 0.25]), Some([-0.5, 0.25]));
        assert_eq!(robot.clamp_action(&[0.0, f64::INFINITY]), None);
        assert!(robot.action_within(&[0.5, -0.5]));
        assert!(!robot.action_within(&[0.50001, 0.0]));
        assert!(robot.state_within(&[0.0, 10.0, 1.0, -1.0]));
        assert!(!robot.state_within(&[0.0, 10.0, 1.0, f64::NAN]));
        assert!(!robot.state_within(&[-0.1, 5.0, 0.0, 0.0]));
    }

    #[test]
    fn another_linear_robot_plugs_in() {
        // A damped 1-D cart, dt = 0.1: x' = x + 0.1 v, v' = 0.9 v + 0.1 u.
        let a = SMatrix::<f64, 2, 2>::new(1.0, 0.1, 0.0, 0.9);
        let b = SMatrix::<f64, 2, 1>::new(0.0, 0.1);
        let cart = LinearDynamics::new(a, b, [(-1.0, 1.0), (-2.0, 2.0)], [(-1.0, 1.0)]).unwrap();
        let next = cart.step(&[0.5, 1.0], &[1.0]);
        assert!((next[0] - 0.6).abs() < 1e-12 && (next[1] - 1.0).abs() < 1e-12);
    }
}
