//! One decoding step of PASTEL or PACT, as llama2.c's `forward`: the weights borrowed from the
//! file, the sequence's state in a [`KvCache`], no allocation, O(t) work for the token at
//! position t.
//!
//! The recipe is the exported ONNX decode step's (and burn's forward pass at that position):
//! embed the token (state, action or spec), add its position and timestep embeddings; per
//! pre-LN block write its key and value into row t and attend over rows `0..=t`; final
//! LayerNorm; for PASTEL the spec embedding's query attends over the causal outputs so far
//! (the cross cache) and a LayerNorm closes the residual; the heads give the action and the
//! next state in physical units.

use libm::sqrtf;
use pastel_stl::tokens::{KINDS, Scale, Tokens, VERSION as TOKENIZER_VERSION, feature_len};

use crate::kernels::{add, attend, dense, gelu, layer_norm};
use crate::kv_cache::{KvCache, Parts};
use crate::spec_encoder::{self, SpecError};
use crate::weights::{Header, ModelKind, SpecEncoder, Weights};

/// A token of the sequence, physical units.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Token {
    /// PASTEL's spec token (the embedding set with [`Decoder::set_spec`]).
    Spec,
    /// A state `(x, y, vx, vy)`.
    State([f32; 4]),
    /// An action `(ux, uy)`.
    Action([f32; 2]),
}

/// What the heads say at a token, physical units.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Prediction {
    /// The action `a_t` (meaningful at a state token). May be NaN or out of the actuator
    /// bounds: the caller (the shield) decides.
    pub action: [f32; 2],
    /// The next state `s_{t+1}` (meaningful at an action token).
    pub next_state: [f32; 4],
}

/// Why a step was refused; the cache is unchanged.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[non_exhaustive]
pub enum DecodeError {
    /// Every position is written.
    CacheFull {
        /// The positions the model has.
        capacity: usize,
    },
    /// A state or action value is NaN or infinite.
    NonFinite,
    /// The cache was made for a model of another shape.
    CacheMismatch,
    /// A PASTEL token came before [`Decoder::set_spec`], or a spec token went to PACT.
    NoSpec,
    /// A spec embedding of the wrong length or with a NaN or infinity.
    BadSpec,
    /// A model with a spec memory was given an embedding alone
    /// ([`Decoder::set_spec_memory`] takes both), or a model without one a memory, or a memory
    /// of no rows, more rows than the model's `max_spec_tokens`, a length that is not a whole
    /// number of `d_model` rows, or a NaN or infinity.
    BadMemory,
    /// [`Decoder::step_observed`]'s attention buffer is shorter than the token's position + 1.
    AttentionBuffer {
        /// Weights the token has (its position + 1).
        needed: usize,
    },
}

impl core::fmt::Display for DecodeError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            DecodeError::CacheFull { capacity } => write!(
                f,
                "the sequence is full: all {capacity} positions are decoded (reset the cache)"
            ),
            DecodeError::NonFinite => write!(f, "a state or action value is NaN or infinite"),
            DecodeError::CacheMismatch => {
                write!(f, "the KV cache was made for a model of another shape")
            }
            DecodeError::NoSpec => write!(
                f,
                "PASTEL needs a spec embedding (Decoder::set_spec) before its first token, \
                 and PACT has no spec token"
            ),
            DecodeError::BadSpec => write!(
                f,
                "the spec embedding has the wrong length or a NaN or infinity"
            ),
            DecodeError::BadMemory => write!(
                f,
                "the spec memory is missing (a model with one needs Decoder::set_spec_memory), \
                 not wanted (a model without one), or not 1..=max_spec_tokens finite rows of \
                 d_model values"
            ),
            DecodeError::AttentionBuffer { needed } => write!(
                f,
                "the attention buffer needs at least {needed} values (the position + 1)"
            ),
        }
    }
}

impl core::error::Error for DecodeError {}

/// Why [`Decoder::load_spec`] refused a spec.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[non_exhaustive]
pub enum LoadSpecError {
    /// The model was trained with another tokenizer version (or vocabulary).
    Tokenizer {
        /// The model's `tokenizer_version`.
        model: u32,
    },
    /// The tokens have another number of signal channels than the model's predicates.
    Channels {
        /// The model's.
        model: usize,
        /// The tokens'.
        given: usize,
    },
    /// The spec encoder refused the tokens (PACT, too many, non-finite numbers).
    Encode(SpecError),
    /// The cache belongs to another model, or the embedding or the spec memory came out non-finite.
    Decode(DecodeError),
}

