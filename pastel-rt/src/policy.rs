//! What a controller calls every tick: [`Policy::reset`] with a spec, then [`Policy::act`]
//! with the measured state for the next action, and [`Policy::executed`] with what the
//! actuators really did.
//!
//! [`Planner`] is the policy of a trained PASTEL or PACT model over any [`Backend`] that
//! decodes one token at a time: [`Native`] (this crate's decoder, no_std, no heap),
//! [`Tract`](tract::Tract) (feature `tract`) and [`Ort`](ort::Ort) (feature `ort`, ONNX
//! Runtime loaded at run time) over the exported ONNX files. The token protocol lives in
//! `Planner` once, so the three backends cannot disagree on it: per timestep PASTEL reads
//! `[spec, s_t, a_t]` and PACT `[s_t, a_t]`; the action is read at `s_t`, and `a_t` is the
//! *executed* action, decoded lazily at the next `act` (so a clamp or a shield between the
//! model and the actuators is what the model sees, as in training's closed-loop evaluation).
//!
//! ```
//! use pastel_rt::dynamics::DoubleIntegrator;
//! use pastel_rt::policy::{Native, Planner, Policy};
//! use pastel_rt::spec::Spec;
//! use pastel_rt::weights::{AlignedBytes, Weights};
//! use pastel_rt::KvCache;
//! # let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../models/pastel.pstw");
//! let file = AlignedBytes::new(&std::fs::read(path).unwrap()); // models/pastel.pstw
//! let weights = Weights::parse(file.as_bytes()).unwrap();
//! let mut storage = vec![0.0_f32; KvCache::required_len(weights.header())];
//! let robot = DoubleIntegrator::double_integrator([0.0, 10.0, 0.0, 10.0], 1.0, 0.5).unwrap();
//! let mut policy = Planner::new(Native::new(weights, &mut storage).unwrap(), &robot, 30).unwrap();
//!
//! let spec: Spec = Spec::parse("F[0,15] (x >= 1 & x <= 3 & y >= 7 & y <= 9)", 30).unwrap();
//! policy.reset(&spec).unwrap();
//! let action = policy.act([5.0, 1.0, 0.0, 0.0]).unwrap();
//! policy.executed(action.map(|u| u.clamp(-0.5, 0.5))).unwrap();
//! // A NaN state is refused and changes nothing.
//! assert!(policy.act([f32::NAN, 1.0, 0.0, 0.0]).is_err());
//! assert!(policy.act([5.0, 1.0, 0.0, 0.5]).is_ok());
//! ```

use pastel_stl::tokens::Scale;

use crate::decoder::{Prediction, Token};
use crate::dynamics::DoubleIntegrator;
use crate::spec::Spec;
use crate::weights::ModelKind;

mod native;
#[cfg(any(feature = "tract", feature = "ort"))]
mod onnx;
#[cfg(feature = "ort")]
pub mod ort;
#[cfg(feature = "tract")]
pub mod tract;

pub use native::{Native, NativeError};
#[cfg(any(feature = "tract", feature = "ort"))]
pub use onnx::{Graphs, OnnxBackend, OnnxError};

pub use crate::signal::{ACTION_DIM, CHANNEL_NAMES, CHANNELS, STATE_DIM};
pub use crate::spec::SpecTokens;

/// A closed-loop controller: a spec, then one action per measured state.
pub trait Policy {
    /// Why a call was refused.
    type Error: core::fmt::Debug + core::fmt::Display;

    /// Starts a new episode of `spec.steps()` ticks that must satisfy `spec`. Everything a
    /// policy knows of the spec comes from here: a wrapper (a shield, guidance) re-derives
    /// what it enforces or aims at, so a reset with another spec is about that spec only.
    ///
    /// # Errors
    /// The policy cannot plan for this spec (empty, too long, or its backend failed).
    fn reset<const N: usize>(&mut self, spec: &Spec<N>) -> Result<(), Self::Error>;

    /// The action to take at `state`, physical units. The value is the model's, unclamped:
    /// it may be NaN or out of the actuator bounds, for the caller (a clamp, the shield) to
    /// handle.
    ///
    /// # Errors
    /// A non-finite state, an episode longer than the model plans, or a backend failure;
    /// the policy's state is unchanged then (save for a backend failure, after which it
    /// must be reset).
    fn act(&mut self, state: [f32; STATE_DIM]) -> Result<[f32; ACTION_DIM], Self::Error>;

