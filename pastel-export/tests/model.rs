//! The model: causality, save and load, a training step that learns, resume.

use burn::module::Module;
use burn::store::ModuleRecord;
use burn::tensor::{Device, Tensor, TensorData};
use pastel_export::learn::batch;
use pastel_export::learn::model::{Config, Encoder, Model, Normalization};
use pastel_export::learn::train::{self, Session, Settings};

fn tiny(spec: bool) -> Config {
    Config {
        spec,
        d_model: 16,
        n_layers: 1,
        n_heads: 2,
        encoder_layers: 1,
        dropout: 0.0,
        max_steps: 31,
        max_spec_tokens: 64,
        encoder: Encoder::Transformer,
        memory: false,
        spec_token: true,
        action_modes: 1,
    }
}

/// PASTEL whose head proposes three candidate actions.
fn tiny_modes() -> Config {
    Config {
        action_modes: 3,
        ..tiny_memory()
    }
}

/// PASTEL whose decoder blocks also read the spec memory.
fn tiny_memory() -> Config {
    Config {
        memory: true,
        ..tiny(true)
    }
}

fn paper() -> batch::Data {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../data/paper-300.safetensors");
    batch::load(&[path.into()]).unwrap()
}

fn values(t: Tensor<3>) -> Vec<f32> {
    t.try_into_vec_as::<f32>().unwrap()
}

#[test]
fn changing_a_future_token_changes_no_earlier_output() {
    let data = paper();
    let device = Device::flex();
    let gcn = Config {
        encoder: Encoder::Gcn,
        ..tiny(true)
    };
    for (spec, config) in [
        (true, tiny(true)),
        (false, tiny(false)),
        (true, gcn),
        (true, tiny_memory()),
        (
            true,
            Config {
                spec_token: false,
                ..tiny_memory()
            },
        ),
        (true, tiny_modes()),
        (
            false,
            Config {
                action_modes: 2,
                ..tiny(false)
            },
        ),
    ] {
        let model = Model::new(&config, &Normalization::identity(), 1, &device).unwrap();
        let (input, _) = batch::batch(&data, &[0, 150, 299], &device).unwrap();
        let base = model.forward(&input).unwrap();
        for t in [0usize, 7, 29] {
            let mut changed = input.clone();
            // Perturb a_t and s_{t+1}: the action at s_0..=s_t and the next state at a_0..a_t
            // must not move.
            let mut a = values(input.actions.clone());
            let mut s = values(input.states.clone());
            for b in 0..3 {
                a[(b * 31 + t) * 2] += 3.0;
                s[(b * 31 + t + 1) * 4 + 1] -= 2.0;
            }
            changed.actions = Tensor::from_data(TensorData::new(a, [3, 31, 2]), &device);
            changed.states = Tensor::from_data(TensorData::new(s, [3, 31, 4]), &device);
            let out = model.forward(&changed).unwrap();
            let (a0, a1) = (values(base.action.clone()), values(out.action));
            let (s0, s1) = (values(base.next_state.clone()), values(out.next_state));
            for b in 0..3 {
                for u in 0..31 {
                    let same_a = a0[(b * 31 + u) * 2..][..2] == a1[(b * 31 + u) * 2..][..2];
                    let same_s = s0[(b * 31 + u) * 4..][..4] == s1[(b * 31 + u) * 4..][..4];
                    assert_eq!(same_a, u <= t, "spec {spec} t {t}: action at s_{u}");
                    assert_eq!(same_s, u < t, "spec {spec} t {t}: next state at a_{u}");
                }
            }
        }
    }
}

#[test]
fn the_per_step_spec_token_is_a_switch_that_old_settings_keep_on() {
    let device = Device::flex();
    // A configuration written before the switch existed has the token.
    let mut old = serde_json::to_value(tiny_memory()).unwrap();
    old.as_object_mut().unwrap().remove("spec_token").unwrap();
    let read: Config = serde_json::from_value(old).unwrap();
    assert!(read.spec_token && read.has_spec_token());
    assert_eq!(read.tokens_per_step(), 3);
    // Without it a timestep is two tokens: the cross-attention sees 2 per step.
    let without = Config {
        spec_token: false,
        ..tiny_memory()
    };
    assert_eq!(without.tokens_per_step(), 2);
    let model = Model::new(&without, &Normalization::identity(), 2, &device).unwrap();
    let (input, _) = batch::batch(&paper(), &[0, 1], &device).unwrap();
    let out = model.forward(&input).unwrap();
    assert_eq!(out.cross.unwrap().dims(), [2, 62, 16]);
    assert_eq!(out.action.dims(), [2, 31, 2]);
    // PACT has no spec token to drop.
    let pact = Config {
        spec_token: false,
        ..tiny(false)
    };
    let e = Model::new(&pact, &Normalization::identity(), 2, &device).unwrap_err();
    assert!(e.to_string().contains("spec_token"), "{e}");
}

