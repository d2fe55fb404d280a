//! The export: the ONNX decode loop, run token by token through tract and through ONNX
//! Runtime, reproduces burn's full-sequence forward pass at every step of a 31-step sequence
//! (PASTEL with either encoder, PACT; tiny random models and the committed ones); the native
//! weight file holds exactly the model's tensors; bad files give clear errors from every reader.

use std::path::{Path, PathBuf};

use burn::module::{Module, Param};
use burn::tensor::{Device, Tensor, TensorData};
use pastel_export::data::scenario::Scenario;
use pastel_export::export;
use pastel_export::learn::batch::{self, SpecTokens};
use pastel_export::learn::model::{Config, Encoder, Input, Model, Normalization};
use pastel_export::learn::train::{self, FORMAT, Meta};
use pastel_rt::policy::ort::Ort;
use pastel_rt::policy::tract::Tract;
use pastel_rt::policy::{Backend, Native};
use pastel_rt::weights::{AlignedBytes, Encoding, Weights};
use pastel_rt::{KvCache, Token};
use prost::Message;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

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
        memory: false,
        spec_token: true,
        action_modes: 1,
    }
}

/// PASTEL whose decoder blocks also attend to the spec memory.
fn tiny_memory(encoder: Encoder) -> Config {
    Config {
        memory: true,
        ..tiny(true, encoder)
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

/// The decode loop through one of `pastel-rt`'s backends: the spec (PASTEL), then per step
/// the spec token (a model with one), the state, the action; the action is read at the state
/// token and the next state at the action token. Returns the spec embedding the backend
/// computed, what the heads said, and whether the backend took a spec token every step.
fn decode_loop<B: Backend>(
    backend: &mut B,
    spec: &pastel_rt::policy::SpecTokens,
    states: &[[f32; 4]],
    actions: &[[f32; 2]],
) -> (Option<Vec<f32>>, Predictions, bool)
where
    B::Error: std::fmt::Debug,
{
    let spec_token = backend.spec_token();
    backend.start(spec, &scale()).unwrap();
    let embedding = backend.spec_embedding().map(<[f32]>::to_vec);
    let mut out = Predictions {
        actions: vec![],
        next_states: vec![],
    };
    for (s, a) in states.iter().zip(actions) {
        if spec_token {
            backend.decode(Token::Spec).unwrap();
        } else {
            // A model without the per-step spec token refuses one, and changes nothing.
            let at = backend.position();
            assert!(backend.decode(Token::Spec).is_err());
            assert_eq!(backend.position(), at);
        }
        out.actions
            .push(backend.decode(Token::State(*s)).unwrap().action);
        out.next_states
            .push(backend.decode(Token::Action(*a)).unwrap().next_state);
    }
    // Full: one more token is refused, and changes nothing.
    let at = backend.position();
    assert!(backend.decode(Token::State(states[0])).is_err());
    assert_eq!(backend.position(), at);
    (embedding, out, spec_token)
}

/// The scenario's spec scale: the horizon and the channel bounds.
fn scale() -> pastel_stl::tokens::Scale<6> {
    let s = scenario();
    let b = s.dynamics.channel_bounds();
    pastel_stl::tokens::Scale::new(s.dynamics.horizon, b.map(|b| b.0), b.map(|b| b.1)).unwrap()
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

/// ONNX Runtime, loaded at run time from the PyPI wheel `.ci/run` installs into `.ort/`.
fn ort_env() -> &'static ort::environment::Environment {
    let lib = std::env::var_os("ORT_DYLIB_PATH").map_or_else(
        || root().join(".ort/onnxruntime/capi/libonnxruntime.so.1.31.1"),
        PathBuf::from,
    );
    assert!(
        lib.is_file(),
        "ONNX Runtime is missing at {}: run `pip install --no-deps --target .ort \
         onnxruntime==1.31.1` in the repository root (what .ci/run does), or set ORT_DYLIB_PATH",
        lib.display()
    );
    pastel_rt::policy::ort::environment(&lib).unwrap()
}

/// The on-board spec features (and graph) are the training's: `pastel_stl`'s tokenizer and
/// `pastel_rt::spec_encoder` against `batch::spec_tokens`.
fn check_on_board_features(
    formula: &pastel_export::data::scenario::SpecFormula,
    tokens: &SpecTokens,
) -> pastel_rt::policy::SpecTokens {
    use pastel_rt::spec_encoder;
    let encoded = pastel_rt::policy::SpecTokens::encode(formula).unwrap();
    let n = encoded.len();
    let mut features = vec![0.0; n * spec_encoder::features_per_token(6)];
    spec_encoder::features(encoded.as_slice(), &scale(), &mut features).unwrap();
    let trained: Vec<f32> = tokens.features.iter().flatten().copied().collect();
    assert_eq!(
        features, trained,
        "on-board features are the training features"
    );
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
    encoded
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
    let scenario = scenario();
    let mut worst = 0.0_f32;
    for (i, name) in ["phi1", "phi2", "phi3"].iter().enumerate() {
        let formula = scenario.formula(name).unwrap();
        let tokens = batch::spec_tokens(&scenario, &formula).unwrap();
        let (states, actions) = sequence(i as u64 + 7);
        let expected = burn_reference(model, &tokens, &states, &actions);
        let burn_spec = model
            .encode_spec(&batch::spec_tensors(&[&tokens], &model.device()))
            .map(|e| e.embedding.try_into_vec_as::<f32>().unwrap());
        let on_board = check_on_board_features(&formula, &tokens);
        let native = AlignedBytes::new(&export::weight_file(model, meta, Encoding::F32).unwrap());
        let weights = Weights::parse(native.as_bytes()).unwrap();
        let mut storage = vec![0.0_f32; KvCache::required_len(weights.header())];
        let runs = [
            (
                "tract",
                decode_loop(
                    &mut Tract::new(&decode, spec.as_deref()).unwrap(),
                    &on_board,
                    &states,
                    &actions,
                ),
            ),
            (
                "ort",
                decode_loop(
                    &mut Ort::new(ort_env(), &decode, spec.as_deref()).unwrap(),
                    &on_board,
                    &states,
                    &actions,
                ),
            ),
            (
                "native",
                decode_loop(
                    &mut Native::new(weights, &mut storage).unwrap(),
                    &on_board,
                    &states,
                    &actions,
                ),
            ),
        ];
        for (rt_name, (embedding, got, spec_token)) in runs {
            assert_eq!(
                embedding.is_some(),
                pastel,
                "{label} {rt_name}: a spec embedding"
            );
            assert_eq!(
                spec_token,
                meta.model.has_spec_token(),
                "{label} {rt_name}: the per-step spec token"
            );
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
            let diff = max_diff(&got, &expected);
            assert!(
                diff <= TOLERANCE,
                "{label} {name} {rt_name}: |Δ| = {diff} over 31 steps\nburn {expected:?}\n{rt_name} {got:?}"
            );
            worst = worst.max(diff);
        }
    }
    eprintln!(
        "{label}: max |Δ| {worst:.2e} (tract, ort and native against burn, 3 specs × 31 steps)"
    );
    worst
}

#[test]
fn tiny_random_models_decode_step_by_step_as_burn_forwards() {
    for (config, label) in [
        (tiny(true, Encoder::Transformer), "tiny PASTEL"),
        (tiny(true, Encoder::Gcn), "tiny PASTEL (graph encoder)"),
        (tiny(false, Encoder::Transformer), "tiny PACT"),
        (
            tiny_memory(Encoder::Transformer),
            "tiny PASTEL with a spec memory",
        ),
        (
            tiny_memory(Encoder::Gcn),
            "tiny PASTEL with a spec memory (graph encoder)",
        ),
        (
            Config {
                spec_token: false,
                ..tiny_memory(Encoder::Transformer)
            },
            "tiny PASTEL with a spec memory and no per-step spec token",
        ),
        (
            Config {
                spec_token: false,
                ..tiny(true, Encoder::Transformer)
            },
            "tiny PASTEL without the per-step spec token",
        ),
        (
            Config {
                action_modes: 4,
                ..tiny_memory(Encoder::Transformer)
            },
            "tiny PASTEL with a spec memory and four candidate actions",
        ),
        (
            Config {
                action_modes: 3,
                ..tiny(false, Encoder::Transformer)
            },
            "tiny PACT with three candidate actions",
        ),
    ] {
        let model = scrambled(&config, 11);
        parity(&model, &meta(&config, &norm()), label);
    }
}

#[test]
fn a_planner_without_the_per_step_spec_token_decodes_two_tokens_a_tick_on_every_backend() {
    use pastel_rt::policy::{Planner, Policy};
    let config = Config {
        spec_token: false,
        ..tiny_memory(Encoder::Transformer)
    };
    let model = scrambled(&config, 5);
    let meta = meta(&config, &norm());
    let decode = export::decode_graph(&model, &meta).unwrap().encode_to_vec();
    let encoder = export::spec_graph(&model, &meta)
        .unwrap()
        .unwrap()
        .encode_to_vec();
    let native = AlignedBytes::new(&export::weight_file(&model, &meta, Encoding::F32).unwrap());
    let weights = Weights::parse(native.as_bytes()).unwrap();
    let s = scenario();
    let robot = s.dynamics.system().unwrap();
    let horizon = s.dynamics.horizon;
    let mut storage = vec![0.0_f32; KvCache::required_len(weights.header())];
    let mut planners = (
        Planner::new(Native::new(weights, &mut storage).unwrap(), &robot, horizon).unwrap(),
        Planner::new(
            Tract::new(&decode, Some(&encoder)).unwrap(),
            &robot,
            horizon,
        )
        .unwrap(),
        Planner::new(
            Ort::new(ort_env(), &decode, Some(&encoder)).unwrap(),
            &robot,
            horizon,
        )
        .unwrap(),
    );
    let spec = s.spec("phi1").unwrap();
    planners.0.reset(&spec).unwrap();
    planners.1.reset(&spec).unwrap();
    planners.2.reset(&spec).unwrap();
    let mut worst = 0.0_f32;
    for t in 0..horizon {
        let state = [1.0 + 0.2 * t as f32, 2.0, 0.1, -0.1];
        let a = planners.0.act(state).unwrap();
        let b = planners.1.act(state).unwrap();
        let c = planners.2.act(state).unwrap();
        for (x, y) in a.iter().zip(&b).chain(a.iter().zip(&c)) {
            worst = worst.max((x - y).abs());
        }
        // The first tick decodes the state alone, every later one the action and the state.
        assert_eq!(
            planners.0.backend().position(),
            2 * t as usize + 1,
            "tick {t}"
        );
        assert_eq!(
            planners.1.backend().position(),
            2 * t as usize + 1,
            "tick {t}"
        );
        let executed = [a[0].clamp(-0.5, 0.5), a[1].clamp(-0.5, 0.5)];
        planners.0.executed(executed).unwrap();
        planners.1.executed(executed).unwrap();
        planners.2.executed(executed).unwrap();
    }
    assert!(worst <= TOLERANCE, "native vs tract and ort: |Δ| = {worst}");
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
            committed(".pstw") == export::weight_file(&model, &meta, Encoding::F32).unwrap(),
            "models/{name}.pstw is stale"
        );
        if name == "pastel" {
            assert!(
                committed("-int8.pstw")
                    == export::weight_file(&model, &meta, Encoding::Int8).unwrap(),
                "models/pastel-int8.pstw is stale: `pastel-export export --checkpoint \
                 models/pastel --out models/pastel-int8 --weights int8`"
            );
        }
    }
}

