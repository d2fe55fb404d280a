//! The [`Backend`] of the exported ONNX files run by `tract` (pure Rust): the decode step with
//! its caches passed in and out every token, the spec encoder once per spec.
//!
//! ```
//! use pastel_rt::dynamics::DoubleIntegrator;
//! use pastel_rt::policy::{Planner, Policy, tract::Tract};
//! # let root = concat!(env!("CARGO_MANIFEST_DIR"), "/../models/");
//! let decode = std::fs::read(format!("{root}pact.onnx")).unwrap(); // models/pact.onnx
//! let robot = DoubleIntegrator::double_integrator([0.0, 10.0, 0.0, 10.0], 1.0, 0.5).unwrap();
//! let mut policy = Planner::new(Tract::new(&decode, None).unwrap(), &robot, 30).unwrap();
//! # let phi: pastel_stl::Formula = pastel_stl::Formula::parse("F x >= 5", &pastel_rt::policy::CHANNEL_NAMES).unwrap();
//! # let spec = pastel_rt::policy::SpecTokens::encode(&phi).unwrap();
//! policy.reset(&spec).unwrap(); // PACT reads no spec, but the episode starts
//! let action = policy.act([1.0, 1.0, 0.0, 0.0]).unwrap();
//! assert!(action.iter().all(|u| u.is_finite()));
//! ```

use std::string::String;
use std::sync::Arc;
use std::vec::Vec;

use pastel_stl::tokens::Scale;
use tract_onnx::prelude::{
    Framework, InferenceModelExt, IntoRunnable, IntoTValue, TValue, Tensor, TypedRunnableModel,
    TypedSimpleState, tvec,
};

pub use super::onnx::OnnxError;
use super::onnx::{Sequence, Shapes, SpecInput, first};
use super::{Backend, CHANNELS, SpecTokens};
use crate::decoder::{Prediction, Token};
use crate::weights::ModelKind;

/// A graph loaded, optimised and ready to run, with a state reused across runs.
struct Graph {
    state: TypedSimpleState,
    /// Input names in the graph's order, with their shapes.
    inputs: Vec<(String, Vec<usize>)>,
}

impl Graph {
    fn load(bytes: &[u8]) -> Result<Self, OnnxError> {
        let load = |e: tract_onnx::prelude::TractError| OnnxError::Load(format!("{e:#}"));
        let plan: Arc<TypedRunnableModel> = tract_onnx::onnx()
            .model_for_read(&mut &bytes[..])
            .and_then(|m| m.into_optimized())
            .and_then(|m| m.into_runnable())
            .map_err(load)?;
        let model = plan.model();
        let mut inputs = Vec::new();
        for (i, outlet) in model.input_outlets().map_err(load)?.iter().enumerate() {
            let fact = model.input_fact(i).map_err(load)?;
            let shape = fact.shape.as_concrete().ok_or_else(|| {
                OnnxError::Graph(format!(
                    "input {i} has a symbolic shape: not a batch-1 export"
                ))
            })?;
            inputs.push((model.node(outlet.node).name.clone(), shape.to_vec()));
        }
        let state = plan.spawn().map_err(load)?;
        Ok(Graph { state, inputs })
    }

    /// Runs with the inputs given by name, in the graph's order.
    fn run(&mut self, mut named: Vec<(&str, Tensor)>) -> Result<Vec<Vec<f32>>, OnnxError> {
        let mut inputs = tvec![];
        for (name, _) in &self.inputs {
            let at = named
                .iter()
                .position(|(n, _)| n == name)
                .ok_or_else(|| OnnxError::Graph(format!("unexpected input `{name}`")))?;
            inputs.push(named.swap_remove(at).1.into_tvalue());
        }
        let run = |e: tract_onnx::prelude::TractError| OnnxError::Run(format!("{e:#}"));
        let outputs = self.state.run(inputs).map_err(run)?;
        outputs.iter().map(|v| plain(v).map_err(run)).collect()
    }
}

fn plain(v: &TValue) -> tract_onnx::prelude::TractResult<Vec<f32>> {
    Ok(v.to_plain_array_view::<f32>()?.iter().copied().collect())
}