#[test]
fn with_several_candidate_actions_the_model_acts_on_the_best_scored() {
    let device = Device::flex();
    let model = Model::new(&tiny_modes(), &Normalization::identity(), 4, &device).unwrap();
    let (input, _) = batch::batch(&paper(), &[0, 120, 250], &device).unwrap();
    let out = model.forward(&input).unwrap();
    let (candidates, scores) = out.modes.expect("three candidates");
    assert_eq!(candidates.dims(), [3, 31, 3, 2]);
    assert_eq!(scores.dims(), [3, 31, 3]);
    let (c, p, a) = (
        candidates.try_into_vec_as::<f32>().unwrap(),
        values(scores),
        values(out.action),
    );
    let mut chosen = [0; 3];
    for step in 0..3 * 31 {
        let s = &p[step * 3..][..3];
        let best = (0..3).fold(0, |b, k| if s[k] > s[b] { k } else { b });
        chosen[best] += 1;
        assert_eq!(
            a[step * 2..][..2],
            c[(step * 3 + best) * 2..][..2],
            "step {step}"
        );
    }
    // The steps do not all pick one candidate, so the choice is what was checked.
    assert!(chosen.iter().filter(|&&n| n > 0).count() > 1, "{chosen:?}");
    // One candidate alone is a single regression, with no scores.
    let one = Model::new(&tiny_memory(), &Normalization::identity(), 4, &device).unwrap();
    assert!(one.forward(&input).unwrap().modes.is_none());
    // A configuration written before the field reads as one candidate; 0 and 17 are refused.
    let mut old = serde_json::to_value(tiny_memory()).unwrap();
    old.as_object_mut().unwrap().remove("action_modes").unwrap();
    assert_eq!(
        serde_json::from_value::<Config>(old).unwrap().action_modes,
        1
    );
    for k in [0, 17] {
        let bad = Config {
            action_modes: k,
            ..tiny_memory()
        };
        let e = Model::new(&bad, &Normalization::identity(), 4, &device).unwrap_err();
        assert!(e.to_string().contains("action_modes"), "{k}: {e}");
    }
}

fn settings(spec: bool) -> Settings {
    Settings {
        data: vec![concat!(env!("CARGO_MANIFEST_DIR"), "/../data/paper-300.safetensors").into()],
        model: Config {
            dropout: 0.1,
            ..tiny(spec)
        },
        epochs: 2,
        batch: 64,
        lr: 3e-3,
        eval_n: 1,
        ..Settings::default()
    }
}

#[test]
fn two_optimiser_steps_lower_the_loss_on_a_fixed_batch() {
    let data = paper();
    let device = Device::flex().autodiff();
    let indices: Vec<usize> = (0..300).step_by(10).collect();
    for (spec, encoder, modes) in [
        (true, Encoder::Transformer, 1),
        (false, Encoder::Transformer, 1),
        (true, Encoder::Gcn, 1),
        (true, Encoder::Transformer, 4),
    ] {
        let mut s = settings(spec);
        s.model.dropout = 0.0;
        s.model.encoder = encoder;
        s.model.action_modes = modes;
        let norm = Normalization {
            state_mean: [5.0, 5.0, 0.0, 0.0],
            state_scale: [2.5, 2.5, 0.3, 0.3],
            action_mean: [0.0; 2],
            action_scale: [0.07; 2],
        };
        let mut model = Model::new(&s.model, &norm, 3, &device).unwrap();
        let mut optim = train::optimizer(&s);
        let (input, mask) = batch::batch(&data, &indices, &device).unwrap();
        let mut losses = Vec::new();
        for k in 0..3 {
            let (m, loss) = train::step(model, &mut optim, &input, &mask, &s, 3e-3, k).unwrap();
            model = m;
            losses.push(loss.total);
        }
        assert!(
            losses[2] < losses[1] && losses[1] < losses[0],
            "spec {spec}: {losses:?}"
        );
        // The normalisation is part of the weights but never trained.
        let mean = model.state_mean.val().try_into_vec_as::<f32>().unwrap();
        assert_eq!(mean, norm.state_mean, "spec {spec}");
    }
}