impl core::fmt::Display for LoadSpecError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            LoadSpecError::Tokenizer { model } => write!(
                f,
                "the model was trained with spec tokenizer version {model}; this is version \
                 {TOKENIZER_VERSION}"
            ),
            LoadSpecError::Channels { model, given } => write!(
                f,
                "the spec tokens have {given} channels; the model's predicates read {model}"
            ),
            LoadSpecError::Encode(e) => write!(f, "spec encoder: {e}"),
            LoadSpecError::Decode(e) => e.fmt(f),
        }
    }
}

impl core::error::Error for LoadSpecError {}

/// Tensor indices in the file's layout (`Header::layout`), by section.
#[derive(Clone, Copy, Debug)]
struct Index {
    /// `layer0.ln_1.weight`.
    blocks: usize,
    /// `ln_f.weight`.
    ln_f: usize,
    /// `cross.query.weight` (PASTEL).
    cross: usize,
    /// `action_head.weight`.
    heads: usize,
    /// `layer0.ln_m.weight` (with a spec memory).
    memory: usize,
}

/// Tensors per decoder block, in the layout's order.
const BLOCK: usize = 12;
/// Tensors of a block's attention to the spec memory (after the heads, layer by layer).
const MEMORY: usize = 8;

impl Index {
    fn of(h: &Header) -> Self {
        let blocks = 6;
        let ln_f = blocks + BLOCK * h.n_layers as usize;
        let after = ln_f + 2;
        let (cross, heads) = match h.kind {
            ModelKind::Pact => (0, after),
            ModelKind::Pastel => {
                let per = match h.encoder {
                    crate::weights::SpecEncoder::Gcn => 6,
                    _ => BLOCK,
                };
                // spec.embed (2), spec.pos, the encoder's layers, spec.ln/fc/out (6).
                let cross = after + 3 + per * h.encoder_layers as usize + 6;
                (cross, cross + 8)
            }
        };
        Index {
            blocks,
            ln_f,
            cross,
            heads,
            memory: heads + 4,
        }
    }
}

/// The decoder of a validated weight file.
#[derive(Clone, Copy, Debug)]
pub struct Decoder<'w> {
    weights: Weights<'w>,
    index: Index,
    parts: Parts,
}

impl<'w> Decoder<'w> {
    /// The decoder of `weights`.
    pub fn new(weights: Weights<'w>) -> Self {
        let h = weights.header();
        Decoder {
            index: Index::of(h),
            parts: Parts::of(h),
            weights,
        }
    }

    /// The model's header.
    pub fn header(&self) -> &Header {
        self.weights.header()
    }