    /// Tells the policy which action was executed after the last [`Policy::act`] (clamped,
    /// shielded). A policy without memory ignores it; without the call a [`Planner`]
    /// assumes its own action was executed.
    ///
    /// # Errors
    /// A non-finite action, or no `act` to answer.
    fn executed(&mut self, action: [f32; ACTION_DIM]) -> Result<(), Self::Error> {
        let _ = action;
        Ok(())
    }
}

/// A policy borrowed is a policy: a wrapper (a timer, a logger) can hold `&mut P`.
impl<P: Policy + ?Sized> Policy for &mut P {
    type Error = P::Error;

    fn reset<const N: usize>(&mut self, spec: &Spec<N>) -> Result<(), Self::Error> {
        (**self).reset(spec)
    }

    fn act(&mut self, state: [f32; STATE_DIM]) -> Result<[f32; ACTION_DIM], Self::Error> {
        (**self).act(state)
    }

    fn executed(&mut self, action: [f32; ACTION_DIM]) -> Result<(), Self::Error> {
        (**self).executed(action)
    }
}

/// A model that decodes one token at a time over its own sequence state.
pub trait Backend {
    /// Why a call failed.
    type Error: core::fmt::Debug + core::fmt::Display;

    /// PASTEL or PACT.
    fn kind(&self) -> ModelKind;

    /// Whether every tick carries the spec token (PASTEL with the per-step spec token; a
    /// PASTEL without it reads the spec through its memory and cross-attention only).
    fn spec_token(&self) -> bool;

    /// Positions of the sequence (`max_steps × tokens_per_step`).
    fn capacity(&self) -> usize;

    /// Tokens decoded since the last [`Backend::start`].
    fn position(&self) -> usize;

    /// Starts a new sequence; PASTEL's spec embedding is computed from `spec` (features
    /// normalised by `scale`), PACT ignores it.
    ///
    /// # Errors
    /// The spec cannot be encoded; the backend has no sequence then.
    fn start(&mut self, spec: &SpecTokens, scale: &Scale<CHANNELS>) -> Result<(), Self::Error>;

    /// Decodes `token` at the next position.
    ///
    /// # Errors
    /// A full sequence, a non-finite token, or a runtime failure.
    fn decode(&mut self, token: Token) -> Result<Prediction, Self::Error>;

    /// Decodes a tick's tokens (`[a_{t−1}, spec, s_t]` with the spec token, else
    /// `[a_{t−1}, s_t]`, without the action at the first tick) at the next positions, `out[i]`
    /// the prediction at `tokens[i]`; `out` is as long as `tokens`. The default decodes them
    /// one by one; [`Native`] reads its weights once for the whole block.
    ///
    /// # Errors
    /// As [`Backend::decode`].
    fn decode_block(
        &mut self,
        tokens: &[Token],
        out: &mut [Prediction],
    ) -> Result<(), Self::Error> {
        debug_assert_eq!(tokens.len(), out.len(), "an output per token");
        for (token, out) in tokens.iter().zip(out) {
            *out = self.decode(*token)?;
        }
        Ok(())
    }

    /// The spec embedding of the current sequence (PASTEL, once started).
    fn spec_embedding(&self) -> Option<&[f32]>;
}

/// A backend whose sequence can be copied from another of its kind (for look-ahead).
pub trait CopyFrom: Backend {
    /// Makes this backend's sequence a copy of `other`'s; returns the bytes copied.
    ///
    /// # Errors
    /// The two belong to models of other shapes.
    fn copy_from(&mut self, other: &Self) -> Result<usize, Self::Error>;

    /// The same, for a backend that already holds `other`'s first `shared` positions from an
    /// earlier copy (see [`KvCache::copy_newer_into`](crate::KvCache::copy_newer_into) for
    /// the promise): only the newer positions move. The default copies everything.
    ///
    /// # Errors
    /// The two belong to models of other shapes.
    fn copy_newer_from(&mut self, other: &Self, shared: usize) -> Result<usize, Self::Error> {
        let _ = shared;
        self.copy_from(other)
    }
}

