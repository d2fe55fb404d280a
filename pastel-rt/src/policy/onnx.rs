//! What the two ONNX backends share: the decode step's shapes, read from the graphs' inputs;
//! the sequence state a general runtime passes in and out each step; the spec encoder's padded
//! inputs, computed by this crate's own tokenizer features, as on board.

use std::string::{String, ToString};
use std::vec;
use std::vec::Vec;

use pastel_stl::tokens::Scale;

use super::{Backend, CHANNELS, SpecTokens};
use crate::decoder::{Prediction, Token};
use crate::spec_encoder::{self, SpecError};
use crate::weights::ModelKind;

/// Why an ONNX backend refused a call.
#[derive(Clone, Debug, PartialEq, Eq)]
#[non_exhaustive]
pub enum OnnxError {
    /// The runtime could not load or optimise a graph.
    Load(String),
    /// A graph is not the export's: an input is missing or has an unexpected shape.
    Graph(String),
    /// The runtime failed to run a step.
    Run(String),
    /// The spec could not be turned into the encoder's inputs.
    Spec(SpecError),
    /// Every position is decoded.
    Full {
        /// Positions of the sequence.
        capacity: usize,
    },
    /// A state or action value is NaN or infinite.
    NonFinite,
    /// A token before the spec is set, a spec token for PACT, or PASTEL without its spec
    /// encoder graph.
    NoSpec,
}

impl core::fmt::Display for OnnxError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            OnnxError::Load(e) => write!(f, "cannot load the ONNX graph: {e}"),
            OnnxError::Graph(e) => write!(f, "not an exported PASTEL/PACT graph: {e}"),
            OnnxError::Run(e) => write!(f, "the ONNX runtime failed: {e}"),
            OnnxError::Spec(e) => write!(f, "spec encoder input: {e}"),
            OnnxError::Full { capacity } => write!(
                f,
                "the sequence is full: all {capacity} positions are decoded (start a new one)"
            ),
            OnnxError::NonFinite => f.write_str("a state or action value is NaN or infinite"),
            OnnxError::NoSpec => f.write_str(
                "PASTEL needs its spec (and the spec encoder graph) before its first token, \
                 and PACT or a PASTEL without the per-step spec token takes none",
            ),
        }
    }
}

impl core::error::Error for OnnxError {}

/// The decode step's metadata key that says how many tokens a timestep takes (2 or 3): a
/// PASTEL export without the per-step spec token says 2.
pub(crate) const TOKENS_PER_STEP: &str = "pastel.tokens_per_step";

/// The shapes of an exported decode step (and spec encoder), from their inputs.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct Shapes {
    pub kind: ModelKind,
    /// Every tick carries the spec token (PASTEL, unless its metadata says 2 tokens a step).
    pub spec_token: bool,
    /// `past_key_values`: `[layers, 2, heads, T, head_dim]`.
    pub cache: [usize; 5],
    /// `past_cross`: `[2, heads, T, head_dim]` (PASTEL).
    pub cross: [usize; 4],
    /// `d_model` (the spec embedding's width; PASTEL).
    pub d: usize,
    /// `spec_tokens`: `[1, S, F]` (PASTEL).
    pub spec_tokens: usize,
    pub spec_features: usize,
    /// Whether the spec encoder reads `spec_adjacency` (the graph encoder).
    pub graph: bool,
    /// `memory_key_values`: `[layers, 2, heads, S, head_dim]` (a model with a spec memory;
    /// else zeros).
    pub memory: [usize; 5],
}

/// `name`'s shape among `inputs`.
fn shape<'a>(inputs: &'a [(String, Vec<usize>)], name: &str) -> Option<&'a [usize]> {
    inputs
        .iter()
        .find(|(n, _)| n == name)
        .map(|(_, s)| s.as_slice())
}