    /// Tensor `i`'s values (the layout guarantees it exists for a validated file).
    fn t(&self, i: usize) -> &'w [f32] {
        self.weights.get(i).map_or(&[], |t| t.data)
    }

    /// Sets the sequence's spec embedding (PASTEL; from the spec encoder) and resets the
    /// cache: a new spec is a new sequence.
    ///
    /// # Errors
    /// [`DecodeError::NoSpec`] for PACT, [`DecodeError::BadSpec`] for an embedding of the
    /// wrong length or not finite, [`DecodeError::CacheMismatch`].
    pub fn set_spec(&self, cache: &mut KvCache<'_>, embedding: &[f32]) -> Result<(), DecodeError> {
        self.set_spec_and_memory(cache, embedding, None)
    }

    /// [`Decoder::set_spec`] for a model with a spec memory: the embedding and the memory, the
    /// spec encoder's output at each of the spec's `n` tokens (`n × d_model` values, what
    /// [`spec_encoder::encode_memory`] writes). Each block's keys and values of the memory are
    /// computed here, once per spec.
    ///
    /// # Errors
    /// As [`Decoder::set_spec`], and [`DecodeError::BadMemory`] for a memory out of shape or
    /// not finite, or a model without a memory.
    pub fn set_spec_memory(
        &self,
        cache: &mut KvCache<'_>,
        embedding: &[f32],
        memory: &[f32],
    ) -> Result<(), DecodeError> {
        self.set_spec_and_memory(cache, embedding, Some(memory))
    }

    fn set_spec_and_memory(
        &self,
        cache: &mut KvCache<'_>,
        embedding: &[f32],
        memory: Option<&[f32]>,
    ) -> Result<(), DecodeError> {
        let p = self.parts;
        if cache.parts != p {
            return Err(DecodeError::CacheMismatch);
        }
        if !p.pastel {
            return Err(DecodeError::NoSpec);
        }
        if embedding.len() != p.d || !embedding.iter().all(|v| v.is_finite()) {
            return Err(DecodeError::BadSpec);
        }
        let rows = match memory {
            Some(m) if p.spec_rows > 0 => m.len() / p.d,
            None if p.spec_rows == 0 => 0,
            _ => return Err(DecodeError::BadMemory),
        };
        if let Some(m) = memory
            && (rows == 0
                || rows > p.spec_rows
                || rows * p.d != m.len()
                || !m.iter().all(|v| v.is_finite()))
        {
            return Err(DecodeError::BadMemory);
        }
        cache.reset();
        if let Some(m) = memory {
            // The scratch's first 2d values hold one token's key and value on the way.
            let (head, scratch) = cache.buf.split_at_mut(p.scratch_at);
            self.fill_memory(head, m, &mut scratch[..2 * p.d]);
            cache.memory_len = rows;
        }
        let (spec, query) = cache.buf[p.spec_at..p.spec_at + 2 * p.d].split_at_mut(p.d);
        spec.copy_from_slice(embedding);
        // The cross-attention's query depends on the spec alone: once per sequence.
        let c = self.index.cross;
        dense(query, spec, self.t(c), self.t(c + 1));
        cache.has_spec = true;
        Ok(())
    }

    /// Each block's keys and values of the spec memory `rows` (`n × d`) into `caches`, through
    /// `kv` (2d values).
    fn fill_memory(&self, caches: &mut [f32], rows: &[f32], kv: &mut [f32]) {
        let p = self.parts;
        let hd = p.head_dim;
        for layer in 0..p.layers {
            let m = self.index.memory + MEMORY * layer;
            for (j, row) in rows.chunks_exact(p.d).enumerate() {
                dense(kv, row, self.t(m + 4), self.t(m + 5));
                for head in 0..p.heads {
                    for which in 0..2 {
                        let at = p.memory(layer, which, head, j);
                        let from = which * p.d + head * hd;
                        caches[at..at + hd].copy_from_slice(&kv[from..from + hd]);
                    }
                }
            }
        }
    }

    /// Encodes `tokens` with the model's own spec encoder, on board, and sets the embedding
    /// ([`Decoder::set_spec`]): a new spec is a new sequence. The encoder works inside the
    /// cache's buffer (which the new sequence overwrites anyway), so no other memory is needed.
    ///
    /// `scale` must be the one the model was trained with (the scenario's horizon and channel
    /// bounds), or the embedding means another spec.
    ///
    /// # Errors
    /// [`LoadSpecError`]: PACT, a tokenizer or channel count other than the model's, more
    /// tokens than it reads, or numbers that overflow. Every check runs before the cache is
    /// touched, so then the cache is unchanged; only an embedding or spec memory that comes out
    /// non-finite (which a validated file cannot cause for finite inputs) leaves it reset,
    /// without a spec.
    pub fn load_spec<const T: usize, const C: usize>(
        &self,
        cache: &mut KvCache<'_>,
        tokens: &Tokens<T, C>,
        scale: &Scale<C>,
    ) -> Result<(), LoadSpecError> {
        let p = self.parts;
        let h = self.weights.header();
        if cache.parts != p {
            return Err(LoadSpecError::Decode(DecodeError::CacheMismatch));
        }
        if !p.pastel {
            return Err(LoadSpecError::Encode(SpecError::NotPastel));
        }
        if h.tokenizer_version != u32::from(TOKENIZER_VERSION) || h.token_kinds != KINDS as u32 {
            return Err(LoadSpecError::Tokenizer {
                model: h.tokenizer_version,
            });
        }
        if h.channels as usize != C {
            return Err(LoadSpecError::Channels {
                model: h.channels as usize,
                given: C,
            });
        }
        let (n, max) = (tokens.len(), h.max_spec_tokens as usize);
        if n == 0 || n > max {
            return Err(LoadSpecError::Encode(SpecError::TokenCount { got: n, max }));
        }
        // Every token's numbers finite, before anything is written.
        let mut row = [0.0_f32; 64];
        let fixed = feature_len(C);
        if fixed > row.len() {
            return Err(LoadSpecError::Channels {
                model: h.channels as usize,
                given: C,
            });
        }
        for token in tokens.iter() {
            scale
                .features(token, &mut row[..fixed])
                .map_err(|_| LoadSpecError::Encode(SpecError::NonFinite))?;
            if !row[..fixed].iter().all(|v| v.is_finite()) {
                return Err(LoadSpecError::Encode(SpecError::NonFinite));
            }
        }

        cache.reset();
        let f = h.spec_features as usize;
        let gcn = h.encoder == SpecEncoder::Gcn;
        let (head, work) = cache.buf.split_at_mut(p.encoder_at);
        let embedding = &mut head[p.spec_at..p.spec_at + p.d];
        let (features, work) = work.split_at_mut(n * f);
        let (graph, work) = work.split_at_mut(if gcn { n * n } else { 0 });
        let (scratch, work) = work.split_at_mut(spec_encoder::scratch_len(h));
        // With a memory: the encoder's token outputs, then one token's key and value.
        let memory = p.spec_rows > 0;
        let (rows, work) = work.split_at_mut(if memory { n * p.d } else { 0 });
        let kv = &mut work[..if memory { 2 * p.d } else { 0 }];
        let encoded = spec_encoder::features(tokens.as_slice(), scale, features)
            .and_then(|()| {
                if gcn {
                    spec_encoder::adjacency(tokens.as_slice(), graph)
                } else {
                    Ok(())
                }
            })
            .and_then(|()| {
                let graph = if gcn { Some(&*graph) } else { None };
                if memory {
                    spec_encoder::encode_memory(
                        &self.weights,
                        features,
                        graph,
                        scratch,
                        embedding,
                        rows,
                    )
                } else {
                    spec_encoder::encode(&self.weights, features, graph, scratch, embedding)
                }
            });
        encoded.map_err(LoadSpecError::Encode)?;
        if memory {
            if !rows.iter().all(|v| v.is_finite()) {
                return Err(LoadSpecError::Decode(DecodeError::BadMemory));
            }
            self.fill_memory(head, rows, kv);
            cache.memory_len = n;
        }
        let (spec, query) = cache.buf[p.spec_at..p.spec_at + 2 * p.d].split_at_mut(p.d);
        if !spec.iter().all(|v| v.is_finite()) {
            return Err(LoadSpecError::Decode(DecodeError::BadSpec));
        }
        let c = self.index.cross;
        dense(query, spec, self.t(c), self.t(c + 1));
        cache.has_spec = true;
        Ok(())
    }

    /// Decodes `token` at the cache's next position and writes its keys and values.
    ///
    /// # Errors
    /// [`DecodeError`]; the cache is unchanged on error.
    pub fn step(&self, cache: &mut KvCache<'_>, token: Token) -> Result<Prediction, DecodeError> {
        self.decode(cache, token, None)
    }

    /// [`Decoder::step`], and where the token looked: `attention[..=pos]` receives the last
    /// block's self-attention weights over positions `0..=pos` (the token's own included),
    /// averaged over the heads, which sum to 1. The same prediction as `step`, bit for bit.
    ///
    /// # Errors
    /// [`DecodeError::AttentionBuffer`] if `attention` is shorter than `pos + 1`, and the
    /// errors of [`Decoder::step`]; the cache is unchanged on error.
    pub fn step_observed(
        &self,
        cache: &mut KvCache<'_>,
        token: Token,
        attention: &mut [f32],
    ) -> Result<Prediction, DecodeError> {
        let needed = cache.len + 1;
        let Some(weights) = attention.get_mut(..needed) else {
            return Err(DecodeError::AttentionBuffer { needed });
        };
        self.decode(cache, token, Some(weights))
    }

    fn decode(
        &self,
        cache: &mut KvCache<'_>,
        token: Token,
        mut attention: Option<&mut [f32]>,
    ) -> Result<Prediction, DecodeError> {
        let p = self.parts;
        let h = self.weights.header();
        if cache.parts != p {
            return Err(DecodeError::CacheMismatch);
        }
        let pos = cache.len;
        if pos >= p.rows {
            return Err(DecodeError::CacheFull { capacity: p.rows });
        }
        if p.pastel != cache.has_spec || (!p.pastel && token == Token::Spec) {
            return Err(DecodeError::NoSpec);
        }
        let finite = match token {
            Token::State(s) => s.iter().all(|v| v.is_finite()),
            Token::Action(a) => a.iter().all(|v| v.is_finite()),
            Token::Spec => true,
        };
        if !finite {
            return Err(DecodeError::NonFinite);
        }
        let (d, eps) = (p.d, h.layer_norm_eps);
        let cache_memory_len = cache.memory_len;
        let (caches, scratch) = cache.buf.split_at_mut(p.scratch_at);
        let (x, rest) = scratch.split_at_mut(d);
        let (xn, rest) = rest.split_at_mut(d);
        let (y, rest) = rest.split_at_mut(d);
        let (z, rest) = rest.split_at_mut(d);
        let (qkv, rest) = rest.split_at_mut(3 * d);
        let (hidden, rest) = rest.split_at_mut(4 * d);
        let scores = &mut rest[..p.rows.max(p.spec_rows)];

        // The token's embedding and its positions.
        let n = &h.norm;
        match token {
            Token::Spec => x.copy_from_slice(&caches[p.spec_at..p.spec_at + d]),
            Token::State(s) => {
                let v: [f32; 4] =
                    core::array::from_fn(|i| (s[i] - n.state_mean[i]) / n.state_scale[i]);
                dense(x, &v, self.t(0), self.t(1));
            }
            Token::Action(a) => {
                let v: [f32; 2] =
                    core::array::from_fn(|i| (a[i] - n.action_mean[i]) / n.action_scale[i]);
                dense(x, &v, self.t(2), self.t(3));
            }
        }
        let step = pos / h.tokens_per_step() as usize;
        let (pos_token, pos_step) = (self.t(4), self.t(5));
        for ((v, a), b) in x
            .iter_mut()
            .zip(&pos_token[pos * d..(pos + 1) * d])
            .zip(&pos_step[step * d..(step + 1) * d])
        {
            *v += a + b;
        }

        // The decoder blocks.
        let scale = 1.0 / sqrtf(p.head_dim as f32);
        if let Some(a) = attention.as_deref_mut() {
            a.fill(0.0);
        }
        for layer in 0..p.layers {
            let w = self.index.blocks + BLOCK * layer;
            layer_norm(xn, x, self.t(w), self.t(w + 1), eps);
            dense(qkv, xn, self.t(w + 2), self.t(w + 3));
            for head in 0..p.heads {
                let hd = p.head_dim;
                let (q, k, v) = (
                    &qkv[head * hd..(head + 1) * hd],
                    &qkv[d + head * hd..d + (head + 1) * hd],
                    &qkv[2 * d + head * hd..2 * d + (head + 1) * hd],
                );
                let rows = (p.kv(layer, 0, head, 0), p.kv(layer, 1, head, 0));
                let out = &mut y[head * hd..(head + 1) * hd];
                cache_and_attend(
                    caches,
                    rows,
                    pos,
                    (q, k, v),
                    out,
                    &mut scores[..=pos],
                    scale,
                );
                if layer + 1 == p.layers
                    && let Some(a) = attention.as_deref_mut()
                {
                    for (a, s) in a.iter_mut().zip(&scores[..=pos]) {
                        *a += s / p.heads as f32;
                    }
                }
            }
            dense(z, y, self.t(w + 4), self.t(w + 5));
            add(x, z);
            if p.spec_rows > 0 {
                // Every real spec token's key and value, written once per spec.
                let m = self.index.memory + MEMORY * layer;
                let rows = cache_memory_len;
                layer_norm(xn, x, self.t(m), self.t(m + 1), eps);
                let q = &mut qkv[..d];
                dense(q, xn, self.t(m + 2), self.t(m + 3));
                for head in 0..p.heads {
                    let hd = p.head_dim;
                    let (k, v) = (p.memory(layer, 0, head, 0), p.memory(layer, 1, head, 0));
                    attend(
                        &mut y[head * hd..(head + 1) * hd],
                        &q[head * hd..(head + 1) * hd],
                        &caches[k..k + rows * hd],
                        &caches[v..v + rows * hd],
                        &mut scores[..rows],
                        scale,
                    );
                }
                dense(z, y, self.t(m + 6), self.t(m + 7));
                add(x, z);
            }
            layer_norm(xn, x, self.t(w + 6), self.t(w + 7), eps);
            dense(hidden, xn, self.t(w + 8), self.t(w + 9));
            gelu(hidden);
            dense(z, hidden, self.t(w + 10), self.t(w + 11));
            add(x, z);
        }
        let f = self.index.ln_f;
        layer_norm(xn, x, self.t(f), self.t(f + 1), eps); // xn = h, the causal output

        // PASTEL: the spec's query over the causal outputs so far, then LayerNorm(h + c).
        let out: &[f32] = if p.pastel {
            let c = self.index.cross;
            // Keys and values of h, then the spec's query (set once per sequence) beside them,
            // laid out as the self-attention's (q | k | v) is read below.
            let (kv, query) = qkv.split_at_mut(2 * d);
            dense(kv, xn, self.t(c + 2), self.t(c + 3));
            query.copy_from_slice(&caches[p.spec_at + d..p.spec_at + 2 * d]);
            for head in 0..p.heads {
                let hd = p.head_dim;
                let head_of = |at: usize| &qkv[at + head * hd..at + (head + 1) * hd];
                let qkv_head = (head_of(2 * d), head_of(0), head_of(d));
                let rows = (p.cross(0, head, 0), p.cross(1, head, 0));
                let out = &mut y[head * hd..(head + 1) * hd];
                cache_and_attend(caches, rows, pos, qkv_head, out, &mut scores[..=pos], scale);
            }
            dense(z, y, self.t(c + 4), self.t(c + 5));
            add(z, xn);
            layer_norm(x, z, self.t(c + 6), self.t(c + 7), eps);
            x
        } else {
            xn
        };

        // The heads, back to physical units.
        let t = self.index.heads;
        let mut action = [0.0_f32; 2];
        let mut next_state = [0.0_f32; 4];
        dense(&mut action, out, self.t(t), self.t(t + 1));
        dense(&mut next_state, out, self.t(t + 2), self.t(t + 3));
        let physical = |v: &mut [f32], scale: &[f32], mean: &[f32]| {
            for ((v, s), m) in v.iter_mut().zip(scale).zip(mean) {
                *v = *v * s + m;
            }
        };
        physical(&mut action, &n.action_scale, &n.action_mean);
        physical(&mut next_state, &n.state_scale, &n.state_mean);
        cache.len = pos + 1;
        Ok(Prediction { action, next_state })
    }
}

