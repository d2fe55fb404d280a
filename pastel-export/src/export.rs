//! What flies: a checkpoint as ONNX graphs of one decoding step with a fixed-size KV cache and
//! of the spec encoder, and as the native weight file that `pastel-rt` reads in place.
//!
//! A decode step is not the training forward pass: it takes one new token, writes its keys and
//! values into row `position` of caches of a fixed shape, attends over the rows written so far
//! (a mask keeps later rows out of the softmax) and returns the heads' predictions with the
//! updated caches. Every graph is built node by node on `tract_onnx::pb`'s prost types; every
//! node and tensor is named by its module path (`layer2.attn.q`), and only the weights a node
//! reads become initializers.
//!
//! The decode step, `NAME.onnx` (batch 1; `T` = `max_steps × tokens_per_step` cache rows):
//!
//! | input | shape | meaning |
//! |---|---|---|
//! | `kind` | `[1]` i64 | 0 spec token (PASTEL with the per-step spec token), 1 state `s_t`, 2 action `a_t` |
//! | `position` | `[1]` i64 | the token's index in the sequence, `0..T` (step × tokens per step + slot) |
//! | `features` | `[1, 4]` f32 | a state `(x, y, vx, vy)`, or an action `(ux, uy, 0, 0)`, physical units |
//! | `spec_embedding` | `[1, d]` f32 | PASTEL: the spec graph's output (the cross-attention's query, and the spec token) |
//! | `past_key_values` | `[layers, 2, heads, T, head_dim]` f32 | self-attention keys and values of the tokens before |
//! | `past_cross` | `[2, heads, T, head_dim]` f32 | PASTEL: the cross-attention's keys and values |
//!
//! | output | shape | meaning |
//! |---|---|---|
//! | `action` | `[1, 2]` | the action `a_t`, physical units (read at a state token; with several candidate actions the best-scored, by `ArgMax`) |
//! | `next_state` | `[1, 4]` | the state `s_{t+1}`, physical units (read at an action token) |
//! | `present_key_values`, `present_cross` | as the inputs | the caches with row `position` written |
//!
//! The spec encoder, `NAME-spec.onnx` (PASTEL): `spec_tokens` `[1, S, F]` (the tokenizer's
//! features then a one-hot of each token's kind, zero rows after the last token),
//! `spec_padding` `[1, S]` bool (true after the last token), for the graph encoder also
//! `spec_adjacency` `[1, S, S]`; out `spec_embedding` `[1, d]`.

use std::collections::{BTreeMap, HashSet};
use std::path::{Path, PathBuf};

use burn::module::Param;
use burn::nn::{LayerNorm, Linear};
use burn::tensor::Tensor;
use pastel_rt::weights::{self, Encoding, Header, ModelKind, Normalization as RtNormalization};
use prost::Message;
use tract_onnx::pb::{
    AttributeProto, GraphProto, ModelProto, NodeProto, OperatorSetIdProto, StringStringEntryProto,
    TensorProto, TensorShapeProto, TypeProto, ValueInfoProto, attribute_proto::AttributeType,
    tensor_proto::DataType, tensor_shape_proto, type_proto,
};

use crate::Error;
use crate::data::scenario::CHANNELS;
use crate::learn::batch::{self, SpecTokens};
use crate::learn::model::{
    ACTION_DIM, Block, Encoder, LAYER_NORM_EPS, Model, SPEC_FEATURES, STATE_DIM,
};
use crate::learn::train::{self, Meta};

/// The ONNX operator set the graphs use (LayerNormalization is in it).
pub const OPSET: i64 = 17;
/// The ONNX IR version that goes with [`OPSET`].
const IR_VERSION: i64 = 8;
/// What masked attention scores get (as in training).
const MASKED: f32 = -1.0e4;

/// A model's tensors by module path, with their shapes: one list for both file formats.
pub type Tensors = BTreeMap<String, (Vec<usize>, Vec<f32>)>;

/// The files of an export.
#[derive(Clone, Debug)]
pub struct Files {
    /// The decode step (an f32 export only: the graphs are f32).
    pub decode: Option<PathBuf>,
    /// The spec encoder (PASTEL).
    pub spec: Option<PathBuf>,
    /// The native weight file.
    pub weights: PathBuf,
}

/// Exports the checkpoint at `checkpoint` (a checkpoint or run folder) to `out.onnx`,
/// `out-spec.onnx` (PASTEL) and `out.pstw`; `out` is a path prefix such as `models/pastel`.
/// With `weights` other than f32 only `out.pstw` is written, its matrices in that encoding
/// (the ONNX graphs are f32: those of the f32 export).
///
/// # Errors
/// [`Error::Setting`] if `out` names a folder (ends with a separator); as
/// [`train::load_checkpoint`]; [`Error::Write`] when a file cannot be written;
/// [`Error::Weight`] or [`Error::Weights`] when the weights hold a NaN or infinity, or one
/// that the encoding cannot hold.
pub fn export(checkpoint: &Path, out: &Path, weights: Encoding) -> Result<Files, Error> {
    let device = burn::tensor::Device::flex();
    let prefix = out.as_os_str().to_string_lossy();
    if prefix.ends_with(std::path::MAIN_SEPARATOR) || out.file_name().is_none() {
        return Err(Error::setting_value(
            "out",
            &prefix,
            "a path prefix such as models/pastel (the files get .onnx, -spec.onnx and .pstw \
             appended), not a folder",
        ));
    }
    let (model, meta, _scenario) = train::load_checkpoint(checkpoint, &device)?;
    let path = |suffix: &str| {
        let mut name = out.file_name().unwrap_or_default().to_os_string();
        name.push(suffix);
        out.with_file_name(name)
    };
    let write = |path: &Path, bytes: &[u8]| {
        if let Some(parent) = path.parent().filter(|p| !p.as_os_str().is_empty()) {
            std::fs::create_dir_all(parent).map_err(|source| Error::Write {
                path: parent.to_owned(),
                source,
            })?;
        }
        std::fs::write(path, bytes).map_err(|source| Error::Write {
            path: path.to_owned(),
            source,
        })
    };
    let graphs = weights == Encoding::F32;
    let files = Files {
        decode: graphs.then(|| path(".onnx")),
        spec: (graphs && model.is_pastel()).then(|| path("-spec.onnx")),
        weights: path(".pstw"),
    };
    // Everything is made before anything is written: a refusal leaves no partial export.
    let bytes = weight_file(&model, &meta, weights)?;
    if let Some(p) = &files.decode {
        write(p, &decode_graph(&model, &meta)?.encode_to_vec())?;
    }
    if let (Some(p), Some(graph)) = (&files.spec, spec_graph(&model, &meta)?) {
        write(p, &graph.encode_to_vec())?;
    }
    write(&files.weights, &bytes)?;
    Ok(files)
}