/// `export --weights`: f16 and int8 write the weight file alone, in that encoding; a misspelt
/// encoding is a usage error that writes nothing.
#[test]
fn export_writes_the_encoding_asked_for() {
    let dir = tempfile::tempdir().unwrap();
    let device = Device::flex();
    let checkpoint = root().join("models/pact");
    let (model, meta, _) = train::load_checkpoint(&checkpoint, &device).unwrap();
    let run = |prefix: &str, weights: &[&str]| {
        std::process::Command::new(env!("CARGO_BIN_EXE_pastel-export"))
            .args([
                "export",
                "--checkpoint",
                checkpoint.to_str().unwrap(),
                "--out",
            ])
            .arg(dir.path().join(prefix))
            .args(weights)
            .output()
            .unwrap()
    };
    let listing = || {
        let mut names: Vec<String> = std::fs::read_dir(dir.path())
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        names.sort();
        names
    };
    for (encoding, flag) in [(Encoding::F16, "f16"), (Encoding::Int8, "int8")] {
        let out = run(flag, &["--weights", flag]);
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(out.status.success(), "{stderr}");
        assert!(stderr.contains("the ONNX graphs are f32"), "{stderr}");
        let bytes = std::fs::read(dir.path().join(format!("{flag}.pstw"))).unwrap();
        assert_eq!(bytes, export::weight_file(&model, &meta, encoding).unwrap());
        let aligned = AlignedBytes::new(&bytes);
        assert_eq!(
            Weights::parse(aligned.as_bytes()).unwrap().header().weights,
            encoding
        );
    }
    assert_eq!(
        listing(),
        ["f16.pstw", "int8.pstw"],
        "no ONNX file beside them"
    );
    let out = run("bad", &["--weights", "int4"]);
    assert_eq!(out.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("`int4` is not an encoding: f32, f16 or int8"),
        "{stderr}"
    );
    let out = run("plain", &[]);
    assert!(out.status.success());
    assert_eq!(
        listing(),
        ["f16.pstw", "int8.pstw", "plain.onnx", "plain.pstw"],
        "f32 by default, with its graph (PACT has no spec graph)"
    );
}