/// One head at position `pos`: writes its key and value into row `pos` of the cache regions
/// starting at `rows` = (keys, values) offsets of `caches`, then attends with its query over
/// rows `0..=pos` into `out`.
fn cache_and_attend(
    caches: &mut [f32],
    (keys, values): (usize, usize),
    pos: usize,
    (q, k, v): (&[f32], &[f32], &[f32]),
    out: &mut [f32],
    scores: &mut [f32],
    scale: f32,
) {
    let hd = q.len();
    caches[keys + pos * hd..keys + (pos + 1) * hd].copy_from_slice(k);
    caches[values + pos * hd..values + (pos + 1) * hd].copy_from_slice(v);
    let seen = (pos + 1) * hd;
    attend(
        out,
        q,
        &caches[keys..keys + seen],
        &caches[values..values + seen],
        scores,
        scale,
    );
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::weights::SpecEncoder;
    use crate::weights::tests::{file, header, words};
    use alloc::vec;
    use alloc::vec::Vec;

    #[test]
    fn refused_tokens_leave_the_cache_unchanged() {
        for (kind, encoder) in [
            (ModelKind::Pact, SpecEncoder::None),
            (ModelKind::Pastel, SpecEncoder::Transformer),
        ] {
            let h = header(kind, encoder);
            let bytes = file(&h);
            let w = words(&bytes);
            let weights = Weights::parse(&bytemuck::cast_slice(&w)[..bytes.len()]).unwrap();
            let decoder = Decoder::new(weights);
            let mut storage = vec![0.0; KvCache::required_len(&h)];
            assert!(KvCache::new(&h, &mut storage[1..]).is_err());
            let mut cache = KvCache::new(&h, &mut storage).unwrap();
            let pastel = kind == ModelKind::Pastel;
            if pastel {
                assert_eq!(
                    decoder.step(&mut cache, Token::Spec),
                    Err(DecodeError::NoSpec)
                );
                let d = h.d_model as usize;
                assert_eq!(
                    decoder.set_spec(&mut cache, &vec![0.1; d - 1]),
                    Err(DecodeError::BadSpec)
                );
                assert_eq!(
                    decoder.set_spec(&mut cache, &vec![f32::NAN; d]),
                    Err(DecodeError::BadSpec)
                );
                decoder.set_spec(&mut cache, &vec![0.1; d]).unwrap();
                decoder.step(&mut cache, Token::Spec).unwrap();
            } else {
                assert_eq!(
                    decoder.step(&mut cache, Token::Spec),
                    Err(DecodeError::NoSpec)
                );
                assert_eq!(
                    decoder.set_spec(&mut cache, &[0.0; 8]),
                    Err(DecodeError::NoSpec)
                );
            }
            let first = decoder
                .step(&mut cache, Token::State([2.0, 3.0, 0.1, -0.1]))
                .unwrap();
            let at = cache.position();
            let before: Vec<f32> = cache.buf.to_vec();
            for bad in [f32::NAN, f32::INFINITY, f32::NEG_INFINITY] {
                assert_eq!(
                    decoder.step(&mut cache, Token::State([bad, 0.0, 0.0, 0.0])),
                    Err(DecodeError::NonFinite)
                );
                assert_eq!(
                    decoder.step(&mut cache, Token::Action([0.0, bad])),
                    Err(DecodeError::NonFinite)
                );
            }
            assert_eq!(cache.position(), at);
            assert_eq!(cache.buf[..], before[..], "a refused token writes nothing");
            // Fill every row; then the cache is full and says so.
            while cache.position() < cache.capacity() {
                decoder.step(&mut cache, Token::Action([0.1, 0.2])).unwrap();
            }
            assert_eq!(
                decoder.step(&mut cache, Token::Action([0.1, 0.2])),
                Err(DecodeError::CacheFull {
                    capacity: cache.capacity()
                })
            );
            // Reset: the same first token gives the same prediction.
            cache.reset();
            if pastel {
                decoder
                    .set_spec(&mut cache, &vec![0.1; h.d_model as usize])
                    .unwrap();
                decoder.step(&mut cache, Token::Spec).unwrap();
            }
            assert_eq!(
                decoder
                    .step(&mut cache, Token::State([2.0, 3.0, 0.1, -0.1]))
                    .unwrap(),
                first
            );
        }
    }

    #[test]
    fn an_observed_step_predicts_the_same_and_its_weights_sum_to_one() {
        let h = header(ModelKind::Pastel, SpecEncoder::Transformer);
        let bytes = file(&h);
        let w = words(&bytes);
        let decoder =
            Decoder::new(Weights::parse(&bytemuck::cast_slice(&w)[..bytes.len()]).unwrap());
        let (mut a, mut b) = (
            vec![0.0; KvCache::required_len(&h)],
            vec![0.0; KvCache::required_len(&h)],
        );
        let mut plain = KvCache::new(&h, &mut a).unwrap();
        let mut seen = KvCache::new(&h, &mut b).unwrap();
        for c in [&mut plain, &mut seen] {
            decoder.set_spec(c, &vec![0.3; h.d_model as usize]).unwrap();
        }
        let mut attention = vec![f32::NAN; 8];
        let tokens = [
            Token::Spec,
            Token::State([1.0, 2.0, 0.1, 0.0]),
            Token::Action([0.2, -0.1]),
            Token::Spec,
        ];
        for (pos, token) in tokens.into_iter().enumerate() {
            let expected = decoder.step(&mut plain, token).unwrap();
            // Too short a buffer is refused, and changes nothing.
            assert_eq!(
                decoder.step_observed(&mut seen, token, &mut attention[..pos]),
                Err(DecodeError::AttentionBuffer { needed: pos + 1 })
            );
            assert_eq!(
                decoder.step_observed(&mut seen, token, &mut attention),
                Ok(expected)
            );
            let sum: f32 = attention[..=pos].iter().sum();
            assert!((sum - 1.0).abs() < 1e-5, "{sum}");
            assert!(attention[..=pos].iter().all(|w| (0.0..=1.0).contains(w)));
        }
    }

    #[test]
    fn a_spec_memory_is_read_checked_and_copied() {
        let h = Header {
            memory: true,
            ..header(ModelKind::Pastel, SpecEncoder::Transformer)
        };
        let bytes = file(&h);
        let w = words(&bytes);
        let decoder =
            Decoder::new(Weights::parse(&bytemuck::cast_slice(&w)[..bytes.len()]).unwrap());
        let d = h.d_model as usize;
        let (mut a, mut b) = (
            vec![0.0; KvCache::required_len(&h)],
            vec![0.0; KvCache::required_len(&h)],
        );
        let mut cache = KvCache::new(&h, &mut a).unwrap();
        let embedding = vec![0.2; d];
        let memory: Vec<f32> = (0..3 * d).map(|i| (i % 7) as f32 * 0.1 - 0.3).collect();
        // The embedding alone, no rows, too many rows, a ragged row, a NaN: refused, and the
        // cache keeps its sequence.
        decoder
            .set_spec_memory(&mut cache, &embedding, &memory)
            .unwrap();
        decoder.step(&mut cache, Token::Spec).unwrap();
        let mut nan = memory.clone();
        nan[4] = f32::NAN;
        let too_many = vec![0.1; (h.max_spec_tokens as usize + 1) * d];
        for bad in [&[][..], &too_many, &memory[..d + 1], &nan] {
            assert_eq!(
                decoder.set_spec_memory(&mut cache, &embedding, bad),
                Err(DecodeError::BadMemory)
            );
        }
        assert_eq!(
            decoder.set_spec(&mut cache, &embedding),
            Err(DecodeError::BadMemory)
        );
        assert_eq!(cache.position(), 1);
        // The memory is read: other rows, another action; the same rows, the same.
        let state = Token::State([1.0, 2.0, 0.1, 0.0]);
        let first = decoder.step(&mut cache, state).unwrap();
        let mut again = |rows: &[f32]| {
            decoder
                .set_spec_memory(&mut cache, &embedding, rows)
                .unwrap();
            decoder.step(&mut cache, Token::Spec).unwrap();
            decoder.step(&mut cache, state).unwrap()
        };
        assert_eq!(again(&memory), first);
        assert_ne!(again(&memory[..2 * d]), first);
        // A copy carries the memory with the sequence.
        again(&memory);
        let mut copy = KvCache::new(&h, &mut b).unwrap();
        cache.copy_into(&mut copy).unwrap();
        let next = Token::Action([0.1, 0.1]);
        assert_eq!(
            decoder.step(&mut copy, next),
            decoder.step(&mut cache, next)
        );
        // A model without a memory takes none.
        let plain = header(ModelKind::Pastel, SpecEncoder::Transformer);
        let bytes = file(&plain);
        let w = words(&bytes);
        let decoder =
            Decoder::new(Weights::parse(&bytemuck::cast_slice(&w)[..bytes.len()]).unwrap());
        let mut c = vec![0.0; KvCache::required_len(&plain)];
        let mut cache = KvCache::new(&plain, &mut c).unwrap();
        assert_eq!(
            decoder.set_spec_memory(&mut cache, &embedding, &memory),
            Err(DecodeError::BadMemory)
        );
    }

    #[test]
    fn a_copied_cache_decodes_as_the_original() {
        let h = header(ModelKind::Pastel, SpecEncoder::Transformer);
        let bytes = file(&h);
        let w = words(&bytes);
        let decoder =
            Decoder::new(Weights::parse(&bytemuck::cast_slice(&w)[..bytes.len()]).unwrap());
        let (mut a, mut b) = (
            vec![0.0; KvCache::required_len(&h)],
            vec![0.0; KvCache::required_len(&h)],
        );
        let mut cache = KvCache::new(&h, &mut a).unwrap();
        let mut copy = KvCache::new(&h, &mut b).unwrap();
        decoder
            .set_spec(&mut cache, &vec![0.2; h.d_model as usize])
            .unwrap();
        for token in [
            Token::Spec,
            Token::State([1.0, 2.0, 0.0, 0.0]),
            Token::Action([0.3, -0.2]),
        ] {
            decoder.step(&mut cache, token).unwrap();
        }
        // Only the live part moves: the spec (embedding and query) and three written rows.
        let row = (h.n_layers as usize * 2 + 2) * h.d_model as usize;
        let spec = 2 * h.d_model as usize;
        assert_eq!(cache.copy_into(&mut copy).unwrap(), spec + 3 * row);
        let next = Token::Spec;
        assert_eq!(
            decoder.step(&mut copy, next),
            decoder.step(&mut cache, next)
        );
        // The copy imagines two tokens of its own; the original decodes two others. Syncing
        // from the shared position copies only the original's new rows, and from there on
        // the two decode alike again.
        let shared = cache.position();
        for token in [
            Token::State([9.0, 9.0, 1.0, 1.0]),
            Token::Action([1.0, 1.0]),
        ] {
            decoder.step(&mut copy, token).unwrap();
        }
        for token in [
            Token::State([1.5, 2.5, 0.1, 0.1]),
            Token::Action([0.2, 0.0]),
        ] {
            decoder.step(&mut cache, token).unwrap();
        }
        assert_eq!(cache.copy_newer_into(&mut copy, shared).unwrap(), 2 * row);
        assert_eq!(copy.position(), cache.position());
        assert_eq!(
            decoder.step(&mut copy, Token::Spec),
            decoder.step(&mut cache, Token::Spec)
        );
        let mut other = header(ModelKind::Pact, SpecEncoder::None);
        other.max_steps = 2;
        let mut c = vec![0.0; KvCache::required_len(&other)];
        let mut wrong = KvCache::new(&other, &mut c).unwrap();
        assert_eq!(
            cache.copy_into(&mut wrong),
            Err(crate::CacheError::ShapeMismatch)
        );
        assert_eq!(
            decoder.step(&mut wrong, Token::State([0.0; 4])),
            Err(DecodeError::CacheMismatch)
        );
    }
}
