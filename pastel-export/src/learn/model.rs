//! PASTEL and its PACT baseline: a causal transformer over (state, action) steps, in burn.
//!
//! One file in nanoGPT's shape: the [`Config`] (every hyper-parameter, its default and why), then
//! the blocks bottom-up ([`Attention`], [`Mlp`], [`Block`], [`SpecEncoder`], [`CrossAttention`])
//! and the [`Model`] with its loss. PACT is this code with `spec = false`: no spec token, no spec
//! encoder, no cross-attention, no spec loss. Nothing else changes.
//!
//! Tokens per timestep `t` (every tensor is `(batch, tokens, d)` unless its comment says):
//!
//! | model | layout | tokens for 31 steps |
//! |---|---|---|
//! | PASTEL | `[spec, s_t, a_t]` | 93 |
//! | PACT | `[s_t, a_t]` | 62 |
//!
//! The action `a_t` is read at `s_t`'s output and the next state `s_{t+1}` at `a_t`'s output, so a
//! causal mask makes the model a planner: at `s_t` it has seen the spec, `s_0..=s_t` and
//! `a_0..a_t`, nothing later. Callers pass physical units; the dataset's means and scales live in
//! the weights (as untrained parameters) so a checkpoint is self-contained.
//!
//! Randomness: weights are drawn from a ChaCha8 generator seeded by the caller (never from burn's
//! global generator), so a model is a function of its seed. Dropout uses burn's generator, which
//! is global to the process; [`train`](crate::learn::train) reseeds it before every step under
//! [`rng_lock`], so step `k` of a run draws the same masks whether the run was resumed or not.

use std::sync::{Mutex, MutexGuard};

use burn::module::{Module, Param};
use burn::nn::{Dropout, DropoutConfig, LayerNorm, LayerNormConfig, Linear};
use burn::tensor::activation::{gelu, log_softmax, softmax};
use burn::tensor::{Bool, Device, Tensor, TensorData};
use pastel_stl::tokens::{DEFAULT_TOKENS, KINDS, feature_len};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::Error;
use crate::data::scenario::CHANNELS;

/// Numbers per state: (x, y, vx, vy).
pub const STATE_DIM: usize = 4;
/// Numbers per action: (ux, uy).
pub const ACTION_DIM: usize = 2;
/// Numbers per spec token fed to the encoder: [`feature_len`] over the scenario's channels, then a
/// one-hot of the token's kind (a one-hot through a linear layer is an embedding of the kind).
pub const SPEC_FEATURES: usize = feature_len(CHANNELS.len()) + KINDS;

/// A batch of specs as the spec encoder reads them
/// ([`spec_tensors`](super::batch::spec_tensors) builds one).
#[derive(Clone, Debug)]
pub struct SpecBatch {
    /// `(b, s, SPEC_FEATURES)`, padded with zeros to the longest spec.
    pub tokens: Tensor<3>,
    /// `(b, s)`, true on padding.
    pub pad: Tensor<2, Bool>,
    /// `(b, s, s)`: the syntax graph with self-loops, undirected, normalised as a GCN's
    /// `D^-1/2 (A + I) D^-1/2`; a padding token has only its self-loop.
    pub adjacency: Tensor<3>,
}

/// Epsilon of every LayerNorm (burn's default, written into exported files).
pub const LAYER_NORM_EPS: f32 = 1e-5;

/// Masked attention scores get this instead of `-inf` (burn's convention, and it keeps f16 and
/// exported graphs finite); `exp(-1e4)` is exactly 0 in f32, so masking is exact.
const MASKED: f32 = -1.0e4;

/// Every hyper-parameter of the model, with its default and why.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Config {
    /// PASTEL (spec token, spec encoder, cross-attention) or the PACT baseline. Default PASTEL.
    pub spec: bool,
    /// Width. 128: PACT's own, and the paper compares at PACT's size.
    pub d_model: usize,
    /// Causal decoder blocks. 4: about 1 M parameters, what one 2-core machine trains (~1 step/s).
    pub n_layers: usize,
    /// Attention heads (divides `d_model`). 4: 32 dimensions per head, as PACT.
    pub n_heads: usize,
    /// Spec-encoder blocks. 2: the paper's specs are under 30 tokens in prefix order, and two
    /// rounds of attention let every predicate reach its operator and the operator's siblings.
    pub encoder_layers: usize,
    /// What the spec encoder is: a transformer over the tokens (default) or a graph network
    /// over the formula's syntax graph (TeLoGraF's best encoder).
    #[serde(default)]
    pub encoder: Encoder,
    /// Dropout in training (embeddings, attention weights, residual branches). 0.1: minGPT's and
    /// PACT's value for a data set this small.
    pub dropout: f64,
    /// Most timesteps (samples) in a sequence. 31: horizon 30 of the paper's scenario.
    pub max_steps: usize,
    /// Most spec tokens. [`DEFAULT_TOKENS`] (64), the tokenizer's capacity.
    pub max_spec_tokens: usize,
    /// PASTEL: every decoder block also attends to the spec encoder's token outputs (the spec
    /// memory), not only to the pooled spec token. Off in checkpoints written before it.
    #[serde(default)]
    pub memory: bool,
    /// PASTEL: the pooled spec embedding is a token of every timestep (`[spec, s_t, a_t]`).
    /// Off, a timestep is `[s_t, a_t]` and the spec reaches the decoder through the memory and
    /// the cross-attention: a third fewer tokens a tick. On in checkpoints written before it;
    /// ignored for PACT.
    #[serde(default = "on")]
    pub spec_token: bool,
    /// Candidate actions the head proposes at every `s_t`, with a score each; the model acts on
    /// the best-scored one. 1 (a single regression, the default and every older checkpoint):
    /// where the expert goes either way (either of two goals, round an obstacle on the left or
    /// the right) one regressed action averages the ways and heads between them. More: each
    /// candidate learns one way (winner-take-all) and the score learns which way this start
    /// takes, so the model commits. At most [`MAX_ACTION_MODES`].
    #[serde(default = "one")]
    pub action_modes: usize,
}

/// Most candidate actions a head may propose ([`Config::action_modes`]).
pub const MAX_ACTION_MODES: usize = 16;

/// Serde's default of a switch that was always on before it existed.
fn on() -> bool {
    true
}

