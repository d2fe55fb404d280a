//! The export: the ONNX decode loop, run token by token through tract and through ONNX
//! Runtime, reproduces burn's full-sequence forward pass at every step of a 31-step sequence
//! (PASTEL with either encoder, PACT; tiny random models and the committed ones); the native
//! weight file holds exactly the model's tensors; bad files give clear errors from every reader.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use burn::module::{Module, Param};
use burn::tensor::{Device, Tensor, TensorData};
use pastel_export::batch::{self, SpecTokens};
use pastel_export::export;
use pastel_export::model::{Config, Encoder, Input, Model, Normalization};
use pastel_export::scenario::Scenario;
use pastel_export::train::{self, FORMAT, Meta};
use pastel_rt::weights::Weights;
use prost::Message;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use tract_onnx::prelude::{
    Framework, InferenceModelExt, IntoRunnable, IntoTValue, Tensor as TractTensor,
    TypedRunnableModel, tvec,
};

/// Largest |Δ| allowed between burn and an ONNX runtime, physical units.
const TOLERANCE: f32 = 1e-4;

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn scenario() -> Scenario {
    Scenario::load(&root().join("scenarios/paper.toml")).unwrap()
}

fn tiny(spec: bool, encoder: Encoder) -> Config {
    Config {
        spec,
        d_model: 16,
        n_layers: 2,
        n_heads: 2,
        encoder_layers: 2,
        dropout: 0.0,
        max_steps: 31,
        max_spec_tokens: 64,
        encoder,
    }
}

fn meta(config: &Config, norm: &Normalization) -> Meta {
    Meta {
        format: FORMAT.into(),
        token_version: pastel_stl::tokens::VERSION,
        model: config.clone(),
        normalization: norm.clone(),
        spec_names: vec!["phi1".into(), "phi2".into(), "phi3".into()],
        epoch: 0,
        batch_in_epoch: 0,
        step: 0,
        seconds: 0.0,
        best: None,
        dagger_rounds: 0,
    }
}

fn norm() -> Normalization {
    Normalization {
        state_mean: [5.0, 4.5, 0.1, -0.1],
        state_scale: [2.5, 3.0, 0.4, 0.5],
        action_mean: [0.02, -0.01],
        action_scale: [0.2, 0.25],
    }
}

/// Adds uniform noise of ±0.15 to every matrix and every vector of at least 8 values (biases,
/// LayerNorms, positions), so that a tiny random model computes something far from its
/// GPT-style initialisation (near-zero weights, unit norms) and a wrong graph shows; the
/// normalisation constants (4 or 2 values) keep their values.
struct Scramble(ChaCha8Rng);

impl burn::module::ModuleMapper for Scramble {
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        let dims = param.val().dims();
        let n: usize = dims.iter().product();
        if D == 1 && n < 8 {
            return param;
        }
        let noise: Vec<f32> = (0..n).map(|_| self.0.random_range(-0.15..0.15)).collect();
        let device = param.val().device();
        param.map(|t| t + Tensor::from_data(TensorData::new(noise, dims), &device))
    }
}

fn scrambled(config: &Config, seed: u64) -> Model {
    let model = Model::new(config, &norm(), seed, &Device::flex()).unwrap();
    model.map(&mut Scramble(ChaCha8Rng::seed_from_u64(seed)))
}

/// 31 states and actions in the scenario's ranges, from `seed`.
fn sequence(seed: u64) -> (Vec<[f32; 4]>, Vec<[f32; 2]>) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let states = (0..31)
        .map(|_| {
            [
                rng.random_range(0.0..10.0),
                rng.random_range(0.0..10.0),
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
            ]
        })
        .collect();
    let actions = (0..31)
        .map(|_| [rng.random_range(-0.5..0.5), rng.random_range(-0.5..0.5)])
        .collect();
    (states, actions)
}

/// What a decode loop predicts at every step, physical units.
#[derive(Debug)]
struct Predictions {
    actions: Vec<[f32; 2]>,
    next_states: Vec<[f32; 4]>,
}