impl Shapes {
    /// From the decode step's inputs (name, concrete shape) and its [`TOKENS_PER_STEP`]
    /// metadata (absent: 3 for PASTEL, 2 for PACT) and, for PASTEL, the spec encoder's inputs.
    pub(crate) fn of(
        decode: &[(String, Vec<usize>)],
        tokens_per_step: Option<&str>,
        spec: Option<&[(String, Vec<usize>)]>,
    ) -> Result<Self, OnnxError> {
        let bad = |what: &str| OnnxError::Graph(what.to_string());
        for name in ["kind", "position", "features"] {
            shape(decode, name).ok_or_else(|| bad(&format!("the decode step has no `{name}`")))?;
        }
        let cache: [usize; 5] = shape(decode, "past_key_values")
            .and_then(|s| s.try_into().ok())
            .ok_or_else(|| bad("`past_key_values` missing or not of rank 5"))?;
        if cache[1] != 2 || cache.contains(&0) {
            return Err(bad(
                "`past_key_values` is not [layers, 2, heads, T, head_dim]",
            ));
        }
        let kind = if shape(decode, "spec_embedding").is_some() {
            ModelKind::Pastel
        } else {
            ModelKind::Pact
        };
        let per_step = match (kind, tokens_per_step.map(str::trim)) {
            (ModelKind::Pastel, None | Some("3")) => 3,
            (_, None | Some("2")) => 2,
            (_, Some(other)) => {
                return Err(bad(&format!(
                    "metadata `{TOKENS_PER_STEP}` is {other:?}: PASTEL takes 3 or 2 tokens a \
                     step, PACT 2"
                )));
            }
        };
        if !cache[3].is_multiple_of(per_step) {
            return Err(bad(&format!(
                "`past_key_values` has {} rows, not a whole number of {per_step}-token steps",
                cache[3]
            )));
        }
        let mut shapes = Shapes {
            kind,
            spec_token: per_step == 3,
            cache,
            cross: [0; 4],
            d: cache[2] * cache[4],
            spec_tokens: 0,
            spec_features: 0,
            graph: false,
            memory: [0; 5],
        };
        if kind == ModelKind::Pastel {
            let cross: [usize; 4] = shape(decode, "past_cross")
                .and_then(|s| s.try_into().ok())
                .ok_or_else(|| bad("PASTEL's `past_cross` missing or not of rank 4"))?;
            if cross != [2, cache[2], cache[3], cache[4]] {
                return Err(bad("`past_cross` does not match `past_key_values`"));
            }
            shapes.cross = cross;
            let spec = spec.ok_or(OnnxError::NoSpec)?;
            let tokens = shape(spec, "spec_tokens")
                .filter(|s| s.len() == 3 && s[0] == 1 && s[1] > 0)
                .ok_or_else(|| bad("the spec encoder has no `spec_tokens` [1, S, F]"))?;
            shapes.spec_tokens = tokens[1];
            shapes.spec_features = tokens[2];
            if tokens[2] != spec_encoder::features_per_token(CHANNELS) {
                return Err(bad(
                    "`spec_tokens` has another feature width than the tokenizer's",
                ));
            }
            shapes.graph = shape(spec, "spec_adjacency").is_some();
            if let Some(m) = shape(decode, "memory_key_values") {
                let expected = [cache[0], 2, cache[2], tokens[1], cache[4]];
                if m != expected || shape(decode, "spec_padding") != Some(&[1, tokens[1]]) {
                    return Err(bad(
                        "`memory_key_values` is not [layers, 2, heads, S, head_dim] with the \
                         spec encoder's S, or `spec_padding` [1, S] is missing",
                    ));
                }
                shapes.memory = expected;
            }
        }
        Ok(shapes)
    }
}

/// The spec encoder's inputs: features `[S, F]` (zero rows after the spec), padding `[S]`,
/// and the normalised syntax graph `[S, S]` (a padding token has only its self-loop).
pub(crate) struct SpecInput {
    pub tokens: Vec<f32>,
    pub padding: Vec<bool>,
    pub adjacency: Option<Vec<f32>>,
}

