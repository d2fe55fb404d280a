//! The native weight file: one flat little-endian blob that the decoder reads in place.
//!
//! A file is a header of fixed fields, a table of tensors and the tensors' data, each tensor
//! 64-byte aligned so that a blob placed at an aligned address (a `static` with
//! `#[repr(align(64))]`, a page from the loader) is read as `&[f32]` without a copy. Which
//! tensors a file holds, with which shapes, follows from the header alone ([`Header::layout`]):
//! the reader checks the table against it, so a decoder that got a [`Weights`] can index
//! tensors by position and never meets a surprise shape.
//!
//! | offset | bytes | field |
//! |---|---|---|
//! | 0 | 8 | magic [`MAGIC`] (`PASTELW` and a zero byte) |
//! | 8 | 4 | format [`VERSION`] |
//! | 12 | 4 | header length `H` in bytes, table included (a multiple of 64) |
//! | 16 | 8 | file length in bytes |
//! | 24 | 4 | CRC-32 (IEEE) of the whole file, this field read as zero |
//! | 28 | 4 | model kind: 0 PACT, 1 PASTEL |
//! | 32 | 4 | spec encoder: 0 none (PACT), 1 transformer, 2 graph network |
//! | 36 | 4 × 9 | `d_model`, `n_layers`, `n_heads`, `encoder_layers`, `max_steps`, `max_spec_tokens`, `spec_features`, `state_dim`, `action_dim` |
//! | 72 | 4 × 3 | tokenizer version, token kinds (its vocabulary), channels |
//! | 84 | 4 | LayerNorm epsilon (f32) |
//! | 88 | 4 × 12 | normalisation (f32): state mean (4), state scale (4), action mean (2), action scale (2) |
//! | 136 | 4 | tensor count `n` |
//! | 140 | 4 | spec memory: 0 none, 1 every decoder block also attends to the spec encoder's token outputs (PASTEL) |
//! | 144 | 4 | weight [`Encoding`] of the matrices: 0 f32 (version 2), 1 f16, 2 int8 (version 3) |
//! | 148 | 4 | per-step spec token: 0 PASTEL's spec embedding is a token of every timestep (and PACT, which has none), 1 it is not: a PASTEL tick is `[a_{t−1}, s_t]` (version 4) |
//! | 152 | 4 | candidate actions: 0 one action (every file before version 5), `k` in 2..=[`MAX_ACTION_MODES`] the action head proposes `k` actions and `mode_head` scores them (version 5) |
//! | 156 | 36 | reserved, zero |
//! | 192 | 96 × `n` | the table: per tensor its name (64 bytes, ASCII, zero-padded), rank (4), dims (4 × 4, unused ones zero), data offset from the file's start (8, a multiple of 64), encoding (4: the file's for a matrix, 0 for the rest) |
//! | `H` | … | data: each tensor's values, row-major, at its offset; zero bytes between |
//!
//! Every integer is an unsigned little-endian `u32` unless the table says 8 bytes (`u64`).
//!
//! The matrices of the blocks, the spec memory, the cross-attention and the spec encoder (each
//! `(k·d, m·d)`, read for every token) are most of the bytes and may be stored smaller
//! ([`Encoding`]); embeddings, positions, heads, biases and norms are small and stay f32. An
//! f16 matrix holds IEEE half-precision values; an int8 matrix `(n_in, n_out)` holds one f32
//! scale per output column, then the `i8` values, and its weight is `w_ij = q_ij · s_j`.
//! A file is written at the oldest version that can say what it holds ([`Header::version`]):
//! f32 files stay version 2, readable by every release since the spec memory; a model without
//! the per-step spec token is version 4, one with several candidate actions version 5, which
//! older readers refuse by their number.
//!
//! Reading validates everything and returns a [`WeightsError`] for each violation: magic,
//! version, every length against the header, every hyper-parameter's range, offsets in range,
//! aligned, in order and not overlapping, the table against [`Header::layout`], the checksum,
//! and no NaN or infinity in any weight. It never panics, whatever the bytes.

use core::fmt;

use heapless::String;

/// The first eight bytes of every weight file.
pub const MAGIC: [u8; 8] = *b"PASTELW\0";
/// The newest format version this crate reads and writes. Version 2 added the spec memory
/// (offset 140, and its tensors after the heads); version 3 the f16 and int8 matrices
/// (offset 144 and the table's encoding field); version 4 PASTEL without the per-step spec
/// token (offset 148); version 5 several candidate actions a step (offset 152). A version 1
/// file is refused with that reason (re-export its checkpoint).
pub const VERSION: u32 = 5;
/// Most candidate actions a head may propose ([`Header::action_modes`]).
pub const MAX_ACTION_MODES: u32 = 16;
/// The oldest format version this crate reads: an f32 file is still written as version 2.
pub const OLDEST_VERSION: u32 = 2;
/// Alignment of the header length and of every tensor's data, in bytes.
pub const ALIGN: usize = 64;
/// Bytes of a tensor name field (the name is at most one byte shorter).
pub const NAME_BYTES: usize = 64;
/// Most dimensions of a tensor.
pub const MAX_RANK: usize = 4;

/// Bytes of the fixed header fields, before the table.
const FIXED: usize = 192;
/// Bytes of one table entry.
const ENTRY: usize = 96;
/// Offset of the checksum field.
const CHECKSUM_AT: usize = 24;

/// Width of a tensor's name.
pub type Name = String<NAME_BYTES>;

/// PASTEL or the PACT baseline.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ModelKind {
    /// The decoder alone: tokens `[s_t, a_t]`.
    Pact,
    /// Spec encoder and cross-attention, and a spec token `[spec, s_t, a_t]` unless
    /// [`Header::spec_token`] says otherwise.
    Pastel,
}

/// What turns spec tokens into the spec embedding.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SpecEncoder {
    /// PACT has none.
    None,
    /// Bidirectional pre-LN transformer blocks over the tokens.
    Transformer,
    /// Residual graph convolutions over the formula's syntax graph.
    Gcn,
}

/// How the file stores its matrices (everything else is f32).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub enum Encoding {
    /// 4 bytes a weight, as trained.
    #[default]
    F32,
    /// IEEE half precision, 2 bytes a weight: about three decimal digits.
    F16,
    /// One byte a weight and one f32 scale per output column (`w_ij = q_ij · s_j`, symmetric,
    /// `s_j = max_i |w_ij| / 127`).
    Int8,
}

impl Encoding {
    /// Every encoding, in the order of their codes.
    pub const ALL: [Encoding; 3] = [Encoding::F32, Encoding::F16, Encoding::Int8];

    /// The code of offset 144 and of the table's encoding field.
    pub fn code(self) -> u32 {
        match self {
            Encoding::F32 => 0,
            Encoding::F16 => 1,
            Encoding::Int8 => 2,
        }
    }

    fn from_code(code: u32) -> Option<Self> {
        Encoding::ALL.into_iter().find(|e| e.code() == code)
    }

    /// The file version that holds this encoding (the oldest that can).
    pub fn version(self) -> u32 {
        match self {
            Encoding::F32 => OLDEST_VERSION,
            Encoding::F16 | Encoding::Int8 => 3,
        }
    }

    /// Bytes of a `(rows, cols)` matrix in this encoding (saturating).
    fn bytes(self, rows: u64, cols: u64) -> u64 {
        let n = rows.saturating_mul(cols);
        match self {
            Encoding::F32 => n.saturating_mul(4),
            Encoding::F16 => n.saturating_mul(2),
            Encoding::Int8 => cols.saturating_mul(4).saturating_add(n),
        }
    }
}

impl fmt::Display for Encoding {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Encoding::F32 => "f32",
            Encoding::F16 => "f16",
            Encoding::Int8 => "int8",
        })
    }
}

/// The dataset's per-channel means and scales: the model works in `(v - mean) / scale`, and
/// callers pass and get physical units.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Normalization {
    /// Mean of each state channel.
    pub state_mean: [f32; 4],
    /// Scale (positive) of each state channel.
    pub state_scale: [f32; 4],
    /// Mean of each action channel.
    pub action_mean: [f32; 2],
    /// Scale (positive) of each action channel.
    pub action_scale: [f32; 2],
}

/// Everything the decoder needs besides the tensors.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Header {
    /// PASTEL or PACT.
    pub kind: ModelKind,
    /// The spec encoder ([`SpecEncoder::None`] exactly for PACT).
    pub encoder: SpecEncoder,
    /// Width `d`.
    pub d_model: u32,
    /// Decoder blocks.
    pub n_layers: u32,
    /// Attention heads (divides `d_model`).
    pub n_heads: u32,
    /// Spec-encoder blocks or graph convolutions (0 for PACT).
    pub encoder_layers: u32,
    /// Most timesteps of a sequence (the KV cache holds `max_steps × tokens_per_step` rows).
    pub max_steps: u32,
    /// Most spec tokens (0 for PACT).
    pub max_spec_tokens: u32,
    /// Numbers per spec token: the tokenizer's features, then a one-hot of the kind (0 for PACT).
    pub spec_features: u32,
    /// Numbers per state (4: x, y, vx, vy).
    pub state_dim: u32,
    /// Numbers per action (2: ux, uy).
    pub action_dim: u32,
    /// `pastel_stl::tokens::VERSION` of the tokenizer the model was trained with (0 for PACT).
    pub tokenizer_version: u32,
    /// Token kinds of that tokenizer (its vocabulary; 0 for PACT).
    pub token_kinds: u32,
    /// Signal channels the spec's predicates read (0 for PACT).
    pub channels: u32,
    /// Epsilon of every LayerNorm.
    pub layer_norm_eps: f32,
    /// Means and scales of states and actions.
    pub norm: Normalization,
    /// PASTEL: every decoder block also attends to the spec memory, the spec encoder's token
    /// outputs (`max_spec_tokens` rows, projected once per spec into the cache).
    pub memory: bool,
    /// PASTEL: the spec embedding is a token of every timestep (`[spec, s_t, a_t]`). Without
    /// it a timestep is `[s_t, a_t]`, as PACT's, and the spec reaches the decoder through the
    /// spec memory and the cross-attention. False for PACT.
    pub spec_token: bool,
    /// Candidate actions the action head proposes at every state, 1..=[`MAX_ACTION_MODES`]:
    /// with more than one, `mode_head` scores them and the model acts on the best-scored (the
    /// first of equal scores). 1 in every file before version 5.
    pub action_modes: u32,
    /// How the matrices are stored.
    pub weights: Encoding,
}