fn burn_reference(
    model: &Model,
    spec: &SpecTokens,
    states: &[[f32; 4]],
    actions: &[[f32; 2]],
) -> Predictions {
    let device = model.device();
    let t = states.len();
    let s: Vec<f32> = states.iter().flatten().copied().collect();
    let a: Vec<f32> = actions.iter().flatten().copied().collect();
    let input = Input {
        states: Tensor::from_data(TensorData::new(s, [1, t, 4]), &device),
        actions: Tensor::from_data(TensorData::new(a, [1, t, 2]), &device),
        spec: batch::spec_tensors(&[spec], &device),
    };
    let out = model.forward(&input).unwrap();
    let act = model.denormalize_actions(out.action);
    let scale = model.state_scale.val().unsqueeze::<3>();
    let mean = model.state_mean.val().unsqueeze::<3>();
    let next = out.next_state * scale + mean;
    let act = act.try_into_vec_as::<f32>().unwrap();
    let next = next.try_into_vec_as::<f32>().unwrap();
    Predictions {
        actions: act.chunks(2).map(|c| [c[0], c[1]]).collect(),
        next_states: next.chunks(4).map(|c| [c[0], c[1], c[2], c[3]]).collect(),
    }
}

/// One decode step's inputs and the spec encoder's, as an ONNX runtime takes them.
trait Runtime {
    fn embed(&mut self, tokens: &[f32], padding: &[bool], adjacency: Option<&[f32]>) -> Vec<f32>;
    fn step(
        &mut self,
        kind: i64,
        position: i64,
        features: [f32; 4],
        spec: Option<&[f32]>,
    ) -> ([f32; 2], [f32; 4]);
}

/// Shapes of the caches.
#[derive(Clone, Copy)]
struct Dims {
    layers: usize,
    heads: usize,
    rows: usize,
    dk: usize,
    d: usize,
    spec_tokens: usize,
    features: usize,
}

impl Dims {
    fn of(config: &Config) -> Self {
        Dims {
            layers: config.n_layers,
            heads: config.n_heads,
            rows: config.max_steps * config.tokens_per_step(),
            dk: config.d_model / config.n_heads,
            d: config.d_model,
            spec_tokens: config.max_spec_tokens,
            features: pastel_export::model::SPEC_FEATURES,
        }
    }
    fn cache(&self) -> [usize; 5] {
        [self.layers, 2, self.heads, self.rows, self.dk]
    }
    fn cross(&self) -> [usize; 4] {
        [2, self.heads, self.rows, self.dk]
    }
}

/// The decode loop: spec token (PASTEL), state, action, every step; the action is read at the
/// state token and the next state at the action token.
fn decode_loop(
    rt: &mut dyn Runtime,
    pastel: bool,
    spec_embedding: Option<&[f32]>,
    states: &[[f32; 4]],
    actions: &[[f32; 2]],
) -> Predictions {
    let k = if pastel { 3 } else { 2 };
    let mut out = Predictions {
        actions: vec![],
        next_states: vec![],
    };
    for (t, (s, a)) in states.iter().zip(actions).enumerate() {
        let base = (t * k) as i64;
        if pastel {
            rt.step(0, base, [0.0; 4], spec_embedding);
        }
        let slot = i64::from(pastel);
        let (action, _) = rt.step(1, base + slot, *s, spec_embedding);
        let (_, next) = rt.step(2, base + slot + 1, [a[0], a[1], 0.0, 0.0], spec_embedding);
        out.actions.push(action);
        out.next_states.push(next);
    }
    out
}

fn max_diff(a: &Predictions, b: &Predictions) -> f32 {
    let pairs = a.actions.iter().flatten().zip(b.actions.iter().flatten());
    let pairs = pairs.chain(
        a.next_states
            .iter()
            .flatten()
            .zip(b.next_states.iter().flatten()),
    );
    pairs.map(|(x, y)| (x - y).abs()).fold(0.0, f32::max)
}

// ---------------------------------------------------------------------------------------------
// tract

/// What a runtime carries between decode steps: the caches, zero at the start.
struct Caches {
    dims: Dims,
    cache: Vec<f32>,
    cross: Vec<f32>,
    pastel: bool,
}

impl Caches {
    fn new(dims: Dims, pastel: bool) -> Self {
        Caches {
            dims,
            cache: vec![0.0; dims.cache().iter().product()],
            cross: vec![0.0; dims.cross().iter().product()],
            pastel,
        }
    }
}

struct Tract {
    decode: std::sync::Arc<TypedRunnableModel>,
    spec: Option<std::sync::Arc<TypedRunnableModel>>,
    state: Caches,
}

