//! What the emulated check runs, shared word for word by the firmware and the host test
//! (`tests/mcu.rs` includes this file): the specs, the trajectories, the deep-nesting inputs,
//! the line format of the results, and the shielded flight both planners take. Only `core`,
//! `pastel-stl` and `pastel-rt`.

use core::fmt;
use core::ops::ControlFlow;

use pastel_rt::dynamics::DoubleIntegrator;
use pastel_rt::policy::Policy;
use pastel_rt::repair::{Budget, Receding};
use pastel_rt::rollout::rollout_with;
use pastel_rt::shield::Shield;
use pastel_rt::spec::Spec;
use pastel_stl::{ParseError, Verdict};

/// The planar robot's channels, in the order of `examples/data/phi2-trajectory.csv`.
pub const CHANNELS: [&str; WIDTH] = ["x", "y", "vx", "vy", "ux", "uy"];
/// Channels per sample.
pub const WIDTH: usize = 6;

/// The regions of `scenarios/paper.toml` as `let` definitions.
macro_rules! regions {
    () => {
        "let R1 = x >= 1 & x <= 3 & y >= 7 & y <= 9;
         let R2 = x >= 7 & x <= 9 & y >= 7 & y <= 9;
         let R3 = x >= 7 & x <= 9 & y >= 1 & y <= 3;
         let O1 = x >= 4 & x <= 6 & y >= 4 & y <= 6;
         "
    };
}

/// The paper's specifications (`docs/stl.md`), each with every region defined.
pub const SPECS: [(&str, &str); 3] = [
    (
        "phi1",
        concat!(
            regions!(),
            "(F[0,10] R1 | F[10,20] R2) & F[20,30] R3 & G[0,30] !O1"
        ),
    ),
    (
        "phi2",
        concat!(regions!(), "F[0,15] G[0,10] R1 & G[0,30] !O1"),
    ),
    ("phi3", concat!(regions!(), "F[0,15] (R1 & F[0,15] R2)")),
];

/// The longest trajectory, in samples.
pub const MAX_LEN: usize = 48;
/// Trajectories: the shipped φ2 example, a tour through R1, R2 and R3, three random walks.
pub const TRAJECTORIES: usize = 5;

/// The shipped trajectory that satisfies φ2 (31 samples).
const SHIPPED: &str = include_str!("../../examples/data/phi2-trajectory.csv");

/// A 32-bit linear congruential generator (Numerical Recipes' constants): the same numbers on
/// every machine.
struct Lcg(u32);

impl Lcg {
    fn next(&mut self) -> u32 {
        self.0 = self.0.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
        self.0
    }

    /// Uniform in [0, 1), a multiple of 2^-24: exact in `f32`.
    fn unit(&mut self) -> f32 {
        (self.next() >> 8) as f32 / 16_777_216.0
    }
}

/// Writes trajectory `k` (row-major, [`WIDTH`] channels) into `out`; returns its sample count.
///
/// # Panics
/// If `k >= TRAJECTORIES` or the shipped CSV is not numbers under the header `x,y,vx,vy,ux,uy`.
pub fn trajectory(k: usize, out: &mut [f32; MAX_LEN * WIDTH]) -> usize {
    match k {
        0 => {
            let mut lines = SHIPPED.lines();
            assert_eq!(lines.next(), Some("x,y,vx,vy,ux,uy"), "the CSV's header");
            let mut n = 0;
            for line in lines.filter(|l| !l.trim().is_empty()) {
                for (c, field) in line.split(',').enumerate() {
                    out[n * WIDTH + c] = field.trim().parse().expect("a number");
                }
                n += 1;
            }
            n
        }
        1 => {
            // R1's centre for t = 0..=10, along y = 8 to R2 by t = 16, down x = 8 to R3 by
            // t = 26, there until t = 30; every position jittered by up to ±0.25.
            let mut lcg = Lcg(7);
            let n = 31;
            for t in 0..n {
                let s = t as f32;
                let (x, y) = match t {
                    0..=10 => (2.0, 8.0),
                    11..=16 => (2.0 + (s - 10.0), 8.0),
                    17..=20 => (8.0, 8.0),
                    21..=26 => (8.0, 8.0 - (s - 20.0)),
                    _ => (8.0, 2.0),
                };
                out[t * WIDTH] = x + 0.5 * lcg.unit() - 0.25;
                out[t * WIDTH + 1] = y + 0.5 * lcg.unit() - 0.25;
            }
            derivatives(out, n);
            n
        }
        2..=4 => {
            // The double integrator of `scenarios/paper.toml` (dt = 1) under random controls:
            // |u| <= 0.5, |v| <= 1, positions kept in the workspace [0, 10]².
            let mut lcg = Lcg(1000 + k as u32);
            let (mut x, mut y) = (10.0 * lcg.unit(), 10.0 * lcg.unit());
            let (mut vx, mut vy) = (0.0_f32, 0.0_f32);
            for t in 0..MAX_LEN {
                let (ux, uy) = (lcg.unit() - 0.5, lcg.unit() - 0.5);
                out[t * WIDTH..(t + 1) * WIDTH].copy_from_slice(&[x, y, vx, vy, ux, uy]);
                x = (x + vx).clamp(0.0, 10.0);
                y = (y + vy).clamp(0.0, 10.0);
                vx = (vx + ux).clamp(-1.0, 1.0);
                vy = (vy + uy).clamp(-1.0, 1.0);
            }
            MAX_LEN
        }
        _ => panic!("no trajectory {k}"),
    }
}