/// Serde's default of a count that was always one before it existed.
fn one() -> usize {
    1
}

/// The spec encoder's kind.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Encoder {
    /// Bidirectional pre-LN transformer blocks over the tokens in prefix order, with learned
    /// positions: a token sees every other token at once.
    #[default]
    Transformer,
    /// Residual graph convolutions (Kipf and Welling's `D^-1/2 (A + I) D^-1/2` over the
    /// syntax graph's operator–operand and reference edges), with the same learned positions:
    /// a token hears its operator and operands, one hop per layer.
    Gcn,
}

impl Default for Config {
    fn default() -> Self {
        Config {
            spec: true,
            d_model: 128,
            n_layers: 4,
            n_heads: 4,
            encoder_layers: 2,
            encoder: Encoder::Transformer,
            dropout: 0.1,
            max_steps: 31,
            max_spec_tokens: DEFAULT_TOKENS,
            memory: false,
            spec_token: true,
            action_modes: 1,
        }
    }
}

impl Config {
    /// The PACT baseline of the same size.
    pub fn pact() -> Self {
        Config {
            spec: false,
            memory: false,
            ..Config::default()
        }
    }

    /// Tokens per timestep: 3 for PASTEL with the per-step spec token, 2 without it and for
    /// PACT.
    pub fn tokens_per_step(&self) -> usize {
        2 + usize::from(self.has_spec_token())
    }

    /// Whether every timestep starts with the spec token (PASTEL with [`Config::spec_token`]).
    pub fn has_spec_token(&self) -> bool {
        self.spec && self.spec_token
    }

    /// Offset of `s_t` within its timestep's tokens (the action head reads here).
    fn state_slot(&self) -> usize {
        usize::from(self.has_spec_token())
    }

    /// Checks every field's range.
    ///
    /// # Errors
    /// [`Error::Setting`] naming the field (`model.d_model`) and its range.
    pub fn validate(&self) -> Result<(), Error> {
        let bad = |name: &str, value: String, rule: String| {
            Err(Error::setting_value(format!("model.{name}"), value, rule))
        };
        for (name, value, max) in [
            ("d_model", self.d_model, 4096),
            ("n_layers", self.n_layers, 64),
            ("n_heads", self.n_heads, 64),
            ("max_steps", self.max_steps, 4096),
            ("max_spec_tokens", self.max_spec_tokens, 4096),
            ("action_modes", self.action_modes, MAX_ACTION_MODES),
        ] {
            if !(1..=max).contains(&value) {
                return bad(name, value.to_string(), format!("must be in 1..={max}"));
            }
        }
        if self.encoder_layers > 64 {
            return bad(
                "encoder_layers",
                self.encoder_layers.to_string(),
                "must be in 0..=64".into(),
            );
        }
        if !self.d_model.is_multiple_of(self.n_heads) {
            return bad(
                "n_heads",
                self.n_heads.to_string(),
                format!("must divide model.d_model = {}", self.d_model),
            );
        }
        if !self.spec_token && !self.spec {
            return bad(
                "spec_token",
                "false".into(),
                "the per-step spec token is PASTEL's: PACT has none to drop".into(),
            );
        }
        if self.memory && !self.spec {
            return bad(
                "memory",
                "true".into(),
                "the spec memory is PASTEL's: PACT reads no spec".into(),
            );
        }
        if !(self.dropout.is_finite() && (0.0..1.0).contains(&self.dropout)) {
            return bad(
                "dropout",
                format!("{:?}", self.dropout),
                "must be in [0, 1)".into(),
            );
        }
        Ok(())
    }
}

/// The dataset's per-channel means and scales: the model works in `(v - mean) / scale`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Normalization {
    /// Mean of each state channel.
    pub state_mean: [f32; STATE_DIM],
    /// Scale (standard deviation, at least [`Normalization::MIN_SCALE`]) of each state channel.
    pub state_scale: [f32; STATE_DIM],
    /// Mean of each action channel.
    pub action_mean: [f32; ACTION_DIM],
    /// Scale of each action channel.
    pub action_scale: [f32; ACTION_DIM],
}

impl Normalization {
    /// Smallest scale: a channel that never moves is not blown up by its tiny spread.
    pub const MIN_SCALE: f32 = 1e-3;

    /// The identity (means 0, scales 1).
    pub fn identity() -> Self {
        Normalization {
            state_mean: [0.0; STATE_DIM],
            state_scale: [1.0; STATE_DIM],
            action_mean: [0.0; ACTION_DIM],
            action_scale: [1.0; ACTION_DIM],
        }
    }

    /// Means and standard deviations of the given samples (weighted by `weights`, one per
    /// sample; a sample of weight 0 is left out).
    ///
    /// # Errors
    /// [`Error::Input`] if the weights sum to zero or a value is not finite.
    pub fn fit(
        states: &[[f32; STATE_DIM]],
        actions: &[[f32; ACTION_DIM]],
        weights: &[f32],
    ) -> Result<Self, Error> {
        fn moments<const C: usize>(
            values: &[[f32; C]],
            weights: &[f32],
        ) -> Option<([f32; C], [f32; C])> {
            let (mut sum, mut total) = ([0.0_f64; C], 0.0_f64);
            for (v, &w) in values.iter().zip(weights) {
                total += f64::from(w);
                for c in 0..C {
                    sum[c] += f64::from(w) * f64::from(v[c]);
                }
            }
            if total.partial_cmp(&0.0) != Some(std::cmp::Ordering::Greater) {
                return None;
            }
            let mean = sum.map(|s| s / total);
            let mut var = [0.0_f64; C];
            for (v, &w) in values.iter().zip(weights) {
                for c in 0..C {
                    var[c] += f64::from(w) * (f64::from(v[c]) - mean[c]).powi(2);
                }
            }
            let scale = var.map(|v| ((v / total).sqrt() as f32).max(Normalization::MIN_SCALE));
            let mean = mean.map(|m| m as f32);
            (mean.iter().chain(&scale).all(|x| x.is_finite())).then_some((mean, scale))
        }
        let bad = || Error::input("normalization", "no weighted, finite samples");
        let (state_mean, state_scale) = moments(states, weights).ok_or_else(bad)?;
        let (action_mean, action_scale) = moments(actions, weights).ok_or_else(bad)?;
        Ok(Normalization {
            state_mean,
            state_scale,
            action_mean,
            action_scale,
        })
    }
}