#[test]
fn the_weight_file_holds_exactly_the_models_tensors() {
    let device = Device::flex();
    for config in [
        tiny(true, Encoder::Transformer),
        tiny(true, Encoder::Gcn),
        tiny(false, Encoder::Transformer),
        tiny_memory(Encoder::Transformer),
    ] {
        let model = Model::new(&config, &norm(), 3, &device).unwrap();
        let meta = meta(&config, &norm());
        let bytes = export::weight_file(&model, &meta, Encoding::F32).unwrap();
        let w = Weights::parse(&bytes).unwrap();
        let all = export::tensors(&model);
        assert_eq!(w.len(), all.len(), "no tensor left out, none added");
        for (name, (shape, values)) in &all {
            let t = w.tensor(name).unwrap_or_else(|e| panic!("{name}: {e}"));
            let shape: Vec<u32> = shape.iter().map(|&d| d as u32).collect();
            assert_eq!(t.shape(), &shape[..], "{name}");
            assert_eq!(t.values.as_f32(), Some(&values[..]), "{name}");
        }
        assert_eq!(w.header().norm.state_mean, norm().state_mean);
        assert_eq!(w.header().norm.action_scale, norm().action_scale);
    }
}

#[test]
fn every_onnx_node_and_initializer_is_named_and_used() {
    let device = Device::flex();
    for config in [
        tiny(true, Encoder::Transformer),
        tiny_memory(Encoder::Transformer),
    ] {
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
            if config.memory {
                assert!(
                    names.contains("layer1.memory.softmax") || names.contains("memory_key_values")
                );
            }
        }
    }
}