/// Fills velocities and controls as forward differences (0 at the end): v from the positions,
/// then u from v.
fn derivatives(out: &mut [f32; MAX_LEN * WIDTH], n: usize) {
    for c in 2..WIDTH {
        for t in 0..n {
            out[t * WIDTH + c] = if t + 1 < n {
                out[(t + 1) * WIDTH + c - 2] - out[t * WIDTH + c - 2]
            } else {
                0.0
            };
        }
    }
}

/// Deep-nesting inputs: name, the text repeated before `x > 0`, the text repeated after.
pub const NESTINGS: [(&str, &str, &str); 4] = [
    ("parens", "(", ")"),
    ("not", "!", ""),
    ("always", "G[0,1] ", ""),
    ("implies", "x > 0 -> ", ""),
];

/// The depths tried for each of [`NESTINGS`]: the deepest accepted, one more, and far more.
/// Parentheses add no node, so 64 of them parse (the parser's depth, `MAX_NESTING`); each
/// operator adds one level to the tree, whose height (with the predicate) is also at most 64.
pub const fn depths(nesting: usize) -> [usize; 4] {
    if nesting == 0 {
        [1, 64, 65, FAR]
    } else {
        [1, 63, 64, FAR]
    }
}

/// Far past the limit (the host tests go to 100,000; RAM is short here).
const FAR: usize = 256;

/// Room for the longest nesting text: [`FAR`] levels of the longest prefix and suffix.
pub const NESTING_TEXT: usize = FAR * 9 + 5;

/// Writes nesting `i` at `depth` levels into `buf` and returns it as text.
///
/// # Panics
/// If `buf` is shorter than the text.
pub fn nesting(buf: &mut [u8], i: usize, depth: usize) -> &str {
    let (_, open, close) = NESTINGS[i];
    let mut n = 0;
    let mut put = |s: &str| {
        buf[n..n + s.len()].copy_from_slice(s.as_bytes());
        n += s.len();
    };
    for _ in 0..depth {
        put(open);
    }
    put("x > 0");
    for _ in 0..depth {
        put(close);
    }
    core::str::from_utf8(&buf[..n]).expect("ASCII")
}

/// One line of output per monitor step:
/// `push SPEC TRAJECTORY STEP LO HI T RHO` (`-` for no value yet), f32 as bit patterns.
pub struct PushLine {
    /// Index into [`SPECS`].
    pub spec: usize,
    /// Trajectory index.
    pub trajectory: usize,
    /// What the monitor returned.
    pub verdict: Verdict<f32>,
}

impl fmt::Display for PushLine {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let v = &self.verdict;
        write!(
            f,
            "push {} {} {} {:08x} {:08x} ",
            self.spec,
            self.trajectory,
            v.step,
            v.bounds.lo.to_bits(),
            v.bounds.hi.to_bits()
        )?;
        match v.robustness {
            Some((t, rho)) => write!(f, "{t} {:08x}", rho.to_bits()),
            None => f.write_str("- -"),
        }
    }
}

/// One line per offline value: `offline SPEC TRAJECTORY T RHO`.
pub struct OfflineLine {
    /// Index into [`SPECS`].
    pub spec: usize,
    /// Trajectory index.
    pub trajectory: usize,
    /// Time.
    pub t: usize,
    /// ρ(φ, t).
    pub rho: f32,
}

impl fmt::Display for OfflineLine {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let OfflineLine {
            spec,
            trajectory,
            t,
            rho,
        } = self;
        write!(f, "offline {spec} {trajectory} {t} {:08x}", rho.to_bits())
    }
}

/// One line per nesting parse: `nest NAME DEPTH ok NODES` or `nest NAME DEPTH err OFFSET KIND`.
pub struct NestLine<'a> {
    /// Index into [`NESTINGS`].
    pub nesting: usize,
    /// Levels.
    pub depth: usize,
    /// Node count, or the error.
    pub outcome: Result<usize, &'a ParseError>,
}