/// A process-wide lock around burn's global random generator: hold it from `device.seed(..)`
/// through the forward pass that draws dropout masks, so that concurrent callers (tests in one
/// process) cannot interleave their draws.
pub fn rng_lock() -> MutexGuard<'static, ()> {
    static LOCK: Mutex<()> = Mutex::new(());
    LOCK.lock().unwrap_or_else(|poisoned| poisoned.into_inner())
}

// ---------------------------------------------------------------------------------------------
// Initialisation (GPT-2's: N(0, 0.02) weights, zero biases, residual projections scaled down by
// √(2·layers), LayerNorm 1 and 0), from a seeded ChaCha8 stream.

/// A seeded source of initial weights.
struct Init {
    rng: ChaCha8Rng,
    device: Device,
}

impl Init {
    fn normal(&mut self, n: usize, std: f32) -> Vec<f32> {
        // Box–Muller: two uniforms in (0, 1] and [0, 1) give two independent normals.
        let mut out = Vec::with_capacity(n + 1);
        while out.len() < n {
            let u1: f32 = 1.0 - self.rng.random::<f32>();
            let u2: f32 = self.rng.random::<f32>();
            let r = (-2.0 * u1.ln()).sqrt() * std;
            let theta = std::f32::consts::TAU * u2;
            out.push(r * theta.cos());
            out.push(r * theta.sin());
        }
        out.truncate(n);
        out
    }

    fn matrix(&mut self, rows: usize, cols: usize, std: f32) -> Param<Tensor<2>> {
        let data = TensorData::new(self.normal(rows * cols, std), [rows, cols]);
        Param::from_tensor(Tensor::from_data(data, &self.device))
    }

    fn linear(&mut self, d_in: usize, d_out: usize, std: f32) -> Linear {
        Linear {
            weight: self.matrix(d_in, d_out, std),
            bias: Some(Param::from_tensor(Tensor::zeros([d_out], &self.device))),
        }
    }

    fn layer_norm(&self, d: usize) -> LayerNorm {
        // Ones and zeros: no draw from any generator.
        LayerNormConfig::new(d)
            .with_epsilon(f64::from(LAYER_NORM_EPS))
            .init(&self.device)
    }

    fn constant<const C: usize>(&self, values: [f32; C]) -> Param<Tensor<1>> {
        let t = Tensor::<1>::from_data(TensorData::new(values.to_vec(), [C]), &self.device);
        Param::from_tensor(t).set_require_grad(false)
    }
}

/// GPT's weight scale.
const STD: f32 = 0.02;

/// Share of the action loss that every candidate learns beside the winner (relaxed
/// winner-take-all, Rupprecht et al. 2017): enough that a candidate no start has yet chosen is
/// still drawn towards the data, little enough that the candidates stay apart.
const MODE_RELAX: f32 = 0.05;

/// Weight of the candidates' score (cross-entropy towards the nearest candidate) in the loss.
/// The scores pick the action the model executes, so they weigh as much as the regression.
const MODE_SCORE_WEIGHT: f32 = 1.0;

fn dropout(p: f64) -> Dropout {
    // `Config::validate` checked `p` (burn's `init` panics on a value outside [0, 1)).
    DropoutConfig::new(p).init()
}

/// `mask` `(rows, cols)` (true = blocked) broadcast to `(batch, heads, rows, cols)`.
fn expand_mask(mask: Tensor<2, Bool>, batch: usize, heads: usize) -> Tensor<4, Bool> {
    let [rows, cols] = mask.dims();
    mask.reshape([1, 1, rows, cols])
        .expand([batch, heads, rows, cols])
}

/// The causal mask of `n` tokens: true above the diagonal (a token may not see later ones).
fn causal_mask(n: usize, device: &Device) -> Tensor<2, Bool> {
    Tensor::<2, Bool>::tril_mask([n, n], 0, device)
}

// ---------------------------------------------------------------------------------------------
// Blocks.

/// Multi-head self-attention with one fused query-key-value projection.
#[derive(Module, Debug)]
pub struct Attention {
    /// `(d, 3d)`: query, key and value, side by side.
    pub qkv: Linear,
    /// `(d, d)`: the heads' outputs back to the residual stream.
    pub proj: Linear,
    /// On the attention weights.
    pub attn_drop: Dropout,
    /// On the output.
    pub resid_drop: Dropout,
    /// Heads.
    pub n_heads: usize,
}

impl Attention {
    fn new(init: &mut Init, c: &Config) -> Self {
        let d = c.d_model;
        let residual_std = STD / (2.0 * c.n_layers.max(1) as f32).sqrt();
        Attention {
            qkv: init.linear(d, 3 * d, STD),
            proj: init.linear(d, d, residual_std),
            attn_drop: dropout(c.dropout),
            resid_drop: dropout(c.dropout),
            n_heads: c.n_heads,
        }
    }

    /// `x` `(b, n, d)`, `mask` `(b, heads, n, n)` true where blocked → `(b, n, d)`.
    pub fn forward(&self, x: Tensor<3>, mask: Tensor<4, Bool>) -> Tensor<3> {
        let [b, n, d] = x.dims();
        let (h, dk) = (self.n_heads, d / self.n_heads);
        let qkv = self.qkv.forward(x).reshape([b, n, 3, h, dk]); // (b, n, 3, h, dk)
        let head = |i: usize| {
            qkv.clone()
                .narrow(2, i, 1)
                .reshape([b, n, h, dk])
                .swap_dims(1, 2) // (b, h, n, dk)
        };
        let scores = head(0).matmul(head(1).transpose()); // (b, h, n, n)
        let y = attend(scores, mask, head(2), &self.attn_drop); // (b, n, d)
        self.resid_drop.forward(self.proj.forward(y))
    }
}

