//! Mission guidance by imagined completions: at every tick, `K` candidate actions (the
//! policy's own and `K − 1` Gaussian perturbations of it) are each followed by the policy's own
//! greedy continuation to the horizon, imagined through the true dynamics, and scored by the
//! exact robustness of the whole spec on the executed past plus the imagined future; the best
//! is executed. The policy is asked `K × (H − t)` extra ticks at tick `t`: that is the price,
//! bounded and stated. Wrap the result in a [`Shield`](crate::shield::Shield) for the
//! guarantee; guidance only aims.
//!
//! A look-ahead is cheap to set up: the imagining planner's cache is synced with the acting
//! one's by the rows decoded since the last tick (not the whole prefix per candidate), and the
//! online monitor's run is copied, not its plan ([`Monitor::copy_run_from`]). [`LookAhead`]
//! reports the bytes each tick copied.

use core::ops::ControlFlow;

use pastel_stl::{
    DEFAULT_CAPACITY, Formula, Monitor, MonitorError, ParseError, Real, monitor::DEFAULT_BUFFER,
};

use crate::dynamics::DoubleIntegrator;
use crate::policy::{Backend, CopyFrom, Planner, Policy, PolicyError};
use crate::rollout::drive;
use crate::signal::{ACTION_DIM, CHANNELS, STATE_DIM, join};
use crate::spec::Spec;

/// Most samples of an episode guidance imagines (the horizon plus one): with
/// [`MAX_CANDIDATES`], the bound on a tick's work.
pub const MAX_SAMPLES: usize = 64;
/// Most candidates per tick: each costs up to a horizon of imagined ticks, so the work per
/// tick stays bounded.
pub const MAX_CANDIDATES: usize = 64;

/// Why guidance refused a call.
#[derive(Clone, Debug, PartialEq)]
#[non_exhaustive]
pub enum GuidanceError<E> {
    /// The spec's episode needs more than [`MAX_SAMPLES`] samples.
    Capacity,
    /// The spec has more nodes than guidance's capacity `N`.
    Spec(ParseError),
    /// More than [`MAX_CANDIDATES`] candidates per tick.
    TooManyCandidates,
    /// The spec's online monitor cannot be built (an unbounded operator, or too little
    /// buffer), or refused a sample.
    Monitor(MonitorError),
    /// `act` before `reset`, or past the horizon.
    NoEpisode,
    /// The policy refused.
    Policy(PolicyError<E>),
}

impl<E: core::fmt::Display> core::fmt::Display for GuidanceError<E> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            GuidanceError::Capacity => {
                write!(
                    f,
                    "guidance: the spec's episode needs more than {MAX_SAMPLES} samples"
                )
            }
            GuidanceError::Spec(e) => write!(f, "guidance: the spec does not fit: {e}"),
            GuidanceError::TooManyCandidates => {
                write!(f, "guidance: at most {MAX_CANDIDATES} candidates per tick")
            }
            GuidanceError::Monitor(e) => write!(f, "guidance: {e}"),
            GuidanceError::NoEpisode => f.write_str("guidance: no episode (reset first)"),
            GuidanceError::Policy(e) => e.fmt(f),
        }
    }
}

impl<E: core::error::Error + 'static> core::error::Error for GuidanceError<E> {
    fn source(&self) -> Option<&(dyn core::error::Error + 'static)> {
        match self {
            GuidanceError::Spec(e) => Some(e),
            GuidanceError::Monitor(e) => Some(e),
            GuidanceError::Policy(e) => Some(e),
            _ => None,
        }
    }
}

/// What guidance did at the last tick: its cost and its pick.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct LookAhead {
    /// Candidates imagined (0 with one candidate: no guidance).
    pub candidates: usize,
    /// Ticks the policy was asked in imagination, over all candidates (each up to three
    /// decoded tokens).
    pub imagined_ticks: usize,
    /// Bytes copied to set up the look-aheads: the cache rows and the monitor's run.
    pub bytes_copied: usize,
    /// The imagined robustness of the executed candidate, if one was scored.
    pub best: Option<f64>,
    /// Whether the policy's own action was scored without imagining it again: it continues
    /// the completion imagined for the action executed at the last tick.
    pub reused: bool,
}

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
///
/// `N` and `M` are the capacities of its copy of the spec and of the spec's online monitors
/// (formula nodes, buffered scalars): two monitors live inside, one for the executed run and
/// one to look ahead on. Both are loaded from the spec at every [`Policy::reset`], and
/// compute in `R` (`f32` on a microcontroller without a double-precision FPU); the imagined
/// dynamics and the perturbations are `f64`, a few operations per imagined tick beside the
/// decoder's.
pub struct Guided<
    B,
    const N: usize = DEFAULT_CAPACITY,
    const M: usize = DEFAULT_BUFFER,
    R: Real = f64,
