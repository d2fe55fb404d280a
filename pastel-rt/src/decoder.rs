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

use crate::kernels::{add, attend, dense, dense_rows, gelu, layer_norm};
use crate::kv_cache::{KvCache, Parts};
use crate::spec_encoder::{self, SpecError};
use crate::weights::{Header, MAX_ACTION_MODES, ModelKind, SpecEncoder, Values, Weights};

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
#[derive(Clone, Copy, Debug, Default, PartialEq)]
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
    /// A PASTEL token came before [`Decoder::set_spec`], or a spec token went to a model
    /// without one (PACT, or PASTEL without the per-step spec token).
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
    /// [`Decoder::step_block`] was given no tokens, more than a tick's, or an output of
    /// another length.
    Block {
        /// Tokens a block may hold (`tokens_per_step`).
        max: usize,
    },
    /// [`Decoder::step_batch`] was given no caches, a token count that is not the same
    /// `m ≥ 1` for each cache, or an output of another length.
    Batch,
    /// [`Decoder::step_batch`]'s scratch is too short.
    BatchScratch {
        /// Values it needs ([`Decoder::batch_scratch_len`]).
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
                 and PACT or a PASTEL without the per-step spec token takes no spec token"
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
            DecodeError::Block { max } => write!(
                f,
                "a block holds 1..={max} tokens (one tick's) and an output per token"
            ),
            DecodeError::Batch => f.write_str(
                "a batch needs at least one cache, the same number (≥ 1) of tokens for each, \
                 and an output per token",
            ),
            DecodeError::BatchScratch { needed } => write!(
                f,
                "the batch scratch needs at least {needed} values (Decoder::batch_scratch_len)"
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
    /// `mode_head.weight` (with several candidate actions).
    modes: usize,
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
        let memory = heads + 4;
        let memory_tensors = if h.memory {
            MEMORY * h.n_layers as usize
        } else {
            0
        };
        Index {
            blocks,
            ln_f,
            cross,
            heads,
            memory,
            modes: memory + memory_tensors,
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

    /// Tensor `i`'s values, an f32 vector or table (the layout guarantees it exists for a
    /// validated file).
    fn t(&self, i: usize) -> &'w [f32] {
        self.weights.vector(i)
    }

    /// Matrix `i`, in the file's encoding.
    fn m(&self, i: usize) -> Values<'w> {
        self.weights.matrix(i)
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
        dense(query, spec, self.m(c), self.t(c + 1));
        cache.has_spec = true;
        Ok(())
    }

    /// Each block's keys and values of the spec memory `rows` (`n × d`) into `caches`, through
    /// `kv` (2d values).
    fn fill_memory(&self, caches: &mut [f32], rows: &[f32], kv: &mut [f32]) {
        let p = self.parts;
        for layer in 0..p.layers {
            let m = self.index.memory + MEMORY * layer;
            for (j, row) in rows.chunks_exact(p.d).enumerate() {
                dense(kv, row, self.m(m + 4), self.t(m + 5));
                write_rows(caches, kv, p.head_dim, |which, head| {
                    p.memory(layer, which, head, j)
                });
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
        dense(query, spec, self.m(c), self.t(c + 1));
        cache.has_spec = true;
        Ok(())
    }

    /// Decodes `token` at the cache's next position and writes its keys and values.
    ///
    /// # Errors
    /// [`DecodeError`]; the cache is unchanged on error.
    pub fn step(&self, cache: &mut KvCache<'_>, token: Token) -> Result<Prediction, DecodeError> {
        let mut out = [EMPTY];
        self.decode_own(cache, &[token], None, &mut out)?;
        Ok(out[0])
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
        let mut out = [EMPTY];
        self.decode_own(cache, &[token], Some(weights), &mut out)?;
        Ok(out[0])
    }

    /// Decodes a tick's `tokens` (at most `tokens_per_step` of them: `[a_{t−1}, spec, s_t]`,
    /// without `spec` for PACT and a model without the per-step spec token)
    /// at the cache's next positions in one pass over the weights, causal within the block;
    /// `out[i]` is what the heads say at `tokens[i]`. The same predictions as one
    /// [`Decoder::step`] per token (the same sums in the same order), at a third of the weight
    /// reads: the decoder is memory-bound, so that is most of a tick's time.
    ///
    /// ```
    /// # use pastel_rt::{Decoder, KvCache, Token, weights::{AlignedBytes, Weights}};
    /// # let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../models/pact.pstw");
    /// # let file = AlignedBytes::new(&std::fs::read(path).unwrap());
    /// # let weights = Weights::parse(file.as_bytes()).unwrap();
    /// let decoder = Decoder::new(weights);
    /// let mut storage = vec![0.0_f32; KvCache::required_len(decoder.header())];
    /// let mut cache = KvCache::new(decoder.header(), &mut storage).unwrap();
    /// let mut out = [Default::default(); 2];
    /// let tick = [Token::State([5.0, 1.0, 0.0, 0.0]), Token::Action([0.5, 0.0])];
    /// decoder.step_block(&mut cache, &tick, &mut out).unwrap();
    /// assert_eq!(cache.position(), 2);
    /// ```
    ///
    /// # Errors
    /// [`DecodeError::Block`] for no tokens, more than `tokens_per_step`, or an `out` of
    /// another length, and the errors of [`Decoder::step`]; the cache is unchanged on error.
    pub fn step_block(
        &self,
        cache: &mut KvCache<'_>,
        tokens: &[Token],
        out: &mut [Prediction],
    ) -> Result<(), DecodeError> {
        let max = self.parts.block;
        if tokens.is_empty() || tokens.len() > max || out.len() != tokens.len() {
            return Err(DecodeError::Block { max });
        }
        self.decode_own(cache, tokens, None, out)
    }

    /// Decodes `m = tokens.len() / caches.len()` tokens for each of `K = caches.len()`
    /// sequences in one pass over the weights: sequence `k` takes `tokens[k·m..(k+1)·m]` at
    /// its own next positions and `out[k·m..(k+1)·m]` receives its predictions. Each weight is
    /// fetched from memory once per batch instead of once per token (the arithmetic still
    /// grows with `K · m`); the results are those of [`Decoder::step`] per token.
    ///
    /// The caches are the caller's (one per sequence, of this model); `scratch` holds
    /// [`Decoder::batch_scratch_len`]`(tokens.len())` values or more.
    ///
    /// # Errors
    /// [`DecodeError::Batch`] for no caches, a token count that is not `m ≥ 1` per cache or an
    /// `out` of another length; [`DecodeError::BatchScratch`] for too little scratch; and the
    /// errors of [`Decoder::step`] for any sequence. Every check runs first: on error no cache
    /// is changed.
    pub fn step_batch(
        &self,
        caches: &mut [KvCache<'_>],
        tokens: &[Token],
        scratch: &mut [f32],
        out: &mut [Prediction],
    ) -> Result<(), DecodeError> {
        let k = caches.len();
        if k == 0
            || tokens.is_empty()
            || !tokens.len().is_multiple_of(k)
            || out.len() != tokens.len()
        {
            return Err(DecodeError::Batch);
        }
        // Every sequence first (each has room for its m tokens), so the scratch is bounded.
        let m = tokens.len() / k;
        for (cache, tokens) in caches.iter().zip(tokens.chunks_exact(m)) {
            self.check(cache, tokens)?;
        }
        let needed = self.batch_scratch_len(tokens.len());
        let Some(scratch) = scratch.get_mut(..needed) else {
            return Err(DecodeError::BatchScratch { needed });
        };
        self.forward(&mut Batch(&mut *caches), tokens, m, scratch, None, out);
        for cache in caches.iter_mut() {
            cache.len += m;
        }
        Ok(())
    }

    /// Scratch values [`Decoder::step_batch`] needs for `tokens` tokens in all (saturating: a
    /// count no batch can hold gives `usize::MAX`).
    pub fn batch_scratch_len(&self, tokens: usize) -> usize {
        self.parts.scratch_len(tokens)
    }

    /// Refuses what [`Decoder::forward`] must not see: another model's cache, too few free
    /// rows, a spec token without a spec (or for PACT), a non-finite state or action.
    fn check(&self, cache: &KvCache<'_>, tokens: &[Token]) -> Result<(), DecodeError> {
        let p = self.parts;
        if cache.parts != p {
            return Err(DecodeError::CacheMismatch);
        }
        if cache.len + tokens.len() > p.rows {
            return Err(DecodeError::CacheFull { capacity: p.rows });
        }
        if p.pastel != cache.has_spec || (!p.spec_token && tokens.contains(&Token::Spec)) {
            return Err(DecodeError::NoSpec);
        }
        let finite = |v: &[f32]| v.iter().all(|v| v.is_finite());
        let all_finite = tokens.iter().all(|t| match t {
            Token::State(s) => finite(s),
            Token::Action(a) => finite(a),
            Token::Spec => true,
        });
        if !all_finite {
            return Err(DecodeError::NonFinite);
        }
        Ok(())
    }

    /// One block for one cache, in the cache's own scratch.
    fn decode_own(
        &self,
        cache: &mut KvCache<'_>,
        tokens: &[Token],
        attention: Option<&mut [f32]>,
        out: &mut [Prediction],
    ) -> Result<(), DecodeError> {
        self.check(cache, tokens)?;
        let p = self.parts;
        let (caches, scratch) = cache.buf.split_at_mut(p.scratch_at);
        let mut one = One {
            caches,
            pos: cache.len,
            memory_len: cache.memory_len,
        };
        self.forward(&mut one, tokens, tokens.len(), scratch, attention, out);
        cache.len += tokens.len();
        Ok(())
    }

    /// The forward pass of `tokens` (`m` per sequence of `seqs`, checked), in `scratch`
    /// ([`Parts::scratch_len`] of `tokens.len()`): every dense layer runs over all the tokens at once
    /// ([`dense_rows`]), every attention per token over its own sequence's rows. `attention`
    /// (a single token only) receives the last block's weights.
    fn forward<S: Sequences + ?Sized>(
        &self,
        seqs: &mut S,
        tokens: &[Token],
        m: usize,
        scratch: &mut [f32],
        mut attention: Option<&mut [f32]>,
        out: &mut [Prediction],
    ) {
        let p = self.parts;
        let h = self.weights.header();
        let (d, eps, n) = (p.d, h.layer_norm_eps, tokens.len());
        let (x, rest) = scratch.split_at_mut(n * d);
        let (xn, rest) = rest.split_at_mut(n * d);
        let (y, rest) = rest.split_at_mut(n * d);
        let (z, rest) = rest.split_at_mut(n * d);
        let (qkv, rest) = rest.split_at_mut(3 * n * d);
        let (hidden, rest) = rest.split_at_mut(4 * n * d);
        let scores = &mut rest[..p.score_rows()];
        // Token r belongs to sequence r / m, at that sequence's position + r % m.
        let at = |seqs: &S, r: usize| (r / m, seqs.position(r / m) + r % m);

        // Each token's embedding and its positions.
        let norm = &h.norm;
        let per_step = h.tokens_per_step() as usize;
        let (pos_token, pos_step) = (self.t(4), self.t(5));
        for ((r, x), token) in x.chunks_exact_mut(d).enumerate().zip(tokens) {
            let (s, pos) = at(&*seqs, r);
            match *token {
                Token::Spec => x.copy_from_slice(&seqs.caches(s)[p.spec_at..p.spec_at + d]),
                Token::State(v) => {
                    let v: [f32; 4] =
                        core::array::from_fn(|i| (v[i] - norm.state_mean[i]) / norm.state_scale[i]);
                    dense(x, &v, self.m(0), self.t(1));
                }
                Token::Action(a) => {
                    let v: [f32; 2] = core::array::from_fn(|i| {
                        (a[i] - norm.action_mean[i]) / norm.action_scale[i]
                    });
                    dense(x, &v, self.m(2), self.t(3));
                }
            }
            let step = pos / per_step;
            for ((v, a), b) in x
                .iter_mut()
                .zip(&pos_token[pos * d..(pos + 1) * d])
                .zip(&pos_step[step * d..(step + 1) * d])
            {
                *v += a + b;
            }
        }

        // The decoder blocks.
        let hd = p.head_dim;
        if let Some(a) = attention.as_deref_mut() {
            a.fill(0.0);
        }
        let norm_rows = |out: &mut [f32], x: &[f32], g: usize, b: usize| {
            for (o, x) in out.chunks_exact_mut(d).zip(x.chunks_exact(d)) {
                layer_norm(o, x, self.t(g), self.t(b), eps);
            }
        };
        for layer in 0..p.layers {
            let w = self.index.blocks + BLOCK * layer;
            norm_rows(xn, x, w, w + 1);
            dense_rows(qkv, xn, self.m(w + 2), self.t(w + 3));
            // Every token's key and value into its row, then each attends causally.
            for (r, qkv) in qkv.chunks_exact(3 * d).enumerate() {
                let (s, pos) = at(&*seqs, r);
                let row = |which, head| p.kv(layer, which, head, pos);
                write_rows(seqs.caches(s), &qkv[d..], hd, row);
            }
            for ((r, y), qkv) in y
                .chunks_exact_mut(d)
                .enumerate()
                .zip(qkv.chunks_exact(3 * d))
            {
                let (s, pos) = at(&*seqs, r);
                let last = layer + 1 == p.layers;
                let observe = |scores: &[f32]| {
                    if let Some(a) = attention.as_deref_mut().filter(|_| last) {
                        for (a, s) in a.iter_mut().zip(scores) {
                            *a += s / p.heads as f32;
                        }
                    }
                };
                let rows = |head| (p.kv(layer, 0, head, 0), p.kv(layer, 1, head, 0));
                let q = &qkv[..d];
                attend_heads(
                    (y, q, hd),
                    (seqs.caches(s), rows),
                    &mut scores[..=pos],
                    observe,
                );
            }
            dense_rows(z, y, self.m(w + 4), self.t(w + 5));
            add(x, z);
            if p.spec_rows > 0 {
                // Every real spec token's key and value, written once per spec; the query in z.
                let mw = self.index.memory + MEMORY * layer;
                norm_rows(xn, x, mw, mw + 1);
                dense_rows(z, xn, self.m(mw + 2), self.t(mw + 3));
                for ((r, y), q) in y.chunks_exact_mut(d).enumerate().zip(z.chunks_exact(d)) {
                    let s = r / m;
                    let rows = seqs.memory_len(s);
                    let at = |head| (p.memory(layer, 0, head, 0), p.memory(layer, 1, head, 0));
                    attend_heads(
                        (y, q, hd),
                        (seqs.caches(s), at),
                        &mut scores[..rows],
                        |_| {},
                    );
                }
                dense_rows(z, y, self.m(mw + 6), self.t(mw + 7));
                add(x, z);
            }
            norm_rows(xn, x, w + 6, w + 7);
            dense_rows(hidden, xn, self.m(w + 8), self.t(w + 9));
            gelu(hidden);
            dense_rows(z, hidden, self.m(w + 10), self.t(w + 11));
            add(x, z);
        }
        let f = self.index.ln_f;
        norm_rows(xn, x, f, f + 1); // xn = h, the causal outputs

        // PASTEL: the spec's query over the causal outputs so far, then LayerNorm(h + c).
        let outputs: &[f32] = if p.pastel {
            let c = self.index.cross;
            let kv = &mut qkv[..2 * n * d];
            dense_rows(kv, xn, self.m(c + 2), self.t(c + 3));
            for (r, kv) in kv.chunks_exact(2 * d).enumerate() {
                let (s, pos) = at(&*seqs, r);
                write_rows(seqs.caches(s), kv, hd, |which, head| {
                    p.cross(which, head, pos)
                });
            }
            for (r, y) in y.chunks_exact_mut(d).enumerate() {
                let (s, pos) = at(&*seqs, r);
                let caches = seqs.caches(s);
                // The query depends on the spec alone: set once per sequence.
                let query = &caches[p.spec_at + d..p.spec_at + 2 * d];
                let rows = |head| (p.cross(0, head, 0), p.cross(1, head, 0));
                attend_heads((y, query, hd), (caches, rows), &mut scores[..=pos], |_| {});
            }
            dense_rows(z, y, self.m(c + 4), self.t(c + 5));
            add(z, xn);
            norm_rows(x, z, c + 6, c + 7);
            x
        } else {
            xn
        };

        // The heads, back to physical units.
        let t = self.index.heads;
        let physical = |v: &mut [f32], scale: &[f32], mean: &[f32]| {
            for ((v, s), m) in v.iter_mut().zip(scale).zip(mean) {
                *v = *v * s + m;
            }
        };
        let modes = h.action_modes as usize;
        for (prediction, row) in out.iter_mut().zip(outputs.chunks_exact(d)) {
            let Prediction { action, next_state } = prediction;
            if modes > 1 {
                // Every candidate and its score; the model acts on the best-scored.
                let mut candidates = [0.0; 2 * MAX_ACTION_MODES as usize];
                let mut scores = [0.0; MAX_ACTION_MODES as usize];
                let (candidates, scores) = (&mut candidates[..2 * modes], &mut scores[..modes]);
                dense(candidates, row, self.m(t), self.t(t + 1));
                let m = self.index.modes;
                dense(scores, row, self.m(m), self.t(m + 1));
                match best_scored(scores) {
                    Some(k) => action.copy_from_slice(&candidates[2 * k..2 * k + 2]),
                    // No candidate is best: the action is as broken as the scores, and the
                    // runtime refuses it as any non-finite output.
                    None => action.fill(f32::NAN),
                }
            } else {
                dense(action, row, self.m(t), self.t(t + 1));
            }
            dense(next_state, row, self.m(t + 2), self.t(t + 3));
            physical(action, &norm.action_scale, &norm.action_mean);
            physical(next_state, &norm.state_scale, &norm.state_mean);
        }
    }
}

/// The index of the highest score, the first of equal ones (ONNX's `ArgMax` and burn's
/// `argmax`), or `None` when a score is NaN (no order says which is best).
fn best_scored(scores: &[f32]) -> Option<usize> {
    if scores.iter().any(|s| s.is_nan()) {
        return None;
    }
    let mut best = 0;
    for (k, s) in scores.iter().enumerate().skip(1) {
        if *s > scores[best] {
            best = k;
        }
    }
    Some(best)
}

/// One token's keys and values (`kv`: `d` keys, then `d` values) into the cache rows that
/// `row(which, head)` locates (`which` 0 the keys, 1 the values), `hd` values per head.
fn write_rows(caches: &mut [f32], kv: &[f32], hd: usize, row: impl Fn(usize, usize) -> usize) {
    let d = kv.len() / 2;
    for head in 0..d / hd.max(1) {
        for which in 0..2 {
            let (at, from) = (row(which, head), which * d + head * hd);
            caches[at..at + hd].copy_from_slice(&kv[from..from + hd]);
        }
    }
}

/// One token's heads: head `h`'s slice of `q` (`hd` values each) attends over the first
/// `scores.len()` rows of the keys and values whose row 0 `rows(h)` locates in `caches`, into
/// its slice of `y`; `observe` sees each head's weights.
fn attend_heads(
    (y, q, hd): (&mut [f32], &[f32], usize),
    (caches, rows): (&[f32], impl Fn(usize) -> (usize, usize)),
    scores: &mut [f32],
    mut observe: impl FnMut(&[f32]),
) {
    let scale = 1.0 / sqrtf(hd as f32);
    let seen = scores.len() * hd;
    for head in 0..q.len() / hd.max(1) {
        let ((k, v), span) = (rows(head), head * hd..(head + 1) * hd);
        let (keys, values) = (&caches[k..k + seen], &caches[v..v + seen]);
        attend(&mut y[span.clone()], &q[span], keys, values, scores, scale);
        observe(scores);
    }
}

/// A prediction before the heads write it.
const EMPTY: Prediction = Prediction {
    action: [0.0; 2],
    next_state: [0.0; 4],
};

/// The sequences a forward pass decodes: for each, its cache rows (everything below the
/// scratch), its next position and its spec memory's rows.
trait Sequences {
    fn caches(&mut self, s: usize) -> &mut [f32];
    fn position(&self, s: usize) -> usize;
    fn memory_len(&self, s: usize) -> usize;
}

/// One cache, its scratch split off for the pass.
struct One<'b> {
    caches: &'b mut [f32],
    pos: usize,
    memory_len: usize,
}

impl Sequences for One<'_> {
    fn caches(&mut self, _: usize) -> &mut [f32] {
        self.caches
    }

    fn position(&self, _: usize) -> usize {
        self.pos
    }

    fn memory_len(&self, _: usize) -> usize {
        self.memory_len
    }
}

/// A batch of caches, the scratch the caller's.
struct Batch<'b, 'c>(&'b mut [KvCache<'c>]);