/// The tail every attention shares: `scores` `(b, h, n, m)` (unscaled q·k) masked where `mask`
/// is true, scaled by 1/√dk, softmax over the `m` keys, dropout on the weights, times the
/// values `v` `(b, h, m, dk)`, heads merged back → `(b, n, h · dk)`.
fn attend(scores: Tensor<4>, mask: Tensor<4, Bool>, v: Tensor<4>, drop: &Dropout) -> Tensor<3> {
    let [b, h, n, _] = scores.dims();
    let dk = v.dims()[3];
    let scores = scores
        .div_scalar((dk as f32).sqrt())
        .mask_fill(mask, MASKED);
    let weights = drop.forward(softmax(scores, 3));
    weights.matmul(v).swap_dims(1, 2).reshape([b, n, h * dk])
}

/// The feed-forward branch: d → 4d → GELU (exact, erf) → d.
#[derive(Module, Debug)]
pub struct Mlp {
    /// `(d, 4d)`.
    pub fc: Linear,
    /// `(4d, d)`.
    pub proj: Linear,
    /// On the output.
    pub drop: Dropout,
}

impl Mlp {
    fn new(init: &mut Init, c: &Config) -> Self {
        let d = c.d_model;
        let residual_std = STD / (2.0 * c.n_layers.max(1) as f32).sqrt();
        Mlp {
            fc: init.linear(d, 4 * d, STD),
            proj: init.linear(4 * d, d, residual_std),
            drop: dropout(c.dropout),
        }
    }

    /// `(b, n, d)` → `(b, n, d)`.
    pub fn forward(&self, x: Tensor<3>) -> Tensor<3> {
        self.drop
            .forward(self.proj.forward(gelu(self.fc.forward(x))))
    }
}

/// Attention from the decoder's tokens to the spec memory (the encoder's token outputs): each
/// token's query reads every real spec token. Not causal: the whole spec is known before the
/// first step, so its keys and values are computed once per spec and cached.
#[derive(Module, Debug)]
pub struct MemoryAttention {
    /// `(d, d)`: the decoder token → its query.
    pub query: Linear,
    /// `(d, 2d)`: a spec token → its key, then its value.
    pub kv: Linear,
    /// `(d, d)`: back to the residual stream.
    pub proj: Linear,
    /// On the attention weights.
    pub attn_drop: Dropout,
    /// On the output.
    pub resid_drop: Dropout,
    /// Heads.
    pub n_heads: usize,
}

impl MemoryAttention {
    fn new(init: &mut Init, c: &Config) -> Self {
        let d = c.d_model;
        let residual_std = STD / (2.0 * c.n_layers.max(1) as f32).sqrt();
        MemoryAttention {
            query: init.linear(d, d, STD),
            kv: init.linear(d, 2 * d, STD),
            proj: init.linear(d, d, residual_std),
            attn_drop: dropout(c.dropout),
            resid_drop: dropout(c.dropout),
            n_heads: c.n_heads,
        }
    }

    /// `x` `(b, n, d)`, `memory` `(b, s, d)`, `mask` `(b, heads, n, s)` true on padding →
    /// `(b, n, d)`.
    pub fn forward(&self, x: Tensor<3>, memory: Tensor<3>, mask: Tensor<4, Bool>) -> Tensor<3> {
        let [b, n, d] = x.dims();
        let s = memory.dims()[1];
        let (h, dk) = (self.n_heads, d / self.n_heads);
        let q = self.query.forward(x).reshape([b, n, h, dk]).swap_dims(1, 2); // (b, h, n, dk)
        let kv = self.kv.forward(memory).reshape([b, s, 2, h, dk]); // (b, s, 2, h, dk)
        let part = |i: usize| {
            kv.clone()
                .narrow(2, i, 1)
                .reshape([b, s, h, dk])
                .swap_dims(1, 2) // (b, h, s, dk)
        };
        let scores = q.matmul(part(0).transpose()); // (b, h, n, s)
        let y = attend(scores, mask, part(1), &self.attn_drop); // (b, n, d)
        self.resid_drop.forward(self.proj.forward(y))
    }
}

/// A pre-LayerNorm transformer block: `x + attn(ln(x))`, then (a decoder block of a model with
/// a spec memory) `x + memory(ln(x))`, then `x + mlp(ln(x))`.
#[derive(Module, Debug)]
pub struct Block {
    /// Before attention.
    pub ln_1: LayerNorm,
    /// Self-attention.
    pub attn: Attention,
    /// Before the memory attention (with a spec memory).
    pub ln_m: Option<LayerNorm>,
    /// Attention to the spec memory (with a spec memory).
    pub memory: Option<MemoryAttention>,
    /// Before the MLP.
    pub ln_2: LayerNorm,
    /// Feed-forward.
    pub mlp: Mlp,
}

impl Block {
    /// A block; `memory` adds the attention to the spec memory (drawn after the
    /// self-attention, so a model without it draws the same weights as before it existed).
    fn new(init: &mut Init, c: &Config, memory: bool) -> Self {
        let ln_1 = init.layer_norm(c.d_model);
        let attn = Attention::new(init, c);
        let (ln_m, memory) = if memory {
            let ln = init.layer_norm(c.d_model);
            (Some(ln), Some(MemoryAttention::new(init, c)))
        } else {
            (None, None)
        };
        Block {
            ln_1,
            attn,
            ln_m,
            memory,
            ln_2: init.layer_norm(c.d_model),
            mlp: Mlp::new(init, c),
        }
    }

    /// `(b, n, d)` with `mask` `(b, heads, n, n)`, and for a block with a memory attention the
    /// spec memory `(b, s, d)` with its padding mask `(b, heads, n, s)` → `(b, n, d)`.
    pub fn forward(
        &self,
        x: Tensor<3>,
        mask: Tensor<4, Bool>,
        memory: Option<(&Tensor<3>, &Tensor<4, Bool>)>,
    ) -> Tensor<3> {
        let mut x = x.clone() + self.attn.forward(self.ln_1.forward(x), mask);
        if let (Some(ln), Some(attn), Some((m, pad))) = (&self.ln_m, &self.memory, memory) {
            x = x.clone() + attn.forward(ln.forward(x), m.clone(), pad.clone());
        }
        x.clone() + self.mlp.forward(self.ln_2.forward(x))
    }
}