fn tract_load(bytes: &[u8]) -> Result<std::sync::Arc<TypedRunnableModel>, String> {
    tract_onnx::onnx()
        .model_for_read(&mut &bytes[..])
        .and_then(|m| m.into_optimized())
        .and_then(|m| m.into_runnable())
        .map_err(|e| format!("{e:?}"))
}

impl Tract {
    fn new(decode: &[u8], spec: Option<&[u8]>, dims: Dims, pastel: bool) -> Self {
        Tract {
            decode: tract_load(decode).unwrap(),
            spec: spec.map(|s| tract_load(s).unwrap()),
            state: Caches::new(dims, pastel),
        }
    }
}

fn tensor<T: tract_onnx::prelude::Datum + Copy>(shape: &[usize], data: &[T]) -> TractTensor {
    TractTensor::from_shape(shape, data).unwrap()
}

fn plain(t: &tract_onnx::prelude::TValue) -> Vec<f32> {
    t.to_plain_array_view::<f32>()
        .unwrap()
        .iter()
        .copied()
        .collect()
}

impl Runtime for Tract {
    fn embed(&mut self, tokens: &[f32], padding: &[bool], adjacency: Option<&[f32]>) -> Vec<f32> {
        let d = self.state.dims;
        let s = d.spec_tokens;
        let mut inputs = tvec![
            tensor(&[1, s, d.features], tokens).into_tvalue(),
            tensor(&[1, s], padding).into_tvalue(),
        ];
        if let Some(a) = adjacency {
            inputs.push(tensor(&[1, s, s], a).into_tvalue());
        }
        let out = self.spec.as_ref().unwrap().run(inputs).unwrap();
        plain(&out[0])
    }

    fn step(
        &mut self,
        kind: i64,
        position: i64,
        features: [f32; 4],
        spec: Option<&[f32]>,
    ) -> ([f32; 2], [f32; 4]) {
        let d = self.state.dims;
        let mut inputs = tvec![
            tensor(&[1], &[kind]).into_tvalue(),
            tensor(&[1], &[position]).into_tvalue(),
            tensor(&[1, 4], &features).into_tvalue(),
        ];
        if self.state.pastel {
            inputs.push(tensor(&[1, d.d], spec.unwrap()).into_tvalue());
        }
        inputs.push(tensor(&d.cache(), &self.state.cache).into_tvalue());
        if self.state.pastel {
            inputs.push(tensor(&d.cross(), &self.state.cross).into_tvalue());
        }
        let out = self.decode.run(inputs).unwrap();
        let a = plain(&out[0]);
        let n = plain(&out[1]);
        self.state.cache = plain(&out[2]);
        if self.state.pastel {
            self.state.cross = plain(&out[3]);
        }
        ([a[0], a[1]], [n[0], n[1], n[2], n[3]])
    }
}

// ---------------------------------------------------------------------------------------------
// ONNX Runtime, loaded at run time from the PyPI wheel `.ci/run` installs into `.ort/`.

fn ort_env() -> &'static ort::environment::Environment {
    static ENV: OnceLock<ort::environment::Environment> = OnceLock::new();
    ENV.get_or_init(|| {
        let lib = root().join(".ort/onnxruntime/capi/libonnxruntime.so.1.31.1");
        assert!(
            lib.is_file() || std::env::var_os("ORT_DYLIB_PATH").is_some(),
            "ONNX Runtime is missing: run `pip install --no-deps --target .ort onnxruntime==1.31.1` \
             in the repository root (what .ci/run does), or set ORT_DYLIB_PATH"
        );
        let path = std::env::var_os("ORT_DYLIB_PATH").map_or(lib, PathBuf::from);
        ort::init_from(&path).unwrap().build().unwrap()
    })
}

struct Ort {
    decode: ort::session::Session,
    spec: Option<ort::session::Session>,
    state: Caches,
}

fn ort_load(bytes: &[u8]) -> Result<ort::session::Session, String> {
    ort::session::Session::builder(ort_env())
        .map_err(|e| e.to_string())?
        .with_intra_threads(1)
        .map_err(|e| e.to_string())?
        .commit_from_memory(bytes)
        .map_err(|e| e.to_string())
}

impl Ort {
    fn new(decode: &[u8], spec: Option<&[u8]>, dims: Dims, pastel: bool) -> Self {
        Ort {
            decode: ort_load(decode).unwrap(),
            spec: spec.map(|s| ort_load(s).unwrap()),
            state: Caches::new(dims, pastel),
        }
    }
}