/// One spec as the spec graph takes it, padded to the encoder's capacity.
#[derive(Clone, Debug, PartialEq)]
pub struct SpecInput {
    /// `spec_tokens` `[1, S, F]`, row-major; rows after the last token are zero.
    pub tokens: Vec<f32>,
    /// `spec_padding` `[1, S]`: true after the last token.
    pub padding: Vec<bool>,
    /// `spec_adjacency` `[1, S, S]` (graph encoder only).
    pub adjacency: Option<Vec<f32>>,
}

/// `tokens` padded to `capacity` rows for the spec graph of a model with `encoder`.
///
/// # Errors
/// [`Error::Shape`] if the spec has more tokens than `capacity`.
pub fn spec_input(
    tokens: &SpecTokens,
    capacity: usize,
    encoder: Encoder,
) -> Result<SpecInput, Error> {
    if tokens.len() > capacity {
        return Err(Error::shape(
            "spec tokens",
            format!(
                "{} tokens, the encoder reads at most {capacity}",
                tokens.len()
            ),
        ));
    }
    let mut values = vec![0.0_f32; capacity * SPEC_FEATURES];
    for (row, features) in values.chunks_exact_mut(SPEC_FEATURES).zip(&tokens.features) {
        row.copy_from_slice(features);
    }
    let padding = (0..capacity).map(|i| i >= tokens.len()).collect();
    let adjacency = (encoder == Encoder::Gcn).then(|| {
        let mut a = vec![0.0_f32; capacity * capacity];
        batch::normalized_adjacency(tokens, capacity, &mut a);
        a
    });
    Ok(SpecInput {
        tokens: values,
        padding,
        adjacency,
    })
}

// ---------------------------------------------------------------------------------------------
// The model's tensors and the native file.

fn values<const D: usize>(t: Tensor<D>) -> (Vec<usize>, Vec<f32>) {
    let shape = t.dims().to_vec();
    let data = t.into_data().convert::<f32>();
    (shape, data.try_to_vec::<f32>().unwrap_or_default())
}

fn put_linear(out: &mut Tensors, name: &str, l: &Linear) {
    out.insert(format!("{name}.weight"), values(l.weight.val()));
    if let Some(b) = &l.bias {
        out.insert(format!("{name}.bias"), values(b.val()));
    }
}

fn put_norm(out: &mut Tensors, name: &str, l: &LayerNorm) {
    out.insert(format!("{name}.weight"), values(l.gamma.val()));
    if let Some(b) = &l.beta {
        out.insert(format!("{name}.bias"), values(b.val()));
    }
}

fn put_param<const D: usize>(out: &mut Tensors, name: &str, p: &Param<Tensor<D>>) {
    out.insert(name.to_owned(), values(p.val()));
}

fn put_block(out: &mut Tensors, prefix: &str, b: &Block) {
    put_norm(out, &format!("{prefix}.ln_1"), &b.ln_1);
    put_linear(out, &format!("{prefix}.attn.qkv"), &b.attn.qkv);
    put_linear(out, &format!("{prefix}.attn.proj"), &b.attn.proj);
    if let (Some(ln), Some(m)) = (&b.ln_m, &b.memory) {
        put_norm(out, &format!("{prefix}.ln_m"), ln);
        put_linear(out, &format!("{prefix}.memory.query"), &m.query);
        put_linear(out, &format!("{prefix}.memory.kv"), &m.kv);
        put_linear(out, &format!("{prefix}.memory.proj"), &m.proj);
    }
    put_norm(out, &format!("{prefix}.ln_2"), &b.ln_2);
    put_linear(out, &format!("{prefix}.mlp.fc"), &b.mlp.fc);
    put_linear(out, &format!("{prefix}.mlp.proj"), &b.mlp.proj);
}

/// Every trained tensor of `model` by the module path both file formats use (the native
/// file's [`pastel_rt::weights::Header::layout`] names). The normalisation is not a tensor
/// here: it goes into the weight file's header and into the graphs as constants.
pub fn tensors(model: &Model) -> Tensors {
    let mut out = Tensors::new();
    put_linear(&mut out, "state_embed", &model.state_embed);
    put_linear(&mut out, "action_embed", &model.action_embed);
    put_param(&mut out, "pos_token", &model.pos_token);
    put_param(&mut out, "pos_step", &model.pos_step);
    for (i, b) in model.blocks.iter().enumerate() {
        put_block(&mut out, &format!("layer{i}"), b);
    }
    put_norm(&mut out, "ln_f", &model.ln_f);
    if let Some(e) = &model.spec_encoder {
        put_linear(&mut out, "spec.embed", &e.embed);
        put_param(&mut out, "spec.pos", &e.pos);
        for (i, b) in e.blocks.iter().enumerate() {
            put_block(&mut out, &format!("spec.layer{i}"), b);
        }
        for (i, g) in e.graph.iter().enumerate() {
            put_norm(&mut out, &format!("spec.graph{i}.ln"), &g.ln);
            put_linear(&mut out, &format!("spec.graph{i}.fc"), &g.fc);
            put_linear(&mut out, &format!("spec.graph{i}.proj"), &g.proj);
        }
        put_norm(&mut out, "spec.ln", &e.ln);
        put_linear(&mut out, "spec.fc", &e.fc);
        put_linear(&mut out, "spec.out", &e.out);
    }
    if let (Some(c), Some(ln)) = (&model.cross, &model.ln_cross) {
        put_linear(&mut out, "cross.query", &c.query);
        put_linear(&mut out, "cross.kv", &c.kv);
        put_linear(&mut out, "cross.proj", &c.proj);
        put_norm(&mut out, "ln_cross", ln);
    }
    put_linear(&mut out, "action_head", &model.action_head);
    put_linear(&mut out, "state_head", &model.state_head);
    if let Some(head) = &model.mode_head {
        put_linear(&mut out, "mode_head", head);
    }
    out
}