> {
    main: Planner<B>,
    imagine: Planner<B>,
    /// Positions of `imagine`'s cache that equal `main`'s (rows `imagine` has not overwritten
    /// since its last copy: it only decodes after them).
    synced: usize,
    dynamics: DoubleIntegrator,
    candidates: usize,
    sigma: f64,
    seed: u64,
    rng: Gauss,
    /// This episode's spec (the monitors are compiled from it).
    formula: Formula<N>,
    /// The executed samples but the last.
    live: Monitor<R, N, M>,
    /// `live`'s run plus one candidate's imagined completion.
    ahead: Monitor<R, N, M>,
    /// The last tick's sample (state, then action): the robot may still report another action
    /// ([`Policy::executed`]), so it joins `live` at the next tick.
    pending: Option<[f64; CHANNELS]>,
    /// Samples of an episode: the spec's steps plus one.
    samples: usize,
    t: usize,
    episode: bool,
    last: Option<LookAhead>,
    /// The score of the last tick's executed candidate, while the robot executed it as chosen.
    carried: Option<f64>,
    /// A score that ends a tick's search (`+∞`: every candidate is imagined).
    enough: f64,
}

impl<B: CopyFrom> Guided<B> {
    /// Guidance with the default capacities: see [`Guided::with_capacity`].
    ///
    /// # Errors
    /// As [`Guided::with_capacity`].
    pub fn new(
        main: Planner<B>,
        imagine: Planner<B>,
        dynamics: DoubleIntegrator,
        candidates_sigma_seed: (usize, f64, u64),
    ) -> Result<Self, GuidanceError<B::Error>> {
        Self::with_capacity(main, imagine, dynamics, candidates_sigma_seed)
    }
}

impl<B: CopyFrom, const N: usize, const M: usize, R: Real> Guided<B, N, M, R> {
    /// Guidance over `main` (the planner that acts) and `imagine` (a second planner of the
    /// same model over its own cache, used for the look-aheads): `candidates` actions per tick
    /// (1 is no guidance), perturbed with standard deviation `sigma` (in the actions' units),
    /// from `seed`. The spec comes with each [`Policy::reset`]; its monitors need bounded
    /// operators (an unbounded one is [`GuidanceError::Monitor`] at `reset`).
    ///
    /// # Errors
    /// [`GuidanceError::TooManyCandidates`] past [`MAX_CANDIDATES`].
    pub fn with_capacity(
        main: Planner<B>,
        imagine: Planner<B>,
        dynamics: DoubleIntegrator,
        (candidates, sigma, seed): (usize, f64, u64),
    ) -> Result<Self, GuidanceError<B::Error>> {
        if candidates > MAX_CANDIDATES {
            return Err(GuidanceError::TooManyCandidates);
        }
        Ok(Guided {
            main,
            imagine,
            synced: 0,
            dynamics,
            candidates: candidates.max(1),
            sigma: if sigma.is_finite() { sigma.abs() } else { 0.0 },
            seed,
            rng: Gauss(seed),
            formula: Formula::empty(),
            live: Monitor::empty(),
            ahead: Monitor::empty(),
            pending: None,
            samples: 0,
            t: 0,
            episode: false,
            last: None,
            carried: None,
            enough: f64::INFINITY,
        })
    }

    /// The acting planner.
    pub fn planner(&self) -> &Planner<B> {
        &self.main
    }

    /// Stops a tick's search once a candidate's imagined robustness reaches `rho`: the
    /// candidates come in order (the policy's own first, its score usually carried over from
    /// the last tick), so a plan already predicted to satisfy the spec by `rho` costs no
    /// imagination at all. The default, `+∞` (also for NaN), imagines every candidate.
    pub fn set_enough(&mut self, rho: f64) {
        self.enough = if rho.is_nan() { f64::INFINITY } else { rho };
    }

    /// What the last tick's look-ahead cost and chose.
    pub fn last_look_ahead(&self) -> Option<LookAhead> {
        self.last
    }

    /// The robustness of the spec if `first` is executed at `state` (tick `t`) and the policy
    /// continues greedily to the end of the episode, imagined through the one closed loop
    /// ([`drive`]) on the look-ahead planner and monitor; `None` if the imagination failed
    /// (the candidate then loses). Counts its cost in `cost`.
    fn score(&mut self, state: [f64; 4], first: [f64; 2], cost: &mut LookAhead) -> Option<f64> {
        cost.candidates += 1;
        cost.bytes_copied += self
            .imagine
            .copy_episode_from(&self.main, self.synced)
            .ok()?;
        self.synced = self.main.backend().position();
        cost.bytes_copied += self.ahead.copy_run_from(&self.live).ok()?;
        let end = self.samples - 1;
        let mut imagined = Continued {
            planner: &mut self.imagine,
            first: Some(first.map(|v| v as f32)),
        };
        let ahead = &mut self.ahead;
        let (mut score, mut asked) = (None, 0);
        drive(
            &mut imagined,
            &self.dynamics,
            (self.t, state),
            end,
            |step, _| {
                asked += usize::from(step.proposed.is_some());
                match ahead.push(&join(&step.state, &step.action).map(R::from_f64)) {
                    Ok(verdict) if step.t == end => {
                        score = verdict
                            .robustness
                            .map(|(_, rho)| rho.to_f64())
                            .filter(|r| !r.is_nan());
                        ControlFlow::Continue(())
                    }
                    Ok(_) => ControlFlow::Continue(()),
                    Err(_) => ControlFlow::Break(()),
                }
            },
        )
        .ok()?;
        // The first action was the candidate's, not asked of the policy.
        cost.imagined_ticks += asked.saturating_sub(1);
        score
    }
}