#[test]
fn masked_steps_contribute_no_loss() {
    let data = paper();
    let device = Device::flex();
    let model = Model::new(&tiny(true), &Normalization::identity(), 5, &device).unwrap();
    let (input, _) = batch::batch(&data, &[3, 200], &device).unwrap();
    // Mask steps 10.. of the first trajectory.
    let mut m = vec![1.0_f32; 62];
    m[10..31].fill(0.0);
    let mask = Tensor::<2>::from_data(TensorData::new(m, [2, 31]), &device);
    let loss = |input: &pastel_export::learn::model::Input| {
        let l = model.loss(input, &mask, 0.1).unwrap();
        l.prediction.try_into_scalar::<f32>().unwrap()
    };
    let base = loss(&input);
    // The action at a masked step is a target no one learns; so is the state it leads to
    // (s_{t+1} for masked t >= 10). s_11 is both the target of a masked step and an input to
    // later, masked predictions only.
    let mut changed = input.clone();
    let mut a = values(input.actions.clone());
    a[20 * 2] += 1.0;
    changed.actions = Tensor::from_data(TensorData::new(a, [2, 31, 2]), &device);
    assert_eq!(loss(&changed), base);
    // An unmasked step's target does count.
    let mut a = values(input.actions.clone());
    a[5 * 2] += 1.0;
    changed.actions = Tensor::from_data(TensorData::new(a, [2, 31, 2]), &device);
    assert_ne!(loss(&changed), base);
}

#[test]
fn save_then_load_gives_identical_outputs() {
    let data = paper();
    let device = Device::flex();
    let dir = tempfile::tempdir().unwrap();
    for spec in [true, false] {
        let norm = Normalization {
            state_mean: [4.0, 6.0, 0.1, -0.1],
            state_scale: [2.0, 2.0, 0.3, 0.25],
            action_mean: [0.01, -0.02],
            action_scale: [0.06, 0.07],
        };
        let model = Model::new(&tiny(spec), &norm, 11, &device).unwrap();
        let (input, _) = batch::batch(&data, &[1, 101, 201], &device).unwrap();
        let before = model.forward(&input).unwrap();
        let path = dir.path().join(format!("model-{spec}.bpk"));
        model.save_file(&path).unwrap();
        // Other weights and another normalisation: the file must replace all of them.
        let other = Model::new(&tiny(spec), &Normalization::identity(), 12, &device).unwrap();
        let loaded = other
            .try_load_record(ModuleRecord::load(&path).unwrap())
            .unwrap();
        let after = loaded.forward(&input).unwrap();
        assert_eq!(values(before.action), values(after.action), "spec {spec}");
        assert_eq!(values(before.next_state), values(after.next_state));
    }
}