fn ort_tensor<T: ort::value::PrimitiveTensorElementType + Copy + std::fmt::Debug + 'static>(
    shape: &[usize],
    data: &[T],
) -> ort::value::DynValue {
    ort::value::Tensor::from_array((shape.to_vec(), data.to_vec().into_boxed_slice()))
        .unwrap()
        .into_dyn()
}

impl Runtime for Ort {
    fn embed(&mut self, tokens: &[f32], padding: &[bool], adjacency: Option<&[f32]>) -> Vec<f32> {
        let d = self.state.dims;
        let s = d.spec_tokens;
        let mut inputs = vec![
            ("spec_tokens", ort_tensor(&[1, s, d.features], tokens)),
            ("spec_padding", ort_tensor(&[1, s], padding)),
        ];
        if let Some(a) = adjacency {
            inputs.push(("spec_adjacency", ort_tensor(&[1, s, s], a)));
        }
        let session = self.spec.as_mut().unwrap();
        let out = session.run(inputs).unwrap();
        out["spec_embedding"]
            .try_extract_tensor::<f32>()
            .unwrap()
            .1
            .to_vec()
    }

    fn step(
        &mut self,
        kind: i64,
        position: i64,
        features: [f32; 4],
        spec: Option<&[f32]>,
    ) -> ([f32; 2], [f32; 4]) {
        let d = self.state.dims;
        let mut inputs = vec![
            ("kind", ort_tensor(&[1], &[kind])),
            ("position", ort_tensor(&[1], &[position])),
            ("features", ort_tensor(&[1, 4], &features)),
            ("past_key_values", ort_tensor(&d.cache(), &self.state.cache)),
        ];
        if self.state.pastel {
            inputs.push(("spec_embedding", ort_tensor(&[1, d.d], spec.unwrap())));
            inputs.push(("past_cross", ort_tensor(&d.cross(), &self.state.cross)));
        }
        let out = self.decode.run(inputs).unwrap();
        let get = |name: &str| out[name].try_extract_tensor::<f32>().unwrap().1.to_vec();
        let a = get("action");
        let n = get("next_state");
        self.state.cache = get("present_key_values");
        if self.state.pastel {
            self.state.cross = get("present_cross");
        }
        ([a[0], a[1]], [n[0], n[1], n[2], n[3]])
    }
}

// ---------------------------------------------------------------------------------------------
// pastel-rt's native decoder over the weight file.

/// `bytes` in 8-byte aligned memory (the reader borrows `f32`s in place).
fn aligned(bytes: &[u8]) -> Vec<u64> {
    let mut words = vec![0_u64; bytes.len().div_ceil(8)];
    bytemuck::cast_slice_mut::<u64, u8>(&mut words)[..bytes.len()].copy_from_slice(bytes);
    words
}

/// The spec embedding on board: `pastel_stl`'s tokenizer, `pastel_rt::spec_encoder`'s
/// features (and graph), its encoder; checked against what training fed the model.
fn native_embedding(
    file: &[u8],
    formula: &pastel_export::scenario::SpecFormula,
    tokens: &SpecTokens,
    gcn: bool,
) -> Vec<f32> {
    use pastel_rt::spec_encoder;
    let words = aligned(file);
    let weights = Weights::parse(&bytemuck::cast_slice::<u64, u8>(&words)[..file.len()]).unwrap();
    let encoded: pastel_stl::tokens::Tokens<64, 6> =
        pastel_stl::tokens::Tokens::encode(formula).unwrap();
    let bounds = scenario().dynamics.channel_bounds();
    let scale =
        pastel_stl::tokens::Scale::new(30, bounds.map(|b| b.0), bounds.map(|b| b.1)).unwrap();
    let n = encoded.len();
    let mut features = vec![0.0; n * spec_encoder::features_per_token(6)];
    spec_encoder::features(encoded.as_slice(), &scale, &mut features).unwrap();
    let trained: Vec<f32> = tokens.features.iter().flatten().copied().collect();
    assert_eq!(
        features, trained,
        "on-board features are the training features"
    );
    let adjacency = gcn.then(|| {
        let mut a = vec![0.0; n * n];
        spec_encoder::adjacency(encoded.as_slice(), &mut a).unwrap();
        let mut trained = vec![0.0; n * n];
        batch::normalized_adjacency(tokens, n, &mut trained);
        let diff = a
            .iter()
            .zip(&trained)
            .map(|(x, y)| (x - y).abs())
            .fold(0.0, f32::max);
        assert!(diff <= 1e-6, "on-board graph |Δ| = {diff}");
        a
    });
    let mut scratch = vec![0.0; pastel_rt::spec_encoder::scratch_len(weights.header())];
    let mut out = vec![0.0; weights.header().d_model as usize];
    pastel_rt::spec_encoder::encode(
        &weights,
        &features,
        adjacency.as_deref(),
        &mut scratch,
        &mut out,
    )
    .unwrap();
    out
}