/// The normalisation the model holds (its untrained parameters, not the checkpoint's copy).
fn normalization(model: &Model) -> RtNormalization {
    let v = |p: &Param<Tensor<1>>| values(p.val()).1;
    let arr = <[f32; STATE_DIM]>::try_from;
    let arr2 = <[f32; ACTION_DIM]>::try_from;
    RtNormalization {
        state_mean: arr(v(&model.state_mean)).unwrap_or([0.0; STATE_DIM]),
        state_scale: arr(v(&model.state_scale)).unwrap_or([1.0; STATE_DIM]),
        action_mean: arr2(v(&model.action_mean)).unwrap_or([0.0; ACTION_DIM]),
        action_scale: arr2(v(&model.action_scale)).unwrap_or([1.0; ACTION_DIM]),
    }
}

/// The native file's header for `model` (trained with `meta`).
pub fn header(model: &Model, meta: &Meta) -> Header {
    let c = &meta.model;
    let pastel = model.is_pastel();
    let on = |v: usize| if pastel { v as u32 } else { 0 };
    Header {
        kind: if pastel {
            ModelKind::Pastel
        } else {
            ModelKind::Pact
        },
        encoder: match (pastel, c.encoder) {
            (false, _) => weights::SpecEncoder::None,
            (true, Encoder::Transformer) => weights::SpecEncoder::Transformer,
            (true, Encoder::Gcn) => weights::SpecEncoder::Gcn,
        },
        d_model: c.d_model as u32,
        n_layers: c.n_layers as u32,
        n_heads: c.n_heads as u32,
        encoder_layers: on(c.encoder_layers),
        max_steps: c.max_steps as u32,
        max_spec_tokens: on(c.max_spec_tokens),
        spec_features: on(SPEC_FEATURES),
        state_dim: STATE_DIM as u32,
        action_dim: ACTION_DIM as u32,
        tokenizer_version: on(usize::from(pastel_stl::tokens::VERSION)),
        token_kinds: on(pastel_stl::tokens::KINDS),
        channels: on(CHANNELS.len()),
        layer_norm_eps: LAYER_NORM_EPS,
        norm: normalization(model),
        memory: pastel && c.memory,
        spec_token: pastel && c.spec_token,
        action_modes: c.action_modes as u32,
        weights: Encoding::F32,
    }
}

/// The native weight file of `model`, its matrices stored in `weights` (f32 as trained, or
/// f16 / int8, [`pastel_rt::weights::write`] says how).
///
/// # Errors
/// [`Error::Weights`] when the writer refuses it (a NaN weight, one beyond f16's range, a
/// shape the header does not imply).
pub fn weight_file(model: &Model, meta: &Meta, weights: Encoding) -> Result<Vec<u8>, Error> {
    let all = tensors(model);
    let refs: Vec<(&str, &[f32])> = all.iter().map(|(n, (_, v))| (n.as_str(), &v[..])).collect();
    let header = Header {
        weights,
        ..header(model, meta)
    };
    weights::write(&header, &refs).map_err(Error::Weights)
}

// ---------------------------------------------------------------------------------------------
// The graph builder.

fn attr_int(name: &str, i: i64) -> AttributeProto {
    AttributeProto {
        name: name.into(),
        r#type: AttributeType::Int as i32,
        i,
        ..Default::default()
    }
}

fn attr_ints(name: &str, ints: &[i64]) -> AttributeProto {
    AttributeProto {
        name: name.into(),
        r#type: AttributeType::Ints as i32,
        ints: ints.to_vec(),
        ..Default::default()
    }
}

fn attr_float(name: &str, f: f32) -> AttributeProto {
    AttributeProto {
        name: name.into(),
        r#type: AttributeType::Float as i32,
        f,
        ..Default::default()
    }
}

fn value_info(name: &str, elem: DataType, dims: &[usize]) -> ValueInfoProto {
    let dim = dims
        .iter()
        .map(|&d| tensor_shape_proto::Dimension {
            value: Some(tensor_shape_proto::dimension::Value::DimValue(d as i64)),
            ..Default::default()
        })
        .collect();
    ValueInfoProto {
        name: name.into(),
        r#type: Some(TypeProto {
            value: Some(type_proto::Value::TensorType(type_proto::Tensor {
                elem_type: elem as i32,
                shape: Some(TensorShapeProto { dim }),
            })),
            ..Default::default()
        }),
        ..Default::default()
    }
}

/// An empty tensor of shape `dims` and type `elem`.
fn proto(dims: &[usize], elem: DataType) -> TensorProto {
    TensorProto {
        dims: dims.iter().map(|&d| d as i64).collect(),
        data_type: elem as i32,
        ..Default::default()
    }
}

/// A graph under construction: nodes in order, the initializers they read, named values.
struct Graph<'a> {
    weights: &'a Tensors,
    nodes: Vec<NodeProto>,
    initializers: Vec<TensorProto>,
    names: HashSet<String>,
    missing: Option<String>,
}

impl<'a> Graph<'a> {
    fn new(weights: &'a Tensors) -> Self {
        Graph {
            weights,
            nodes: Vec::new(),
            initializers: Vec::new(),
            names: HashSet::new(),
            missing: None,
        }
    }

    /// Adds the initializer `name` that `make` builds, once (later uses share it).
    fn initializer(&mut self, name: &str, make: impl FnOnce() -> Option<TensorProto>) -> String {
        if self.names.insert(name.to_owned()) {
            match make() {
                Some(t) => self.initializers.push(TensorProto {
                    name: name.into(),
                    ..t
                }),
                None => self.missing = Some(name.to_owned()),
            }
        }
        name.to_owned()
    }

