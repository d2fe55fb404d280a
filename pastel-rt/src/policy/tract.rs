//! The [`Backend`](super::Backend) of the exported ONNX files run by `tract` (pure Rust): an
//! [`OnnxBackend`] over tract's engine, a plan per graph with a state reused across runs.
//!
//! ```
//! use pastel_rt::dynamics::DoubleIntegrator;
//! use pastel_rt::policy::{Planner, Policy, tract::Tract};
//! # let root = concat!(env!("CARGO_MANIFEST_DIR"), "/../models/");
//! let decode = std::fs::read(format!("{root}pact.onnx")).unwrap(); // models/pact.onnx
//! let robot = DoubleIntegrator::double_integrator([0.0, 10.0, 0.0, 10.0], 1.0, 0.5).unwrap();
//! let mut policy = Planner::new(Tract::new(&decode, None).unwrap(), &robot, 30).unwrap();
//! # let spec: pastel_rt::spec::Spec = pastel_rt::spec::Spec::parse("F[0,30] x >= 5", 30).unwrap();
//! policy.reset(&spec).unwrap(); // PACT reads no spec, but the episode starts
//! let action = policy.act([1.0, 1.0, 0.0, 0.0]).unwrap();
//! assert!(action.iter().all(|u| u.is_finite()));
//! ```

use std::string::String;
use std::sync::Arc;
use std::vec::Vec;

use tract_onnx::prelude::{
    Framework, InferenceModelExt, IntoRunnable, IntoTValue, TValue, Tensor, TypedRunnableModel,
    TypedSimpleState, tvec,
};

pub use super::onnx::OnnxError;
use super::onnx::{Graphs, OnnxBackend, RunGraph, Sequence, Shapes, TOKENS_PER_STEP, Value};

/// A graph loaded, optimised and ready to run, with a state reused across runs.
pub struct TractGraph {
    state: TypedSimpleState,
    /// Input names in the graph's order, with their shapes.
    inputs: Vec<(String, Vec<usize>)>,
    /// Output names in the graph's order.
    outputs: Vec<String>,
    /// The export's `pastel.tokens_per_step` metadata, if the graph has it.
    tokens_per_step: Option<String>,
}

fn load_error(e: tract_onnx::prelude::TractError) -> OnnxError {
    OnnxError::Load(format!("{e:#}"))
}

fn run_error(e: tract_onnx::prelude::TractError) -> OnnxError {
    OnnxError::Run(format!("{e:#}"))
}

impl TractGraph {
    fn load(bytes: &[u8]) -> Result<Self, OnnxError> {
        let model = tract_onnx::onnx()
            .model_for_read(&mut &bytes[..])
            .map_err(load_error)?;
        let tokens_per_step = model
            .properties
            .get(&format!("onnx.metadata_props.{TOKENS_PER_STEP}"))
            .and_then(|t| {
                t.to_plain_array_view::<String>()
                    .ok()?
                    .iter()
                    .next()
                    .cloned()
            });
        let plan: Arc<TypedRunnableModel> = model
            .into_optimized()
            .and_then(|m| m.into_runnable())
            .map_err(load_error)?;
        let model = plan.model();
        let mut inputs = Vec::new();
        for (i, outlet) in model
            .input_outlets()
            .map_err(load_error)?
            .iter()
            .enumerate()
        {
            let fact = model.input_fact(i).map_err(load_error)?;
            let shape = fact.shape.as_concrete().ok_or_else(|| {
                OnnxError::Graph(format!(
                    "input {i} has a symbolic shape: not a batch-1 export"
                ))
            })?;
            inputs.push((model.node(outlet.node).name.clone(), shape.to_vec()));
        }
        let outputs = model
            .output_outlets()
            .map_err(load_error)?
            .iter()
            .map(|&o| {
                model
                    .outlet_label(o)
                    .map_or_else(|| model.node(o.node).name.clone(), String::from)
            })
            .collect();
        let state = plan.spawn().map_err(load_error)?;
        Ok(TractGraph {
            state,
            inputs,
            outputs,
            tokens_per_step,
        })
    }
}

impl RunGraph for TractGraph {
    fn run(
        &mut self,
        named: &[(&str, Value<'_>)],
        wanted: &[&str],
    ) -> Result<Vec<Vec<f32>>, OnnxError> {
        let mut inputs = tvec![];
        for (name, _) in &self.inputs {
            let (_, value) = named
                .iter()
                .find(|(n, _)| n == name)
                .ok_or_else(|| OnnxError::Graph(format!("unexpected input `{name}`")))?;
            let tensor = match *value {
                Value::F32(shape, data) => Tensor::from_shape(shape, data),
                Value::I64(shape, data) => Tensor::from_shape(shape, data),
                Value::Bool(shape, data) => Tensor::from_shape(shape, data),
            };
            inputs.push(tensor.map_err(run_error)?.into_tvalue());
        }
        let outputs = self.state.run(inputs).map_err(run_error)?;
        wanted
            .iter()
            .map(|&name| {
                let at = self
                    .outputs
                    .iter()
                    .position(|n| n == name)
                    .ok_or_else(|| OnnxError::Run(format!("no output `{name}`")))?;
                plain(&outputs[at]).map_err(run_error)
            })
            .collect()
    }
}

fn plain(v: &TValue) -> tract_onnx::prelude::TractResult<Vec<f32>> {
    Ok(v.to_plain_array_view::<f32>()?.iter().copied().collect())
}

/// The exported decode step (and PASTEL's spec encoder) in `tract`.
pub type Tract = OnnxBackend<Graphs<TractGraph>>;

impl OnnxBackend<Graphs<TractGraph>> {
    /// Loads the decode step `NAME.onnx` and, for PASTEL, the spec encoder `NAME-spec.onnx`
    /// (bytes of the files `pastel-export export` writes).
    ///
    /// # Errors
    /// [`OnnxError::Load`] for bytes tract cannot read, [`OnnxError::Graph`] for graphs that
    /// are not the export's, [`OnnxError::NoSpec`] for PASTEL without its spec encoder.
    pub fn new(decode: &[u8], spec: Option<&[u8]>) -> Result<Self, OnnxError> {
        let decode = TractGraph::load(decode)?;
        let spec = spec.map(TractGraph::load).transpose()?;
        let shapes = Shapes::of(
            &decode.inputs,
            decode.tokens_per_step.as_deref(),
            spec.as_ref().map(|s| &s.inputs[..]),
        )?;
        Ok(OnnxBackend {
            engine: Graphs { decode, spec },
            sequence: Sequence::new(shapes),
        })
    }
}