fn native_loop(
    file: &[u8],
    spec_embedding: Option<&[f32]>,
    states: &[[f32; 4]],
    actions: &[[f32; 2]],
) -> Predictions {
    use pastel_rt::{Decoder, KvCache, Token};
    let words = aligned(file);
    let weights = Weights::parse(&bytemuck::cast_slice::<u64, u8>(&words)[..file.len()]).unwrap();
    let decoder = Decoder::new(weights);
    let mut storage = vec![0.0_f32; KvCache::required_len(decoder.header())];
    let mut cache = KvCache::new(decoder.header(), &mut storage).unwrap();
    if let Some(e) = spec_embedding {
        decoder.set_spec(&mut cache, e).unwrap();
    }
    let mut out = Predictions {
        actions: vec![],
        next_states: vec![],
    };
    for (s, a) in states.iter().zip(actions) {
        if spec_embedding.is_some() {
            decoder.step(&mut cache, Token::Spec).unwrap();
        }
        out.actions
            .push(decoder.step(&mut cache, Token::State(*s)).unwrap().action);
        let next = decoder
            .step(&mut cache, Token::Action(*a))
            .unwrap()
            .next_state;
        out.next_states.push(next);
    }
    // Full: one more token is refused, and changes nothing.
    let at = cache.position();
    assert!(decoder.step(&mut cache, Token::State(states[0])).is_err());
    assert_eq!(cache.position(), at);
    out
}

// ---------------------------------------------------------------------------------------------
// The checks.

/// Exports `model` in memory and compares both runtimes with burn on one sequence per spec;
/// returns the largest |Δ| seen.
fn parity(model: &Model, meta: &Meta, label: &str) -> f32 {
    let pastel = model.is_pastel();
    let decode = export::decode_graph(model, meta).unwrap().encode_to_vec();
    let spec = export::spec_graph(model, meta)
        .unwrap()
        .map(|g| g.encode_to_vec());
    let dims = Dims::of(&meta.model);
    let scenario = scenario();
    let mut worst = 0.0_f32;
    for (i, name) in ["phi1", "phi2", "phi3"].iter().enumerate() {
        let formula = scenario.formula(name).unwrap();
        let tokens = batch::spec_tokens(&scenario, &formula).unwrap();
        let (states, actions) = sequence(i as u64 + 7);
        let expected = burn_reference(model, &tokens, &states, &actions);
        let burn_spec = model
            .encode_spec(&batch::spec_tensors(&[&tokens], &model.device()))
            .map(|e| e.try_into_vec_as::<f32>().unwrap());
        let input =
            export::spec_input(&tokens, meta.model.max_spec_tokens, meta.model.encoder).unwrap();
        let runtimes: [(&str, Box<dyn Runtime>); 2] = [
            (
                "tract",
                Box::new(Tract::new(&decode, spec.as_deref(), dims, pastel)),
            ),
            (
                "ort",
                Box::new(Ort::new(&decode, spec.as_deref(), dims, pastel)),
            ),
        ];
        for (rt_name, mut rt) in runtimes {
            let embedding =
                pastel.then(|| rt.embed(&input.tokens, &input.padding, input.adjacency.as_deref()));
            if let (Some(e), Some(b)) = (&embedding, &burn_spec) {
                let diff = e
                    .iter()
                    .zip(b)
                    .map(|(x, y)| (x - y).abs())
                    .fold(0.0, f32::max);
                assert!(
                    diff <= TOLERANCE,
                    "{label} {name} {rt_name}: spec embedding |Δ| = {diff}"
                );
            }
            let got = decode_loop(rt.as_mut(), pastel, embedding.as_deref(), &states, &actions);
            let diff = max_diff(&got, &expected);
            assert!(
                diff <= TOLERANCE,
                "{label} {name} {rt_name}: |Δ| = {diff} over 31 steps\nburn {expected:?}\n{rt_name} {got:?}"
            );
            worst = worst.max(diff);
        }
        // The native spec encoder and decoder, from the weight file alone.
        let native = export::weight_file(model, meta).unwrap();
        let embedding = pastel.then(|| {
            native_embedding(
                &native,
                &formula,
                &tokens,
                meta.model.encoder == Encoder::Gcn,
            )
        });
        if let (Some(e), Some(b)) = (&embedding, &burn_spec) {
            let diff = e
                .iter()
                .zip(b)
                .map(|(x, y)| (x - y).abs())
                .fold(0.0, f32::max);
            assert!(
                diff <= TOLERANCE,
                "{label} {name} native: spec embedding |Δ| = {diff}"
            );
        }
        let got = native_loop(&native, embedding.as_deref(), &states, &actions);
        let diff = max_diff(&got, &expected);
        assert!(
            diff <= TOLERANCE,
            "{label} {name} native: |Δ| = {diff} over 31 steps"
        );
        worst = worst.max(diff);
    }
    eprintln!(
        "{label}: max |Δ| {worst:.2e} (tract, ort and native against burn, 3 specs × 31 steps)"
    );
    worst
}