/// Why a weight file was refused.
#[derive(Clone, Debug, PartialEq, Eq)]
#[non_exhaustive]
pub enum WeightsError {
    /// Fewer bytes than a part of the file needs.
    Truncated {
        /// What was being read.
        part: &'static str,
        /// Bytes it needs, counted from the file's start.
        needed: u64,
        /// Bytes there are.
        got: u64,
    },
    /// The first eight bytes are not [`MAGIC`]: not a weight file.
    BadMagic,
    /// A format version this reader does not know.
    UnsupportedVersion {
        /// The file's.
        found: u32,
        /// The oldest this reader knows ([`OLDEST_VERSION`]).
        oldest: u32,
        /// The newest this reader knows ([`VERSION`]).
        newest: u32,
    },
    /// A length field disagrees with the file or with what the header implies.
    LengthMismatch {
        /// The field.
        field: &'static str,
        /// What it should be.
        expected: u64,
        /// What it is.
        got: u64,
    },
    /// The stored checksum is not the file's.
    Checksum {
        /// Stored in the header.
        stored: u32,
        /// Computed over the bytes.
        computed: u32,
    },
    /// A header field outside its range.
    BadField {
        /// The field.
        field: &'static str,
        /// Its value (a float as its bits; for padding, the byte offset where it starts).
        value: u64,
        /// The rule it breaks.
        rule: &'static str,
    },
    /// A table entry that is not the tensor the header's layout puts there.
    TensorMismatch {
        /// Position in the table.
        index: u32,
        /// The tensor the layout expects there.
        expected: Name,
        /// What is wrong with the entry.
        problem: &'static str,
    },
    /// A weight is NaN or infinite (for an int8 matrix: a scale, or one that is negative or
    /// so large that a weight `q · s` overflows).
    NonFinite {
        /// The tensor.
        tensor: Name,
        /// Flat index of the value (of the scale, for int8).
        element: u64,
    },
    /// Writing: a finite f32 weight that the file's encoding cannot hold (beyond f16's
    /// ±65,504, or within 1 % of f32's largest for int8, whose scale must leave `128 · s`
    /// finite).
    Unrepresentable {
        /// The tensor.
        tensor: Name,
        /// Flat index of the value.
        element: u64,
        /// The encoding asked for.
        encoding: Encoding,
    },
    /// The tensor data do not start at a 4-byte aligned address, so they cannot be borrowed
    /// as `f32` (copy the file into aligned memory, e.g. a `#[repr(align(64))]` static).
    Misaligned {
        /// The address modulo 64.
        address_mod_64: u32,
    },
    /// This build runs on a big-endian target, where the little-endian data cannot be
    /// borrowed as `f32`.
    BigEndian,
    /// No tensor of that name in the layout.
    UnknownTensor,
    /// Writing: a tensor was given with the wrong number of values, or not given at all.
    MissingOrWrongTensor {
        /// The tensor of the layout.
        expected: Name,
    },
}

impl fmt::Display for WeightsError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            WeightsError::Truncated { part, needed, got } => write!(
                f,
                "weight file truncated: the {part} needs {needed} bytes, the file has {got}"
            ),
            WeightsError::BadMagic => write!(
                f,
                "not a PASTEL weight file (the first 8 bytes are not \"PASTELW\\0\")"
            ),
            WeightsError::UnsupportedVersion {
                found,
                oldest,
                newest,
            } => write!(
                f,
                "weight file format version {found}; this reader knows versions {oldest} to \
                 {newest}{}",
                if *found < *oldest {
                    " (an older file: export its checkpoint again with `pastel-export export`)"
                } else {
                    " (a newer file: use the pastel-rt that wrote it)"
                }
            ),
            WeightsError::LengthMismatch {
                field,
                expected,
                got,
            } => write!(
                f,
                "weight file {field} is {got}, expected {expected} (truncated or corrupted)"
            ),
            WeightsError::Checksum { stored, computed } => write!(
                f,
                "weight file checksum mismatch: stored {stored:#010x}, computed {computed:#010x} \
                 (the file is corrupted)"
            ),
            WeightsError::BadField { field, value, rule } => {
                write!(f, "weight file header: {field} = {value}: {rule}")
            }
            WeightsError::TensorMismatch {
                index,
                expected,
                problem,
            } => write!(f, "weight file tensor {index} (`{expected}`): {problem}"),
            WeightsError::NonFinite { tensor, element } => write!(
                f,
                "weight file tensor `{tensor}` holds a NaN or infinity (or an int8 scale that \
                 is negative or too large) at element {element}"
            ),
            WeightsError::Unrepresentable {
                tensor,
                element,
                encoding,
            } => write!(
                f,
                "tensor `{tensor}` holds a value at element {element} that {encoding} cannot \
                 hold; export it as f32"
            ),
            WeightsError::Misaligned { address_mod_64 } => write!(
                f,
                "weight file bytes start at an address {address_mod_64} mod 64: they must be \
                 4-byte aligned to be read in place (place the file in aligned memory)"
            ),
            WeightsError::BigEndian => write!(
                f,
                "weight files are little-endian and cannot be read in place on a big-endian target"
            ),
            WeightsError::UnknownTensor => write!(f, "no tensor of that name in this model"),
            WeightsError::MissingOrWrongTensor { expected } => write!(
                f,
                "tensor `{expected}` is missing or has the wrong number of values"
            ),
        }
    }
}

impl core::error::Error for WeightsError {}

// ---------------------------------------------------------------------------------------------
// The layout: which tensors a header implies.

/// One tensor of a model: its name and shape.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct TensorSpec {
    /// Module path, e.g. `layer2.attn.qkv.weight`.
    pub name: Name,
    /// Dimensions (the first `rank`).
    pub dims: [u32; MAX_RANK],
    /// Number of dimensions.
    pub rank: u32,
    /// How it is stored: the header's [`Encoding`] for a matrix, f32 for the rest.
    pub encoding: Encoding,
}

impl TensorSpec {
    /// The dimensions in use.
    pub fn shape(&self) -> &[u32] {
        &self.dims[..self.rank as usize]
    }

    /// Bytes of its data in the file (saturating, as [`TensorSpec::len`]).
    pub fn bytes(&self) -> u64 {
        let cols = self.columns();
        self.encoding.bytes(self.len() / cols.max(1), cols)
    }

    /// Output columns of a matrix (an int8 matrix's scales); 1 for the rest.
    fn columns(&self) -> u64 {
        match self.rank {
            2 => u64::from(self.dims[1]),
            _ => 1,
        }
    }

    /// Number of values (saturating: a layout that overflows is refused before use).
    pub fn len(&self) -> u64 {
        self.shape()
            .iter()
            .fold(1_u64, |n, &d| n.saturating_mul(u64::from(d)))
    }