impl SpecInput {
    pub(crate) fn new(
        spec: &SpecTokens,
        scale: &Scale<CHANNELS>,
        shapes: &Shapes,
    ) -> Result<Self, OnnxError> {
        let (s, f) = (shapes.spec_tokens, shapes.spec_features);
        let mut tokens = vec![0.0_f32; s * f];
        let mut padding = vec![false; s];
        let mut adjacency = shapes.graph.then(|| vec![0.0_f32; s * s]);
        spec_encoder::encoder_input(
            spec.as_slice(),
            scale,
            &mut tokens,
            &mut padding,
            adjacency.as_deref_mut(),
        )
        .map_err(OnnxError::Spec)?;
        Ok(SpecInput {
            tokens,
            padding,
            adjacency,
        })
    }
}

/// What a general runtime carries between decode steps: the caches (zero at the start), the
/// spec embedding, the position.
pub(crate) struct Sequence {
    pub shapes: Shapes,
    pub cache: Vec<f32>,
    pub cross: Vec<f32>,
    pub embedding: Option<Vec<f32>>,
    /// With a spec memory: its keys and values and the spec's padding.
    pub memory: Option<(Vec<f32>, Vec<bool>)>,
    pub position: usize,
    /// Whether a sequence is started (PASTEL: with its embedding).
    pub started: bool,
}

impl Sequence {
    pub(crate) fn new(shapes: Shapes) -> Self {
        let cross = if shapes.kind == ModelKind::Pastel {
            shapes.cross.iter().product()
        } else {
            0
        };
        Sequence {
            shapes,
            cache: vec![0.0; shapes.cache.iter().product()],
            cross: vec![0.0; cross],
            embedding: None,
            memory: None,
            position: 0,
            started: false,
        }
    }

    /// Positions of the sequence.
    pub(crate) fn capacity(&self) -> usize {
        self.shapes.cache[3]
    }

    /// A new sequence (with PASTEL's embedding, and a spec memory's keys, values and
    /// padding): the caches back to zero.
    pub(crate) fn start(
        &mut self,
        embedding: Option<Vec<f32>>,
        memory: Option<(Vec<f32>, Vec<bool>)>,
    ) {
        self.cache.fill(0.0);
        self.cross.fill(0.0);
        self.embedding = embedding;
        self.memory = memory;
        self.position = 0;
        self.started = true;
    }

    /// The decode step's `kind` and `features` for `token`, after the checks a step needs.
    pub(crate) fn input(&self, token: Token) -> Result<(i64, [f32; 4]), OnnxError> {
        if self.position >= self.capacity() {
            return Err(OnnxError::Full {
                capacity: self.capacity(),
            });
        }
        let pastel = self.shapes.kind == ModelKind::Pastel;
        if !self.started
            || (pastel && self.embedding.is_none())
            || (!self.shapes.spec_token && token == Token::Spec)
        {
            return Err(OnnxError::NoSpec);
        }
        let (kind, features) = match token {
            Token::Spec => (0, [0.0; 4]),
            Token::State(s) => (1, s),
            Token::Action([ux, uy]) => (2, [ux, uy, 0.0, 0.0]),
        };
        if !features.iter().all(|v| v.is_finite()) {
            return Err(OnnxError::NonFinite);
        }
        Ok((kind, features))
    }
}

/// The first `N` values of `v`, or an error naming the output.
pub(crate) fn first<const N: usize>(v: &[f32], name: &str) -> Result<[f32; N], OnnxError> {
    v.get(..N)
        .and_then(|s| s.try_into().ok())
        .ok_or_else(|| OnnxError::Run(format!("output `{name}` has fewer than {N} values")))
}

/// An input tensor for an engine: shape and values.
pub(crate) enum Value<'a> {
    F32(&'a [usize], &'a [f32]),
    I64(&'a [usize], &'a [i64]),
    Bool(&'a [usize], &'a [bool]),
}

/// The two exported graphs.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum GraphKind {
    Decode,
    Spec,
}

