//! The one definition of the signal a spec is judged on, shared by the shield, the monitors,
//! the judge, guidance's imagination and the dataset's MILP.
//!
//! An episode of `T` ticks has states `s_0 ..= s_T` and actions `a_0 .. a_{T-1}`; `a_t` is the
//! action executed at `s_t`. Sample `t` is `(x, y, vx, vy, ux, uy)` = `(s_t, a_t)` for
//! `t < T`. **At the last sample no action is taken: its action channels read zero**
//! ([`LAST_ACTION`]), so `G[0,T] (ux <= 0.3)` and `F[T,T] (ux >= 0.1)` are judged on
//! `(s_T, 0, 0)`: the second one is unsatisfiable, and the shield keeps the first at `s_T`
//! with the action channels zero, as everywhere else it checks.
//!
//! ```
//! use pastel_rt::signal::{sample, LAST_ACTION};
//!
//! let states = [[0.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.5, 0.0]];
//! let actions = [[0.5, 0.0]];
//! assert_eq!(sample(&states, &actions, 0), Some([0.0, 0.0, 0.0, 0.0, 0.5, 0.0]));
//! assert_eq!(sample(&states, &actions, 1), Some([0.0, 0.0, 0.5, 0.0, LAST_ACTION[0], LAST_ACTION[1]]));
//! assert_eq!(sample(&states, &actions, 2), None);
//! ```

/// Numbers in a state `(x, y, vx, vy)`.
pub const STATE_DIM: usize = 4;
/// Numbers in an action `(ux, uy)`.
pub const ACTION_DIM: usize = 2;
/// Signal channels a spec's predicates read: the state's, then the action's.
pub const CHANNELS: usize = STATE_DIM + ACTION_DIM;
/// Their names in spec text, in channel order (as `pastel_stl::Formula::parse` takes them).
pub const CHANNEL_NAMES: [&str; CHANNELS] = ["x", "y", "vx", "vy", "ux", "uy"];
/// What the action channels read at the last sample `s_T`, where no action is taken.
pub const LAST_ACTION: [f64; ACTION_DIM] = [0.0; ACTION_DIM];

/// Sample `(s, a)` as the spec's channels.
#[inline]
pub fn join(state: &[f64; STATE_DIM], action: &[f64; ACTION_DIM]) -> [f64; CHANNELS] {
    [state[0], state[1], state[2], state[3], action[0], action[1]]
}

/// Sample `t` of the trajectory `states` (`T + 1` of them) and `actions` (`T`): the action
/// channels of the last sample are [`LAST_ACTION`]. `None` past the last sample, or for
/// buffers that are not one state longer than the actions.
pub fn sample(
    states: &[[f64; STATE_DIM]],
    actions: &[[f64; ACTION_DIM]],
    t: usize,
) -> Option<[f64; CHANNELS]> {
    if states.len() != actions.len() + 1 {
        return None;
    }
    let state = states.get(t)?;
    Some(join(state, actions.get(t).unwrap_or(&LAST_ACTION)))
}

/// The whole trajectory as row-major samples in `out` (at least `CHANNELS × states.len()`
/// values), by [`sample`]'s rule; returns the written prefix, or `None` for mismatched
/// buffers.
pub fn write<'o>(
    states: &[[f64; STATE_DIM]],
    actions: &[[f64; ACTION_DIM]],
    out: &'o mut [f64],
) -> Option<&'o [f64]> {
    let len = states.len().checked_mul(CHANNELS)?;
    let out = out.get_mut(..len)?;
    for (t, row) in out.chunks_exact_mut(CHANNELS).enumerate() {
        row.copy_from_slice(&sample(states, actions, t)?);
    }
    Some(out)
}