#[test]
fn a_resumed_run_is_identical_to_an_uninterrupted_one() {
    let device = Device::flex();
    let data = paper();
    let (input, _) = batch::batch(&data, &[0, 77, 154, 231], &device).unwrap();
    for spec in [true, false] {
        let s = settings(spec);
        let whole = tempfile::tempdir().unwrap();
        let session = Session::default();
        let a = train::run(&s, whole.path(), &session).unwrap();
        assert!(a.finished);
        // Interrupted mid-epoch (540 training records of the committed 600: 9 steps an epoch),
        // then twice more, the second time past the end of an epoch.
        let parts = tempfile::tempdir().unwrap();
        let stop = |n| Session {
            max_steps: Some(n),
            ..Session::default()
        };
        let first = train::run(&s, parts.path(), &stop(3)).unwrap();
        assert!(!first.finished);
        assert_eq!((first.meta.step, first.meta.batch_in_epoch), (3, 3));
        let resume = |n| Session {
            resume: true,
            ..stop(n)
        };
        let second = train::run(&Settings::default(), parts.path(), &resume(7)).unwrap();
        assert_eq!((second.meta.step, second.meta.epoch), (10, 1));
        let third = train::run(&Settings::default(), parts.path(), &resume(100)).unwrap();
        assert!(third.finished);
        assert_eq!(third.meta.step, a.meta.step);
        let (ma, meta_a) =
            train::load_model(&train::checkpoint_dir(whole.path()).unwrap(), &device).unwrap();
        let (mb, meta_b) =
            train::load_model(&train::checkpoint_dir(parts.path()).unwrap(), &device).unwrap();
        assert_eq!(meta_a.step, meta_b.step);
        assert_eq!(meta_a.best, meta_b.best, "the same closed-loop evaluations");
        let (oa, ob) = (ma.forward(&input).unwrap(), mb.forward(&input).unwrap());
        assert_eq!(values(oa.action), values(ob.action), "spec {spec}");
        assert_eq!(values(oa.next_state), values(ob.next_state));
        // A run folder that holds a run is not overwritten by a new one.
        assert!(train::run(&s, whole.path(), &session).is_err());
    }
}

#[test]
fn closed_loop_evaluation_is_seeded_and_survives_nan_actions() {
    use burn::module::Param;
    use pastel_export::data::scenario::Scenario;
    use pastel_export::learn::evaluate::{self, Options};
    let data = paper();
    let scenario = Scenario::from_toml(&data.scenario_text).unwrap();
    let device = Device::flex();
    let mut model = Model::new(&tiny(true), &Normalization::identity(), 2, &device).unwrap();
    let options = Options {
        n: 3,
        seed: 9,
        batch: 4, // chunks that cut across specs
        ..Options::default()
    };
    let run =
        |m: &Model, o: &Options| evaluate::evaluate(m, &scenario, &data.spec_names, o).unwrap();
    let report = run(&model, &options);
    assert_eq!(report, run(&model, &options));
    // Nearby seeds draw other initial states (not the same ones in another order).
    for seed in [8, 10, 11] {
        let other = Options {
            seed,
            ..options.clone()
        };
        assert_ne!(run(&model, &other), report, "seed {seed}");
    }
    assert_eq!(report.specs.len(), 3);
    for s in &report.specs {
        assert_eq!((s.n, s.steps, s.samples, s.non_finite), (3, 90, 93, 0));
        assert!(s.mean_robustness.is_finite());
    }
    let random = Options {
        layout: evaluate::Layouts::Random,
        ..options.clone()
    };
    assert_ne!(run(&model, &random), report);
    // `Fixed` gives a randomised-layout scenario its `[regions]` boxes back.
    let mut randomised = scenario.clone();
    randomised.layout = Some(pastel_export::data::layout::LayoutConfig::default());
    let fixed = Options {
        layout: evaluate::Layouts::Fixed,
        ..options.clone()
    };
    let on =
        |s: &Scenario, o: &Options| evaluate::evaluate(&model, s, &data.spec_names, o).unwrap();
    assert_eq!(on(&randomised, &fixed), report);
    assert_ne!(
        on(&randomised, &options),
        report,
        "the scenario's own layouts are random"
    );
    // A model that outputs NaN: every rollout fails, nothing panics.
    model.action_head.bias = Some(Param::from_tensor(Tensor::from_data(
        TensorData::new(vec![f32::NAN, 0.0], [2]),
        &device,
    )));
    let report = run(&model, &options);
    for s in &report.specs {
        assert_eq!((s.non_finite, s.satisfied), (3, 0), "{s:?}");
    }
}

#[test]
fn a_mask_tensor_in_the_dataset_weights_the_steps() {
    // The committed file's own masks: experts learn every step, a recovery only the steps
    // after its perturbed one.
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../data/paper-300.safetensors");
    let file = pastel_export::data::dataset::read_file(std::path::Path::new(path)).unwrap();
    let data = batch::load(&[path.into()]).unwrap();
    assert_eq!(data.examples.len(), 600);
    for (example, record) in data.examples.iter().zip(&file.records) {
        let expected: Vec<f32> = record
            .mask()
            .iter()
            .map(|&m| f32::from(u8::from(m)))
            .collect();
        assert_eq!(example.mask, expected);
    }
    assert!(file.records.iter().any(|r| r.perturbed.is_some()));
    assert_eq!(
        data.specs.len(),
        3,
        "one token matrix per distinct spec text"
    );
}