/// The spec encoder: a bidirectional transformer over the spec's tokens ([`SPEC_FEATURES`] each),
/// padding masked, mean-pooled over the real tokens, then an MLP to `d`.
#[derive(Module, Debug)]
pub struct SpecEncoder {
    /// `(SPEC_FEATURES, d)`: token features and one-hot kind → width.
    pub embed: Linear,
    /// `(max_spec_tokens, d)`: learned position of each token.
    pub pos: Param<Tensor<2>>,
    /// On the embeddings.
    pub drop: Dropout,
    /// Encoder blocks (transformer encoder).
    pub blocks: Vec<Block>,
    /// Graph convolutions (graph encoder).
    pub graph: Vec<GraphLayer>,
    /// After the blocks.
    pub ln: LayerNorm,
    /// `(d, d)`, GELU, then `out`.
    pub fc: Linear,
    /// `(d, d)`.
    pub out: Linear,
    /// Heads.
    pub n_heads: usize,
}

impl SpecEncoder {
    fn new(init: &mut Init, c: &Config) -> Self {
        let d = c.d_model;
        SpecEncoder {
            embed: init.linear(SPEC_FEATURES, d, STD),
            pos: init.matrix(c.max_spec_tokens, d, STD),
            drop: dropout(c.dropout),
            blocks: match c.encoder {
                Encoder::Transformer => (0..c.encoder_layers)
                    .map(|_| Block::new(init, c, false))
                    .collect(),
                Encoder::Gcn => Vec::new(),
            },
            graph: match c.encoder {
                Encoder::Transformer => Vec::new(),
                Encoder::Gcn => (0..c.encoder_layers)
                    .map(|_| GraphLayer::new(init, c))
                    .collect(),
            },
            ln: init.layer_norm(d),
            fc: init.linear(d, d, STD),
            out: init.linear(d, d, STD),
            n_heads: c.n_heads,
        }
    }

    /// A batch of specs → its embedding `(b, d)` and memory `(b, s, d)`.
    pub fn forward(&self, spec: &SpecBatch) -> Encoded {
        let (tokens, pad) = (spec.tokens.clone(), spec.pad.clone());
        let [b, s, _] = tokens.dims();
        let device = tokens.device();
        let pos = self.pos.val().narrow(0, 0, s).unsqueeze::<3>(); // (1, s, d)
        let mut x = self.drop.forward(self.embed.forward(tokens) + pos); // (b, s, d)
        let [_, _, d] = x.dims();
        // Every query sees every real token, no padding.
        let mask = pad
            .clone()
            .reshape([b, 1, 1, s])
            .expand([b, self.n_heads, s, s]);
        for block in &self.blocks {
            x = block.forward(x, mask.clone(), None);
        }
        for layer in &self.graph {
            x = layer.forward(x, spec.adjacency.clone());
        }
        let x = self.ln.forward(x); // (b, s, d): the memory
        // Mean over the real tokens.
        let keep = Tensor::<2>::ones([b, s], &device).mask_fill(pad.clone(), 0.0); // (b, s)
        let count = keep.clone().sum_dim(1).clamp_min(1.0); // (b, 1)
        let pooled = (x.clone() * keep.reshape([b, s, 1]))
            .sum_dim(1)
            .reshape([b, d])
            / count; // (b, d)
        Encoded {
            embedding: self.out.forward(gelu(self.fc.forward(pooled))),
            memory: x,
            pad,
        }
    }
}

/// A batch of specs as the decoder reads them: the pooled embedding (the per-step spec token)
/// and the memory (every token's output, for a model with [`Config::memory`]).
#[derive(Clone, Debug)]
pub struct Encoded {
    /// `(b, d)`.
    pub embedding: Tensor<2>,
    /// `(b, s, d)`: the encoder's output at each token (padding rows included, masked).
    pub memory: Tensor<3>,
    /// `(b, s)`: true on padding.
    pub pad: Tensor<2, Bool>,
}

/// One residual graph convolution: `x + proj(GELU(Â · fc(LN(x))))`, `Â` the normalised
/// adjacency `(b, s, s)` of [`SpecBatch`]. A padding token has only its self-loop, so it
/// never reaches a real one.
#[derive(Module, Debug)]
pub struct GraphLayer {
    /// Before the convolution.
    pub ln: LayerNorm,
    /// `(d, d)`: the message of each token.
    pub fc: Linear,
    /// `(d, d)`: back to the residual stream.
    pub proj: Linear,
    /// On the output.
    pub drop: Dropout,
}

impl GraphLayer {
    fn new(init: &mut Init, c: &Config) -> Self {
        let d = c.d_model;
        GraphLayer {
            ln: init.layer_norm(d),
            fc: init.linear(d, d, STD),
            proj: init.linear(d, d, STD / (2.0 * c.encoder_layers.max(1) as f32).sqrt()),
            drop: dropout(c.dropout),
        }
    }

    /// `(b, s, d)` with `adjacency` `(b, s, s)` → `(b, s, d)`.
    pub fn forward(&self, x: Tensor<3>, adjacency: Tensor<3>) -> Tensor<3> {
        let messages = adjacency.matmul(self.fc.forward(self.ln.forward(x.clone())));
        x + self.drop.forward(self.proj.forward(gelu(messages)))
    }
}

/// PASTEL's cross-attention: the spec embedding is the query, the decoder's outputs up to the
/// current token are keys and values (causal, so a KV cache serves it as it serves the decoder).
#[derive(Module, Debug)]
pub struct CrossAttention {
    /// `(d, d)` from the spec embedding.
    pub query: Linear,
    /// `(d, 2d)` from the decoder outputs: keys, then values.
    pub kv: Linear,
    /// `(d, d)`.
    pub proj: Linear,
    /// On the attention weights.
    pub attn_drop: Dropout,
    /// On the output.
    pub resid_drop: Dropout,
    /// Heads.
    pub n_heads: usize,
}

impl CrossAttention {
    fn new(init: &mut Init, c: &Config) -> Self {
        let d = c.d_model;
        CrossAttention {
            query: init.linear(d, d, STD),
            kv: init.linear(d, 2 * d, STD),
            proj: init.linear(d, d, STD),
            attn_drop: dropout(c.dropout),
            resid_drop: dropout(c.dropout),
            n_heads: c.n_heads,
        }
    }