/// What differs between ONNX runtimes: loading and running a graph by input and output names.
pub(crate) trait Engine {
    /// Runs `graph` on the named inputs; returns the named outputs' values, in order.
    fn run(
        &mut self,
        graph: GraphKind,
        inputs: &[(&str, Value<'_>)],
        outputs: &[&str],
    ) -> Result<Vec<Vec<f32>>, OnnxError>;
}

/// A runtime's loaded graph: runs on named inputs, returns the named outputs in order.
pub(crate) trait RunGraph {
    fn run(
        &mut self,
        inputs: &[(&str, Value<'_>)],
        outputs: &[&str],
    ) -> Result<Vec<Vec<f32>>, OnnxError>;
}

/// The decode step's graph and PASTEL's spec encoder, as one runtime loaded them.
pub struct Graphs<G> {
    pub(crate) decode: G,
    pub(crate) spec: Option<G>,
}

impl<G: RunGraph> Engine for Graphs<G> {
    fn run(
        &mut self,
        graph: GraphKind,
        inputs: &[(&str, Value<'_>)],
        outputs: &[&str],
    ) -> Result<Vec<Vec<f32>>, OnnxError> {
        match graph {
            GraphKind::Decode => self.decode.run(inputs, outputs),
            GraphKind::Spec => self
                .spec
                .as_mut()
                .ok_or(OnnxError::NoSpec)?
                .run(inputs, outputs),
        }
    }
}

/// The exported decode step (and PASTEL's spec encoder) on an ONNX runtime: the caches passed
/// in and out every token, the spec encoder once per spec. [`Tract`](super::tract::Tract) and
/// [`Ort`](super::ort::Ort) are this over their engines.
pub struct OnnxBackend<E> {
    pub(crate) engine: E,
    pub(crate) sequence: Sequence,
}

impl<E> core::fmt::Debug for OnnxBackend<E> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("OnnxBackend")
            .field("shapes", &self.sequence.shapes)
            .field("position", &self.sequence.position)
            .finish_non_exhaustive()
    }
}

impl<E: Engine> Backend for OnnxBackend<E> {
    type Error = OnnxError;

    fn kind(&self) -> ModelKind {
        self.sequence.shapes.kind
    }

    fn spec_token(&self) -> bool {
        self.sequence.shapes.spec_token
    }

    fn capacity(&self) -> usize {
        self.sequence.capacity()
    }

    fn position(&self) -> usize {
        self.sequence.position
    }

    fn start(&mut self, spec: &SpecTokens, scale: &Scale<CHANNELS>) -> Result<(), OnnxError> {
        self.sequence.started = false;
        let shapes = self.sequence.shapes;
        if shapes.kind == ModelKind::Pact {
            self.sequence.start(None, None);
            return Ok(());
        }
        let input = SpecInput::new(spec, scale, &shapes)?;
        let s = shapes.spec_tokens;
        let (tokens, row, square) = ([1, s, shapes.spec_features], [1, s], [1, s, s]);
        let mut inputs = vec![
            ("spec_tokens", Value::F32(&tokens, &input.tokens)),
            ("spec_padding", Value::Bool(&row, &input.padding)),
        ];
        if let Some(a) = &input.adjacency {
            inputs.push(("spec_adjacency", Value::F32(&square, a)));
        }
        let memory = shapes.memory[0] > 0;
        let names: &[&str] = if memory {
            &["spec_embedding", "memory_key_values"]
        } else {
            &["spec_embedding"]
        };
        let mut out = self.engine.run(GraphKind::Spec, &inputs, names)?;
        if out.len() != names.len() {
            return Err(OnnxError::Run("the spec encoder gave other outputs".into()));
        }
        let memory = if memory {
            let kv = out.swap_remove(1);
            if kv.len() != shapes.memory.iter().product::<usize>() {
                return Err(OnnxError::Run(
                    "the spec memory has another shape than the decode step reads".into(),
                ));
            }
            if !kv.iter().all(|v| v.is_finite()) {
                return Err(OnnxError::Run(
                    "the spec memory holds a NaN or infinity".into(),
                ));
            }
            Some((kv, input.padding.clone()))
        } else {
            None
        };
        let embedding = out.swap_remove(0);
        if embedding.len() != shapes.d || !embedding.iter().all(|v| v.is_finite()) {
            return Err(OnnxError::Run(
                "the spec embedding is not d finite values".into(),
            ));
        }
        self.sequence.start(Some(embedding), memory);
        Ok(())
    }

    fn spec_embedding(&self) -> Option<&[f32]> {
        self.sequence.embedding.as_deref()
    }

    fn decode(&mut self, token: Token) -> Result<Prediction, OnnxError> {
        let (kind, features) = self.sequence.input(token)?;
        let q = &self.sequence;
        let shapes = q.shapes;
        let pastel = shapes.kind == ModelKind::Pastel;
        let position = [q.position as i64];
        let kind = [kind];
        let d = [1, shapes.d];
        let mut inputs = vec![
            ("kind", Value::I64(&[1], &kind)),
            ("position", Value::I64(&[1], &position)),
            ("features", Value::F32(&[1, 4], &features)),
            ("past_key_values", Value::F32(&shapes.cache, &q.cache)),
        ];
        let padding = [1, shapes.memory[3]];
        if let Some(e) = &q.embedding {
            inputs.push(("spec_embedding", Value::F32(&d, e)));
            inputs.push(("past_cross", Value::F32(&shapes.cross, &q.cross)));
        }
        if let Some((kv, pad)) = &q.memory {
            inputs.push(("memory_key_values", Value::F32(&shapes.memory, kv)));
            inputs.push(("spec_padding", Value::Bool(&padding, pad)));
        }
        let names: &[&str] = if pastel {
            &[
                "action",
                "next_state",
                "present_key_values",
                "present_cross",
            ]
        } else {
            &["action", "next_state", "present_key_values"]
        };
        let mut out = self.engine.run(GraphKind::Decode, &inputs, names)?;
        let q = &mut self.sequence;
        if out.len() != names.len()
            || out[2].len() != q.cache.len()
            || (pastel && out[3].len() != q.cross.len())
        {
            return Err(OnnxError::Run("a present cache has another shape".into()));
        }
        let action = first(&out[0], "action")?;
        let next_state = first(&out[1], "next_state")?;
        if pastel {
            q.cross = out.swap_remove(3);
        }
        q.cache = out.swap_remove(2);
        q.position += 1;
        Ok(Prediction { action, next_state })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::borrow::ToOwned;

    /// A decode step's inputs: PASTEL (with a spec embedding) or PACT, `rows` cache rows.
    fn decode(pastel: bool, rows: usize) -> Vec<(String, Vec<usize>)> {
        let mut inputs = vec![
            ("kind".to_owned(), vec![1]),
            ("position".to_owned(), vec![1]),
            ("features".to_owned(), vec![1, 4]),
            ("past_key_values".to_owned(), vec![2, 2, 2, rows, 8]),
        ];
        if pastel {
            inputs.push(("spec_embedding".to_owned(), vec![1, 16]));
            inputs.push(("past_cross".to_owned(), vec![2, 2, rows, 8]));
        }
        inputs
    }

    fn spec() -> Vec<(String, Vec<usize>)> {
        let f = spec_encoder::features_per_token(CHANNELS);
        vec![
            ("spec_tokens".to_owned(), vec![1, 64, f]),
            ("spec_padding".to_owned(), vec![1, 64]),
        ]
    }

    #[test]
    fn the_tokens_per_step_metadata_says_whether_a_tick_has_the_spec_token() {
        let s = spec();
        let of = |pastel, rows, meta| Shapes::of(&decode(pastel, rows), meta, Some(&s[..]));
        assert!(
            of(true, 93, None).unwrap().spec_token,
            "absent: 3 for PASTEL"
        );
        assert!(of(true, 93, Some("3")).unwrap().spec_token);
        assert!(!of(true, 62, Some("2")).unwrap().spec_token);
        assert!(!of(false, 62, None).unwrap().spec_token, "PACT has none");
        for (pastel, rows, meta) in [
            (false, 93, Some("3")),
            (true, 93, Some("4")),
            (true, 93, Some("")),
            (true, 93, Some("three")),
            (true, 62, Some("3")),
            (true, 93, Some("2")),
        ] {
            let e = of(pastel, rows, meta).unwrap_err();
            assert!(
                matches!(e, OnnxError::Graph(_)),
                "{pastel} {rows} {meta:?}: {e}"
            );
        }
    }
}
