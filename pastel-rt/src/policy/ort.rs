//! The [`Backend`](super::Backend) of the exported ONNX files run by ONNX Runtime, loaded at
//! run time from its shared library (`libonnxruntime.so`, e.g. from the `onnxruntime` PyPI
//! wheel), one intra-op thread: an [`OnnxBackend`] over ONNX Runtime's sessions.
//!
//! ```no_run
//! use pastel_rt::dynamics::DoubleIntegrator;
//! use pastel_rt::policy::{Planner, ort};
//! let env = ort::environment("libonnxruntime.so.1.31.1".as_ref()).unwrap();
//! let decode = std::fs::read("models/pastel.onnx").unwrap();
//! let spec = std::fs::read("models/pastel-spec.onnx").unwrap();
//! let robot = DoubleIntegrator::double_integrator([0.0, 10.0, 0.0, 10.0], 1.0, 0.5).unwrap();
//! let policy = Planner::new(ort::Ort::new(env, &decode, Some(&spec)).unwrap(), &robot, 30);
//! ```

use std::path::Path;
use std::string::{String, ToString};
use std::sync::{Mutex, OnceLock};
use std::vec::Vec;

/// ONNX Runtime's environment, which [`environment`] loads once per process.
pub use ::ort::environment::Environment;
use ::ort::session::Session;
use ::ort::value::{DynValue, PrimitiveTensorElementType, Tensor};

pub use super::onnx::OnnxError;
use super::onnx::{Graphs, OnnxBackend, RunGraph, Sequence, Shapes, TOKENS_PER_STEP, Value};

/// ONNX Runtime's process-wide environment, loaded from `library` on the first call (later
/// calls return the first one, whatever their path: a process has one runtime).
///
/// # Errors
/// [`OnnxError::Load`] if the library cannot be loaded or the environment built.
pub fn environment(library: &Path) -> Result<&'static Environment, OnnxError> {
    static ENV: OnceLock<Environment> = OnceLock::new();
    static INIT: Mutex<()> = Mutex::new(());
    let _one_at_a_time = INIT.lock().unwrap_or_else(|poisoned| poisoned.into_inner());
    if let Some(env) = ENV.get() {
        return Ok(env);
    }
    let load = |e: &dyn core::fmt::Display| {
        OnnxError::Load(format!("ONNX Runtime from {}: {e}", library.display()))
    };
    let env = ::ort::init_from(library)
        .map_err(|e| load(&e))?
        .with_name("pastel")
        .build()
        .map_err(|e| load(&e))?;
    Ok(ENV.get_or_init(|| env))
}

/// A session with its input names and shapes.
pub struct OrtGraph {
    session: Session,
    inputs: Vec<(String, Vec<usize>)>,
    /// The export's `pastel.tokens_per_step` metadata, if the graph has it.
    tokens_per_step: Option<String>,
}

impl OrtGraph {
    fn load(env: &Environment, bytes: &[u8]) -> Result<Self, OnnxError> {
        let load = |e: ::ort::Error| OnnxError::Load(e.to_string());
        let session = Session::builder(env)
            .map_err(load)?
            .with_intra_threads(1)
            .map_err(|e| OnnxError::Load(e.to_string()))?
            .commit_from_memory(bytes)
            .map_err(load)?;
        let mut inputs = Vec::new();
        for outlet in session.inputs() {
            let shape = outlet
                .dtype()
                .tensor_shape()
                .filter(|s| s.iter().all(|&d| d > 0))
                .ok_or_else(|| {
                    OnnxError::Graph(format!(
                        "input `{}` is not a tensor of fixed shape",
                        outlet.name()
                    ))
                })?;
            let shape = shape.iter().map(|&d| d as usize).collect();
            inputs.push((outlet.name().to_string(), shape));
        }
        let tokens_per_step = session
            .metadata()
            .ok()
            .and_then(|m| m.custom(TOKENS_PER_STEP));
        Ok(OrtGraph {
            session,
            inputs,
            tokens_per_step,
        })
    }
}

impl RunGraph for OrtGraph {
    fn run(
        &mut self,
        named: &[(&str, Value<'_>)],
        wanted: &[&str],
    ) -> Result<Vec<Vec<f32>>, OnnxError> {
        let run = |e: ::ort::Error| OnnxError::Run(e.to_string());
        let mut inputs = Vec::with_capacity(named.len());
        for (name, value) in named {
            let tensor = match *value {
                Value::F32(shape, data) => tensor(shape, data),
                Value::I64(shape, data) => tensor(shape, data),
                Value::Bool(shape, data) => tensor(shape, data),
            }?;
            inputs.push((*name, tensor));
        }
        let out = self.session.run(inputs).map_err(run)?;
        wanted
            .iter()
            .map(|&name| {
                let value = out
                    .get(name)
                    .ok_or_else(|| OnnxError::Run(format!("no output `{name}`")))?;
                Ok(value.try_extract_tensor::<f32>().map_err(run)?.1.to_vec())
            })
            .collect()
    }
}

fn tensor<T: PrimitiveTensorElementType + Copy + core::fmt::Debug + 'static>(
    shape: &[usize],
    data: &[T],
) -> Result<DynValue, OnnxError> {
    Tensor::from_array((shape.to_vec(), data.to_vec().into_boxed_slice()))
        .map(|t| t.into_dyn())
        .map_err(|e| OnnxError::Run(e.to_string()))
}

/// The exported decode step (and PASTEL's spec encoder) in ONNX Runtime.
pub type Ort = OnnxBackend<Graphs<OrtGraph>>;

impl OnnxBackend<Graphs<OrtGraph>> {
    /// Loads the decode step `NAME.onnx` and, for PASTEL, the spec encoder `NAME-spec.onnx`
    /// into sessions of `env` ([`environment`]), one intra-op thread each.
    ///
    /// # Errors
    /// [`OnnxError::Load`] for bytes ONNX Runtime cannot read, [`OnnxError::Graph`] for
    /// graphs that are not the export's, [`OnnxError::NoSpec`] for PASTEL without its spec
    /// encoder.
    pub fn new(env: &Environment, decode: &[u8], spec: Option<&[u8]>) -> Result<Self, OnnxError> {
        let decode = OrtGraph::load(env, decode)?;
        let spec = spec.map(|s| OrtGraph::load(env, s)).transpose()?;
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