    /// `spec` `(b, d)`, `x` `(b, n, d)` → `(b, n, d)`: output `i` attends to `x[..=i]`.
    pub fn forward(&self, spec: Tensor<2>, x: Tensor<3>) -> Tensor<3> {
        let [b, n, d] = x.dims();
        let (h, dk) = (self.n_heads, d / self.n_heads);
        let q = self.query.forward(spec).reshape([b, h, 1, dk]); // (b, h, 1, dk)
        let kv = self.kv.forward(x.clone()).reshape([b, n, 2, h, dk]); // (b, n, 2, h, dk)
        let part = |i: usize| {
            kv.clone()
                .narrow(2, i, 1)
                .reshape([b, n, h, dk])
                .swap_dims(1, 2) // (b, h, n, dk)
        };
        // One query, the same at every position; row i keeps keys 0..=i.
        let scores = q.matmul(part(0).transpose()).expand([b, h, n, n]); // (b, h, n, n)
        let mask = expand_mask(causal_mask(n, &x.device()), b, h);
        let y = attend(scores, mask, part(1), &self.attn_drop); // (b, n, d)
        self.resid_drop.forward(self.proj.forward(y))
    }
}

// ---------------------------------------------------------------------------------------------
// The model.

/// PASTEL (with `spec`) or PACT.
#[derive(Module, Debug)]
pub struct Model {
    /// `(4, d)`: a normalised state → its token.
    pub state_embed: Linear,
    /// `(2, d)`: a normalised action → its token.
    pub action_embed: Linear,
    /// `(max_steps · tokens_per_step, d)`: learned position of each token in the sequence.
    pub pos_token: Param<Tensor<2>>,
    /// `(max_steps, d)`: learned embedding of each timestep, shared by its tokens.
    pub pos_step: Param<Tensor<2>>,
    /// On the token embeddings.
    pub drop: Dropout,
    /// Causal decoder blocks.
    pub blocks: Vec<Block>,
    /// After the blocks.
    pub ln_f: LayerNorm,
    /// PASTEL only.
    pub spec_encoder: Option<SpecEncoder>,
    /// PASTEL only.
    pub cross: Option<CrossAttention>,
    /// PASTEL only: after the cross-attention's residual.
    pub ln_cross: Option<LayerNorm>,
    /// `(d, 2 · modes)`: the candidate actions, read at `s_t`'s output (mode-major: candidate
    /// `k` is columns `2k, 2k + 1`).
    pub action_head: Linear,
    /// `(d, 4)`: the next state, read at `a_t`'s output.
    pub state_head: Linear,
    /// `(d, modes)`: each candidate action's score, read at `s_t`'s output (with more than one
    /// [`Config::action_modes`]).
    pub mode_head: Option<Linear>,
    /// `(4)`, untrained: [`Normalization::state_mean`].
    pub state_mean: Param<Tensor<1>>,
    /// `(4)`, untrained.
    pub state_scale: Param<Tensor<1>>,
    /// `(2)`, untrained.
    pub action_mean: Param<Tensor<1>>,
    /// `(2)`, untrained.
    pub action_scale: Param<Tensor<1>>,
    /// Tokens per timestep (3 or 2).
    pub tokens_per_step: usize,
    /// Offset of `s_t` in its timestep: 1 after the per-step spec token, else 0.
    pub state_slot: usize,
    /// Heads of the decoder.
    pub n_heads: usize,
}

/// A batch in physical units, as [`Model::forward`] takes it.
#[derive(Clone, Debug)]
pub struct Input {
    /// `(b, t, 4)`.
    pub states: Tensor<3>,
    /// `(b, t, 2)`; `a_t` may be anything where only the action at `s_t` is wanted (causality).
    pub actions: Tensor<3>,
    /// The specs (PASTEL only; PACT ignores them).
    pub spec: SpecBatch,
}

/// What [`Model::forward`] returns, in normalised units.
#[derive(Clone, Debug)]
pub struct Output {
    /// `(b, t, 2)`: `a_t` predicted at `s_t` (the best-scored candidate, with several).
    pub action: Tensor<3>,
    /// `(b, t, modes, 2)` candidates and `(b, t, modes)` scores (logits), with several
    /// [`Config::action_modes`].
    pub modes: Option<(Tensor<4>, Tensor<3>)>,
    /// `(b, t, 4)`: `s_{t+1}` predicted at `a_t`.
    pub next_state: Tensor<3>,
    /// `(b, d)`: the spec embedding (PASTEL).
    pub spec: Option<Tensor<2>>,
    /// `(b, t · tokens_per_step, d)`: the cross-attention's output (PASTEL).
    pub cross: Option<Tensor<3>>,
}

impl Model {
    /// A model with fresh weights drawn from `seed`, on `device`.
    ///
    /// # Errors
    /// [`Error::Setting`] if `config` breaks a rule of [`Config::validate`], [`Error::Input`] if
    /// `norm` holds a scale that is not positive and finite.
    pub fn new(
        config: &Config,
        norm: &Normalization,
        seed: u64,
        device: &Device,
    ) -> Result<Self, Error> {
        config.validate()?;
        let mut scales = norm.state_scale.iter().chain(&norm.action_scale);
        let mut means = norm.state_mean.iter().chain(&norm.action_mean);
        if !scales.all(|s| s.is_finite() && *s > 0.0) || !means.all(|m| m.is_finite()) {
            return Err(Error::input(
                "normalization",
                format!("{norm:?}: scales must be positive and finite, means finite"),
            ));
        }
        let mut init = Init {
            rng: ChaCha8Rng::seed_from_u64(seed),
            device: device.clone(),
        };
        let c = config;
        let d = c.d_model;
        let n_tokens = c.max_steps * c.tokens_per_step();
        Ok(Model {
            state_embed: init.linear(STATE_DIM, d, STD),
            action_embed: init.linear(ACTION_DIM, d, STD),
            pos_token: init.matrix(n_tokens, d, STD),
            pos_step: init.matrix(c.max_steps, d, STD),
            drop: dropout(c.dropout),
            blocks: (0..c.n_layers)
                .map(|_| Block::new(&mut init, c, c.memory))
                .collect(),
            ln_f: init.layer_norm(d),
            spec_encoder: c.spec.then(|| SpecEncoder::new(&mut init, c)),
            cross: c.spec.then(|| CrossAttention::new(&mut init, c)),
            ln_cross: c.spec.then(|| init.layer_norm(d)),
            action_head: init.linear(d, ACTION_DIM * c.action_modes, STD),
            state_head: init.linear(d, STATE_DIM, STD),
            mode_head: (c.action_modes > 1).then(|| init.linear(d, c.action_modes, STD)),
            state_mean: init.constant(norm.state_mean),
            state_scale: init.constant(norm.state_scale),
            action_mean: init.constant(norm.action_mean),
            action_scale: init.constant(norm.action_scale),
            tokens_per_step: c.tokens_per_step(),
            state_slot: c.state_slot(),
            n_heads: c.n_heads,
        })
    }