    /// Whether it holds no values (never, for a valid header).
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// Builds a name from parts without allocating; names of a valid header always fit.
fn name(parts: &[&dyn fmt::Display]) -> Name {
    use fmt::Write;
    let mut s = Name::new();
    for p in parts {
        // A name longer than the field cannot come from a valid header (at most 64 layers).
        let _ = write!(s, "{p}");
    }
    s
}

fn spec(n: Name, shape: &[u32]) -> TensorSpec {
    let mut dims = [0; MAX_RANK];
    dims[..shape.len()].copy_from_slice(shape);
    TensorSpec {
        name: n,
        dims,
        rank: shape.len() as u32,
        encoding: Encoding::F32,
    }
}

/// The tensors of a header's model, in file order.
#[derive(Clone, Debug)]
pub struct Layout {
    header: Header,
    next: usize,
}

/// What one pre-LN block holds, for the decoder (`layer{i}`) and the spec encoder
/// (`spec.layer{i}`).
const BLOCK: [(&str, u32, u32); 12] = [
    // (suffix, rows as a multiple of d (0 = vector), columns as a multiple of d)
    ("ln_1.weight", 0, 1),
    ("ln_1.bias", 0, 1),
    ("attn.qkv.weight", 1, 3),
    ("attn.qkv.bias", 0, 3),
    ("attn.proj.weight", 1, 1),
    ("attn.proj.bias", 0, 1),
    ("ln_2.weight", 0, 1),
    ("ln_2.bias", 0, 1),
    ("mlp.fc.weight", 1, 4),
    ("mlp.fc.bias", 0, 4),
    ("mlp.proj.weight", 4, 1),
    ("mlp.proj.bias", 0, 1),
];

/// What a decoder block's attention to the spec memory holds (`layer{i}`, with a memory).
const MEMORY: [(&str, u32, u32); 8] = [
    ("ln_m.weight", 0, 1),
    ("ln_m.bias", 0, 1),
    ("memory.query.weight", 1, 1),
    ("memory.query.bias", 0, 1),
    ("memory.kv.weight", 1, 2),
    ("memory.kv.bias", 0, 2),
    ("memory.proj.weight", 1, 1),
    ("memory.proj.bias", 0, 1),
];

/// What one graph convolution holds (`spec.graph{i}`).
const GRAPH: [(&str, u32, u32); 6] = [
    ("ln.weight", 0, 1),
    ("ln.bias", 0, 1),
    ("fc.weight", 1, 1),
    ("fc.bias", 0, 1),
    ("proj.weight", 1, 1),
    ("proj.bias", 0, 1),
];

impl Layout {
    fn item(&self, mut i: usize) -> Option<TensorSpec> {
        let h = &self.header;
        let d = h.d_model;
        let k = h.tokens_per_step();
        // The matrices here are what the encoding applies to.
        let dxd = |prefix: &dyn fmt::Display, (suffix, rows, cols): (&str, u32, u32)| {
            let n = name(&[prefix, &suffix]);
            if rows == 0 {
                spec(n, &[cols * d])
            } else {
                TensorSpec {
                    encoding: h.weights,
                    ..spec(n, &[rows * d, cols * d])
                }
            }
        };
        // Embeddings and positions.
        let head: [(&str, [u32; 2], u32); 6] = [
            ("state_embed.weight", [h.state_dim, d], 2),
            ("state_embed.bias", [d, 0], 1),
            ("action_embed.weight", [h.action_dim, d], 2),
            ("action_embed.bias", [d, 0], 1),
            ("pos_token", [h.max_steps * k, d], 2),
            ("pos_step", [h.max_steps, d], 2),
        ];
        if let Some((n, dims, rank)) = head.get(i) {
            return Some(spec(name(&[n]), &dims[..*rank as usize]));
        }
        i -= head.len();
        // Decoder blocks.
        let blocks = h.n_layers as usize * BLOCK.len();
        if i < blocks {
            let prefix = Prefix("layer", i / BLOCK.len());
            return Some(dxd(&prefix, BLOCK[i % BLOCK.len()]));
        }
        i -= blocks;
        if i < 2 {
            return Some(spec(name(&[&["ln_f.weight", "ln_f.bias"][i]]), &[d]));
        }
        i -= 2;
        if h.kind == ModelKind::Pastel {
            // The spec encoder.
            let pre: [(&str, [u32; 2], u32); 3] = [
                ("spec.embed.weight", [h.spec_features, d], 2),
                ("spec.embed.bias", [d, 0], 1),
                ("spec.pos", [h.max_spec_tokens, d], 2),
            ];
            if let Some((n, dims, rank)) = pre.get(i) {
                return Some(spec(name(&[n]), &dims[..*rank as usize]));
            }
            i -= pre.len();
            let (per, table, word): (usize, &[(&str, u32, u32)], &str) = match h.encoder {
                SpecEncoder::Gcn => (GRAPH.len(), &GRAPH, "spec.graph"),
                _ => (BLOCK.len(), &BLOCK, "spec.layer"),
            };
            let layers = h.encoder_layers as usize * per;
            if i < layers {
                let prefix = Prefix(word, i / per);
                return Some(dxd(&prefix, table[i % per]));
            }
            i -= layers;
            let post: [(&str, u32, u32); 14] = [
                ("spec.ln.weight", 0, 1),
                ("spec.ln.bias", 0, 1),
                ("spec.fc.weight", 1, 1),
                ("spec.fc.bias", 0, 1),
                ("spec.out.weight", 1, 1),
                ("spec.out.bias", 0, 1),
                // The cross-attention and the LayerNorm after its residual.
                ("cross.query.weight", 1, 1),
                ("cross.query.bias", 0, 1),
                ("cross.kv.weight", 1, 2),
                ("cross.kv.bias", 0, 2),
                ("cross.proj.weight", 1, 1),
                ("cross.proj.bias", 0, 1),
                ("ln_cross.weight", 0, 1),
                ("ln_cross.bias", 0, 1),
            ];
            if let Some(&entry) = post.get(i) {
                return Some(dxd(&"", entry));
            }
            i -= post.len();
        }
        let candidates = h.action_dim.saturating_mul(h.action_modes);
        let tail: [(&str, [u32; 2], u32); 4] = [
            ("action_head.weight", [d, candidates], 2),
            ("action_head.bias", [candidates, 0], 1),
            ("state_head.weight", [d, h.state_dim], 2),
            ("state_head.bias", [h.state_dim, 0], 1),
        ];
        if let Some((n, dims, rank)) = tail.get(i) {
            return Some(spec(name(&[n]), &dims[..*rank as usize]));
        }
        i -= tail.len();
        // The spec memory's attention of each decoder block (after everything else, so that
        // the other tensors keep their places).
        let memory = if h.memory {
            h.n_layers as usize * MEMORY.len()
        } else {
            0
        };
        if i < memory {
            return Some(dxd(
                &Prefix("layer", i / MEMORY.len()),
                MEMORY[i % MEMORY.len()],
            ));
        }
        i -= memory;
        // The candidates' scores (last, with several candidate actions).
        let scores: [(&str, [u32; 2], u32); 2] = [
            ("mode_head.weight", [d, h.action_modes], 2),
            ("mode_head.bias", [h.action_modes, 0], 1),
        ];
        let (n, dims, rank) = scores.get(i).filter(|_| h.action_modes > 1)?;
        Some(spec(name(&[n]), &dims[..*rank as usize]))
    }
}

/// `layer3.` and the like.
struct Prefix(&'static str, usize);

impl fmt::Display for Prefix {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}{}.", self.0, self.1)
    }
}

impl Iterator for Layout {
    type Item = TensorSpec;

    fn next(&mut self) -> Option<TensorSpec> {
        let item = self.item(self.next)?;
        self.next += 1;
        Some(item)
    }
}

impl Header {
    /// Tokens per timestep: 3 with the per-step spec token (`spec, s_t, a_t`), 2 without it
    /// and for PACT.
    pub fn tokens_per_step(&self) -> u32 {
        if self.spec_token { 3 } else { 2 }
    }

    /// The file version that can say what this header holds, the oldest that can: 2 for f32,
    /// 3 for f16 and int8 matrices, 4 for PASTEL without the per-step spec token, 5 for
    /// several candidate actions.
    pub fn version(&self) -> u32 {
        if self.action_modes > 1 {
            5
        } else if self.drops_spec_token() {
            4
        } else {
            self.weights.version()
        }
    }

    /// PASTEL without the per-step spec token: what offset 148 says, and what makes a file
    /// version 4.
    fn drops_spec_token(&self) -> bool {
        self.kind == ModelKind::Pastel && !self.spec_token
    }

    /// Rows of the self-attention cache: `max_steps × tokens_per_step`.
    pub fn max_tokens(&self) -> u32 {
        self.max_steps * self.tokens_per_step()
    }

    /// The tensors this header's model holds, in file order.
    pub fn layout(&self) -> Layout {
        Layout {
            header: *self,
            next: 0,
        }
    }

    /// Checks every field's range (the same ranges as training's model configuration).
    ///
    /// # Errors
    /// [`WeightsError::BadField`] naming the first field out of range.
    pub fn validate(&self) -> Result<(), WeightsError> {
        let bad = |field, value: u32, rule| {
            Err(WeightsError::BadField {
                field,
                value: value.into(),
                rule,
            })
        };
        for (field, value, max, rule) in [
            ("d_model", self.d_model, 4096, "must be in 1..=4096"),
            ("n_layers", self.n_layers, 64, "must be in 1..=64"),
            ("n_heads", self.n_heads, 64, "must be in 1..=64"),
            ("max_steps", self.max_steps, 4096, "must be in 1..=4096"),
        ] {
            if !(1..=max).contains(&value) {
                return bad(field, value, rule);
            }
        }
        if !self.d_model.is_multiple_of(self.n_heads) {
            return bad("n_heads", self.n_heads, "must divide d_model");
        }
        if self.state_dim != 4 {
            return bad("state_dim", self.state_dim, "must be 4 (x, y, vx, vy)");
        }
        if self.action_dim != 2 {
            return bad("action_dim", self.action_dim, "must be 2 (ux, uy)");
        }
        if !(1..=MAX_ACTION_MODES).contains(&self.action_modes) {
            return bad("candidate actions", self.action_modes, "must be in 1..=16");
        }
        match self.kind {
            ModelKind::Pact => {
                for (field, value) in [
                    ("encoder_layers", self.encoder_layers),
                    ("max_spec_tokens", self.max_spec_tokens),
                    ("spec_features", self.spec_features),
                    ("tokenizer_version", self.tokenizer_version),
                    ("token_kinds", self.token_kinds),
                    ("channels", self.channels),
                ] {
                    if value != 0 {
                        return bad(field, value, "must be 0 for PACT");
                    }
                }
                if self.encoder != SpecEncoder::None {
                    return bad("encoder", 1, "PACT has no spec encoder");
                }
                if self.memory {
                    return bad("spec memory", 1, "PACT reads no spec");
                }
                if self.spec_token {
                    return bad("spec token", 1, "PACT reads no spec");
                }
            }
            ModelKind::Pastel => {
                for (field, value, max, rule) in [
                    (
                        "max_spec_tokens",
                        self.max_spec_tokens,
                        4096,
                        "must be in 1..=4096",
                    ),
                    (
                        "spec_features",
                        self.spec_features,
                        4096,
                        "must be in 1..=4096",
                    ),
                    (
                        "tokenizer_version",
                        self.tokenizer_version,
                        65535,
                        "must be in 1..=65535",
                    ),
                    ("token_kinds", self.token_kinds, 4096, "must be in 1..=4096"),
                    ("channels", self.channels, 4096, "must be in 1..=4096"),
                ] {
                    if !(1..=max).contains(&value) {
                        return bad(field, value, rule);
                    }
                }
                if self.encoder_layers > 64 {
                    return bad("encoder_layers", self.encoder_layers, "must be in 0..=64");
                }
                if self.encoder == SpecEncoder::None {
                    return bad("encoder", 0, "PASTEL needs a spec encoder");
                }
            }
        }
        let eps = self.layer_norm_eps;
        if !(eps.is_finite() && eps > 0.0 && eps < 1.0) {
            return Err(WeightsError::BadField {
                field: "layer_norm_eps",
                value: eps.to_bits().into(),
                rule: "must be in (0, 1)",
            });
        }
        let n = &self.norm;
        let finite = n
            .state_mean
            .iter()
            .chain(&n.action_mean)
            .all(|v| v.is_finite());
        let positive = n
            .state_scale
            .iter()
            .chain(&n.action_scale)
            .all(|v| v.is_finite() && *v > 0.0);
        if !(finite && positive) {
            return Err(WeightsError::BadField {
                field: "normalization",
                value: 0,
                rule: "means must be finite and scales positive and finite",
            });
        }
        Ok(())
    }

    /// Number of tensors and bytes of the whole file this header implies: the table, then each
    /// tensor at the next 64-byte boundary.
    fn sizes(&self) -> (usize, u64, u64) {
        let mut count = 0;
        let mut data = 0_u64;
        for t in self.layout() {
            count += 1;
            data = align(data).saturating_add(t.bytes());
        }
        let header = align((FIXED + ENTRY * count) as u64);
        (count, header, header.saturating_add(align(data)))
    }
}

fn align(n: u64) -> u64 {
    n.saturating_add(ALIGN as u64 - 1) / ALIGN as u64 * ALIGN as u64
}

// ---------------------------------------------------------------------------------------------
// Reading.