/// Why a [`Planner`] refused a call.
#[derive(Clone, Debug, PartialEq)]
#[non_exhaustive]
pub enum PolicyError<E> {
    /// `act` before `reset`, or after a backend failure.
    NoEpisode,
    /// A state component is NaN or infinite.
    NonFiniteState,
    /// The executed action (or, without [`Policy::executed`], the model's own) is NaN or
    /// infinite: the model cannot read it.
    NonFiniteAction,
    /// `executed` without an `act` to answer.
    NothingToExecute,
    /// Every timestep of the model is planned: reset for a new episode.
    EpisodeFull {
        /// Timesteps the model plans.
        steps: usize,
    },
    /// `reset` with an empty [`Spec`].
    EmptySpec,
    /// The spec's episode is longer than the model plans.
    EpisodeTooLong {
        /// Ticks of the spec's episode.
        steps: usize,
        /// Ticks the model plans.
        model: usize,
    },
    /// The spec tokenizer's scale could not be made from the dynamics and horizon.
    Scale,
    /// The backend failed.
    Backend(E),
}

impl<E: core::fmt::Display> core::fmt::Display for PolicyError<E> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            PolicyError::NoEpisode => f.write_str("no episode: call reset with a spec first"),
            PolicyError::NonFiniteState => f.write_str("a state value is NaN or infinite"),
            PolicyError::NonFiniteAction => f.write_str(
                "the executed action is NaN or infinite (report a finite one with `executed`)",
            ),
            PolicyError::NothingToExecute => f.write_str("`executed` without an `act` to answer"),
            PolicyError::EpisodeFull { steps } => write!(
                f,
                "the model plans {steps} timesteps and all are used: reset for a new episode"
            ),
            PolicyError::EmptySpec => f.write_str("reset with an empty spec: load one first"),
            PolicyError::EpisodeTooLong { steps, model } => write!(
                f,
                "the spec's episode has {steps} steps; the model plans at most {model}"
            ),
            PolicyError::Scale => f.write_str(
                "the spec scale needs a positive horizon and bounded channels with lo < hi",
            ),
            PolicyError::Backend(e) => e.fmt(f),
        }
    }
}

impl<E: core::error::Error + 'static> core::error::Error for PolicyError<E> {
    fn source(&self) -> Option<&(dyn core::error::Error + 'static)> {
        match self {
            PolicyError::Backend(e) => Some(e),
            _ => None,
        }
    }
}

/// The policy of a trained model over a decoding [`Backend`].
#[derive(Debug)]
pub struct Planner<B> {
    backend: B,
    scale: Scale<CHANNELS>,
    episode: bool,
    /// The action of the last `act`, until the next `act` decodes it.
    pending: Option<[f32; ACTION_DIM]>,
    /// What the heads said at the last token.
    last: Option<Prediction>,
}

impl<B: Backend> Planner<B> {
    /// The policy of `backend` for a robot with `dynamics` over episodes of `horizon` steps:
    /// the spec's numbers are normalised by the dynamics' channel bounds and the horizon, as
    /// in training (the scenario's `dynamics`).
    ///
    /// # Errors
    /// [`PolicyError::Scale`] for a zero horizon or an empty channel bound.
    pub fn new(
        backend: B,
        dynamics: &DoubleIntegrator,
        horizon: u32,
    ) -> Result<Self, PolicyError<B::Error>> {
        let bounds = dynamics.channel_bounds();
        let scale = Scale::new(horizon, bounds.map(|b| b.0), bounds.map(|b| b.1))
            .map_err(|_| PolicyError::Scale)?;
        Ok(Planner {
            backend,
            scale,
            episode: false,
            pending: None,
            last: None,
        })
    }

    /// The backend.
    pub fn backend(&self) -> &B {
        &self.backend
    }

    /// The backend, mutably (a caller that changes its sequence must [`Policy::reset`]).
    pub fn backend_mut(&mut self) -> &mut B {
        &mut self.backend
    }

    /// What the heads said at the last `act`: the action at `s_t` and (from the action token
    /// before it) the model's guess of `s_t` itself; at an episode's first tick, with no action
    /// token yet, `next_state` is the state token's, which means nothing.
    pub fn last_prediction(&self) -> Option<Prediction> {
        self.last
    }

