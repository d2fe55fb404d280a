//! The decoder's state for one sequence, in memory the caller owns.
//!
//! One `&mut [f32]` of [`KvCache::required_len`] values holds everything a sequence changes:
//! PASTEL's spec embedding and its cross-attention query, for a model with a spec memory the
//! memory's keys and values in every layer (`(layers, 2, heads, S, head_dim)`, `S` =
//! `max_spec_tokens`, written once per spec), the self-attention keys and values
//! of every layer (`(layers, 2, heads, T, head_dim)`, the ONNX graph's `past_key_values`),
//! PASTEL's cross-attention keys and values (`(2, heads, T, head_dim)`), and the decoder's
//! scratch. `T` = `max_steps × tokens_per_step`. Nothing is allocated; a copy for a
//! look-ahead is [`KvCache::copy_into`] another buffer of the same length.
//!
//! A new spec starts a new sequence, so while [`Decoder::load_spec`](crate::Decoder::load_spec)
//! encodes one on board, everything after the spec embedding (and the spec memory, which it
//! fills) is its working memory: the buffer is as long as the larger of the two needs, never
//! their sum. A spec memory costs `2 × layers × max_spec_tokens × d_model` values (65,536, or
//! 256 KiB, at d = 128, 4 layers, 64 tokens).

use crate::weights::{Header, ModelKind};

/// Why a cache cannot be made or used.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[non_exhaustive]
pub enum CacheError {
    /// The buffer's length is not [`KvCache::required_len`] of the header.
    WrongLength {
        /// What the header needs.
        expected: usize,
        /// What was given.
        got: usize,
    },
    /// Every row is written: the sequence is as long as the model's positions.
    Full {
        /// Rows of the cache.
        rows: usize,
    },
    /// The two caches belong to models of different shapes.
    ShapeMismatch,
}

impl core::fmt::Display for CacheError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            CacheError::WrongLength { expected, got } => write!(
                f,
                "KV cache buffer of {got} values; this model needs exactly {expected} \
                 (KvCache::required_len)"
            ),
            CacheError::Full { rows } => {
                write!(
                    f,
                    "KV cache full: all {rows} positions are written (reset it)"
                )
            }
            CacheError::ShapeMismatch => write!(f, "the caches belong to models of other shapes"),
        }
    }
}

impl core::error::Error for CacheError {}

/// Offsets of the parts of a cache buffer, from a header.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct Parts {
    pub d: usize,
    pub heads: usize,
    pub head_dim: usize,
    pub layers: usize,
    pub rows: usize,
    pub pastel: bool,
    /// A spec token is one of every tick's tokens (PASTEL with the per-step spec token).
    pub spec_token: bool,
    /// `spec (d), cross query (d)` at 0 (PASTEL; else 0 long).
    pub spec_at: usize,
    /// Rows of the spec memory (`max_spec_tokens` with a memory, else 0).
    pub spec_rows: usize,
    /// `(layers, 2, heads, spec_rows, head_dim)` after the spec (0 long without a memory).
    pub memory_at: usize,
    /// `(layers, 2, heads, rows, head_dim)` after the memory.
    pub kv_at: usize,
    /// `(2, heads, rows, head_dim)` after the self-attention cache (PASTEL; else 0 long).
    pub cross_at: usize,
    /// Tokens one forward pass in the cache's own scratch may hold: a tick's.
    pub block: usize,
    /// Scratch of a forward pass over `block` tokens ([`Parts::scratch_len`]).
    pub scratch_at: usize,
    /// Where the on-board spec encoder's working memory starts (after the spec embedding).
    pub encoder_at: usize,
    pub len: usize,
}