    /// The model tensor `name` as an initializer.
    fn w(&mut self, name: &str) -> String {
        let weights = self.weights;
        self.initializer(name, || {
            let (dims, data) = weights.get(name)?;
            Some(TensorProto {
                float_data: data.clone(),
                ..proto(dims, DataType::Float)
            })
        })
    }

    /// A float constant of shape `dims`.
    fn f32s(&mut self, name: &str, dims: &[usize], data: Vec<f32>) -> String {
        self.initializer(name, || {
            Some(TensorProto {
                float_data: data,
                ..proto(dims, DataType::Float)
            })
        })
    }

    /// An i64 constant of shape `dims` (`[]` for a scalar).
    fn i64s(&mut self, name: &str, dims: &[usize], data: Vec<i64>) -> String {
        self.initializer(name, || {
            Some(TensorProto {
                int64_data: data,
                ..proto(dims, DataType::Int64)
            })
        })
    }

    /// Node `name` of type `op` reading `inputs`; its one output is also called `name`.
    fn op(
        &mut self,
        op: &str,
        name: &str,
        inputs: &[&str],
        attribute: Vec<AttributeProto>,
    ) -> String {
        self.nodes.push(NodeProto {
            input: inputs.iter().map(|s| (*s).to_owned()).collect(),
            output: vec![name.to_owned()],
            name: name.into(),
            op_type: op.into(),
            attribute,
            ..Default::default()
        });
        name.to_owned()
    }

    fn binary(&mut self, op: &str, name: &str, a: &str, b: &str) -> String {
        self.op(op, name, &[a, b], vec![])
    }

    /// `x · W + b` with the model's `{prefix}.weight` and `{prefix}.bias`.
    fn linear(&mut self, prefix: &str, x: &str) -> String {
        let w = self.w(&format!("{prefix}.weight"));
        let b = self.w(&format!("{prefix}.bias"));
        let y = self.binary("MatMul", &format!("{prefix}.matmul"), x, &w);
        self.binary("Add", prefix, &y, &b)
    }

    /// LayerNormalization over the last axis with `{prefix}.weight` and `{prefix}.bias`.
    fn layer_norm(&mut self, prefix: &str, x: &str) -> String {
        let g = self.w(&format!("{prefix}.weight"));
        let b = self.w(&format!("{prefix}.bias"));
        let attrs = vec![attr_int("axis", -1), attr_float("epsilon", LAYER_NORM_EPS)];
        self.op("LayerNormalization", prefix, &[x, &g, &b], attrs)
    }

    /// The exact GELU, `x · (1 + erf(x / √2)) / 2`, as burn's.
    fn gelu(&mut self, prefix: &str, x: &str) -> String {
        let sqrt2 = self.f32s("const.sqrt2", &[], vec![std::f32::consts::SQRT_2]);
        let one = self.f32s("const.one", &[], vec![1.0]);
        let half = self.f32s("const.half", &[], vec![0.5]);
        let s = self.binary("Div", &format!("{prefix}.scaled"), x, &sqrt2);
        let e = self.op("Erf", &format!("{prefix}.erf"), &[&s], vec![]);
        let e1 = self.binary("Add", &format!("{prefix}.erf_plus_one"), &e, &one);
        let xe = self.binary("Mul", &format!("{prefix}.times_x"), x, &e1);
        self.binary("Mul", prefix, &xe, &half)
    }

    /// The MLP branch `proj(GELU(fc(x)))`.
    fn mlp(&mut self, prefix: &str, x: &str) -> String {
        let h = self.linear(&format!("{prefix}.fc"), x);
        let g = self.gelu(&format!("{prefix}.gelu"), &h);
        self.linear(&format!("{prefix}.proj"), &g)
    }

    fn gather(&mut self, name: &str, x: &str, index: &str, axis: i64) -> String {
        self.op("Gather", name, &[x, index], vec![attr_int("axis", axis)])
    }

    fn reshape(&mut self, name: &str, x: &str, shape: &[i64]) -> String {
        let s = self.i64s(&format!("{name}.shape"), &[shape.len()], shape.to_vec());
        self.binary("Reshape", name, x, &s)
    }

    fn transpose(&mut self, name: &str, x: &str, perm: &[i64]) -> String {
        self.op("Transpose", name, &[x], vec![attr_ints("perm", perm)])
    }

    fn unsqueeze(&mut self, name: &str, x: &str, axis: i64) -> String {
        let a = self.i64s(&format!("{name}.axes"), &[1], vec![axis]);
        self.binary("Unsqueeze", name, x, &a)
    }

    /// Softmax over the last axis of `scores / √dk` with `blocked` positions at [`MASKED`],
    /// times `v`.
    fn attend(
        &mut self,
        prefix: &str,
        q: &str,
        k_t: &str,
        v: &str,
        visible: &str,
        dk: usize,
    ) -> String {
        let scores = self.binary("MatMul", &format!("{prefix}.scores"), q, k_t);
        let root = self.f32s(&format!("const.sqrt_dk{dk}"), &[], vec![(dk as f32).sqrt()]);
        let scaled = self.binary("Div", &format!("{prefix}.scaled"), &scores, &root);
        let masked = self.f32s("const.masked", &[], vec![MASKED]);
        let kept = self.op(
            "Where",
            &format!("{prefix}.mask"),
            &[visible, &scaled, &masked],
            vec![],
        );
        let w = self.op(
            "Softmax",
            &format!("{prefix}.softmax"),
            &[&kept],
            vec![attr_int("axis", -1)],
        );
        self.binary("MatMul", &format!("{prefix}.weighted"), &w, v)
    }

