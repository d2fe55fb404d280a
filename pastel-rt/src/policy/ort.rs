//! The [`Backend`] of the exported ONNX files run by ONNX Runtime, loaded at run time from its
//! shared library (`libonnxruntime.so`, e.g. from the `onnxruntime` PyPI wheel), one
//! intra-op thread: the decode step with its caches passed in and out every token, the spec
//! encoder once per spec.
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

use ::ort::environment::Environment;
use ::ort::session::Session;
use ::ort::value::{DynValue, PrimitiveTensorElementType, Tensor};
use pastel_stl::tokens::Scale;

pub use super::onnx::OnnxError;
use super::onnx::{Sequence, Shapes, SpecInput, first};
use super::{Backend, CHANNELS, SpecTokens};
use crate::decoder::{Prediction, Token};
use crate::weights::ModelKind;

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
struct Graph {
    session: Session,
    inputs: Vec<(String, Vec<usize>)>,
}

impl Graph {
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
        Ok(Graph { session, inputs })
    }

    /// Runs and returns the outputs `names`, in that order.
    fn run(
        &mut self,
        inputs: Vec<(&str, DynValue)>,
        names: &[&str],
    ) -> Result<Vec<Vec<f32>>, OnnxError> {
        let run = |e: ::ort::Error| OnnxError::Run(e.to_string());
        let out = self.session.run(inputs).map_err(run)?;
        names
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
pub struct Ort {
    decode: Graph,
    spec: Option<Graph>,
    sequence: Sequence,
}

impl core::fmt::Debug for Ort {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("Ort")
            .field("shapes", &self.sequence.shapes)
            .field("position", &self.sequence.position)
            .finish_non_exhaustive()
    }
}

impl Ort {
    /// Loads the decode step `NAME.onnx` and, for PASTEL, the spec encoder `NAME-spec.onnx`
    /// into sessions of `env` ([`environment`]), one intra-op thread each.
    ///
    /// # Errors
    /// [`OnnxError::Load`] for bytes ONNX Runtime cannot read, [`OnnxError::Graph`] for
    /// graphs that are not the export's, [`OnnxError::NoSpec`] for PASTEL without its spec
    /// encoder.
    pub fn new(env: &Environment, decode: &[u8], spec: Option<&[u8]>) -> Result<Self, OnnxError> {
        let decode = Graph::load(env, decode)?;
        let spec = spec.map(|s| Graph::load(env, s)).transpose()?;
        let shapes = Shapes::of(&decode.inputs, spec.as_ref().map(|s| &s.inputs[..]))?;
        Ok(Ort {
            decode,
            spec,
            sequence: Sequence::new(shapes),
        })
    }
}

impl Backend for Ort {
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
        let mut inputs = vec![
            (
                "spec_tokens",
                tensor(&[1, s, shapes.spec_features], &input.tokens)?,
            ),
            ("spec_padding", tensor(&[1, s], &input.padding)?),
        ];
        if let Some(a) = &input.adjacency {
            inputs.push(("spec_adjacency", tensor(&[1, s, s], a)?));
        }
        let encoder = self.spec.as_mut().ok_or(OnnxError::NoSpec)?;
        let embedding = encoder.run(inputs, &["spec_embedding"])?.swap_remove(0);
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
        let mut inputs = vec![
            ("kind", tensor(&[1], &[kind])?),
            ("position", tensor(&[1], &[q.position as i64])?),
            ("features", tensor(&[1, 4], &features)?),
            ("past_key_values", tensor(&shapes.cache, &q.cache)?),
        ];
        let pastel = shapes.kind == ModelKind::Pastel;
        if let Some(e) = &q.embedding {
            inputs.push(("spec_embedding", tensor(&[1, shapes.d], e)?));
            inputs.push(("past_cross", tensor(&shapes.cross, &q.cross)?));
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
        let mut out = self.decode.run(inputs, names)?;
        let q = &mut self.sequence;
        if out[2].len() != q.cache.len() || (pastel && out[3].len() != q.cross.len()) {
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