#[test]
fn padding_changes_no_spec_embedding() {
    // A spec encoded alone and beside a longer one (so padded) gives the same embedding, for
    // both encoders.
    let data = paper();
    let device = Device::flex();
    let (long, short) = (&data.specs[0], &data.specs[2]);
    assert!(long.len() > short.len());
    for encoder in [Encoder::Transformer, Encoder::Gcn] {
        let config = Config {
            encoder,
            ..tiny(true)
        };
        let model = Model::new(&config, &Normalization::identity(), 8, &device).unwrap();
        let embed = |specs: &[&batch::SpecTokens]| {
            model
                .encode_spec(&batch::spec_tensors(specs, &device))
                .unwrap()
                .embedding
                .try_into_vec_as::<f32>()
                .unwrap()
        };
        let alone = embed(&[short]);
        let padded = embed(&[long, short]);
        let d = alone.len();
        for (a, b) in alone.iter().zip(&padded[d..]) {
            assert!((a - b).abs() < 1e-5, "{encoder:?}: {a} vs {b}");
        }
        assert_ne!(
            alone,
            padded[..d],
            "{encoder:?}: another spec, another embedding"
        );
    }
}

/// The spec memory's padding rows are masked: a sequence decoded beside a longer spec (so its
/// memory is padded) gets the actions it gets alone; and the memory is read: another spec,
/// other actions.
#[test]
fn padding_changes_no_output_of_a_model_with_a_spec_memory() {
    let data = paper();
    let device = Device::flex();
    let model = Model::new(&tiny_memory(), &Normalization::identity(), 5, &device).unwrap();
    let (long, short) = (&data.specs[0], &data.specs[2]);
    let (input, _) = batch::batch(&data, &[299], &device).unwrap();
    let actions = |specs: &[&batch::SpecTokens]| {
        let b = specs.len();
        let repeat = |t: Tensor<3>| Tensor::cat(vec![t; b], 0);
        let out = model
            .decode(
                &repeat(input.states.clone()),
                &repeat(input.actions.clone()),
                model.encode_spec(&batch::spec_tensors(specs, &device)),
            )
            .unwrap();
        values(out.action)
    };
    let alone = actions(&[short]);
    let padded = actions(&[long, short]);
    let n = alone.len();
    for (a, b) in alone.iter().zip(&padded[n..]) {
        assert!((a - b).abs() < 1e-5, "{a} vs {b}");
    }
    assert!(
        alone
            .iter()
            .zip(&padded[..n])
            .any(|(a, b)| (a - b).abs() > 1e-4),
        "another spec, other actions"
    );
}

#[test]
fn per_spec_trains_on_the_first_trajectories_of_each_spec() {
    // 10 per spec of the committed 100, with their recoveries: 60 records, 54 after the
    // held-out tenth, 7 steps of 8.
    let s = Settings {
        epochs: 1,
        batch: 8,
        eval_n: 0,
        per_spec: Some(10),
        ..settings(false)
    };
    let dir = tempfile::tempdir().unwrap();
    let run = train::run(&s, dir.path(), &Session::default()).unwrap();
    assert_eq!(run.meta.step, 7);
    let bad = Settings {
        per_spec: Some(0),
        ..s
    };
    let other = tempfile::tempdir().unwrap();
    assert!(train::run(&bad, other.path(), &Session::default()).is_err());
}

/// A family dataset of `families` (as `scenarios/families.toml` otherwise), two experts each.
fn family_file(dir: &std::path::Path, families: &[&str], seed: u64) -> std::path::PathBuf {
    family_file_with(dir, families, seed, |text| text)
}

/// [`family_file`] with `edit` applied to the scenario text.
fn family_file_with(
    dir: &std::path::Path,
    families: &[&str],
    seed: u64,
    edit: impl Fn(String) -> String,
) -> std::path::PathBuf {
    use pastel_export::data::dataset;
    use pastel_export::data::scenario::Scenario;
    let text = include_str!("../../scenarios/families.toml");
    let (from, to) = (
        text.find("train = [").unwrap(),
        text.find("held_out").unwrap(),
    );
    let list: Vec<String> = families.iter().map(|f| format!("{f:?}")).collect();
    let text = edit(format!(
        "{}train = [{}]\n{}",
        &text[..from],
        list.join(", "),
        &text[to..]
    ));
    let out = dir.join(format!("{}-{seed}.safetensors", families.join("+")));
    let scenario = Scenario::from_toml(&text).unwrap();
    dataset::generate(
        &scenario,
        &text,
        &dataset::Config::new(2, seed),
        &out,
        |_, _| {},
    )
    .unwrap();
    out
}