    /// The device the weights live on.
    pub fn device(&self) -> Device {
        self.state_mean.val().device()
    }

    /// Whether this is PASTEL.
    pub fn is_pastel(&self) -> bool {
        self.spec_encoder.is_some()
    }

    /// Most timesteps a sequence may have.
    pub fn max_steps(&self) -> usize {
        self.pos_step.val().dims()[0]
    }

    /// `(b, t, 4)` physical → normalised.
    pub fn normalize_states(&self, s: Tensor<3>) -> Tensor<3> {
        (s - self.state_mean.val().unsqueeze::<3>()) / self.state_scale.val().unsqueeze::<3>()
    }

    /// `(b, t, 2)` physical → normalised.
    pub fn normalize_actions(&self, a: Tensor<3>) -> Tensor<3> {
        (a - self.action_mean.val().unsqueeze::<3>()) / self.action_scale.val().unsqueeze::<3>()
    }

    /// `(b, t, 2)` normalised → physical.
    pub fn denormalize_actions(&self, a: Tensor<3>) -> Tensor<3> {
        a * self.action_scale.val().unsqueeze::<3>() + self.action_mean.val().unsqueeze::<3>()
    }

    /// The spec embedding and memory of `spec`, or `None` for PACT.
    pub fn encode_spec(&self, spec: &SpecBatch) -> Option<Encoded> {
        self.spec_encoder.as_ref().map(|e| e.forward(spec))
    }

    /// The whole model on one batch.
    ///
    /// # Errors
    /// [`Error::Shape`] if the batch has more timesteps than `max_steps`, more spec tokens
    /// than the encoder's positions, or shapes that disagree.
    pub fn forward(&self, input: &Input) -> Result<Output, Error> {
        let spec = &input.spec;
        let [b, s, s_dim] = spec.tokens.dims();
        if self.is_pastel() {
            let max = self
                .spec_encoder
                .as_ref()
                .map_or(0, |e| e.pos.val().dims()[0]);
            if s > max || spec.pad.dims() != [b, s] || spec.adjacency.dims() != [b, s, s] {
                return Err(Error::shape(
                    "spec tokens",
                    format!(
                        "{:?} with padding {:?} and adjacency {:?}: at most {max} tokens, shapes \
                         must agree",
                        spec.tokens.dims(),
                        spec.pad.dims(),
                        spec.adjacency.dims()
                    ),
                ));
            }
            if s_dim != SPEC_FEATURES {
                return Err(Error::shape(
                    "spec tokens",
                    format!("{s_dim} features, the model reads {SPEC_FEATURES}"),
                ));
            }
        }
        self.decode(&input.states, &input.actions, self.encode_spec(spec))
    }

    /// The decoder (and cross-attention) given the encoded specs (PASTEL).
    ///
    /// # Errors
    /// As [`Model::forward`]; also a PASTEL model without `spec`.
    pub fn decode(
        &self,
        states: &Tensor<3>,
        actions: &Tensor<3>,
        encoded: Option<Encoded>,
    ) -> Result<Output, Error> {
        let [b, t, sd] = states.dims();
        let [ab, at, ad] = actions.dims();
        if t == 0
            || t > self.max_steps()
            || [ab, at] != [b, t]
            || sd != STATE_DIM
            || ad != ACTION_DIM
        {
            return Err(Error::shape(
                "states and actions",
                format!(
                    "{:?} and {:?}: need (b, t, {STATE_DIM}) and (b, t, {ACTION_DIM}) with 1 <= t \
                     <= {}",
                    states.dims(),
                    actions.dims(),
                    self.max_steps()
                ),
            ));
        }
        let spec = encoded.as_ref().map(|e| e.embedding.clone());
        if self.is_pastel() && spec.as_ref().is_none_or(|e| e.dims()[0] != b) {
            return Err(Error::shape(
                "spec embedding",
                "PASTEL needs one per sequence",
            ));
        }
        let k = self.tokens_per_step;
        let n = t * k;
        let s = self
            .state_embed
            .forward(self.normalize_states(states.clone())); // (b, t, d)
        let a = self
            .action_embed
            .forward(self.normalize_actions(actions.clone())); // (b, t, d)
        let [_, _, d] = s.dims();
        let mut per_step = Vec::with_capacity(k);
        if let (Some(e), true) = (&spec, self.state_slot == 1) {
            per_step.push(e.clone().reshape([b, 1, d]).expand([b, t, d])); // (b, t, d)
        }
        per_step.push(s);
        per_step.push(a);
        let x = Tensor::stack::<4>(per_step, 2).reshape([b, n, d]); // (b, n, d), step-major
        let pos_step = self.pos_step.val().narrow(0, 0, t); // (t, d)
        let pos_step = pos_step
            .reshape([1, t, 1, d])
            .expand([1, t, k, d])
            .reshape([1, n, d]);
        let pos_token = self.pos_token.val().narrow(0, 0, n).unsqueeze::<3>(); // (1, n, d)
        let mut x = self.drop.forward(x + pos_token + pos_step);
        let mask = expand_mask(causal_mask(n, &x.device()), b, self.n_heads);
        // Every token sees every real spec token.
        let memory = encoded.as_ref().map(|e| {
            let s = e.memory.dims()[1];
            let pad = e
                .pad
                .clone()
                .reshape([b, 1, 1, s])
                .expand([b, self.n_heads, n, s]);
            (e.memory.clone(), pad)
        });
        for block in &self.blocks {
            x = block.forward(x, mask.clone(), memory.as_ref().map(|(m, p)| (m, p)));
        }
        let h = self.ln_f.forward(x); // (b, n, d)
        let (z, cross) = match (&self.cross, &self.ln_cross, &spec) {
            (Some(cross), Some(ln), Some(e)) => {
                let c = cross.forward(e.clone(), h.clone()); // (b, n, d)
                (ln.forward(h + c.clone()), Some(c))
            }
            _ => (h, None),
        };
        let z = z.reshape([b, t, k, d]); // (b, t, k, d)
        let at_slot = |slot: usize| z.clone().narrow(2, slot, 1).reshape([b, t, d]);
        let at_state = at_slot(self.state_slot);
        let candidates = self.action_head.forward(at_state.clone()); // (b, t, 2 · modes)
        let (action, modes) = match &self.mode_head {
            None => (candidates, None),
            Some(head) => {
                let scores = head.forward(at_state); // (b, t, modes)
                let [_, _, k] = scores.dims();
                let candidates = candidates.reshape([b, t, k, ACTION_DIM]);
                // The first of equal best scores, as ONNX's ArgMax and the native decoder.
                let best = scores
                    .clone()
                    .argmax(2)
                    .reshape([b, t, 1, 1])
                    .expand([b, t, 1, ACTION_DIM]);
                let action = candidates
                    .clone()
                    .gather(2, best)
                    .reshape([b, t, ACTION_DIM]);
                (action, Some((candidates, scores)))
            }
        };
        Ok(Output {
            action, // (b, t, 2)
            modes,
            next_state: self.state_head.forward(at_slot(self.state_slot + 1)), // (b, t, 4)
            spec,
            cross,
        })
    }
}