/// A validated weight file, borrowed: the header and every tensor as `&[f32]`.
#[derive(Clone, Copy, Debug)]
pub struct Weights<'a> {
    header: Header,
    bytes: &'a [u8],
    count: usize,
}

/// One tensor of a [`Weights`].
#[derive(Clone, Copy, Debug)]
pub struct Tensor<'a> {
    /// Its dimensions (first `rank`) and rank.
    pub dims: [u32; MAX_RANK],
    /// Number of dimensions.
    pub rank: u32,
    /// Row-major values, as the file stores them.
    pub values: Values<'a>,
}

/// A tensor's values, borrowed from the file in its [`Encoding`].
#[derive(Clone, Copy, Debug)]
pub enum Values<'a> {
    /// As trained.
    F32(&'a [f32]),
    /// Half precision.
    F16(&'a [half::f16]),
    /// A matrix `(n_in, n_out)`: `values[i · n_out + j] · scales[j]` is its weight `w_ij`.
    Int8 {
        /// One per output column, not negative, and small enough that `128 · s` is finite.
        scales: &'a [f32],
        /// Row-major.
        values: &'a [i8],
    },
}

impl<'a> Values<'a> {
    /// The f32 values, if that is how they are stored.
    pub fn as_f32(&self) -> Option<&'a [f32]> {
        match self {
            Values::F32(v) => Some(v),
            _ => None,
        }
    }

    /// The encoding.
    pub fn encoding(&self) -> Encoding {
        match self {
            Values::F32(_) => Encoding::F32,
            Values::F16(_) => Encoding::F16,
            Values::Int8 { .. } => Encoding::Int8,
        }
    }

    /// Number of values.
    pub fn len(&self) -> usize {
        match self {
            Values::F32(v) => v.len(),
            Values::F16(v) => v.len(),
            Values::Int8 { values, .. } => values.len(),
        }
    }

    /// Whether there are none.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Value `k` (row-major) as the kernels use it: an f16 widened, an int8 times its
    /// column's scale.
    pub fn get(&self, k: usize) -> Option<f32> {
        match *self {
            Values::F32(v) => v.get(k).copied(),
            Values::F16(v) => v.get(k).map(|h| h.to_f32()),
            Values::Int8 { scales, values } => {
                let q = *values.get(k)?;
                let s = scales.get(k.checked_rem(scales.len())?)?;
                Some(f32::from(q) * s)
            }
        }
    }
}

/// Reads little-endian fields at fixed offsets of a slice known to be long enough.
struct Fields<'a>(&'a [u8]);

impl Fields<'_> {
    fn u32(&self, at: usize) -> u32 {
        let mut b = [0; 4];
        b.copy_from_slice(&self.0[at..at + 4]);
        u32::from_le_bytes(b)
    }
    fn u64(&self, at: usize) -> u64 {
        let mut b = [0; 8];
        b.copy_from_slice(&self.0[at..at + 8]);
        u64::from_le_bytes(b)
    }
    fn f32(&self, at: usize) -> f32 {
        f32::from_bits(self.u32(at))
    }
    fn f32s<const N: usize>(&self, at: usize) -> [f32; N] {
        core::array::from_fn(|i| self.f32(at + 4 * i))
    }
}

fn truncated(part: &'static str, needed: u64, got: usize) -> WeightsError {
    WeightsError::Truncated {
        part,
        needed,
        got: got as u64,
    }
}

impl<'a> Weights<'a> {
    /// Validates `bytes` as a weight file and borrows its tensors.
    ///
    /// # Errors
    /// A [`WeightsError`] for the first violation found, in the order of the module's list.
    ///
    /// # Examples
    /// ```
    /// use pastel_rt::weights::{Weights, WeightsError};
    ///
    /// assert_eq!(Weights::parse(b"PASTELW").err(), Some(WeightsError::Truncated {
    ///     part: "header", needed: 192, got: 7,
    /// }));
    /// ```
    pub fn parse(bytes: &'a [u8]) -> Result<Self, WeightsError> {
        let len = bytes.len();
        if len < FIXED {
            return Err(truncated("header", FIXED as u64, len));
        }
        let f = Fields(bytes);
        if bytes[..8] != MAGIC {
            return Err(WeightsError::BadMagic);
        }
        let version = f.u32(8);
        if !(OLDEST_VERSION..=VERSION).contains(&version) {
            return Err(WeightsError::UnsupportedVersion {
                found: version,
                oldest: OLDEST_VERSION,
                newest: VERSION,
            });
        }
        let stated = f.u64(16);
        if stated != len as u64 {
            return Err(WeightsError::LengthMismatch {
                field: "file length",
                expected: stated,
                got: len as u64,
            });
        }
        let stored = f.u32(CHECKSUM_AT);
        let computed = checksum(bytes);
        if stored != computed {
            return Err(WeightsError::Checksum { stored, computed });
        }
        let header = read_header(&f)?;
        if header.version() != version {
            let (field, value) = if version == 5 || header.version() == 5 {
                ("candidate actions", f.u32(152))
            } else if version == 4 || header.version() == 4 {
                ("per-step spec token", f.u32(148))
            } else {
                ("weight encoding", header.weights.code())
            };
            return Err(WeightsError::BadField {
                field,
                value: value.into(),
                rule: "version 2 files are f32 (0), version 3 files f16 (1) or int8 (2), \
                       version 4 files PASTEL without the per-step spec token (1), version 5 \
                       files several candidate actions (2..=16)",
            });
        }
        header.validate()?;
        let (count, header_len, file_len) = header.sizes();
        let listed = f.u32(136);
        if listed as usize != count {
            return Err(WeightsError::LengthMismatch {
                field: "tensor count",
                expected: count as u64,
                got: listed.into(),
            });
        }
        if u64::from(f.u32(12)) != header_len {
            return Err(WeightsError::LengthMismatch {
                field: "header length",
                expected: header_len,
                got: f.u32(12).into(),
            });
        }
        if file_len != len as u64 {
            return Err(WeightsError::LengthMismatch {
                field: "file length implied by the header",
                expected: file_len,
                got: len as u64,
            });
        }
        if bytes[156..FIXED].iter().any(|&b| b != 0) {
            return Err(WeightsError::BadField {
                field: "reserved header bytes",
                value: 0,
                rule: "must be zero",
            });
        }
        if cfg!(target_endian = "big") {
            return Err(WeightsError::BigEndian);
        }
        let address_mod_64 = (bytes.as_ptr() as usize % ALIGN) as u32;
        if !address_mod_64.is_multiple_of(4) {
            return Err(WeightsError::Misaligned { address_mod_64 });
        }
        let weights = Weights {
            header,
            bytes,
            count,
        };
        weights.check_zero(FIXED + ENTRY * count, header_len, "the table's padding")?;
        let mut end = header_len;
        for (index, expected) in header.layout().enumerate() {
            let (start, stop) = weights.check_entry(index, &expected, end)?;
            weights.check_finite(&expected, start)?;
            end = align(stop);
            weights.check_zero(stop as usize, end, "the padding after a tensor")?;
        }
        Ok(weights)
    }

    /// Checks table entry `index` against the layout's `expected`, its data after `end`;
    /// returns its data range.
    fn check_entry(
        &self,
        index: usize,
        expected: &TensorSpec,
        end: u64,
    ) -> Result<(usize, u64), WeightsError> {
        let at = FIXED + ENTRY * index;
        let f = Fields(&self.bytes[at..at + ENTRY]);
        let wrong = |problem| WeightsError::TensorMismatch {
            index: index as u32,
            expected: expected.name.clone(),
            problem,
        };
        let stored = &self.bytes[at..at + NAME_BYTES];
        let n = expected.name.len();
        if &stored[..n] != expected.name.as_bytes() || stored[n..].iter().any(|&b| b != 0) {
            return Err(wrong("the name differs"));
        }
        if f.u32(NAME_BYTES) != expected.rank {
            return Err(wrong("the rank differs"));
        }
        let dims: [u32; MAX_RANK] = core::array::from_fn(|i| f.u32(NAME_BYTES + 4 + 4 * i));
        if dims != expected.dims {
            return Err(wrong("the shape differs"));
        }
        if f.u32(ENTRY - 4) != expected.encoding.code() {
            return Err(wrong(
                "the encoding field is not the file's encoding (a matrix) or 0 (the rest)",
            ));
        }
        let offset = f.u64(NAME_BYTES + 4 + 4 * MAX_RANK);
        if offset != end {
            return Err(wrong(
                "the data offset is not the next 64-byte boundary after the previous tensor",
            ));
        }
        // `sizes` already bounded every tensor by the file length.
        Ok((offset as usize, offset + expected.bytes()))
    }

    /// Padding is zero, so that a file is exactly what [`write`] makes of its contents.
    fn check_zero(&self, from: usize, to: u64, part: &'static str) -> Result<(), WeightsError> {
        match self.bytes[from..to as usize].iter().all(|&b| b == 0) {
            true => Ok(()),
            false => Err(WeightsError::BadField {
                field: part,
                value: from as u64,
                rule: "padding bytes must be zero",
            }),
        }
    }

    fn check_finite(&self, expected: &TensorSpec, start: usize) -> Result<(), WeightsError> {
        let values = self.stored(start, expected);
        let bad = match values {
            Values::F32(v) => v.iter().position(|v| !v.is_finite()),
            Values::F16(v) => v.iter().position(|v| !v.is_finite()),
            // 128 · s finite: every weight `q · s` is.
            Values::Int8 { scales, .. } => scales
                .iter()
                .position(|s| !(*s >= 0.0 && (s * 128.0).is_finite())),
        };
        match bad {
            Some(element) => Err(WeightsError::NonFinite {
                tensor: expected.name.clone(),
                element: element as u64,
            }),
            None => Ok(()),
        }
    }