#[test]
fn bad_files_give_clear_errors_from_every_reader() {
    let device = Device::flex();
    let config = tiny(false, Encoder::Transformer);
    let model = Model::new(&config, &norm(), 5, &device).unwrap();
    let meta = meta(&config, &norm());
    let onnx = export::decode_graph(&model, &meta).unwrap().encode_to_vec();
    let native = export::weight_file(&model, &meta, Encoding::F32).unwrap();
    // Truncated.
    let cut = &onnx[..onnx.len() / 2];
    let e = Tract::new(cut, None).unwrap_err().to_string();
    assert!(e.contains("cannot load"), "{e}");
    let e = Ort::new(ort_env(), cut, None).unwrap_err().to_string();
    eprintln!("truncated ONNX file: ort says {e}");
    assert!(e.contains("cannot load"), "{e}");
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
    assert!(
        Ort::new(ort_env(), &future, None).is_err(),
        "ort refuses opset 999"
    );
    // A file of the other kind: the ONNX bytes are not a weight file, and the reverse.
    let e = Weights::parse(&onnx).unwrap_err().to_string();
    assert!(e.contains("not a PASTEL weight file"), "{e}");
    assert!(Tract::new(&native, None).is_err() && Ort::new(ort_env(), &native, None).is_err());
    // A model with a NaN weight is refused by every writer, with the tensor's name.
    let mut broken = Model::new(&config, &norm(), 5, &device).unwrap();
    let nan = Tensor::from_data(TensorData::new(vec![f32::NAN, 0.0], [2]), &device);
    broken.action_head.bias = Some(Param::from_tensor(nan));
    let e = export::decode_graph(&broken, &meta)
        .unwrap_err()
        .to_string();
    assert!(e.contains("action_head.bias") && e.contains("NaN"), "{e}");
    let e = export::weight_file(&broken, &meta, Encoding::F32)
        .unwrap_err()
        .to_string();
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
