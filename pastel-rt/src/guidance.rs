//! Mission guidance by imagined completions: at every tick, `K` candidate actions (the
//! policy's own and `K − 1` Gaussian perturbations of it) are each followed by the policy's own
//! greedy continuation to the horizon, imagined on a copy of its KV cache through the true
//! dynamics, and scored by the exact robustness of the whole spec on the executed past plus the
//! imagined future; the best is executed. The policy is asked `K × (H − t)` extra ticks at tick
//! `t`: that is the price, bounded and stated. Wrap the result in a
//! [`Shield`](crate::shield::Shield) for the guarantee; guidance only aims.

use pastel_stl::{Formula, Trace, robustness};

use crate::dynamics::DoubleIntegrator;
use crate::policy::{ACTION_DIM, CopyFrom, Planner, Policy, PolicyError, STATE_DIM, SpecTokens};

/// Most samples of an episode the guidance keeps (the horizon plus one).
pub const MAX_SAMPLES: usize = 64;
/// Most candidates per tick: each costs up to a horizon of imagined ticks, so the work per
/// tick stays bounded.
pub const MAX_CANDIDATES: usize = 64;
/// Numbers per sample: the state, then the action.
const WIDTH: usize = STATE_DIM + ACTION_DIM;

/// Why guidance refused a call.
#[derive(Clone, Debug, PartialEq)]
#[non_exhaustive]
pub enum GuidanceError<E> {
    /// The spec's horizon needs more than [`MAX_SAMPLES`] samples, or the robustness scratch
    /// is shorter than `robustness::scratch_len` of the spec over them.
    Capacity,
    /// More than [`MAX_CANDIDATES`] candidates per tick.
    TooManyCandidates,
    /// `act` before `reset`, or past the horizon.
    NoEpisode,
    /// The policy refused.
    Policy(PolicyError<E>),
}

impl<E: core::fmt::Display> core::fmt::Display for GuidanceError<E> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            GuidanceError::Capacity => write!(
                f,
                "guidance: the spec needs more than {MAX_SAMPLES} samples or more robustness \
                 scratch than given"
            ),
            GuidanceError::TooManyCandidates => {
                write!(f, "guidance: at most {MAX_CANDIDATES} candidates per tick")
            }
            GuidanceError::NoEpisode => f.write_str("guidance: no episode (reset first)"),
            GuidanceError::Policy(e) => e.fmt(f),
        }
    }
}

impl<E: core::fmt::Debug + core::fmt::Display> core::error::Error for GuidanceError<E> {}

/// SplitMix64 and Box–Muller: seeded Gaussian perturbations, no_std.
#[derive(Clone, Copy, Debug)]
struct Gauss(u64);

impl Gauss {
    fn unit(&mut self) -> f64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^= z >> 31;
        ((z >> 11) as f64 + 0.5) / (1u64 << 53) as f64
    }

    fn normal(&mut self) -> f64 {
        let (u, v) = (self.unit(), self.unit());
        libm::sqrt(-2.0 * libm::log(u)) * libm::cos(core::f64::consts::TAU * v)
    }
}

/// A planner guided toward the mission by imagined completions.
pub struct Guided<'f, 's, B, const N: usize> {
    main: Planner<B>,
    imagine: Planner<B>,
    formula: &'f Formula<N>,
    dynamics: DoubleIntegrator,
    scratch: &'s mut [f64],
    candidates: usize,
    sigma: f64,
    seed: u64,
    rng: Gauss,
    /// The executed samples so far (state, then the action taken there), row-major.
    past: [f64; MAX_SAMPLES * WIDTH],
    /// Samples of an episode: the spec's horizon plus one.
    samples: usize,
    t: usize,
    episode: bool,
}

impl<'f, 's, B: CopyFrom, const N: usize> Guided<'f, 's, B, N> {
    /// Guidance for `formula` over `main` (the planner that acts) and `imagine` (a second
    /// planner of the same model over its own cache, used for the look-aheads): `candidates`
    /// actions per tick (1 is no guidance), perturbed with standard deviation `sigma` (in the
    /// actions' units), from `seed`. `scratch` is the robustness evaluator's
    /// (`pastel_stl::robustness::scratch_len(formula, horizon + 1)` values).
    ///
    /// # Errors
    /// [`GuidanceError::Capacity`] if the spec's horizon or the scratch do not fit,
    /// [`GuidanceError::TooManyCandidates`] past [`MAX_CANDIDATES`].
    pub fn new(
        main: Planner<B>,
        imagine: Planner<B>,
        formula: &'f Formula<N>,
        dynamics: DoubleIntegrator,
        scratch: &'s mut [f64],
        (candidates, sigma, seed): (usize, f64, u64),
    ) -> Result<Self, GuidanceError<B::Error>> {
        let samples = formula.horizon(formula.root()) as usize + 1;
        if samples > MAX_SAMPLES || scratch.len() < robustness::scratch_len(formula, samples) {
            return Err(GuidanceError::Capacity);
        }
        if candidates > MAX_CANDIDATES {
            return Err(GuidanceError::TooManyCandidates);
        }
        Ok(Guided {
            main,
            imagine,
            formula,
            dynamics,
            scratch,
            candidates: candidates.max(1),
            sigma: if sigma.is_finite() { sigma.abs() } else { 0.0 },
            seed,
            rng: Gauss(seed),
            past: [0.0; MAX_SAMPLES * WIDTH],
            samples,
            t: 0,
            episode: false,
        })
    }