/// The loss of one batch, and its parts.
#[derive(Clone, Debug)]
pub struct Loss {
    /// What is minimised: `prediction + spec_weight · spec`.
    pub total: Tensor<1>,
    /// MSE + MAE of the normalised actions and next states, over the unmasked steps (with
    /// several candidate actions: the nearest one's, relaxed, plus the scores' cross-entropy
    /// towards it).
    pub prediction: Tensor<1>,
    /// `1 − cos(spec embedding, mean cross-attention output)`, batch mean (0 for PACT).
    pub spec: Tensor<1>,
}

impl Model {
    /// The training loss: MSE + MAE on normalised actions `a_t` and next states `s_{t+1}` for
    /// `t < T − 1` (the last sample has neither), weighted by `mask` `(b, T)` (1 = learn step
    /// `t`, 0 = skip it), plus `spec_weight` times the spec-relevance term (PASTEL).
    ///
    /// # Errors
    /// As [`Model::forward`], and a `mask` whose shape is not `(b, T)`, or `T < 2`.
    pub fn loss(&self, input: &Input, mask: &Tensor<2>, spec_weight: f32) -> Result<Loss, Error> {
        let [b, t, _] = input.states.dims();
        if mask.dims() != [b, t] || t < 2 {
            return Err(Error::shape(
                "mask",
                format!("{:?}: need (b, t) = ({b}, {t}) with t >= 2", mask.dims()),
            ));
        }
        let out = self.forward(input)?;
        let m = t - 1;
        let weights = mask.clone().narrow(1, 0, m).reshape([b, m, 1]); // (b, m, 1)
        let count = weights.clone().sum().clamp_min(1.0); // (1)
        let target_a = self
            .normalize_actions(input.actions.clone())
            .narrow(1, 0, m);
        let target_s = self.normalize_states(input.states.clone()).narrow(1, 1, m);
        let err_s = out.next_state.narrow(1, 0, m) - target_s; // (b, m, 4)
        let mean_over_steps =
            |per_step: Tensor<3>| (per_step * weights.clone()).sum() / count.clone();
        // Squared plus absolute error, each component; the last axis is the channels.
        fn mse_mae<const D: usize>(e: Tensor<D>) -> Tensor<D> {
            e.clone().powf_scalar(2.0) + e.abs()
        }
        let term = |e: Tensor<3>, dims: usize| {
            mean_over_steps(mse_mae(e).sum_dim(2)) / dims as f32 // over (b, m, 1)
        };
        let action = match &out.modes {
            None => term(out.action.narrow(1, 0, m) - target_a, ACTION_DIM),
            Some((candidates, scores)) => {
                let k = candidates.dims()[2];
                let target = target_a
                    .reshape([b, m, 1, ACTION_DIM])
                    .expand([b, m, k, ACTION_DIM]);
                let e = candidates.clone().narrow(1, 0, m) - target; // (b, m, k, 2)
                let per_mode = mse_mae(e)
                    .sum_dim(3)
                    .reshape([b, m, k])
                    .div_scalar(ACTION_DIM as f32); // (b, m, k)
                // Winner-take-all, relaxed: the nearest candidate learns the expert's action,
                // the candidates' mean a little of it (so none is left untrained), and the
                // scores learn which candidate was nearest.
                let winner = per_mode.clone().argmin(2); // (b, m, 1)
                let nearest = per_mode.clone().gather(2, winner.clone()); // (b, m, 1)
                let spread = per_mode.mean_dim(2); // (b, m, 1)
                let regression =
                    nearest.mul_scalar(1.0 - MODE_RELAX) + spread.mul_scalar(MODE_RELAX);
                let scores = scores.clone().narrow(1, 0, m); // (b, m, k)
                let log_p = log_softmax(scores, 2);
                let chosen = log_p.gather(2, winner).neg(); // (b, m, 1)
                mean_over_steps(regression) + mean_over_steps(chosen).mul_scalar(MODE_SCORE_WEIGHT)
            }
        };
        let prediction = action + term(err_s, STATE_DIM);
        let spec = match (&out.spec, &out.cross) {
            (Some(e), Some(c)) => {
                let [_, _, d] = c.dims();
                let mean = c.clone().mean_dim(1).reshape([b, d]); // (b, d)
                let dot = (e.clone() * mean.clone()).sum_dim(1); // (b, 1)
                let norms = e.clone().powf_scalar(2.0).sum_dim(1).sqrt()
                    * mean.powf_scalar(2.0).sum_dim(1).sqrt();
                let cos = dot / norms.clamp_min(1e-8);
                cos.neg().add_scalar(1.0).mean() // (1)
            }
            _ => Tensor::zeros([1], &self.device()),
        };
        Ok(Loss {
            total: prediction.clone() + spec.clone().mul_scalar(spec_weight),
            prediction,
            spec,
        })
    }
}