/// The look-ahead planner continuing its copied episode: its first action is the candidate
/// (the state of this tick is decoded already), then it plans. Repair imagines the model's
/// completion with it too.
pub(crate) struct Continued<'p, B> {
    pub(crate) planner: &'p mut Planner<B>,
    pub(crate) first: Option<[f32; ACTION_DIM]>,
}

impl<B: Backend> Policy for Continued<'_, B> {
    type Error = PolicyError<B::Error>;

    fn reset<const N: usize>(&mut self, spec: &Spec<N>) -> Result<(), Self::Error> {
        self.first = None;
        self.planner.reset(spec)
    }

    fn act(&mut self, state: [f32; STATE_DIM]) -> Result<[f32; ACTION_DIM], Self::Error> {
        match self.first.take() {
            Some(first) => Ok(first),
            None => self.planner.act(state),
        }
    }

    fn executed(&mut self, action: [f32; ACTION_DIM]) -> Result<(), Self::Error> {
        self.planner.executed(action)
    }
}

impl<B: CopyFrom, const N: usize, const M: usize, R: Real> Policy for Guided<B, N, M, R> {
    type Error = GuidanceError<B::Error>;

    fn reset<const K: usize>(&mut self, spec: &Spec<K>) -> Result<(), Self::Error> {
        self.episode = false;
        self.main.reset(spec).map_err(GuidanceError::Policy)?;
        // This episode's spec, re-derived in place.
        if spec.samples() > MAX_SAMPLES {
            return Err(GuidanceError::Capacity);
        }
        self.formula
            .copy_from(spec.formula())
            .map_err(GuidanceError::Spec)?;
        self.live
            .load(&self.formula)
            .map_err(GuidanceError::Monitor)?;
        self.ahead
            .load(&self.formula)
            .map_err(GuidanceError::Monitor)?;
        self.samples = spec.samples();
        // The acting cache starts over: the look-ahead's shares nothing with it now.
        self.synced = 0;
        self.rng = Gauss(self.seed);
        self.pending = None;
        self.t = 0;
        self.last = None;
        self.carried = None;
        self.episode = true;
        Ok(())
    }

    fn act(&mut self, state: [f32; 4]) -> Result<[f32; 2], Self::Error> {
        if !self.episode || self.t + 1 >= self.samples {
            return Err(GuidanceError::NoEpisode);
        }
        let proposal = self.main.act(state).map_err(GuidanceError::Policy)?;
        // The last tick's sample is final now.
        if let Some(sample) = self.pending.take() {
            self.live
                .push(&sample.map(R::from_f64))
                .map_err(GuidanceError::Monitor)?;
        }
        let x = state.map(f64::from);
        let own = self.dynamics.clamp_action(&proposal.map(f64::from));
        let mut best: Option<([f64; 2], f64)> = None;
        let mut cost = LookAhead::default();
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
                // The policy's own action continues the completion imagined for the action
                // executed at the last tick (the same tokens in the same cache, the state it
                // led to up to the f32 rounding the robot reports): its score carries over.
                let carried = if k == 0 { self.carried.take() } else { None };
                cost.reused |= carried.is_some();
                let score = carried.or_else(|| self.score(x, candidate, &mut cost));
                if let Some(score) = score
                    && best.is_none_or(|(_, b)| score > b)
                {
                    best = Some((candidate, score));
                }
                if best.is_some_and(|(_, b)| b >= self.enough) {
                    break;
                }
            }
        }
        cost.best = best.map(|(_, score)| score);
        self.carried = cost.best;
        self.last = Some(cost);
        let chosen = best.map(|(c, _)| c).or(own).unwrap_or([0.0; 2]);
        let executed = chosen.map(|v| v as f32);
        self.main
            .executed(executed)
            .map_err(GuidanceError::Policy)?;
        self.pending = Some(join(&x, &chosen));
        self.t += 1;
        Ok(executed)
    }

    fn executed(&mut self, action: [f32; 2]) -> Result<(), Self::Error> {
        // What the robot did at the last tick (clamped, or shielded around this policy).
        self.main.executed(action).map_err(GuidanceError::Policy)?;
        if let Some(sample) = &mut self.pending {
            let action = action.map(f64::from);
            if sample[STATE_DIM..] != action {
                // Not the imagined candidate: its completion no longer applies.
                self.carried = None;
            }
            sample[STATE_DIM..].copy_from_slice(&action);
        }
        Ok(())
    }
}