    /// The acting planner.
    pub fn planner(&self) -> &Planner<B> {
        &self.main
    }

    /// The robustness of the spec if `first` is executed at `state` (tick `t`) and the policy
    /// continues greedily to the horizon, imagined on the look-ahead planner; `None` if the
    /// imagination failed (the candidate then loses).
    fn score(&mut self, state: [f64; 4], first: [f64; 2]) -> Option<f64> {
        let mut trace = self.past;
        self.imagine.copy_episode_from(&self.main).ok()?;
        self.imagine.executed(first.map(|v| v as f32)).ok()?;
        let mut x = state;
        let mut u = first;
        for tau in self.t..self.samples {
            let row = &mut trace[tau * WIDTH..(tau + 1) * WIDTH];
            row[..STATE_DIM].copy_from_slice(&x);
            row[STATE_DIM..].copy_from_slice(&u);
            if tau + 1 == self.samples {
                break;
            }
            x = self.dynamics.step(&x, &u);
            if tau + 2 == self.samples {
                u = [0.0; 2];
                continue;
            }
            let planned = self.imagine.act(x.map(|v| v as f32)).ok()?;
            u = self
                .dynamics
                .clamp_action(&planned.map(f64::from))
                .unwrap_or([0.0; 2]);
            self.imagine.executed(u.map(|v| v as f32)).ok()?;
        }
        let trace = Trace::new(&trace[..self.samples * WIDTH], WIDTH).ok()?;
        let rho = robustness::evaluate(self.formula, &trace, self.scratch).ok()?;
        rho.first().copied().filter(|r| !r.is_nan())
    }
}

impl<B: CopyFrom, const N: usize> Policy for Guided<'_, '_, B, N> {
    type Error = GuidanceError<B::Error>;

    fn reset(&mut self, spec: &SpecTokens) -> Result<(), Self::Error> {
        self.episode = false;
        self.main.reset(spec).map_err(GuidanceError::Policy)?;
        self.rng = Gauss(self.seed);
        self.past = [0.0; MAX_SAMPLES * WIDTH];
        self.t = 0;
        self.episode = true;
        Ok(())
    }

    fn act(&mut self, state: [f32; 4]) -> Result<[f32; 2], Self::Error> {
        if !self.episode || self.t + 1 >= self.samples {
            return Err(GuidanceError::NoEpisode);
        }
        let proposal = self.main.act(state).map_err(GuidanceError::Policy)?;
        let x = state.map(f64::from);
        let own = self.dynamics.clamp_action(&proposal.map(f64::from));
        let mut best: Option<([f64; 2], f64)> = None;
        if self.candidates > 1 {
            let centre = own.unwrap_or([0.0; 2]);
            for k in 0..self.candidates {
                let candidate = if k == 0 {
                    centre
                } else {
                    let noisy = [
                        centre[0] + self.sigma * self.rng.normal(),
                        centre[1] + self.sigma * self.rng.normal(),
                    ];
                    self.dynamics.clamp_action(&noisy).unwrap_or(centre)
                };
                let candidate = candidate.map(|v| f64::from(v as f32));
                if let Some(score) = self.score(x, candidate)
                    && best.is_none_or(|(_, b)| score > b)
                {
                    best = Some((candidate, score));
                }
            }
        }
        let chosen = best.map(|(c, _)| c).or(own).unwrap_or([0.0; 2]);
        let executed = chosen.map(|v| v as f32);
        self.main
            .executed(executed)
            .map_err(GuidanceError::Policy)?;
        let row = &mut self.past[self.t * WIDTH..(self.t + 1) * WIDTH];
        row[..STATE_DIM].copy_from_slice(&x);
        row[STATE_DIM..].copy_from_slice(&chosen);
        self.t += 1;
        Ok(executed)
    }

    fn executed(&mut self, action: [f32; 2]) -> Result<(), Self::Error> {
        // What the robot did at the last tick (clamped, or shielded around this policy).
        if self.t > 0 {
            let row = &mut self.past[(self.t - 1) * WIDTH..self.t * WIDTH];
            row[STATE_DIM..].copy_from_slice(&action.map(f64::from));
        }
        self.main.executed(action).map_err(GuidanceError::Policy)
    }
}