    fn finish(
        self,
        name: &str,
        inputs: Vec<ValueInfoProto>,
        outputs: Vec<ValueInfoProto>,
        metadata: Vec<(String, String)>,
    ) -> Result<ModelProto, Error> {
        if let Some(missing) = self.missing {
            return Err(Error::Weight {
                tensor: missing,
                problem: "is read by the exported graph, but the model does not hold it".into(),
            });
        }
        if let Some(t) = self
            .initializers
            .iter()
            .find(|t| t.float_data.iter().any(|v| !v.is_finite()))
        {
            return Err(Error::Weight {
                tensor: t.name.clone(),
                problem: "holds a NaN or infinity: export refuses it".into(),
            });
        }
        Ok(ModelProto {
            ir_version: IR_VERSION,
            opset_import: vec![OperatorSetIdProto {
                domain: String::new(),
                version: OPSET,
            }],
            producer_name: "pastel-export".into(),
            producer_version: env!("CARGO_PKG_VERSION").into(),
            graph: Some(GraphProto {
                node: self.nodes,
                name: name.into(),
                initializer: self.initializers,
                input: inputs,
                output: outputs,
                ..Default::default()
            }),
            metadata_props: metadata
                .into_iter()
                .map(|(key, value)| StringStringEntryProto { key, value })
                .collect(),
            ..Default::default()
        })
    }
}

/// Shapes of a model's decode step.
struct Shape {
    d: usize,
    heads: usize,
    dk: usize,
    layers: usize,
    rows: usize,
    per_step: usize,
    pastel: bool,
    /// PASTEL's spec embedding is a token of every timestep (`kind` 0).
    spec_token: bool,
    /// Rows of the spec memory (`max_spec_tokens` with one, else 0).
    memory: usize,
    /// Candidate actions the head proposes (the graph returns the best-scored).
    action_modes: usize,
}

fn shape(model: &Model, meta: &Meta) -> Shape {
    let c = &meta.model;
    Shape {
        d: c.d_model,
        heads: c.n_heads,
        dk: c.d_model / c.n_heads,
        layers: c.n_layers,
        rows: c.max_steps * c.tokens_per_step(),
        per_step: c.tokens_per_step(),
        pastel: model.is_pastel(),
        spec_token: c.has_spec_token(),
        memory: if model.is_pastel() && c.memory {
            c.max_spec_tokens
        } else {
            0
        },
        action_modes: c.action_modes,
    }
}

fn metadata(model: &Model, meta: &Meta, s: &Shape) -> Vec<(String, String)> {
    let h = header(model, meta);
    vec![
        (
            "pastel.model".into(),
            if s.pastel { "pastel" } else { "pact" }.into(),
        ),
        ("pastel.tokens_per_step".into(), s.per_step.to_string()),
        ("pastel.max_steps".into(), meta.model.max_steps.to_string()),
        ("pastel.cache_rows".into(), s.rows.to_string()),
        (
            "pastel.tokenizer_version".into(),
            h.tokenizer_version.to_string(),
        ),
        ("pastel.token_kinds".into(), h.token_kinds.to_string()),
        ("pastel.spec_names".into(), meta.spec_names.join(",")),
        ("pastel.trained_steps".into(), meta.step.to_string()),
    ]
}