/// The spec name of each example, in order.
fn example_names(data: &batch::Data) -> Vec<&str> {
    data.examples
        .iter()
        .map(|e| data.spec_names[e.spec_name].as_str())
        .collect()
}

#[test]
fn a_later_file_may_weight_the_earlier_specs_or_add_its_own() {
    let dir = tempfile::tempdir().unwrap();
    let both = family_file(dir.path(), &["reach", "sequence"], 1);
    let sequence = family_file(dir.path(), &["sequence"], 2);
    let until = family_file(dir.path(), &["until"], 3);
    let data = batch::load(&[both.clone(), sequence.clone()]).unwrap();
    assert_eq!(data.spec_names, ["reach", "sequence"]);
    // The first file's records in its order (reach, then sequence), then the later file's,
    // filed under the first file's index of "sequence", each with its own spec text.
    assert_eq!(
        example_names(&data),
        [
            "reach", "reach", "sequence", "sequence", "sequence", "sequence"
        ]
    );
    assert_eq!(data.specs.len(), 6, "every record has its own boxes");
    // A later file's own specs are named after the earlier files', in its order.
    let data = batch::load(&[sequence.clone(), both.clone(), until]).unwrap();
    assert_eq!(data.spec_names, ["sequence", "reach", "until"]);
    assert_eq!(
        example_names(&data),
        [
            "sequence", "sequence", "reach", "reach", "sequence", "sequence", "until", "until"
        ]
    );
    // Another robot is refused, naming the dynamics.
    let faster = family_file_with(dir.path(), &["reach"], 4, |text| {
        text.replace("max_speed = 1.0", "max_speed = 1.5")
    });
    let err = batch::load(&[both, faster]).unwrap_err().to_string();
    assert!(
        err.contains("dynamics") && err.contains("the same robot"),
        "{err}"
    );
}

#[test]
fn a_run_on_families_and_the_papers_specs_evaluates_the_first_files_scenario() {
    // Task families first (their scenario is the run's), the paper's three specs after them:
    // the model trains on all five, and the closed-loop evaluation rolls out the families
    // trained on and the held-out one, which the families' scenario draws.
    let dir = tempfile::tempdir().unwrap();
    let families = family_file(dir.path(), &["reach", "sequence"], 5);
    let s = Settings {
        data: vec![
            families,
            concat!(env!("CARGO_MANIFEST_DIR"), "/../data/paper-300.safetensors").into(),
        ],
        epochs: 1,
        batch: 8,
        eval_n: 1,
        per_spec: Some(2),
        ..settings(true)
    };
    let out = dir.path().join("run");
    let run = train::run(&s, &out, &Session::default()).unwrap();
    assert_eq!(
        run.meta.spec_names,
        ["reach", "sequence", "phi1", "phi2", "phi3"]
    );
    let report = run.report.expect("evaluated after the epoch");
    let evaluated: Vec<&str> = report.specs.iter().map(|r| r.name.as_str()).collect();
    assert_eq!(evaluated, ["reach", "sequence", "any-order"]);
    let log = std::fs::read_to_string(out.join("log.csv")).unwrap();
    let header = log.lines().next().unwrap();
    assert!(header.contains("sat_sequence,") && header.contains("sat_any-order,"));
    assert!(!header.contains("phi1"), "{header}");
    // The checkpoint evaluates in the same scenario, as the evaluate command does.
    let latest = std::fs::read_to_string(out.join("latest")).unwrap();
    let scenario = pastel_export::data::scenario::Scenario::from_toml(
        &std::fs::read_to_string(out.join(latest.trim()).join("scenario.toml")).unwrap(),
    )
    .unwrap();
    assert_eq!(
        scenario.with_held_out(&run.meta.spec_names),
        ["reach", "sequence", "any-order"]
    );
}