impl Parts {
    pub(crate) fn of(h: &Header) -> Self {
        let d = h.d_model as usize;
        let heads = h.n_heads as usize;
        let head_dim = d / heads.max(1);
        let layers = h.n_layers as usize;
        let rows = h.max_tokens() as usize;
        let pastel = h.kind == ModelKind::Pastel;
        let kv_len = layers * 2 * heads * rows * head_dim;
        let cross_len = if pastel {
            2 * heads * rows * head_dim
        } else {
            0
        };
        let spec_len = if pastel { 2 * d } else { 0 };
        let spec_rows = if pastel && h.memory {
            h.max_spec_tokens as usize
        } else {
            0
        };
        let memory_len = layers * 2 * heads * spec_rows * head_dim;
        let block = h.tokens_per_step() as usize;
        let scratch_len = forward_scratch(d, rows.max(spec_rows), block);
        let spec_at = 0;
        let memory_at = spec_at + spec_len;
        let kv_at = memory_at + memory_len;
        let cross_at = kv_at + kv_len;
        let scratch_at = cross_at + cross_len;
        let decoding = scratch_at + scratch_len;
        // The encoder works after the memory, which it fills from its token outputs.
        let encoder_at = memory_at + memory_len;
        let encoding = if pastel {
            // With a memory: the token outputs (spec_rows × d) and one key and value (2d).
            let memory = if spec_rows > 0 {
                (spec_rows + 2) * d
            } else {
                0
            };
            encoder_at + crate::spec_encoder::working_len(h) + memory
        } else {
            0
        };
        Parts {
            d,
            heads,
            head_dim,
            layers,
            rows,
            pastel,
            spec_token: h.spec_token,
            spec_at,
            spec_rows,
            block,
            memory_at,
            kv_at,
            cross_at,
            scratch_at,
            encoder_at,
            len: decoding.max(encoding),
        }
    }

    /// Scratch values of a forward pass over `tokens` tokens.
    pub(crate) fn scratch_len(&self, tokens: usize) -> usize {
        forward_scratch(self.d, self.score_rows(), tokens)
    }

    /// The most attention scores one head of one token needs: over the cache's rows or the
    /// spec memory's.
    pub(crate) fn score_rows(&self) -> usize {
        self.rows.max(self.spec_rows)
    }

    /// Offset of row `row` of head `head`'s keys (`which` = 0) or values (1) in layer `layer`.
    pub(crate) fn kv(&self, layer: usize, which: usize, head: usize, row: usize) -> usize {
        self.kv_at + (((layer * 2 + which) * self.heads + head) * self.rows + row) * self.head_dim
    }

    /// The same in the spec memory (`row` a spec token).
    pub(crate) fn memory(&self, layer: usize, which: usize, head: usize, row: usize) -> usize {
        self.memory_at
            + (((layer * 2 + which) * self.heads + head) * self.spec_rows + row) * self.head_dim
    }

    /// The same in the cross-attention cache.
    pub(crate) fn cross(&self, which: usize, head: usize, row: usize) -> usize {
        self.cross_at + ((which * self.heads + head) * self.rows + row) * self.head_dim
    }
}

/// Scratch of a forward pass over `tokens` tokens: `x, xn, y, z (d each), qkv (3d), hidden
/// (4d)` per token, and one row of `scores` attention scores.
fn forward_scratch(d: usize, scores: usize, tokens: usize) -> usize {
    (11 * d).saturating_mul(tokens).saturating_add(scores)
}

/// One sequence's state: caches, spec embedding, position, scratch.
#[derive(Debug)]
pub struct KvCache<'a> {
    pub(crate) buf: &'a mut [f32],
    pub(crate) parts: Parts,
    /// Tokens written (the next token's position).
    pub(crate) len: usize,
    /// Whether a spec embedding is set (PASTEL).
    pub(crate) has_spec: bool,
    /// Real rows of the spec memory (its spec's tokens), with a memory.
    pub(crate) memory_len: usize,
}

impl<'a> KvCache<'a> {
    /// Values a cache buffer for a model with `header` must hold.
    ///
    /// ```
    /// # use pastel_rt::{KvCache, weights::Header};
    /// # fn f(header: &Header) {
    /// let mut storage = vec![0.0_f32; KvCache::required_len(header)];
    /// let cache = KvCache::new(header, &mut storage).unwrap();
    /// # }
    /// ```
    pub fn required_len(header: &Header) -> usize {
        Parts::of(header).len
    }