    /// Tokens one timestep takes: the state, the action and, with one, the spec token.
    fn tokens_per_step(&self) -> usize {
        2 + usize::from(self.backend.spec_token())
    }

    /// Makes this planner a copy of `other`'s episode (the sequence, the pending action), so
    /// that it can imagine a continuation without touching `other`: a look-ahead. `shared`
    /// positions are already in place from an earlier copy ([`CopyFrom::copy_newer_from`]; 0
    /// copies all). Returns the bytes copied.
    ///
    /// # Errors
    /// The backends cannot copy (another model's shape).
    pub fn copy_episode_from(
        &mut self,
        other: &Self,
        shared: usize,
    ) -> Result<usize, PolicyError<B::Error>>
    where
        B: CopyFrom,
    {
        let copied = self
            .backend
            .copy_newer_from(&other.backend, shared)
            .map_err(PolicyError::Backend)?;
        self.episode = other.episode;
        self.pending = other.pending;
        self.last = other.last;
        Ok(copied)
    }

    fn decode_block(
        &mut self,
        tokens: &[Token],
        out: &mut [Prediction],
    ) -> Result<(), PolicyError<B::Error>> {
        self.backend.decode_block(tokens, out).map_err(|e| {
            // The sequence may be half written: the episode is over.
            self.episode = false;
            PolicyError::Backend(e)
        })
    }
}

impl<B: Backend> Policy for Planner<B> {
    type Error = PolicyError<B::Error>;

    fn reset<const N: usize>(&mut self, spec: &Spec<N>) -> Result<(), Self::Error> {
        self.episode = false;
        self.pending = None;
        self.last = None;
        if spec.is_empty() {
            return Err(PolicyError::EmptySpec);
        }
        // Tick t decodes up to `per` tokens; the last tick's action is never decoded.
        let model = self.backend.capacity() / self.tokens_per_step();
        if spec.steps() > model {
            return Err(PolicyError::EpisodeTooLong {
                steps: spec.steps(),
                model,
            });
        }
        self.backend
            .start(spec.tokens(), &self.scale)
            .map_err(PolicyError::Backend)?;
        self.episode = true;
        Ok(())
    }

    fn act(&mut self, state: [f32; STATE_DIM]) -> Result<[f32; ACTION_DIM], Self::Error> {
        if !self.episode {
            return Err(PolicyError::NoEpisode);
        }
        if !state.iter().all(|v| v.is_finite()) {
            return Err(PolicyError::NonFiniteState);
        }
        if self
            .pending
            .is_some_and(|a| !a.iter().all(|v| v.is_finite()))
        {
            return Err(PolicyError::NonFiniteAction);
        }
        let per = self.tokens_per_step();
        let needed = usize::from(self.pending.is_some()) + per - 1;
        if self.backend.position() + needed > self.backend.capacity() {
            return Err(PolicyError::EpisodeFull {
                steps: self.backend.capacity() / per,
            });
        }
        // The tick's tokens in one block: the executed action, the spec token (with one), the
        // state.
        let mut tokens = [Token::Spec; 3];
        let mut n = 0;
        let mut push = |token| {
            tokens[n] = token;
            n += 1;
        };
        if let Some(action) = self.pending {
            push(Token::Action(action));
        }
        if self.backend.spec_token() {
            push(Token::Spec);
        }
        push(Token::State(state));
        let mut out = [Prediction::default(); 3];
        self.decode_block(&tokens[..n], &mut out[..n])?;
        // The action at s_t, and the guess of s_t made at the action token before it.
        let mut last = out[n - 1];
        if self.pending.is_some() {
            last.next_state = out[0].next_state;
        }
        self.last = Some(last);
        self.pending = Some(last.action);
        Ok(last.action)
    }

    fn executed(&mut self, action: [f32; ACTION_DIM]) -> Result<(), Self::Error> {
        if !self.episode || self.pending.is_none() {
            return Err(PolicyError::NothingToExecute);
        }
        if !action.iter().all(|v| v.is_finite()) {
            return Err(PolicyError::NonFiniteAction);
        }
        self.pending = Some(action);
        Ok(())
    }
}