fn tensor<T: tract_onnx::prelude::Datum + Copy>(
    shape: &[usize],
    data: &[T],
) -> Result<Tensor, OnnxError> {
    Tensor::from_shape(shape, data).map_err(|e| OnnxError::Run(format!("{e:#}")))
}

/// The exported decode step (and PASTEL's spec encoder) in `tract`.
pub struct Tract {
    decode: Graph,
    spec: Option<Graph>,
    sequence: Sequence,
}

impl core::fmt::Debug for Tract {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("Tract")
            .field("shapes", &self.sequence.shapes)
            .field("position", &self.sequence.position)
            .finish_non_exhaustive()
    }
}

impl Tract {
    /// Loads the decode step `NAME.onnx` and, for PASTEL, the spec encoder `NAME-spec.onnx`
    /// (bytes of the files `pastel-export export` writes).
    ///
    /// # Errors
    /// [`OnnxError::Load`] for bytes tract cannot read, [`OnnxError::Graph`] for graphs that
    /// are not the export's, [`OnnxError::NoSpec`] for PASTEL without its spec encoder.
    pub fn new(decode: &[u8], spec: Option<&[u8]>) -> Result<Self, OnnxError> {
        let decode = Graph::load(decode)?;
        let spec = spec.map(Graph::load).transpose()?;
        let shapes = Shapes::of(&decode.inputs, spec.as_ref().map(|s| &s.inputs[..]))?;
        Ok(Tract {
            decode,
            spec,
            sequence: Sequence::new(shapes),
        })
    }
}

impl Backend for Tract {
    type Error = OnnxError;

    fn kind(&self) -> ModelKind {
        self.sequence.shapes.kind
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
            self.sequence.start(None);
            return Ok(());
        }
        let input = SpecInput::new(spec, scale, &shapes)?;
        let s = shapes.spec_tokens;
        let mut named = vec![
            (
                "spec_tokens",
                tensor(&[1, s, shapes.spec_features], &input.tokens)?,
            ),
            ("spec_padding", tensor(&[1, s], &input.padding)?),
        ];
        if let Some(a) = &input.adjacency {
            named.push(("spec_adjacency", tensor(&[1, s, s], a)?));
        }
        let encoder = self.spec.as_mut().ok_or(OnnxError::NoSpec)?;
        let embedding = encoder.run(named)?.swap_remove(0);
        if embedding.len() != shapes.d || !embedding.iter().all(|v| v.is_finite()) {
            return Err(OnnxError::Run(
                "the spec embedding is not d finite values".into(),
            ));
        }
        self.sequence.start(Some(embedding));
        Ok(())
    }

    fn spec_embedding(&self) -> Option<&[f32]> {
        self.sequence.embedding.as_deref()
    }

    fn decode(&mut self, token: Token) -> Result<Prediction, OnnxError> {
        let (kind, features) = self.sequence.input(token)?;
        let q = &self.sequence;
        let shapes = q.shapes;
        let mut named = vec![
            ("kind", tensor(&[1], &[kind])?),
            ("position", tensor(&[1], &[q.position as i64])?),
            ("features", tensor(&[1, 4], &features)?),
            ("past_key_values", tensor(&shapes.cache, &q.cache)?),
        ];
        if let Some(e) = &q.embedding {
            named.push(("spec_embedding", tensor(&[1, shapes.d], e)?));
            named.push(("past_cross", tensor(&shapes.cross, &q.cross)?));
        }
        let mut out = self.decode.run(named)?.into_iter();
        let mut next = |name: &str| {
            out.next()
                .ok_or_else(|| OnnxError::Run(format!("no output `{name}`")))
        };
        let action = first(&next("action")?, "action")?;
        let next_state = first(&next("next_state")?, "next_state")?;
        let cache = next("present_key_values")?;
        let cross = if shapes.kind == ModelKind::Pastel {
            Some(next("present_cross")?)
        } else {
            None
        };
        let q = &mut self.sequence;
        if cache.len() != q.cache.len() || cross.as_ref().is_some_and(|c| c.len() != q.cross.len())
        {
            return Err(OnnxError::Run("a present cache has another shape".into()));
        }
        q.cache = cache;
        if let Some(c) = cross {
            q.cross = c;
        }
        q.position += 1;
        Ok(Prediction { action, next_state })
    }
}