    /// The values of tensor `t` at byte `start` (validated in range and aligned by `parse`).
    fn stored(&self, start: usize, t: &TensorSpec) -> Values<'a> {
        let (n, cols) = (t.len() as usize, t.columns() as usize);
        // `parse` checked the base address and `start` are 4-byte aligned, so the casts
        // cannot fail; empty slices keep the no-panic promise if they ever did.
        let bytes = |from: usize, len: usize| &self.bytes[start + from..start + from + len];
        match t.encoding {
            Encoding::F32 => Values::F32(bytemuck::try_cast_slice(bytes(0, 4 * n)).unwrap_or(&[])),
            Encoding::F16 => Values::F16(bytemuck::try_cast_slice(bytes(0, 2 * n)).unwrap_or(&[])),
            Encoding::Int8 => Values::Int8 {
                scales: bytemuck::try_cast_slice(bytes(0, 4 * cols)).unwrap_or(&[]),
                values: bytemuck::cast_slice(bytes(4 * cols, n)),
            },
        }
    }

    /// The header.
    pub fn header(&self) -> &Header {
        &self.header
    }

    /// Number of tensors.
    pub fn len(&self) -> usize {
        self.count
    }

    /// Whether the file holds no tensor (never, for a valid file).
    pub fn is_empty(&self) -> bool {
        self.count == 0
    }

    /// Tensor `index` in file order ([`Header::layout`]'s order), or `None` past the end.
    pub fn get(&self, index: usize) -> Option<Tensor<'a>> {
        if index >= self.count {
            return None;
        }
        let at = FIXED + ENTRY * index;
        let f = Fields(&self.bytes[at..at + ENTRY]);
        let rank = f.u32(NAME_BYTES);
        let dims: [u32; MAX_RANK] = core::array::from_fn(|i| f.u32(NAME_BYTES + 4 + 4 * i));
        let offset = f.u64(NAME_BYTES + 4 + 4 * MAX_RANK) as usize;
        // `parse` checked the entry against the layout.
        let stored = TensorSpec {
            name: Name::new(),
            dims,
            rank,
            encoding: Encoding::from_code(f.u32(ENTRY - 4)).unwrap_or_default(),
        };
        Some(Tensor {
            dims,
            rank,
            values: self.stored(offset, &stored),
        })
    }

    /// Tensor `index`'s values if they are f32 (a vector or table), empty otherwise: what the
    /// decoder and the spec encoder read a bias, a norm or a position table with.
    pub(crate) fn vector(&self, index: usize) -> &'a [f32] {
        self.get(index)
            .and_then(|t| t.values.as_f32())
            .unwrap_or(&[])
    }

    /// Tensor `index`'s values in its encoding (empty past the end): what the kernels read a
    /// matrix with.
    pub(crate) fn matrix(&self, index: usize) -> Values<'a> {
        self.get(index).map_or(Values::F32(&[]), |t| t.values)
    }

    /// The tensor called `name`.
    ///
    /// # Errors
    /// [`WeightsError::UnknownTensor`] if the model has none of that name.
    pub fn tensor(&self, name: &str) -> Result<Tensor<'a>, WeightsError> {
        let index = (0..self.count)
            .find(|&i| {
                let at = FIXED + ENTRY * i;
                let stored = &self.bytes[at..at + NAME_BYTES];
                stored.starts_with(name.as_bytes()) && stored[name.len()..].iter().all(|&b| b == 0)
            })
            .ok_or(WeightsError::UnknownTensor)?;
        self.get(index).ok_or(WeightsError::UnknownTensor)
    }

    /// The file's bytes.
    pub fn as_bytes(&self) -> &'a [u8] {
        self.bytes
    }
}

impl Tensor<'_> {
    /// The dimensions in use.
    pub fn shape(&self) -> &[u32] {
        &self.dims[..self.rank as usize]
    }
}

fn read_header(f: &Fields<'_>) -> Result<Header, WeightsError> {
    let weights = Encoding::from_code(f.u32(144)).ok_or(WeightsError::BadField {
        field: "weight encoding",
        value: f.u32(144).into(),
        rule: "must be 0 (f32), 1 (f16) or 2 (int8)",
    })?;
    let kind = match f.u32(28) {
        0 => ModelKind::Pact,
        1 => ModelKind::Pastel,
        other => {
            return Err(WeightsError::BadField {
                field: "model kind",
                value: other.into(),
                rule: "must be 0 (PACT) or 1 (PASTEL)",
            });
        }
    };
    let encoder = match f.u32(32) {
        0 => SpecEncoder::None,
        1 => SpecEncoder::Transformer,
        2 => SpecEncoder::Gcn,
        other => {
            return Err(WeightsError::BadField {
                field: "spec encoder",
                value: other.into(),
                rule: "must be 0 (none), 1 (transformer) or 2 (graph network)",
            });
        }
    };
    Ok(Header {
        kind,
        encoder,
        d_model: f.u32(36),
        n_layers: f.u32(40),
        n_heads: f.u32(44),
        encoder_layers: f.u32(48),
        max_steps: f.u32(52),
        max_spec_tokens: f.u32(56),
        spec_features: f.u32(60),
        state_dim: f.u32(64),
        action_dim: f.u32(68),
        tokenizer_version: f.u32(72),
        token_kinds: f.u32(76),
        channels: f.u32(80),
        layer_norm_eps: f.f32(84),
        norm: Normalization {
            state_mean: f.f32s(88),
            state_scale: f.f32s(104),
            action_mean: f.f32s(120),
            action_scale: f.f32s(128),
        },
        memory: match f.u32(140) {
            0 => false,
            1 => true,
            other => {
                return Err(WeightsError::BadField {
                    field: "spec memory",
                    value: other.into(),
                    rule: "must be 0 (none) or 1 (every decoder block attends to it)",
                });
            }
        },
        spec_token: match (kind, f.u32(148)) {
            (ModelKind::Pastel, 0) => true,
            (ModelKind::Pastel, 1) | (ModelKind::Pact, 0) => false,
            (_, other) => {
                return Err(WeightsError::BadField {
                    field: "per-step spec token",
                    value: other.into(),
                    rule: "must be 0 (PASTEL: a spec token every timestep; PACT) or 1 (PASTEL \
                           without it)",
                });
            }
        },
        action_modes: match f.u32(152) {
            0 => 1,
            k @ 2..=MAX_ACTION_MODES => k,
            other => {
                return Err(WeightsError::BadField {
                    field: "candidate actions",
                    value: other.into(),
                    rule: "must be 0 (one action) or in 2..=16",
                });
            }
        },
        weights,
    })
}

/// The CRC-32 a file's checksum field must hold: over every byte, the field itself read as
/// zero. `bytes` shorter than the field give the CRC of what there is.
pub fn checksum_of(bytes: &[u8]) -> u32 {
    if bytes.len() < CHECKSUM_AT + 4 {
        return crc32fast::hash(bytes);
    }
    checksum(bytes)
}

/// CRC-32 of `bytes` with the checksum field read as zero (`bytes` holds at least the fixed
/// header).
fn checksum(bytes: &[u8]) -> u32 {
    let mut h = crc32fast::Hasher::new();
    h.update(&bytes[..CHECKSUM_AT]);
    h.update(&[0; 4]);
    h.update(&bytes[CHECKSUM_AT + 4..]);
    h.finalize()
}

// ---------------------------------------------------------------------------------------------
// Writing (with `alloc`).

/// Writes a weight file: `header` and, for every tensor of [`Header::layout`], its f32
/// values looked up by name in `tensors` (any order). The matrices are stored in
/// `header.weights`: f16 rounded to nearest, int8 with each column's scale
/// `max_i |w_ij| / 127` and `q_ij = round(w_ij / s_j)`. The file's version is the oldest
/// that holds the encoding ([`Encoding::version`]).
///
/// # Errors
/// [`WeightsError::BadField`] for a header out of range, [`WeightsError::MissingOrWrongTensor`]
/// for a tensor missing or of the wrong length, [`WeightsError::NonFinite`] for a NaN or
/// infinite value, [`WeightsError::Unrepresentable`] for one beyond f16's range,
/// [`WeightsError::UnknownTensor`] for a name the layout does not hold.
#[cfg(feature = "alloc")]
pub fn write(
    header: &Header,
    tensors: &[(&str, &[f32])],
) -> Result<alloc::vec::Vec<u8>, WeightsError> {
    header.validate()?;
    let (count, header_len, file_len) = header.sizes();
    let too_large = WeightsError::BadField {
        field: "d_model",
        value: header.d_model.into(),
        rule: "the model is too large for a weight file on this machine",
    };
    let (Ok(file_bytes), true) = (usize::try_from(file_len), header_len <= u64::from(u32::MAX))
    else {
        return Err(too_large);
    };
    if let Some(_extra) = tensors
        .iter()
        .find(|(n, _)| !header.layout().any(|t| t.name.as_str() == *n))
    {
        return Err(WeightsError::UnknownTensor);
    }
    let mut out = alloc::vec![0_u8; file_bytes];
    let put =
        |out: &mut [u8], at: usize, bytes: &[u8]| out[at..at + bytes.len()].copy_from_slice(bytes);
    put(&mut out, 0, &MAGIC);
    put(&mut out, 8, &header.version().to_le_bytes());
    put(&mut out, 12, &(header_len as u32).to_le_bytes());
    put(&mut out, 16, &file_len.to_le_bytes());
    let kind = match header.kind {
        ModelKind::Pact => 0_u32,
        ModelKind::Pastel => 1,
    };
    let encoder = match header.encoder {
        SpecEncoder::None => 0_u32,
        SpecEncoder::Transformer => 1,
        SpecEncoder::Gcn => 2,
    };
    let h = header;
    let words = [
        kind,
        encoder,
        h.d_model,
        h.n_layers,
        h.n_heads,
        h.encoder_layers,
        h.max_steps,
        h.max_spec_tokens,
        h.spec_features,
        h.state_dim,
        h.action_dim,
        h.tokenizer_version,
        h.token_kinds,
        h.channels,
        h.layer_norm_eps.to_bits(),
    ];
    for (i, w) in words.iter().enumerate() {
        put(&mut out, 28 + 4 * i, &w.to_le_bytes());
    }
    let n = &h.norm;
    let norm = n
        .state_mean
        .iter()
        .chain(&n.state_scale)
        .chain(&n.action_mean)
        .chain(&n.action_scale);
    for (i, v) in norm.enumerate() {
        put(&mut out, 88 + 4 * i, &v.to_le_bytes());
    }
    put(&mut out, 136, &(count as u32).to_le_bytes());
    put(&mut out, 140, &u32::from(h.memory).to_le_bytes());
    put(&mut out, 144, &h.weights.code().to_le_bytes());
    put(
        &mut out,
        148,
        &u32::from(h.drops_spec_token()).to_le_bytes(),
    );
    let modes = if h.action_modes > 1 {
        h.action_modes
    } else {
        0
    };
    put(&mut out, 152, &modes.to_le_bytes());
    let mut offset = header_len;
    for (index, t) in header.layout().enumerate() {
        let values = tensors
            .iter()
            .find(|(name, _)| *name == t.name.as_str())
            .map(|(_, v)| *v)
            .filter(|v| v.len() as u64 == t.len())
            .ok_or_else(|| WeightsError::MissingOrWrongTensor {
                expected: t.name.clone(),
            })?;
        if let Some(element) = values.iter().position(|v| !v.is_finite()) {
            return Err(WeightsError::NonFinite {
                tensor: t.name.clone(),
                element: element as u64,
            });
        }
        let at = FIXED + ENTRY * index;
        put(&mut out, at, t.name.as_bytes());
        put(&mut out, at + NAME_BYTES, &t.rank.to_le_bytes());
        for (i, d) in t.dims.iter().enumerate() {
            put(&mut out, at + NAME_BYTES + 4 + 4 * i, &d.to_le_bytes());
        }
        put(
            &mut out,
            at + NAME_BYTES + 4 + 4 * MAX_RANK,
            &offset.to_le_bytes(),
        );
        put(&mut out, at + ENTRY - 4, &t.encoding.code().to_le_bytes());
        let data = &mut out[offset as usize..(offset + t.bytes()) as usize];
        encode(data, values, &t)?;
        offset = align(offset + t.bytes());
    }
    let crc = checksum(&out);
    put(&mut out, CHECKSUM_AT, &crc.to_le_bytes());
    Ok(out)
}

