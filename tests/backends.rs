//! `pastel-rt`'s three policy backends on the committed models: the native decoder over
//! `models/NAME.pstw`, tract and ONNX Runtime over `models/NAME.onnx` (and `NAME-spec.onnx`).
//! The same closed-loop rollout through the paper's dynamics, within 1e-4 at every step; and
//! every bad input a clear error that changes nothing.
//!
//! ONNX Runtime is loaded from the PyPI wheel `.ci/run` installs into `.ort/` (or from
//! `ORT_DYLIB_PATH`).

use std::path::PathBuf;

use pastel_export::data::scenario::{Scenario, ScenarioSpec};
use pastel_rt::dynamics::DoubleIntegrator;
use pastel_rt::policy::ort::Ort;
use pastel_rt::policy::tract::Tract;
use pastel_rt::policy::{
    Backend, Native, NativeError, OnnxError, Planner, Policy, PolicyError, SpecTokens,
};
use pastel_rt::rollout::rollout;
use pastel_rt::weights::{AlignedBytes, Weights};
use pastel_rt::{KvCache, LoadSpecError};

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn read(name: &str) -> Vec<u8> {
    let path = root().join("models").join(name);
    std::fs::read(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

fn scenario() -> Scenario {
    Scenario::load(&root().join("scenarios/paper.toml")).unwrap()
}

fn ort_env() -> &'static pastel_rt::policy::ort::Environment {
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

/// The spec `name` of the paper's scenario, as the runtime reads it.
fn spec(s: &Scenario, name: &str) -> ScenarioSpec {
    s.spec(name).unwrap()
}

/// A rollout's executed trajectory.
struct Run {
    states: Vec<[f64; 4]>,
    actions: Vec<[f64; 2]>,
}

fn run<P: Policy>(
    policy: &mut P,
    robot: &DoubleIntegrator,
    spec: &ScenarioSpec,
    x0: [f64; 4],
) -> Run
where
    P::Error: std::fmt::Debug,
{
    let mut states = vec![[0.0; 4]; 31];
    let mut actions = vec![[0.0; 2]; 30];
    rollout(policy, robot, spec, x0, &mut states, &mut actions).unwrap();
    Run { states, actions }
}

/// Largest |Δ| at any step between two runs.
fn max_diff(a: &Run, b: &Run) -> f64 {
    let s = a.states.iter().flatten().zip(b.states.iter().flatten());
    let u = a.actions.iter().flatten().zip(b.actions.iter().flatten());
    s.chain(u).map(|(x, y)| (x - y).abs()).fold(0.0, f64::max)
}

fn backends_agree(name: &str) {
    let pastel = name == "pastel";
    let s = scenario();
    let robot = s.dynamics.system().unwrap();
    let horizon = s.dynamics.horizon;
    let file = AlignedBytes::new(&read(&format!("{name}.pstw")));
    let weights = Weights::parse(file.as_bytes()).unwrap();
    let mut storage = vec![0.0_f32; KvCache::required_len(weights.header())];
    let mut native =
        Planner::new(Native::new(weights, &mut storage).unwrap(), &robot, horizon).unwrap();
    let decode = read(&format!("{name}.onnx"));
    let encoder = pastel.then(|| read(&format!("{name}-spec.onnx")));
    let mut tract = Planner::new(
        Tract::new(&decode, encoder.as_deref()).unwrap(),
        &robot,
        horizon,
    )
    .unwrap();
    let mut ort = Planner::new(
        Ort::new(ort_env(), &decode, encoder.as_deref()).unwrap(),
        &robot,
        horizon,
    )
    .unwrap();
    let mut rng = <rand_chacha::ChaCha8Rng as rand::SeedableRng>::seed_from_u64(11);
    let mut worst = 0.0_f64;
    for phi in ["phi1", "phi2", "phi3"] {
        let tokens = spec(&s, phi);
        for _ in 0..2 {
            let x0 = s.sample_initial(&mut rng).unwrap();
            let a = run(&mut native, &robot, &tokens, x0);
            let b = run(&mut tract, &robot, &tokens, x0);
            let c = run(&mut ort, &robot, &tokens, x0);
            if pastel {
                // The spec embeddings: on board against each runtime's spec encoder graph.
                let e = tract.backend().spec_embedding().unwrap();
                let f = ort.backend().spec_embedding().unwrap();
                let g = native.backend().spec_embedding().unwrap();
                let de = e
                    .iter()
                    .zip(g)
                    .map(|(x, y)| (x - y).abs())
                    .fold(0.0, f32::max);
                let df = f
                    .iter()
                    .zip(g)
                    .map(|(x, y)| (x - y).abs())
                    .fold(0.0, f32::max);
                assert!(
                    de <= 1e-5 && df <= 1e-5,
                    "{phi}: embeddings differ by {de}, {df}"
                );
            }
            let (ab, ac) = (max_diff(&a, &b), max_diff(&a, &c));
            assert!(
                ab <= 1e-4 && ac <= 1e-4,
                "{name} {phi} from {x0:?}: native vs tract {ab:e}, vs ort {ac:e}"
            );
            worst = worst.max(ab).max(ac);
            // A rollout moves: the planner is not stuck at its start.
            assert!(a.actions.iter().any(|u| u != &[0.0, 0.0]));
        }
    }
    println!("{name}: the three backends agree within {worst:.2e} over 6 rollouts of 30 steps");
}

#[test]
fn pastel_rolls_out_the_same_through_native_tract_and_ort() {
    backends_agree("pastel");
}

#[test]
fn pact_rolls_out_the_same_through_native_tract_and_ort() {
    backends_agree("pact");
}

/// The native planner of the committed PASTEL, over `storage`.
fn native_pastel<'a>(file: &'a AlignedBytes, storage: &'a mut Vec<f32>) -> Planner<Native<'a, 'a>> {
    let s = scenario();
    let weights = Weights::parse(file.as_bytes()).unwrap();
    storage.resize(KvCache::required_len(weights.header()), 0.0);
    let robot = s.dynamics.system().unwrap();
    Planner::new(
        Native::new(weights, storage).unwrap(),
        &robot,
        s.dynamics.horizon,
    )
    .unwrap()
}

#[test]
fn bad_calls_are_clear_errors_that_change_nothing() {
    let s = scenario();
    let file = AlignedBytes::new(&read("pastel.pstw"));
    let mut storage = Vec::new();
    let mut p = native_pastel(&file, &mut storage);
    let x = [1.0, 1.0, 0.0, 0.0];
    assert_eq!(p.act(x), Err(PolicyError::NoEpisode));
    assert_eq!(p.executed([0.0, 0.0]), Err(PolicyError::NothingToExecute));
    p.reset(&spec(&s, "phi2")).unwrap();
    // A NaN or infinite state is refused; the next act is as if it never happened.
    for bad in [f32::NAN, f32::INFINITY, f32::NEG_INFINITY] {
        assert_eq!(
            p.act([bad, 1.0, 0.0, 0.0]),
            Err(PolicyError::NonFiniteState)
        );
    }
    let first = p.act(x).unwrap();
    assert_eq!(
        p.executed([f32::NAN, 0.0]),
        Err(PolicyError::NonFiniteAction)
    );
    p.executed([0.5, 0.5]).unwrap();
    let second = p.act([1.0, 1.0, 0.5, 0.5]).unwrap();
    // The same two steps from a fresh episode: bit for bit.
    p.reset(&spec(&s, "phi2")).unwrap();
    assert_eq!(p.act(x).unwrap(), first);
    p.executed([0.5, 0.5]).unwrap();
    assert_eq!(p.act([1.0, 1.0, 0.5, 0.5]).unwrap(), second);
    // 31 timesteps fill the model; the 32nd is refused, and a reset starts over.
    for _ in 2..31 {
        p.act(x).unwrap();
    }
    let full = p.act(x).unwrap_err();
    assert_eq!(full, PolicyError::EpisodeFull { steps: 31 });
    assert!(full.to_string().contains("reset"), "{full}");
    p.reset(&spec(&s, "phi2")).unwrap();
    assert_eq!(p.act(x).unwrap(), first);
    // Without `executed`, the planner assumes its own action was executed.
    let own = p.act([1.0, 1.0, 0.5, 0.5]).unwrap();
    p.reset(&spec(&s, "phi2")).unwrap();
    p.act(x).unwrap();
    p.executed(first).unwrap();
    assert_eq!(p.act([1.0, 1.0, 0.5, 0.5]).unwrap(), own);
}

#[test]
fn specs_the_model_cannot_read_are_refused_before_the_sequence_changes() {
    let s = scenario();
    let file = AlignedBytes::new(&read("pastel.pstw"));
    let mut storage = Vec::new();
    let mut p = native_pastel(&file, &mut storage);
    p.reset(&spec(&s, "phi1")).unwrap();
    let x = [1.0, 1.0, 0.0, 0.0];
    let first = p.act(x).unwrap();
    // A spec whose numbers overflow when normalised, refused before anything is written:
    // the episode goes on as before.
    let huge: pastel_stl::Formula =
        pastel_stl::Formula::parse("F[0,5] x >= 1e308", &pastel_rt::policy::CHANNEL_NAMES).unwrap();
    let huge = SpecTokens::encode(&huge).unwrap();
    let err = p.backend_mut().start(&huge, &scale(&s)).unwrap_err();
    assert!(
        matches!(err, NativeError::Spec(LoadSpecError::Encode(_))),
        "{err:?}"
    );
    assert!(!err.to_string().is_empty());
    p.reset(&spec(&s, "phi1")).unwrap();
    assert_eq!(p.act(x).unwrap(), first);
    // Too long for the tokenizer: an error where the tokens are made.
    let long = (0..80)
        .map(|i| format!("x >= {i}"))
        .collect::<Vec<_>>()
        .join(" | ");
    let long: pastel_stl::Formula<512> =
        pastel_stl::Formula::parse(&long, &pastel_rt::policy::CHANNEL_NAMES).unwrap();
    assert!(SpecTokens::encode(&long).is_err());
    let err = pastel_rt::spec::Spec::from_formula(long, 30).unwrap_err();
    assert!(
        matches!(err, pastel_rt::spec::SpecError::Tokens(_)),
        "{err:?}"
    );
}

fn scale(s: &Scenario) -> pastel_stl::tokens::Scale<6> {
    let b = s.dynamics.channel_bounds();
    pastel_stl::tokens::Scale::new(s.dynamics.horizon, b.map(|b| b.0), b.map(|b| b.1)).unwrap()
}

#[test]
fn files_of_the_wrong_kind_are_refused_by_every_backend() {
    // PASTEL's decode step without its spec encoder, the spec encoder as a decode step, and
    // bytes that are not ONNX.
    let (decode, encoder) = (read("pastel.onnx"), read("pastel-spec.onnx"));
    let junk = b"not an onnx file".to_vec();
    for (what, d, e) in [
        ("no spec encoder", &decode, None),
        ("encoder as decode", &encoder, None),
        ("junk", &junk, None),
        ("junk encoder", &decode, Some(&junk)),
    ] {
        let t = Tract::new(d, e.map(|v| v.as_slice())).unwrap_err();
        let o = Ort::new(ort_env(), d, e.map(|v| v.as_slice())).unwrap_err();
        for err in [&t, &o] {
            assert!(!err.to_string().is_empty(), "{what}");
            assert!(
                matches!(
                    err,
                    OnnxError::NoSpec | OnnxError::Graph(_) | OnnxError::Load(_)
                ),
                "{what}: {err:?}"
            );
        }
    }
    // A PACT weight file with a cache sized for PASTEL.
    let pact = AlignedBytes::new(&read("pact.pstw"));
    let pastel = AlignedBytes::new(&read("pastel.pstw"));
    let w = Weights::parse(pact.as_bytes()).unwrap();
    let len = KvCache::required_len(Weights::parse(pastel.as_bytes()).unwrap().header());
    let mut storage = vec![0.0_f32; len];
    assert!(matches!(
        Native::new(w, &mut storage),
        Err(NativeError::Cache(_))
    ));
}