impl fmt::Display for NestLine<'_> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "nest {} {} ", NESTINGS[self.nesting].0, self.depth)?;
        match self.outcome {
            Ok(nodes) => write!(f, "ok {nodes}"),
            Err(e) => write!(f, "err {} {:?}", e.offset, e.kind),
        }
    }
}

/// The closed-loop rollouts: a tiny PASTEL (`tiny-rollout.pstw`, d = 4, one block,
/// deterministic weights, 31 steps, 32 spec tokens) plans each spec from this start for [`ROLLOUT_STEPS`]
/// steps through the paper's double integrator.
pub const ROLLOUT_START: [f64; 4] = [5.0, 1.0, 0.0, 0.0];
/// Steps of each rollout (the model's whole horizon).
pub const ROLLOUT_STEPS: usize = 30;

/// `rollout SPEC T UX UY` (the executed action, f64 bit patterns in hex).
pub struct RolloutLine {
    /// Index into [`SPECS`].
    pub spec: usize,
    /// Step.
    pub t: usize,
    /// The executed action.
    pub action: [f64; 2],
}

impl fmt::Display for RolloutLine {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "rollout {} {} {:016x} {:016x}",
            SPECS[self.spec].0,
            self.t,
            self.action[0].to_bits(),
            self.action[1].to_bits()
        )
    }
}

/// Guidance in the shielded rollouts: candidates per tick, their spread, the seed.
pub const GUIDANCE: (usize, f64, u64) = (2, 0.2, 1);
/// The shielded rollouts' capacities: spec nodes (φ1 with its regions has 30) and buffered
/// monitor scalars (φ1 needs 150).
pub const SHIELD_NODES: usize = 32;
/// See [`SHIELD_NODES`].
pub const SHIELD_BUFFER: usize = 256;

/// Repair's scratch on board, in values: `gradient::scratch_len` of the largest paper spec
/// (φ1 with its regions, 30 nodes) over the episode's 31 samples is 1,892 (`tests/mcu.rs`
/// checks that every spec fits).
pub const REPAIR_SCRATCH: usize = 1_920;

/// Repair's settings on board: the runtime's defaults with a quarter of the gradient steps
/// (50 per warm start at the first tick, 5 at each later one), so that QEMU, which emulates
/// in software every floating-point operation of a part without an FPU, flies the three
/// specs in seconds. The arithmetic is the same; only the budget is smaller.
pub fn receding() -> Receding {
    let defaults = Receding::default();
    Receding {
        first: Budget {
            iterations: defaults.first.iterations / 4,
            ..defaults.first
        },
        tick: Budget {
            iterations: defaults.tick.iterations / 4,
            ..defaults.tick
        },
        ..defaults
    }
}

/// A planner inside the shield, everything in `f32`, as both firmwares' planners fly.
pub type Guard<P> = Shield<P, SHIELD_NODES, SHIELD_BUFFER, f32>;

/// One closed-loop rollout of `spec` from [`ROLLOUT_START`] by the shielded planner, into
/// `states` and `actions`; returns which ticks the shield changed the planner's proposal at.
pub fn fly<P: Policy>(
    guard: &mut Guard<P>,
    robot: &DoubleIntegrator,
    spec: &Spec<SHIELD_NODES>,
    states: &mut [[f64; 4]; ROLLOUT_STEPS + 1],
    actions: &mut [[f64; 2]; ROLLOUT_STEPS],
) -> Result<[bool; ROLLOUT_STEPS], &'static str> {
    let mut changed = [false; ROLLOUT_STEPS];
    rollout_with(
        guard,
        robot,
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
    .map_err(|_| "rollout")?;
    Ok(changed)
}

/// `shielded PLANNER SPEC T UX UY CHANGED`: a tick of a shielded rollout (the planner inside
/// the shield, `guided` or `repaired`; the executed action as f64 bit patterns; whether the
/// shield changed the proposal).
pub struct ShieldedLine {
    /// The planner inside the shield.
    pub planner: &'static str,
    /// Index into [`SPECS`].
    pub spec: usize,
    /// Step.
    pub t: usize,
    /// The executed action.
    pub action: [f64; 2],
    /// Whether the shield intervened.
    pub changed: bool,
}

impl fmt::Display for ShieldedLine {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "shielded {} {} {} {:016x} {:016x} {}",
            self.planner,
            SPECS[self.spec].0,
            self.t,
            self.action[0].to_bits(),
            self.action[1].to_bits(),
            u8::from(self.changed)
        )
    }
}