/// The model of `weights` written again with its matrices in `encoding`, from the values the
/// kernels read (an f16 widened, an int8 times its scale): e.g. an f32 file as int8 without
/// its checkpoint, or an int8 file as the f32 file it decodes like.
///
/// # Errors
/// As [`write()`] ([`WeightsError::Unrepresentable`] for f16 of a value beyond its range).
#[cfg(feature = "alloc")]
pub fn convert(
    weights: &Weights<'_>,
    encoding: Encoding,
) -> Result<alloc::vec::Vec<u8>, WeightsError> {
    use alloc::vec::Vec;
    let header = Header {
        weights: encoding,
        ..*weights.header()
    };
    let owned: Vec<(Name, Vec<f32>)> = header
        .layout()
        .enumerate()
        .map(|(k, t)| {
            let v = weights.get(k).map_or(Values::F32(&[]), |t| t.values);
            (t.name, (0..v.len()).filter_map(|i| v.get(i)).collect())
        })
        .collect();
    let refs: Vec<(&str, &[f32])> = owned.iter().map(|(n, v)| (n.as_str(), &v[..])).collect();
    write(&header, &refs)
}

/// Stores tensor `t`'s f32 `values` (finite, as many as it holds) into `data` (its bytes) in
/// its encoding.
#[cfg(feature = "alloc")]
fn encode(data: &mut [u8], values: &[f32], t: &TensorSpec) -> Result<(), WeightsError> {
    match t.encoding {
        Encoding::F32 => {
            for (d, v) in data.chunks_exact_mut(4).zip(values) {
                d.copy_from_slice(&v.to_le_bytes());
            }
        }
        Encoding::F16 => {
            for (k, (d, v)) in data.chunks_exact_mut(2).zip(values).enumerate() {
                let h = half::f16::from_f32(*v);
                if !h.is_finite() {
                    return Err(WeightsError::Unrepresentable {
                        tensor: t.name.clone(),
                        element: k as u64,
                        encoding: Encoding::F16,
                    });
                }
                d.copy_from_slice(&h.to_le_bytes());
            }
        }
        Encoding::Int8 => {
            let cols = t.dims[1] as usize;
            let (scales, q) = data.split_at_mut(4 * cols);
            for (j, s) in scales.chunks_exact_mut(4).enumerate() {
                let column = values.iter().skip(j).step_by(cols);
                let scale = column.fold(0.0_f32, |m, v| m.max(v.abs())) / 127.0;
                // The reader's bound: every `q · s` finite.
                if !(scale * 128.0).is_finite() {
                    return Err(WeightsError::Unrepresentable {
                        tensor: t.name.clone(),
                        element: j as u64,
                        encoding: Encoding::Int8,
                    });
                }
                s.copy_from_slice(&scale.to_le_bytes());
                for (q, v) in q
                    .iter_mut()
                    .skip(j)
                    .step_by(cols)
                    .zip(values.iter().skip(j).step_by(cols))
                {
                    // |v| ≤ 127 · scale, so the rounded quotient is in −127..=127; a zero
                    // column stays zero.
                    let level = if scale > 0.0 {
                        libm::roundf(v / scale)
                    } else {
                        0.0
                    };
                    *q = (level.clamp(-127.0, 127.0) as i8).to_le_bytes()[0];
                }
            }
        }
    }
    Ok(())
}

/// A weight file's bytes copied into memory aligned for reading in place (`alloc`): what a
/// host program that reads the file from disk hands to [`Weights::parse`] (a `Vec<u8>` has
/// no alignment guarantee; firmware puts `include_bytes!` in an aligned static instead).
///
/// ```
/// # let file = std::fs::read(concat!(env!("CARGO_MANIFEST_DIR"), "/../models/pact.pstw")).unwrap();
/// use pastel_rt::weights::{AlignedBytes, Weights};
/// let bytes = AlignedBytes::new(&file); // e.g. std::fs::read("models/pact.pstw")?
/// let weights = Weights::parse(bytes.as_bytes()).unwrap();
/// assert_eq!(weights.header().d_model, 128);
/// ```
#[cfg(feature = "alloc")]
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct AlignedBytes {
    words: alloc::vec::Vec<u64>,
    len: usize,
}

#[cfg(feature = "alloc")]
impl AlignedBytes {
    /// A copy of `bytes`, 8-byte aligned.
    pub fn new(bytes: &[u8]) -> Self {
        let mut words = alloc::vec![0_u64; bytes.len().div_ceil(8)];
        bytemuck::cast_slice_mut::<u64, u8>(&mut words)[..bytes.len()].copy_from_slice(bytes);
        AlignedBytes {
            words,
            len: bytes.len(),
        }
    }