#[test]
fn tiny_random_models_decode_step_by_step_as_burn_forwards() {
    for (spec, encoder, label) in [
        (true, Encoder::Transformer, "tiny PASTEL"),
        (true, Encoder::Gcn, "tiny PASTEL (graph encoder)"),
        (false, Encoder::Transformer, "tiny PACT"),
    ] {
        let config = tiny(spec, encoder);
        let model = scrambled(&config, 11);
        parity(&model, &meta(&config, &norm()), label);
    }
}

#[test]
fn committed_models_decode_step_by_step_as_burn_forwards_and_match_their_files() {
    let device = Device::flex();
    for name in ["pastel", "pact"] {
        let dir = root().join("models").join(name);
        let (model, meta, _) = train::load_checkpoint(&dir, &device).unwrap();
        parity(&model, &meta, &format!("models/{name}"));
        // The committed files are what the export makes of the committed checkpoint.
        let prefix = root().join("models").join(name);
        let committed = |suffix: &str| {
            let path = PathBuf::from(format!("{}{suffix}", prefix.display()));
            std::fs::read(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
        };
        let decode = export::decode_graph(&model, &meta).unwrap().encode_to_vec();
        assert!(
            committed(".onnx") == decode,
            "models/{name}.onnx is stale: re-export it"
        );
        if let Some(spec) = export::spec_graph(&model, &meta).unwrap() {
            assert!(
                committed("-spec.onnx") == spec.encode_to_vec(),
                "models/{name}-spec.onnx is stale"
            );
        }
        assert!(
            committed(".pstw") == export::weight_file(&model, &meta).unwrap(),
            "models/{name}.pstw is stale"
        );
    }
}

#[test]
fn the_weight_file_holds_exactly_the_models_tensors() {
    let device = Device::flex();
    for (spec, encoder) in [
        (true, Encoder::Transformer),
        (true, Encoder::Gcn),
        (false, Encoder::Transformer),
    ] {
        let config = tiny(spec, encoder);
        let model = Model::new(&config, &norm(), 3, &device).unwrap();
        let meta = meta(&config, &norm());
        let bytes = export::weight_file(&model, &meta).unwrap();
        let w = Weights::parse(&bytes).unwrap();
        let all = export::tensors(&model);
        assert_eq!(w.len(), all.len(), "no tensor left out, none added");
        for (name, (shape, values)) in &all {
            let t = w.tensor(name).unwrap_or_else(|e| panic!("{name}: {e}"));
            let shape: Vec<u32> = shape.iter().map(|&d| d as u32).collect();
            assert_eq!(t.shape(), &shape[..], "{name}");
            assert_eq!(t.data, &values[..], "{name}");
        }
        assert_eq!(w.header().norm.state_mean, norm().state_mean);
        assert_eq!(w.header().norm.action_scale, norm().action_scale);
    }
}

#[test]
fn every_onnx_node_and_initializer_is_named_and_used() {
    let device = Device::flex();
    let config = tiny(true, Encoder::Transformer);
    let model = Model::new(&config, &norm(), 5, &device).unwrap();
    let meta = meta(&config, &norm());
    for graph in [
        export::decode_graph(&model, &meta).unwrap(),
        export::spec_graph(&model, &meta).unwrap().unwrap(),
    ] {
        let g = graph.graph.unwrap();
        let read: std::collections::HashSet<&str> = g
            .node
            .iter()
            .flat_map(|n| n.input.iter().map(String::as_str))
            .collect();
        for init in &g.initializer {
            assert!(
                read.contains(init.name.as_str()),
                "initializer {} is never read",
                init.name
            );
        }
        let mut names = std::collections::HashSet::new();
        for n in &g.node {
            assert!(
                !n.name.is_empty(),
                "a node of type {} has no name",
                n.op_type
            );
            assert!(names.insert(n.name.clone()), "node name {} twice", n.name);
        }
        assert!(
            names.contains("layer1.attn.softmax") || names.contains("spec.layer1.attn.softmax")
        );
    }
}

#[test]
fn bad_files_give_clear_errors_from_every_reader() {
    let device = Device::flex();
    let config = tiny(false, Encoder::Transformer);
    let model = Model::new(&config, &norm(), 5, &device).unwrap();
    let meta = meta(&config, &norm());
    let onnx = export::decode_graph(&model, &meta).unwrap().encode_to_vec();
    let native = export::weight_file(&model, &meta).unwrap();
    // Truncated.
    let cut = &onnx[..onnx.len() / 2];
    let Err(e) = tract_load(cut) else {
        panic!("tract read a truncated file")
    };
    assert!(!e.is_empty());
    let Err(e) = ort_load(cut) else {
        panic!("ort read a truncated file")
    };
    eprintln!("truncated ONNX file: ort says {e}");
    assert!(!e.is_empty());
    let e = Weights::parse(&native[..native.len() / 2])
        .unwrap_err()
        .to_string();
    assert!(e.contains("length"), "{e}");
    // A flipped bit in the weight data: the checksum says so.
    let mut flipped = native.clone();
    let last = flipped.len() - 100;
    flipped[last] ^= 0x04;
    let e = Weights::parse(&flipped).unwrap_err().to_string();
    assert!(e.contains("checksum"), "{e}");
    // A wrong version.
    let mut v9 = native.clone();
    v9[8] = 9;
    let e = Weights::parse(&v9).unwrap_err().to_string();
    assert!(e.contains("version 9"), "{e}");
    // An ONNX file that asks for an opset no runtime knows.
    let mut graph = export::decode_graph(&model, &meta).unwrap();
    graph.opset_import[0].version = 999;
    let future = graph.encode_to_vec();
    assert!(ort_load(&future).is_err(), "ort refuses opset 999");
    // A file of the other kind: the ONNX bytes are not a weight file, and the reverse.
    let e = Weights::parse(&onnx).unwrap_err().to_string();
    assert!(e.contains("not a PASTEL weight file"), "{e}");
    assert!(tract_load(&native).is_err() && ort_load(&native).is_err());
    // A model with a NaN weight is refused by every writer, with the tensor's name.
    let mut broken = Model::new(&config, &norm(), 5, &device).unwrap();
    let nan = Tensor::from_data(TensorData::new(vec![f32::NAN, 0.0], [2]), &device);
    broken.action_head.bias = Some(Param::from_tensor(nan));
    let e = export::decode_graph(&broken, &meta)
        .unwrap_err()
        .to_string();
    assert!(e.contains("action_head.bias") && e.contains("NaN"), "{e}");
    let e = export::weight_file(&broken, &meta).unwrap_err().to_string();
    assert!(e.contains("action_head.bias") && e.contains("NaN"), "{e}");
}

#[test]
fn python_onnxruntime_loads_every_committed_onnx_file() {
    let ort_dir = root().join(".ort");
    assert!(
        ort_dir.join("onnxruntime").is_dir() && ort_dir.join("numpy").is_dir(),
        "run `pip install --no-deps --target .ort onnxruntime==1.31.1 numpy==2.4.6` in the \
         repository root (what .ci/run does)"
    );
    let mut files: Vec<PathBuf> = std::fs::read_dir(root().join("models"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|x| x == "onnx"))
        .collect();
    files.sort();
    assert!(files.len() >= 3, "models/ holds {} ONNX files", files.len());
    let out = std::process::Command::new("python3")
        .arg(root().join("pastel-export/tests/python/onnxruntime_loads.py"))
        .args(&files)
        .env("PYTHONPATH", &ort_dir)
        .output()
        .expect("python3 runs");
    assert!(
        out.status.success(),
        "onnxruntime (Python) refused a committed file:\n{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
}