impl Sequences for Batch<'_, '_> {
    fn caches(&mut self, s: usize) -> &mut [f32] {
        self.0[s].buf
    }

    fn position(&self, s: usize) -> usize {
        self.0[s].len
    }

    fn memory_len(&self, s: usize) -> usize {
        self.0[s].memory_len
    }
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
    fn a_model_without_the_per_step_spec_token_refuses_one() {
        let h = Header {
            memory: true,
            spec_token: false,
            ..header(ModelKind::Pastel, SpecEncoder::Transformer)
        };
        let bytes = file(&h);
        let w = words(&bytes);
        let decoder =
            Decoder::new(Weights::parse(&bytemuck::cast_slice(&w)[..bytes.len()]).unwrap());
        let mut storage = vec![0.0; KvCache::required_len(&h)];
        let mut cache = KvCache::new(&h, &mut storage).unwrap();
        assert_eq!(cache.capacity(), 2 * h.max_steps as usize);
        start(&decoder, &mut cache, 0);
        assert_eq!(
            decoder.step(&mut cache, Token::Spec),
            Err(DecodeError::NoSpec)
        );
        let mut out = [Prediction::default(); 3];
        let state = Token::State([1.0, 2.0, 0.0, 0.0]);
        let with_spec = [Token::Action([0.1, 0.0]), Token::Spec, state];
        assert_eq!(
            decoder.step_block(&mut cache, &with_spec, &mut out),
            Err(DecodeError::Block { max: 2 })
        );
        assert_eq!(
            decoder.step_block(&mut cache, &[Token::Spec, state], &mut out[..2]),
            Err(DecodeError::NoSpec)
        );
        assert_eq!(cache.position(), 0, "refusals write nothing");
        decoder
            .step_block(&mut cache, &[state], &mut out[..1])
            .unwrap();
        assert_eq!(cache.position(), 1);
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

    /// The models a parity test runs: PACT, PASTEL with each encoder, PASTEL with a memory
    /// (with and without the per-step spec token), one wide enough (d = 64) for the dense
    /// kernel's register tiles, and PASTEL and PACT with several candidate actions.
    fn models() -> Vec<Header> {
        vec![
            header(ModelKind::Pact, SpecEncoder::None),
            header(ModelKind::Pastel, SpecEncoder::Transformer),
            header(ModelKind::Pastel, SpecEncoder::Gcn),
            Header {
                memory: true,
                ..header(ModelKind::Pastel, SpecEncoder::Transformer)
            },
            Header {
                memory: true,
                spec_token: false,
                ..header(ModelKind::Pastel, SpecEncoder::Transformer)
            },
            Header {
                memory: true,
                d_model: 64,
                ..header(ModelKind::Pastel, SpecEncoder::Transformer)
            },
            Header {
                memory: true,
                action_modes: 3,
                ..header(ModelKind::Pastel, SpecEncoder::Transformer)
            },
            Header {
                action_modes: 2,
                ..header(ModelKind::Pact, SpecEncoder::None)
            },
        ]
    }

    #[test]
    fn the_best_score_is_the_first_of_equal_ones_and_a_nan_has_none() {
        assert_eq!(best_scored(&[0.5]), Some(0));
        assert_eq!(best_scored(&[0.1, 0.7, 0.7, -3.0]), Some(1));
        assert_eq!(best_scored(&[f32::NEG_INFINITY, f32::INFINITY]), Some(1));
        assert_eq!(best_scored(&[1.0, f32::NAN]), None);
        assert_eq!(best_scored(&[f32::NAN, 1.0]), None);
    }

    /// Sequence `k`'s tick `t`: `[a_{t−1}, spec, s_t]` (without the spec token for PACT and
    /// a model without one, tick 0 without the action), numbers that differ by sequence and
    /// tick.
    fn tick(h: &Header, k: usize, t: usize) -> Vec<Token> {
        let f = (k * 7 + t) as f32 * 0.13;
        let mut tokens = Vec::new();
        if t > 0 {
            tokens.push(Token::Action([0.3 - f * 0.1, f.sin() * 0.4]));
        }
        if h.spec_token {
            tokens.push(Token::Spec);
        }
        tokens.push(Token::State([1.0 + f, 9.0 - f, f.cos() * 0.5, -0.2]));
        tokens
    }

    /// Starts a sequence in `cache`: a spec embedding and memory of sequence `k`'s own.
    fn start(decoder: &Decoder<'_>, cache: &mut KvCache<'_>, k: usize) {
        let h = *decoder.header();
        let d = h.d_model as usize;
        let embedding: Vec<f32> = (0..d).map(|i| ((i + k) % 5) as f32 * 0.1).collect();
        if h.kind == ModelKind::Pact {
            cache.reset();
        } else if h.memory {
            let memory: Vec<f32> = (0..(2 + k) * d)
                .map(|i| (i % 7) as f32 * 0.1 - 0.3)
                .collect();
            decoder.set_spec_memory(cache, &embedding, &memory).unwrap();
        } else {
            decoder.set_spec(cache, &embedding).unwrap();
        }
    }

    /// Everything a sequence keeps (the scratch is not part of it).
    fn kept<'a>(cache: &'a KvCache<'_>) -> &'a [f32] {
        &cache.buf[..cache.parts.scratch_at]
    }

    #[test]
    fn a_block_and_a_batch_predict_as_one_step_per_token() {
        for h in models() {
            let bytes = file(&h);
            let w = words(&bytes);
            let decoder =
                Decoder::new(Weights::parse(&bytemuck::cast_slice(&w)[..bytes.len()]).unwrap());
            let len = KvCache::required_len(&h);
            // One tick fewer than the model holds: room for the offsets below.
            let ticks = h.max_steps as usize - 1;
            const K: usize = 3;
            let mut stepped: Vec<Vec<f32>> = vec![vec![0.0; len]; K];
            let mut blocked: Vec<Vec<f32>> = vec![vec![0.0; len]; K];
            let mut batched: Vec<Vec<f32>> = vec![vec![0.0; len]; K];
            let mut stepped: Vec<KvCache<'_>> = stepped
                .iter_mut()
                .map(|b| KvCache::new(&h, b).unwrap())
                .collect();
            let mut blocked: Vec<KvCache<'_>> = blocked
                .iter_mut()
                .map(|b| KvCache::new(&h, b).unwrap())
                .collect();
            let mut batched: Vec<KvCache<'_>> = batched
                .iter_mut()
                .map(|b| KvCache::new(&h, b).unwrap())
                .collect();
            // Sequence k starts k tokens further on: the batch's positions differ.
            for k in 0..K {
                for cache in [&mut stepped[k], &mut blocked[k], &mut batched[k]] {
                    start(&decoder, cache, k);
                    for _ in 0..k {
                        decoder
                            .step(cache, Token::State([1.0, 2.0, 0.0, 0.0]))
                            .unwrap();
                    }
                }
            }
            // Tick 0 has one token fewer (no action yet): batched as its own shape.
            for t in 0..ticks {
                let tokens: Vec<Token> = (0..K).flat_map(|k| tick(&h, k, t)).collect();
                let m = tokens.len() / K;
                let mut one = Vec::new();
                for (k, cache) in stepped.iter_mut().enumerate() {
                    for token in &tokens[k * m..(k + 1) * m] {
                        one.push(decoder.step(cache, *token).unwrap());
                    }
                }
                let mut block = vec![Prediction::default(); tokens.len()];
                for (k, cache) in blocked.iter_mut().enumerate() {
                    let range = k * m..(k + 1) * m;
                    decoder
                        .step_block(cache, &tokens[range.clone()], &mut block[range])
                        .unwrap();
                }
                let mut batch = vec![Prediction::default(); tokens.len()];
                let mut scratch = vec![f32::NAN; decoder.batch_scratch_len(tokens.len())];
                decoder
                    .step_batch(&mut batched, &tokens, &mut scratch, &mut batch)
                    .unwrap();
                // The same sums in the same order: bit for bit.
                assert_eq!(block, one, "{:?}, tick {t}", h.kind);
                assert_eq!(batch, one, "{:?}, tick {t}", h.kind);
            }
            for k in 0..K {
                assert_eq!(blocked[k].position(), stepped[k].position());
                assert_eq!(batched[k].position(), stepped[k].position());
                assert_eq!(kept(&blocked[k]), kept(&stepped[k]));
                assert_eq!(kept(&batched[k]), kept(&stepped[k]));
            }
        }
    }

    /// `bytes` (any encoding) written again as f32 with the values the kernels read: the
    /// widened f16 or the int8 times its scale.
    fn widened(bytes: &[u8]) -> (Header, Vec<u8>) {
        let w = words(bytes);
        let weights = Weights::parse(&bytemuck::cast_slice(&w)[..bytes.len()]).unwrap();
        let plain = crate::weights::convert(&weights, crate::weights::Encoding::F32).unwrap();
        let h = Header {
            weights: crate::weights::Encoding::F32,
            ..*weights.header()
        };
        (h, plain)
    }

    /// An f16 model decodes exactly as the f32 model of its widened values (the kernel widens
    /// as it reads and sums in the same order); an int8 one within 1e-5 relative (it applies
    /// each column's scale to the sum instead of to every weight). Spec encoder included.
    #[test]
    fn f16_and_int8_weights_decode_as_their_widened_f32_values() {
        use crate::weights::Encoding;
        for base in models() {
            for encoding in [Encoding::F16, Encoding::Int8] {
                let h = Header {
                    weights: encoding,
                    ..base
                };
                let bytes = file(&h);
                let (plain_h, plain) = widened(&bytes);
                let (w, pw) = (words(&bytes), words(&plain));
                let coded = Weights::parse(&bytemuck::cast_slice(&w)[..bytes.len()]).unwrap();
                let exact = Weights::parse(&bytemuck::cast_slice(&pw)[..plain.len()]).unwrap();
                let close = |a: f32, b: f32| match encoding {
                    Encoding::F16 => a.to_bits() == b.to_bits(),
                    _ => (a - b).abs() <= 1e-5 * (1.0 + b.abs()),
                };
                if h.kind == ModelKind::Pastel {
                    let (d, n) = (h.d_model as usize, 4);
                    let features: Vec<f32> = (0..n * h.spec_features as usize)
                        .map(|i| (i % 9) as f32 * 0.2 - 0.8)
                        .collect();
                    let adjacency = vec![0.25; n * n];
                    let adjacency = (h.encoder == SpecEncoder::Gcn).then_some(&adjacency[..]);
                    let mut scratch = vec![0.0; spec_encoder::scratch_len(&h)];
                    let (mut a, mut b) = (vec![0.0; d], vec![0.0; d]);
                    let (mut ma, mut mb) = (vec![0.0; n * d], vec![0.0; n * d]);
                    spec_encoder::encode_memory(
                        &coded,
                        &features,
                        adjacency,
                        &mut scratch,
                        &mut a,
                        &mut ma,
                    )
                    .unwrap();
                    spec_encoder::encode_memory(
                        &exact,
                        &features,
                        adjacency,
                        &mut scratch,
                        &mut b,
                        &mut mb,
                    )
                    .unwrap();
                    for (x, y) in a.iter().chain(&ma).zip(b.iter().chain(&mb)) {
                        assert!(close(*x, *y), "{encoding} encoder: {x} vs {y}");
                    }
                }
                let (one, two) = (Decoder::new(coded), Decoder::new(exact));
                assert_eq!(*two.header(), plain_h);
                let len = KvCache::required_len(&h);
                let (mut sa, mut sb) = (vec![0.0; len], vec![0.0; len]);
                let mut ca = KvCache::new(&h, &mut sa).unwrap();
                let mut cb = KvCache::new(&plain_h, &mut sb).unwrap();
                start(&one, &mut ca, 1);
                start(&two, &mut cb, 1);
                for t in 0..h.max_steps as usize {
                    for token in tick(&h, 1, t) {
                        let (p, q) = (
                            one.step(&mut ca, token).unwrap(),
                            two.step(&mut cb, token).unwrap(),
                        );
                        for (x, y) in p
                            .action
                            .iter()
                            .chain(&p.next_state)
                            .zip(q.action.iter().chain(&q.next_state))
                        {
                            assert!(
                                close(*x, *y),
                                "{encoding} {:?} d={} tick {t}: {x} vs {y}",
                                h.kind,
                                h.d_model
                            );
                        }
                    }
                }
            }
        }
    }

    #[test]
    fn a_refused_block_or_batch_changes_no_cache() {
        let h = header(ModelKind::Pastel, SpecEncoder::Transformer);
        let bytes = file(&h);
        let w = words(&bytes);
        let decoder =
            Decoder::new(Weights::parse(&bytemuck::cast_slice(&w)[..bytes.len()]).unwrap());
        let len = KvCache::required_len(&h);
        let (mut a, mut b) = (vec![0.0; len], vec![0.0; len]);
        let mut caches = [
            KvCache::new(&h, &mut a).unwrap(),
            KvCache::new(&h, &mut b).unwrap(),
        ];
        for (k, cache) in caches.iter_mut().enumerate() {
            start(&decoder, cache, k);
        }
        let good = tick(&h, 0, 1);
        let mut nan = good.clone();
        nan[2] = Token::State([0.0, f32::NAN, 0.0, 0.0]);
        let before: Vec<Vec<f32>> = caches.iter().map(|c| c.buf.to_vec()).collect();
        let mut out = [Prediction::default(); 8];
        let max = h.tokens_per_step() as usize;
        let [first, _] = &mut caches;
        // Blocks: none, more than a tick, a short output, a NaN in the last token.
        let four = [good.clone(), vec![Token::Spec]].concat();
        assert_eq!(
            decoder.step_block(first, &[], &mut out[..0]),
            Err(DecodeError::Block { max })
        );
        assert_eq!(
            decoder.step_block(first, &four, &mut out[..4]),
            Err(DecodeError::Block { max })
        );
        assert_eq!(
            decoder.step_block(first, &good, &mut out[..2]),
            Err(DecodeError::Block { max })
        );
        assert_eq!(
            decoder.step_block(first, &nan, &mut out[..3]),
            Err(DecodeError::NonFinite)
        );
        // Batches: no caches, a ragged count, a short output or scratch, one bad sequence.
        let mut scratch = vec![0.0; decoder.batch_scratch_len(6)];
        let both = [good.clone(), good.clone()].concat();
        let one_bad = [good.clone(), nan.clone()].concat();
        assert_eq!(
            decoder.step_batch(&mut [], &both, &mut scratch, &mut out[..6]),
            Err(DecodeError::Batch)
        );
        assert_eq!(
            decoder.step_batch(&mut caches, &both[..5], &mut scratch, &mut out[..5]),
            Err(DecodeError::Batch)
        );
        assert_eq!(
            decoder.step_batch(&mut caches, &both, &mut scratch, &mut out[..5]),
            Err(DecodeError::Batch)
        );
        assert_eq!(
            decoder.step_batch(&mut caches, &both, &mut scratch[..10], &mut out[..6]),
            Err(DecodeError::BatchScratch {
                needed: decoder.batch_scratch_len(6)
            })
        );
        assert_eq!(
            decoder.step_batch(&mut caches, &one_bad, &mut scratch, &mut out[..6]),
            Err(DecodeError::NonFinite)
        );
        for (cache, before) in caches.iter().zip(&before) {
            assert_eq!(cache.position(), 0);
            assert_eq!(&cache.buf[..], &before[..]);
        }
        // A block that would pass the last row is refused whole.
        let [first, _] = &mut caches;
        while first.position() + 3 <= first.capacity() {
            decoder.step_block(first, &good, &mut out[..3]).unwrap();
        }
        let at = first.position();
        assert_eq!(
            decoder.step_block(first, &good, &mut out[..3]),
            Err(DecodeError::CacheFull {
                capacity: first.capacity()
            })
        );
        assert_eq!(first.position(), at);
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