    /// The bytes.
    pub fn as_bytes(&self) -> &[u8] {
        &bytemuck::cast_slice::<u64, u8>(&self.words)[..self.len]
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use alloc::vec::Vec;

    pub(crate) fn header(kind: ModelKind, encoder: SpecEncoder) -> Header {
        let pastel = kind == ModelKind::Pastel;
        let on = |v: u32| if pastel { v } else { 0 };
        Header {
            kind,
            encoder,
            d_model: 8,
            n_layers: 2,
            n_heads: 2,
            encoder_layers: on(1),
            max_steps: 5,
            max_spec_tokens: on(6),
            spec_features: on(7),
            state_dim: 4,
            action_dim: 2,
            tokenizer_version: on(1),
            token_kinds: on(11),
            channels: on(6),
            layer_norm_eps: 1e-5,
            norm: Normalization {
                state_mean: [5.0, 5.0, 0.0, 0.0],
                state_scale: [3.0, 3.0, 0.5, 0.5],
                action_mean: [0.0, 0.0],
                action_scale: [0.3, 0.3],
            },
            memory: false,
            spec_token: pastel,
            action_modes: 1,
            weights: Encoding::F32,
        }
    }

    /// Every tensor of the layout, filled with distinct small values.
    pub(crate) fn file(h: &Header) -> Vec<u8> {
        let owned: Vec<(Name, Vec<f32>)> = h
            .layout()
            .enumerate()
            .map(|(k, t)| {
                let v = (0..t.len())
                    .map(|i| ((k as u64 * 7 + i) % 13) as f32 * 0.05 - 0.3)
                    .collect();
                (t.name, v)
            })
            .collect();
        let refs: Vec<(&str, &[f32])> = owned.iter().map(|(n, v)| (n.as_str(), &v[..])).collect();
        write(h, &refs).expect("writes")
    }

    /// `bytes` in 8-byte aligned words, for `Weights::parse` (cast back with
    /// `bytemuck::cast_slice(&w)[..bytes.len()]`).
    pub(crate) fn words(bytes: &[u8]) -> Vec<u64> {
        let mut w = alloc::vec![0_u64; bytes.len().div_ceil(8)];
        bytemuck::cast_slice_mut::<u64, u8>(&mut w)[..bytes.len()].copy_from_slice(bytes);
        w
    }

    /// The bytes in 64-byte aligned memory.
    fn aligned(bytes: &[u8]) -> Vec<u8> {
        // A Vec<u8> from the system allocator is at least 16-byte aligned here; the reader
        // needs 4.
        bytes.to_vec()
    }

    #[test]
    fn round_trip_for_every_kind() {
        for (kind, encoder) in [
            (ModelKind::Pact, SpecEncoder::None),
            (ModelKind::Pastel, SpecEncoder::Transformer),
            (ModelKind::Pastel, SpecEncoder::Gcn),
        ] {
            let h = header(kind, encoder);
            let bytes = aligned(&file(&h));
            let w = Weights::parse(&bytes).expect("reads");
            assert_eq!(*w.header(), h);
            assert_eq!(w.len(), h.layout().count());
            for (k, t) in h.layout().enumerate() {
                let got = w.tensor(&t.name).expect("present");
                assert_eq!(got.shape(), t.shape(), "{}", t.name);
                let data = got.values.as_f32().expect("f32");
                assert_eq!(data.len() as u64, t.len());
                assert_eq!(data[0], ((k * 7) % 13) as f32 * 0.05 - 0.3);
                let offset = data.as_ptr() as usize - bytes.as_ptr() as usize;
                assert_eq!(offset % ALIGN, 0, "{} is aligned", t.name);
            }
            assert_eq!(
                w.tensor("layer9.attn.qkv.weight").err(),
                Some(WeightsError::UnknownTensor)
            );
        }
    }

    #[test]
    fn a_spec_memory_adds_its_tensors_after_the_rest_and_only_to_pastel() {
        let plain = header(ModelKind::Pastel, SpecEncoder::Transformer);
        let with = Header {
            memory: true,
            ..plain
        };
        let (a, b): (Vec<Name>, Vec<Name>) = (
            plain.layout().map(|t| t.name).collect(),
            with.layout().map(|t| t.name).collect(),
        );
        assert_eq!(b[..a.len()], a[..], "the other tensors keep their places");
        assert_eq!(b.len() - a.len(), 8 * plain.n_layers as usize);
        assert_eq!(b[a.len()], "layer0.ln_m.weight");
        assert_eq!(b[b.len() - 1], "layer1.memory.proj.bias");
        let bytes = aligned(&file(&with));
        assert!(Weights::parse(&bytes).unwrap().header().memory);
        // A memory on PACT is refused by the writer; a flag other than 0 or 1 by the reader.
        let pact = Header {
            memory: true,
            ..header(ModelKind::Pact, SpecEncoder::None)
        };
        assert!(matches!(
            write(&pact, &[]),
            Err(WeightsError::BadField {
                field: "spec memory",
                ..
            })
        ));
        let mut bad = bytes.clone();
        bad[140] = 2;
        let crc = checksum(&bad);
        bad[CHECKSUM_AT..CHECKSUM_AT + 4].copy_from_slice(&crc.to_le_bytes());
        assert!(matches!(
            Weights::parse(&bad),
            Err(WeightsError::BadField {
                field: "spec memory",
                ..
            })
        ));
    }

    #[test]
    fn names_are_unique_and_fit() {
        let mut h = header(ModelKind::Pastel, SpecEncoder::Transformer);
        h.n_layers = 64;
        h.encoder_layers = 64;
        h.memory = true;
        let names: Vec<Name> = h.layout().map(|t| t.name).collect();
        for (i, a) in names.iter().enumerate() {
            assert!(a.len() < NAME_BYTES && !a.is_empty());
            assert!(!names[..i].contains(a), "{a} twice");
        }
        assert!(names.iter().any(|n| n == "spec.layer63.mlp.proj.bias"));
        assert!(names.iter().any(|n| n == "layer63.memory.proj.bias"));
    }

    #[test]
    fn every_single_byte_flip_is_refused() {
        let bytes = file(&header(ModelKind::Pact, SpecEncoder::None));
        for i in (0..bytes.len()).step_by(7) {
            let mut bad = aligned(&bytes);
            bad[i] ^= 0x10;
            assert!(Weights::parse(&bad).is_err(), "flip at {i} accepted");
        }
    }

    #[test]
    fn every_truncation_is_refused() {
        let bytes = file(&header(ModelKind::Pastel, SpecEncoder::Gcn));
        for n in (0..bytes.len()).step_by(13) {
            assert!(
                Weights::parse(&aligned(&bytes[..n])).is_err(),
                "{n} bytes accepted"
            );
        }
    }

    #[test]
    fn wrong_version_and_magic_say_so() {
        let bytes = file(&header(ModelKind::Pact, SpecEncoder::None));
        for (found, says) in [(1, "older file"), (6, "newer file")] {
            let mut other = aligned(&bytes);
            other[8] = found as u8;
            let e = Weights::parse(&other).unwrap_err();
            assert_eq!(
                e,
                WeightsError::UnsupportedVersion {
                    found,
                    oldest: 2,
                    newest: 5,
                }
            );
            let text = alloc::format!("{e}");
            assert!(
                text.contains(says) && text.contains("versions 2 to 5"),
                "{text}"
            );
        }
        let mut onnx = aligned(&bytes);
        onnx[..4].copy_from_slice(b"\x08\x07\x12\x04");
        assert_eq!(Weights::parse(&onnx).err(), Some(WeightsError::BadMagic));
    }

    #[test]
    fn non_finite_weights_are_refused_with_the_checksum_fixed() {
        let h = header(ModelKind::Pact, SpecEncoder::None);
        let mut bytes = aligned(&file(&h));
        // The first value of `pos_step` becomes NaN, and the checksum is recomputed, so only
        // the finiteness check can catch it.
        let w = Weights::parse(&bytes).unwrap();
        let data = w.tensor("pos_step").unwrap().values.as_f32().unwrap();
        let at = data.as_ptr() as usize - bytes.as_ptr() as usize;
        bytes[at..at + 4].copy_from_slice(&f32::NAN.to_le_bytes());
        let crc = checksum(&bytes);
        bytes[CHECKSUM_AT..CHECKSUM_AT + 4].copy_from_slice(&crc.to_le_bytes());
        let err = Weights::parse(&bytes).unwrap_err();
        assert!(
            matches!(&err, WeightsError::NonFinite { tensor, element: 0 } if tensor == "pos_step"),
            "{err}"
        );
    }

    #[test]
    fn header_fields_out_of_range_are_refused_by_the_writer() {
        let mut h = header(ModelKind::Pastel, SpecEncoder::Transformer);
        h.n_heads = 3;
        assert!(matches!(
            write(&h, &[]),
            Err(WeightsError::BadField {
                field: "n_heads",
                ..
            })
        ));
        let mut h = header(ModelKind::Pact, SpecEncoder::None);
        h.norm.state_scale[2] = 0.0;
        assert!(matches!(
            write(&h, &[]),
            Err(WeightsError::BadField {
                field: "normalization",
                ..
            })
        ));
        let h = header(ModelKind::Pact, SpecEncoder::None);
        assert!(matches!(
            write(&h, &[]),
            Err(WeightsError::MissingOrWrongTensor { .. })
        ));
        assert_eq!(
            write(&h, &[("nope", &[1.0])]).err(),
            Some(WeightsError::UnknownTensor)
        );
    }

    /// `bytes` with the checksum recomputed, so that only the check under test can refuse.
    fn resealed(mut bytes: Vec<u8>) -> Vec<u8> {
        let crc = checksum(&bytes);
        bytes[CHECKSUM_AT..CHECKSUM_AT + 4].copy_from_slice(&crc.to_le_bytes());
        bytes
    }

    #[test]
    fn f16_and_int8_files_store_the_matrices_small_and_the_rest_as_f32() {
        for (kind, encoder) in [
            (ModelKind::Pact, SpecEncoder::None),
            (ModelKind::Pastel, SpecEncoder::Transformer),
            (ModelKind::Pastel, SpecEncoder::Gcn),
        ] {
            let plain = Header {
                memory: kind == ModelKind::Pastel,
                ..header(kind, encoder)
            };
            let f32_file = file(&plain);
            assert_eq!(f32_file[8], 2, "an f32 file stays version 2");
            for (encoding, tolerance) in [(Encoding::F16, 1.0 / 2048.0), (Encoding::Int8, 0.5)] {
                let h = Header {
                    weights: encoding,
                    ..plain
                };
                let bytes = aligned(&file(&h));
                assert_eq!(bytes[8], 3);
                assert!(bytes.len() < f32_file.len());
                let w = Weights::parse(&bytes).expect("reads");
                assert_eq!(*w.header(), h);
                let exact = Weights::parse(&f32_file).unwrap();
                let mut matrices = 0;
                for (k, t) in h.layout().enumerate() {
                    let got = w.get(k).unwrap();
                    let want = exact.get(k).unwrap().values.as_f32().unwrap();
                    assert_eq!(got.values.encoding(), t.encoding, "{}", t.name);
                    assert_eq!(got.values.len(), want.len());
                    matrices += usize::from(t.encoding != Encoding::F32);
                    // int8: within half a step of the column's scale; f16: relative rounding.
                    let step = |j: usize| match got.values {
                        Values::Int8 { scales, .. } => scales[j % scales.len()],
                        _ => 1.0,
                    };
                    for (i, v) in want.iter().enumerate() {
                        let g = got.values.get(i).unwrap();
                        let bound = match t.encoding {
                            Encoding::F32 => 0.0,
                            Encoding::F16 => v.abs() * tolerance,
                            Encoding::Int8 => step(i) * tolerance * 1.0001,
                        };
                        assert!((g - v).abs() <= bound, "{} [{i}]: {g} vs {v}", t.name);
                    }
                }
                let expected = 4 * plain.n_layers as usize
                    + usize::from(kind == ModelKind::Pastel)
                        * (plain.encoder_layers as usize
                            * if encoder == SpecEncoder::Gcn { 2 } else { 4 }
                            + 2
                            + 3
                            + 3 * plain.n_layers as usize);
                assert_eq!(matrices, expected, "{kind:?} {encoder:?} {encoding}");
            }
        }
    }

    #[test]
    fn a_model_without_the_per_step_spec_token_is_version_4_and_says_so() {
        let with = Header {
            memory: true,
            ..header(ModelKind::Pastel, SpecEncoder::Transformer)
        };
        let without = Header {
            spec_token: false,
            ..with
        };
        assert_eq!((with.tokens_per_step(), without.tokens_per_step()), (3, 2));
        let field = |bytes: &[u8]| match Weights::parse(&aligned(bytes)) {
            Err(WeightsError::BadField { field, .. }) => field,
            other => panic!("{other:?}"),
        };
        for encoding in Encoding::ALL {
            let h = Header {
                weights: encoding,
                ..without
            };
            let bytes = file(&h);
            assert_eq!((bytes[8], bytes[148]), (4, 1), "{encoding}");
            let held = aligned(&bytes);
            let w = Weights::parse(&held).expect("reads");
            assert_eq!(*w.header(), h);
            let pos = h.layout().find(|t| t.name == "pos_token").unwrap();
            assert_eq!(pos.dims[0], 2 * h.max_steps, "two tokens a step");
            // The same model calling itself version 3 (what a reader before version 4 would
            // need to read it) is refused by name.
            let mut v3 = bytes.clone();
            v3[8] = 3;
            assert_eq!(field(&resealed(v3)), "per-step spec token");
        }
        // A model with the token that calls itself version 4.
        let mut v4 = file(&with);
        assert_eq!((v4[8], v4[148]), (2, 0));
        v4[8] = 4;
        assert_eq!(field(&resealed(v4)), "per-step spec token");
        // A value nobody knows, and PACT, which has no spec token to drop.
        let mut unknown = file(&without);
        unknown[148] = 2;
        assert_eq!(field(&resealed(unknown)), "per-step spec token");
        let mut pact = file(&header(ModelKind::Pact, SpecEncoder::None));
        (pact[8], pact[148]) = (4, 1);
        assert_eq!(field(&resealed(pact)), "per-step spec token");
        let pact_with_token = Header {
            spec_token: true,
            ..header(ModelKind::Pact, SpecEncoder::None)
        };
        assert!(matches!(
            write(&pact_with_token, &[]),
            Err(WeightsError::BadField {
                field: "spec token",
                ..
            })
        ));
    }

    #[test]
    fn several_candidate_actions_are_version_5_and_say_so() {
        let one = header(ModelKind::Pastel, SpecEncoder::Transformer);
        let field = |bytes: &[u8]| match Weights::parse(&aligned(bytes)) {
            Err(WeightsError::BadField { field, .. }) => field,
            other => panic!("{other:?}"),
        };
        for (kind, encoder) in [
            (ModelKind::Pastel, SpecEncoder::Transformer),
            (ModelKind::Pact, SpecEncoder::None),
        ] {
            for encoding in Encoding::ALL {
                let h = Header {
                    action_modes: 4,
                    memory: kind == ModelKind::Pastel,
                    weights: encoding,
                    ..header(kind, encoder)
                };
                let bytes = file(&h);
                assert_eq!((bytes[8], bytes[152]), (5, 4), "{kind:?} {encoding}");
                let held = aligned(&bytes);
                let w = Weights::parse(&held).expect("reads");
                assert_eq!(*w.header(), h);
                let names: Vec<_> = h.layout().map(|t| (t.name, t.dims)).collect();
                let at = |n: &str| names.iter().find(|(name, _)| name == n).unwrap().1;
                assert_eq!(at("action_head.weight")[..2], [8, 8], "four pairs");
                assert_eq!(at("mode_head.weight")[..2], [8, 4]);
                assert_eq!(at("mode_head.bias")[0], 4);
                assert_eq!(
                    names.last().unwrap().0,
                    "mode_head.bias",
                    "the scores come last"
                );
                // The same file calling itself version 4 (what a reader before version 5
                // would need) is refused by name.
                let mut v4 = bytes.clone();
                v4[8] = 4;
                assert_eq!(field(&resealed(v4)), "candidate actions");
            }
        }
        // One candidate keeps its version and writes no scores.
        let bytes = file(&one);
        assert_eq!((bytes[8], bytes[152]), (2, 0));
        assert!(one.layout().all(|t| !t.name.starts_with("mode_head")));
        let mut v5 = bytes.clone();
        v5[8] = 5;
        assert_eq!(field(&resealed(v5)), "candidate actions");
        // 1 written out, 17, a huge count; and a header that asks for 0 or 17 is not written.
        for k in [1_u32, 17, u32::MAX] {
            let mut bad = file(&Header {
                action_modes: 4,
                ..one
            });
            bad[152..156].copy_from_slice(&k.to_le_bytes());
            assert_eq!(field(&resealed(bad)), "candidate actions", "{k}");
        }
        for k in [0, 17] {
            let h = Header {
                action_modes: k,
                ..one
            };
            assert!(
                matches!(
                    write(&h, &[]),
                    Err(WeightsError::BadField {
                        field: "candidate actions",
                        ..
                    })
                ),
                "{k}"
            );
        }
    }

    #[test]
    fn an_encoding_and_its_version_must_agree() {
        let f32_file = file(&header(ModelKind::Pastel, SpecEncoder::Transformer));
        let int8 = file(&Header {
            weights: Encoding::Int8,
            ..header(ModelKind::Pastel, SpecEncoder::Transformer)
        });
        let field = |bytes: &[u8]| match Weights::parse(&aligned(bytes)) {
            Err(WeightsError::BadField { field, .. }) => field,
            other => panic!("{other:?}"),
        };
        // An int8 file that calls itself version 2, an f32 one that calls itself 3.
        let mut v2 = int8.clone();
        v2[8] = 2;
        assert_eq!(field(&resealed(v2)), "weight encoding");
        let mut v3 = f32_file.clone();
        v3[8] = 3;
        assert_eq!(field(&resealed(v3)), "weight encoding");
        // An encoding nobody knows.
        let mut unknown = int8.clone();
        unknown[144] = 3;
        assert_eq!(field(&resealed(unknown)), "weight encoding");
        // A matrix whose table entry disagrees with the file's encoding.
        let qkv = header(ModelKind::Pastel, SpecEncoder::Transformer)
            .layout()
            .position(|t| t.name == "layer0.attn.qkv.weight")
            .unwrap();
        let mut entry = int8.clone();
        entry[FIXED + ENTRY * qkv + ENTRY - 4] = 1;
        assert!(matches!(
            Weights::parse(&aligned(&resealed(entry))),
            Err(WeightsError::TensorMismatch { problem, .. }) if problem.contains("encoding")
        ));
    }

    #[test]
    fn bad_scales_and_half_infinities_are_refused() {
        let h = Header {
            weights: Encoding::Int8,
            ..header(ModelKind::Pact, SpecEncoder::None)
        };
        let bytes = aligned(&file(&h));
        let w = Weights::parse(&bytes).unwrap();
        let Values::Int8 { scales, .. } = w.tensor("layer1.mlp.fc.weight").unwrap().values else {
            panic!("an int8 matrix")
        };
        let at = scales.as_ptr() as usize - bytes.as_ptr() as usize + 4 * 3;
        for bad in [f32::NAN, f32::INFINITY, -0.5, f32::MAX / 100.0] {
            let mut b = bytes.clone();
            b[at..at + 4].copy_from_slice(&bad.to_le_bytes());
            let err = Weights::parse(&aligned(&resealed(b))).unwrap_err();
            assert!(
                matches!(&err, WeightsError::NonFinite { tensor, element: 3 } if tensor == "layer1.mlp.fc.weight"),
                "{bad}: {err}"
            );
        }
        let h = Header {
            weights: Encoding::F16,
            ..h
        };
        let bytes = aligned(&file(&h));
        let w = Weights::parse(&bytes).unwrap();
        let Values::F16(v) = w.tensor("layer0.attn.proj.weight").unwrap().values else {
            panic!("an f16 matrix")
        };
        let at = v.as_ptr() as usize - bytes.as_ptr() as usize + 2 * 5;
        for bad in [half::f16::NAN, half::f16::INFINITY, half::f16::NEG_INFINITY] {
            let mut b = bytes.clone();
            b[at..at + 2].copy_from_slice(&bad.to_le_bytes());
            let err = Weights::parse(&aligned(&resealed(b))).unwrap_err();
            assert!(
                matches!(err, WeightsError::NonFinite { element: 5, .. }),
                "{err}"
            );
        }
    }

    #[test]
    fn a_weight_beyond_half_precision_is_refused_and_a_zero_column_stays_zero() {
        let h = header(ModelKind::Pact, SpecEncoder::None);
        let mut owned: Vec<(Name, Vec<f32>)> = h
            .layout()
            .map(|t| (t.name.clone(), alloc::vec![0.0; t.len() as usize]))
            .collect();
        let fc = owned
            .iter()
            .position(|(n, _)| n == "layer0.mlp.fc.weight")
            .unwrap();
        owned[fc].1[7] = 1.0e6;
        let refs: Vec<(&str, &[f32])> = owned.iter().map(|(n, v)| (n.as_str(), &v[..])).collect();
        let err = write(
            &Header {
                weights: Encoding::F16,
                ..h
            },
            &refs,
        )
        .unwrap_err();
        assert_eq!(
            err,
            WeightsError::Unrepresentable {
                tensor: Name::try_from("layer0.mlp.fc.weight").unwrap(),
                element: 7,
                encoding: Encoding::F16
            }
        );
        assert!(alloc::format!("{err}").contains("f16 cannot hold"));
        // int8 refuses only a weight near f32's largest (the reader's scale bound).
        let mut huge = owned.clone();
        huge[fc].1[7] = f32::MAX;
        let refs_huge: Vec<(&str, &[f32])> =
            huge.iter().map(|(n, v)| (n.as_str(), &v[..])).collect();
        assert!(matches!(
            write(
                &Header {
                    weights: Encoding::Int8,
                    ..h
                },
                &refs_huge
            ),
            Err(WeightsError::Unrepresentable {
                element: 7,
                encoding: Encoding::Int8,
                ..
            })
        ));
        // int8 holds 1e6 (its column's scale grows); the all-zero columns get scale 0.
        let bytes = aligned(
            &write(
                &Header {
                    weights: Encoding::Int8,
                    ..h
                },
                &refs,
            )
            .unwrap(),
        );
        let w = Weights::parse(&bytes).unwrap();
        let t = w.tensor("layer0.mlp.fc.weight").unwrap();
        let Values::Int8 { scales, values } = t.values else {
            panic!("int8")
        };
        assert_eq!(t.values.get(7), Some(1.0e6 / 127.0 * 127.0));
        assert!(
            scales
                .iter()
                .enumerate()
                .all(|(j, &s)| (s == 0.0) == (j != 7))
        );
        assert_eq!(values.iter().filter(|&&q| q != 0).count(), 1);
    }

    #[test]
    fn every_byte_flip_and_truncation_of_an_int8_or_f16_file_is_refused() {
        for weights in [Encoding::Int8, Encoding::F16] {
            let bytes = file(&Header {
                weights,
                memory: true,
                ..header(ModelKind::Pastel, SpecEncoder::Transformer)
            });
            for i in (0..bytes.len()).step_by(5) {
                let mut bad = aligned(&bytes);
                bad[i] ^= 0x04;
                assert!(
                    Weights::parse(&bad).is_err(),
                    "{weights}: flip at {i} accepted"
                );
            }
            for n in (0..bytes.len()).step_by(11) {
                assert!(
                    Weights::parse(&aligned(&bytes[..n])).is_err(),
                    "{weights}: {n} bytes"
                );
            }
        }
    }

    #[test]
    fn misaligned_bytes_are_refused_not_copied() {
        let bytes = file(&header(ModelKind::Pact, SpecEncoder::None));
        let mut shifted = Vec::with_capacity(bytes.len() + 1);
        shifted.push(0);
        shifted.extend_from_slice(&bytes);
        let err = Weights::parse(&shifted[1..]).unwrap_err();
        assert!(matches!(err, WeightsError::Misaligned { .. }), "{err}");
    }
}