/// The decode step of `model` (see the module's table).
///
/// # Errors
/// [`Error::Weight`] when a weight is NaN or infinite.
pub fn decode_graph(model: &Model, meta: &Meta) -> Result<ModelProto, Error> {
    let weights = tensors(model);
    let s = shape(model, meta);
    let norm = normalization(model);
    let (d, h, dk, rows) = (s.d, s.heads, s.dk, s.rows);
    let mut g = Graph::new(&weights);

    // Which cache row this token writes, and which rows it may read.
    let row_ids = g.i64s("cache.rows", &[rows], (0..rows as i64).collect());
    let written = g.binary("Equal", "cache.written", &row_ids, "position");
    let write_mask = g.reshape("cache.write_mask", &written, &[1, rows as i64, 1]); // (1, T, 1)
    let one = g.i64s("const.one_i64", &[1], vec![1]);
    let next = g.binary("Add", "cache.next_position", "position", &one);
    let visible = g.binary("Less", "cache.visible", &row_ids, &next);
    let visible = g.reshape("cache.visible_mask", &visible, &[1, 1, rows as i64]); // (1, 1, T)

    // The token's embedding: state, action or spec, plus its positions.
    let mean = g.f32s("norm.state_mean", &[STATE_DIM], norm.state_mean.to_vec());
    let scale = g.f32s("norm.state_scale", &[STATE_DIM], norm.state_scale.to_vec());
    let centred = g.binary("Sub", "state.centred", "features", &mean);
    let s_norm = g.binary("Div", "state.normalized", &centred, &scale); // (1, 4)
    let state_tok = g.linear("state_embed", &s_norm); // (1, d)
    let starts = g.i64s("action.slice.starts", &[1], vec![0]);
    let ends = g.i64s("action.slice.ends", &[1], vec![ACTION_DIM as i64]);
    let axes = g.i64s("action.slice.axes", &[1], vec![1]);
    let a_raw = g.op(
        "Slice",
        "action.features",
        &["features", &starts, &ends, &axes],
        vec![],
    );
    let mean = g.f32s("norm.action_mean", &[ACTION_DIM], norm.action_mean.to_vec());
    let scale = g.f32s(
        "norm.action_scale",
        &[ACTION_DIM],
        norm.action_scale.to_vec(),
    );
    let centred = g.binary("Sub", "action.centred", &a_raw, &mean);
    let a_norm = g.binary("Div", "action.normalized", &centred, &scale); // (1, 2)
    let action_tok = g.linear("action_embed", &a_norm); // (1, d)
    // `kind` through two lookups that fail for a kind outside the model's: Gather refuses an
    // index outside [-n, n-1], so `kind - lo` bounds it above and `kind - lo - n` below,
    // and a caller passing a kind it should not gets the runtime's error, not a silent
    // state token.
    let kinds: Vec<i64> = if s.spec_token {
        vec![0, 1, 2]
    } else {
        vec![1, 2]
    };
    let (lo, n) = (kinds[0], kinds.len() as i64);
    let table = g.i64s("token.kind_check.kinds", &[kinds.len()], kinds);
    let first = g.i64s("token.kind_check.lo", &[1], vec![lo]);
    let past = g.i64s("token.kind_check.lo_n", &[1], vec![lo + n]);
    let from_lo = g.binary("Sub", "token.kind_check.from_lo", "kind", &first);
    let from_hi = g.binary("Sub", "token.kind_check.from_lo_n", "kind", &past);
    let above = g.gather("token.kind_check.at_most_the_last", &table, &from_lo, 0);
    let below = g.gather("token.kind_check.at_least_the_first", &table, &from_hi, 0);
    let kind = g.op("Max", "token.kind", &[&above, &below], vec![]);
    let kind_state = g.i64s("const.kind_state", &[1], vec![1]);
    let kind_action = g.i64s("const.kind_action", &[1], vec![2]);
    let is_state = g.binary("Equal", "token.is_state", &kind, &kind_state);
    let is_action = g.binary("Equal", "token.is_action", &kind, &kind_action);
    let other = if s.spec_token {
        g.op(
            "Where",
            "token.spec_or_state",
            &[&is_state, &state_tok, "spec_embedding"],
            vec![],
        )
    } else {
        state_tok.clone()
    };
    let tok = g.op(
        "Where",
        "token.embedding",
        &[&is_action, &action_tok, &other],
        vec![],
    );
    let pos_token = g.w("pos_token");
    let pos_tok = g.gather("token.pos_token", &pos_token, "position", 0); // (1, d)
    let per_step = g.i64s("const.tokens_per_step", &[1], vec![s.per_step as i64]);
    let step = g.binary("Div", "token.step", "position", &per_step);
    let pos_step = g.w("pos_step");
    let pos_st = g.gather("token.pos_step", &pos_step, &step, 0); // (1, d)
    let x = g.binary("Add", "token.with_pos_token", &tok, &pos_tok);
    let mut x = g.binary("Add", "token.input", &x, &pos_st); // (1, d)

    // With a spec memory: which of its rows are real.
    let memory_visible = (s.memory > 0).then(|| {
        let blocked = g.reshape("memory.padding", "spec_padding", &[1, 1, s.memory as i64]);
        g.op("Not", "memory.visible", &[&blocked], vec![]) // (1, 1, S)
    });

    // The decoder blocks, each reading and writing its rows of the cache.
    let index = |g: &mut Graph, i: usize| g.i64s(&format!("const.index{i}"), &[], vec![i as i64]);
    let mut presents = Vec::with_capacity(s.layers);
    for l in 0..s.layers {
        let p = format!("layer{l}");
        let li = index(&mut g, l);
        let past = g.gather(&format!("{p}.past"), "past_key_values", &li, 0); // (2, H, T, dk)
        let (i0, i1, i2) = (index(&mut g, 0), index(&mut g, 1), index(&mut g, 2));
        let past_k = g.gather(&format!("{p}.past_k"), &past, &i0, 0); // (H, T, dk)
        let past_v = g.gather(&format!("{p}.past_v"), &past, &i1, 0);
        let hn = g.layer_norm(&format!("{p}.ln_1"), &x);
        let qkv = g.linear(&format!("{p}.attn.qkv"), &hn); // (1, 3d)
        let qkv = g.reshape(
            &format!("{p}.attn.qkv_heads"),
            &qkv,
            &[3, h as i64, 1, dk as i64],
        );
        let q = g.gather(&format!("{p}.attn.q"), &qkv, &i0, 0); // (H, 1, dk)
        let k = g.gather(&format!("{p}.attn.k"), &qkv, &i1, 0);
        let v = g.gather(&format!("{p}.attn.v"), &qkv, &i2, 0);
        let k_all = g.op(
            "Where",
            &format!("{p}.present_k"),
            &[&write_mask, &k, &past_k],
            vec![],
        );
        let v_all = g.op(
            "Where",
            &format!("{p}.present_v"),
            &[&write_mask, &v, &past_v],
            vec![],
        );
        let k_t = g.transpose(&format!("{p}.attn.k_t"), &k_all, &[0, 2, 1]); // (H, dk, T)
        let y = g.attend(&format!("{p}.attn"), &q, &k_t, &v_all, &visible, dk); // (H, 1, dk)
        let y = g.transpose(&format!("{p}.attn.heads"), &y, &[1, 0, 2]); // (1, H, dk)
        let y = g.reshape(&format!("{p}.attn.merged"), &y, &[1, d as i64]);
        let y = g.linear(&format!("{p}.attn.proj"), &y);
        x = g.binary("Add", &format!("{p}.attn.residual"), &x, &y);
        if s.memory > 0 {
            // Every real spec token's key and value, from the spec graph.
            let visible = memory_visible.as_deref().unwrap_or_default();
            let hn = g.layer_norm(&format!("{p}.ln_m"), &x);
            let q = g.linear(&format!("{p}.memory.query"), &hn); // (1, d)
            let q = g.reshape(&format!("{p}.memory.q"), &q, &[h as i64, 1, dk as i64]);
            let mem = g.gather(&format!("{p}.memory.kv"), "memory_key_values", &li, 0); // (2, H, S, dk)
            let k = g.gather(&format!("{p}.memory.k"), &mem, &i0, 0); // (H, S, dk)
            let v = g.gather(&format!("{p}.memory.v"), &mem, &i1, 0);
            let k_t = g.transpose(&format!("{p}.memory.k_t"), &k, &[0, 2, 1]); // (H, dk, S)
            let y = g.attend(&format!("{p}.memory"), &q, &k_t, &v, visible, dk); // (H, 1, dk)
            let y = g.transpose(&format!("{p}.memory.heads"), &y, &[1, 0, 2]);
            let y = g.reshape(&format!("{p}.memory.merged"), &y, &[1, d as i64]);
            let y = g.linear(&format!("{p}.memory.proj"), &y);
            x = g.binary("Add", &format!("{p}.memory.residual"), &x, &y);
        }
        let hn = g.layer_norm(&format!("{p}.ln_2"), &x);
        let m = g.mlp(&format!("{p}.mlp"), &hn);
        x = g.binary("Add", &format!("{p}.mlp.residual"), &x, &m);
        let kk = g.unsqueeze(&format!("{p}.present_k.row"), &k_all, 0);
        let vv = g.unsqueeze(&format!("{p}.present_v.row"), &v_all, 0);
        let kv = g.op(
            "Concat",
            &format!("{p}.present"),
            &[&kk, &vv],
            vec![attr_int("axis", 0)],
        );
        presents.push(g.unsqueeze(&format!("{p}.present.row"), &kv, 0));
    }
    let refs: Vec<&str> = presents.iter().map(String::as_str).collect();
    g.op(
        "Concat",
        "present_key_values",
        &refs,
        vec![attr_int("axis", 0)],
    );
    let hf = g.layer_norm("ln_f", &x); // (1, d)

    // PASTEL: the spec embedding asks the causal outputs so far (the cross cache).
    let z = if s.pastel {
        let (i0, i1) = (index(&mut g, 0), index(&mut g, 1));
        let q = g.linear("cross.query", "spec_embedding");
        let q = g.reshape("cross.q", &q, &[h as i64, 1, dk as i64]); // (H, 1, dk)
        let kv = g.linear("cross.kv", &hf); // (1, 2d)
        let kv = g.reshape("cross.kv_heads", &kv, &[2, h as i64, 1, dk as i64]);
        let k = g.gather("cross.k", &kv, &i0, 0);
        let v = g.gather("cross.v", &kv, &i1, 0);
        let past_k = g.gather("cross.past_k", "past_cross", &i0, 0); // (H, T, dk)
        let past_v = g.gather("cross.past_v", "past_cross", &i1, 0);
        let k_all = g.op(
            "Where",
            "cross.present_k",
            &[&write_mask, &k, &past_k],
            vec![],
        );
        let v_all = g.op(
            "Where",
            "cross.present_v",
            &[&write_mask, &v, &past_v],
            vec![],
        );
        let k_t = g.transpose("cross.k_t", &k_all, &[0, 2, 1]);
        let y = g.attend("cross", &q, &k_t, &v_all, &visible, dk);
        let y = g.transpose("cross.heads", &y, &[1, 0, 2]);
        let y = g.reshape("cross.merged", &y, &[1, d as i64]);
        let c = g.linear("cross.proj", &y);
        let r = g.binary("Add", "cross.residual", &hf, &c);
        let kk = g.unsqueeze("cross.present_k.row", &k_all, 0);
        let vv = g.unsqueeze("cross.present_v.row", &v_all, 0);
        g.op(
            "Concat",
            "present_cross",
            &[&kk, &vv],
            vec![attr_int("axis", 0)],
        );
        g.layer_norm("ln_cross", &r)
    } else {
        hf
    };

    // The heads, back to physical units; with several candidate actions the best-scored
    // (ArgMax: the first of equal scores).
    let a = g.linear("action_head", &z);
    let a = if s.action_modes > 1 {
        let k = s.action_modes as i64;
        let scores = g.linear("mode_head", &z); // (1, k)
        let best = g.op(
            "ArgMax",
            "mode.best",
            &[&scores],
            vec![attr_int("axis", 1), attr_int("keepdims", 0)],
        ); // (1)
        let candidates = g.reshape("action.candidates", &a, &[k, ACTION_DIM as i64]);
        g.gather("action.best", &candidates, &best, 0) // (1, 2)
    } else {
        a
    };
    let scale = g.f32s(
        "norm.action_scale",
        &[ACTION_DIM],
        norm.action_scale.to_vec(),
    );
    let mean = g.f32s("norm.action_mean", &[ACTION_DIM], norm.action_mean.to_vec());
    let a = g.binary("Mul", "action.scaled", &a, &scale);
    g.binary("Add", "action", &a, &mean);
    let n = g.linear("state_head", &z);
    let scale = g.f32s("norm.state_scale", &[STATE_DIM], norm.state_scale.to_vec());
    let mean = g.f32s("norm.state_mean", &[STATE_DIM], norm.state_mean.to_vec());
    let n = g.binary("Mul", "next_state.scaled", &n, &scale);
    g.binary("Add", "next_state", &n, &mean);

    let cache = [s.layers, 2, h, rows, dk];
    let cross = [2, h, rows, dk];
    let mut inputs = vec![
        value_info("kind", DataType::Int64, &[1]),
        value_info("position", DataType::Int64, &[1]),
        value_info("features", DataType::Float, &[1, STATE_DIM]),
    ];
    let mut outputs = vec![
        value_info("action", DataType::Float, &[1, ACTION_DIM]),
        value_info("next_state", DataType::Float, &[1, STATE_DIM]),
        value_info("present_key_values", DataType::Float, &cache),
    ];
    if s.pastel {
        inputs.push(value_info("spec_embedding", DataType::Float, &[1, d]));
    }
    if s.memory > 0 {
        let memory = [s.layers, 2, h, s.memory, dk];
        inputs.push(value_info("memory_key_values", DataType::Float, &memory));
        inputs.push(value_info("spec_padding", DataType::Bool, &[1, s.memory]));
    }
    inputs.push(value_info("past_key_values", DataType::Float, &cache));
    if s.pastel {
        inputs.push(value_info("past_cross", DataType::Float, &cross));
        outputs.push(value_info("present_cross", DataType::Float, &cross));
    }
    let name = if s.pastel {
        "pastel.decode_step"
    } else {
        "pact.decode_step"
    };
    let meta_props = metadata(model, meta, &s);
    g.finish(name, inputs, outputs, meta_props)
}