    /// A cache over `buf`, empty.
    ///
    /// # Errors
    /// [`CacheError::WrongLength`] if `buf` is not [`KvCache::required_len`] long.
    pub fn new(header: &Header, buf: &'a mut [f32]) -> Result<Self, CacheError> {
        let parts = Parts::of(header);
        if buf.len() != parts.len {
            return Err(CacheError::WrongLength {
                expected: parts.len,
                got: buf.len(),
            });
        }
        Ok(KvCache {
            buf,
            parts,
            len: 0,
            has_spec: false,
            memory_len: 0,
        })
    }

    /// Forgets the sequence (and the spec): the next token is at position 0. O(1): rows are
    /// overwritten before they are read.
    pub fn reset(&mut self) {
        self.len = 0;
        self.has_spec = false;
    }

    /// Back to position 0, keeping the spec embedding (PASTEL): the same spec from a new
    /// start, without encoding it again. O(1).
    pub fn rewind(&mut self) {
        self.len = 0;
    }

    /// Tokens written so far: the next token's position.
    pub fn position(&self) -> usize {
        self.len
    }

    /// The spec embedding of the sequence (PASTEL, once set).
    pub fn spec_embedding(&self) -> Option<&[f32]> {
        let p = self.parts;
        self.has_spec.then(|| &self.buf[p.spec_at..p.spec_at + p.d])
    }

    /// Positions this cache holds (`max_steps × tokens_per_step`).
    pub fn capacity(&self) -> usize {
        self.parts.rows
    }

    /// Copies this sequence's state into `other` (a look-ahead on a copy, as guidance does);
    /// returns the values copied.
    ///
    /// Only what is live moves: the spec embedding and the written rows of every cache, not
    /// the rows beyond the position nor the scratch. At position `p` of `T` that is
    /// `2d + p × (2 × layers + 2) × d` values for PASTEL (`2 × layers × d` per row for PACT),
    /// and with a spec memory its `2 × layers × S × d` values.
    ///
    /// # Errors
    /// [`CacheError::ShapeMismatch`] if `other` belongs to a model of another shape.
    pub fn copy_into(&self, other: &mut KvCache<'_>) -> Result<usize, CacheError> {
        self.copy_newer_into(other, 0)
    }

    /// Like [`KvCache::copy_into`], for an `other` that already holds this sequence's spec and
    /// first `shared` rows: a copy made earlier, at position `shared` or later, with neither
    /// cache rewritten below `shared` since (this one only appended; `other` only decoded
    /// from `shared` on). Only rows `shared..position` move; `shared = 0` copies everything
    /// live. Returns the values copied.
    ///
    /// The promise is the caller's: a broken one gives a wrong sequence, never unsoundness.
    /// [`Guided`](crate::guidance::Guided) keeps it to sync its look-ahead cache with the
    /// acting one at 3 rows a tick instead of the whole prefix per candidate.
    ///
    /// # Errors
    /// [`CacheError::ShapeMismatch`] if `other` belongs to a model of another shape.
    pub fn copy_newer_into(
        &self,
        other: &mut KvCache<'_>,
        shared: usize,
    ) -> Result<usize, CacheError> {
        let p = self.parts;
        if other.parts != p {
            return Err(CacheError::ShapeMismatch);
        }
        let from = shared.min(self.len);
        let mut copied = 0;
        let mut rows = |at: usize| {
            let range = at + from * p.head_dim..at + self.len * p.head_dim;
            copied += range.len();
            other.buf[range.clone()].copy_from_slice(&self.buf[range]);
        };
        for layer in 0..p.layers {
            for which in 0..2 {
                for head in 0..p.heads {
                    rows(p.kv(layer, which, head, 0));
                }
            }
        }
        if p.pastel {
            for which in 0..2 {
                for head in 0..p.heads {
                    rows(p.cross(which, head, 0));
                }
            }
        }
        if from == 0 {
            let spec = p.spec_at..p.kv_at;
            copied += spec.len();
            other.buf[spec.clone()].copy_from_slice(&self.buf[spec]);
        }
        other.len = self.len;
        other.has_spec = self.has_spec;
        other.memory_len = self.memory_len;
        Ok(copied)
    }
}