/// The spec encoder of a PASTEL `model` (`None` for PACT).
///
/// # Errors
/// [`Error::Weight`] when a weight is NaN or infinite.
pub fn spec_graph(model: &Model, meta: &Meta) -> Result<Option<ModelProto>, Error> {
    let Some(encoder) = &model.spec_encoder else {
        return Ok(None);
    };
    let weights = tensors(model);
    let sh = shape(model, meta);
    let (d, h, dk) = (sh.d, sh.heads, sh.dk);
    let s = meta.model.max_spec_tokens;
    let gcn = !encoder.graph.is_empty();
    let mut g = Graph::new(&weights);
    let x = g.linear("spec.embed", "spec_tokens"); // (1, S, d)
    let pos = g.w("spec.pos");
    let mut x = g.binary("Add", "spec.input", &x, &pos);
    // Every query sees every real token (transformer); padding has only its self-loop (graph).
    let blocked = g.reshape("spec.key_padding", "spec_padding", &[1, 1, 1, s as i64]);
    let visible = g.op("Not", "spec.key_visible", &[&blocked], vec![]);
    let (i0, i1, i2) = (
        g.i64s("const.index0", &[], vec![0]),
        g.i64s("const.index1", &[], vec![1]),
        g.i64s("const.index2", &[], vec![2]),
    );
    for l in 0..encoder.blocks.len() {
        let p = format!("spec.layer{l}");
        let hn = g.layer_norm(&format!("{p}.ln_1"), &x);
        let qkv = g.linear(&format!("{p}.attn.qkv"), &hn); // (1, S, 3d)
        let qkv = g.reshape(
            &format!("{p}.attn.qkv_heads"),
            &qkv,
            &[1, s as i64, 3, h as i64, dk as i64],
        );
        let qkv = g.transpose(&format!("{p}.attn.qkv_split"), &qkv, &[2, 0, 3, 1, 4]); // (3, 1, H, S, dk)
        let q = g.gather(&format!("{p}.attn.q"), &qkv, &i0, 0); // (1, H, S, dk)
        let k = g.gather(&format!("{p}.attn.k"), &qkv, &i1, 0);
        let v = g.gather(&format!("{p}.attn.v"), &qkv, &i2, 0);
        let k_t = g.transpose(&format!("{p}.attn.k_t"), &k, &[0, 1, 3, 2]);
        let y = g.attend(&format!("{p}.attn"), &q, &k_t, &v, &visible, dk); // (1, H, S, dk)
        let y = g.transpose(&format!("{p}.attn.heads"), &y, &[0, 2, 1, 3]);
        let y = g.reshape(&format!("{p}.attn.merged"), &y, &[1, s as i64, d as i64]);
        let y = g.linear(&format!("{p}.attn.proj"), &y);
        x = g.binary("Add", &format!("{p}.attn.residual"), &x, &y);
        let hn = g.layer_norm(&format!("{p}.ln_2"), &x);
        let m = g.mlp(&format!("{p}.mlp"), &hn);
        x = g.binary("Add", &format!("{p}.mlp.residual"), &x, &m);
    }
    for l in 0..encoder.graph.len() {
        let p = format!("spec.graph{l}");
        let hn = g.layer_norm(&format!("{p}.ln"), &x);
        let f = g.linear(&format!("{p}.fc"), &hn);
        let m = g.binary("MatMul", &format!("{p}.messages"), "spec_adjacency", &f);
        let m = g.gelu(&format!("{p}.gelu"), &m);
        let m = g.linear(&format!("{p}.proj"), &m);
        x = g.binary("Add", &format!("{p}.residual"), &x, &m);
    }
    let x = g.layer_norm("spec.ln", &x);
    // With a spec memory: each decoder block's keys and values of every token, once per spec.
    if sh.memory > 0 {
        let mut layers = Vec::with_capacity(sh.layers);
        for l in 0..sh.layers {
            let p = format!("layer{l}.memory");
            let kv = g.linear(&format!("{p}.kv"), &x); // (1, S, 2d)
            let kv = g.reshape(
                &format!("{p}.kv_heads"),
                &kv,
                &[1, s as i64, 2, h as i64, dk as i64],
            );
            let kv = g.transpose(&format!("{p}.kv_split"), &kv, &[2, 0, 3, 1, 4]); // (2, 1, H, S, dk)
            let kv = g.reshape(
                &format!("{p}.kv_rows"),
                &kv,
                &[1, 2, h as i64, s as i64, dk as i64],
            );
            layers.push(kv);
        }
        let refs: Vec<&str> = layers.iter().map(String::as_str).collect();
        g.op(
            "Concat",
            "memory_key_values",
            &refs,
            vec![attr_int("axis", 0)],
        );
    }
    // The mean over the real tokens.
    let real = g.op("Not", "spec.real", &["spec_padding"], vec![]);
    let keep = g.op(
        "Cast",
        "spec.keep",
        &[&real],
        vec![attr_int("to", DataType::Float as i64)],
    );
    let keep3 = g.unsqueeze("spec.keep_column", &keep, 2); // (1, S, 1)
    let kept = g.binary("Mul", "spec.kept", &x, &keep3);
    let axis1 = g.i64s("const.axis1", &[1], vec![1]);
    let sum = g.op(
        "ReduceSum",
        "spec.sum",
        &[&kept, &axis1],
        vec![attr_int("keepdims", 0)],
    ); // (1, d)
    let count = g.op(
        "ReduceSum",
        "spec.count",
        &[&keep, &axis1],
        vec![attr_int("keepdims", 1)],
    ); // (1, 1)
    let one = g.f32s("const.one", &[], vec![1.0]);
    let count = g.binary("Max", "spec.count_at_least_one", &count, &one);
    let pooled = g.binary("Div", "spec.pooled", &sum, &count);
    let f = g.linear("spec.fc", &pooled);
    let f = g.gelu("spec.fc.gelu", &f);
    let out = g.linear("spec.out", &f);
    g.op("Identity", "spec_embedding", &[&out], vec![]);

    let mut inputs = vec![
        value_info("spec_tokens", DataType::Float, &[1, s, SPEC_FEATURES]),
        value_info("spec_padding", DataType::Bool, &[1, s]),
    ];
    if gcn {
        inputs.push(value_info("spec_adjacency", DataType::Float, &[1, s, s]));
    }
    let mut outputs = vec![value_info("spec_embedding", DataType::Float, &[1, d])];
    if sh.memory > 0 {
        let memory = [sh.layers, 2, h, s, dk];
        outputs.push(value_info("memory_key_values", DataType::Float, &memory));
    }
    let meta_props = metadata(model, meta, &sh);
    g.finish("pastel.spec_encoder", inputs, outputs, meta_props)
        .map(Some)
}
