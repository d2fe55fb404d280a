//! DAgger: a round labels the policy's own prefixes with verified expert continuations, and a
//! run with rounds resumes exactly.

use burn::tensor::{Device, Tensor, TensorData};
use pastel_export::data::dataset;
use pastel_export::data::scenario::{CHANNELS, Scenario};
use pastel_export::learn::batch;
use pastel_export::learn::dagger::{self, Dagger};
use pastel_export::learn::model::{Config, Model, Normalization};
use pastel_export::learn::train::{self, Session, Settings};
use pastel_stl::{Trace, robustness};

const PAPER: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../data/paper-300.safetensors");

fn tiny() -> Config {
    Config {
        d_model: 16,
        n_layers: 1,
        n_heads: 2,
        encoder_layers: 1,
        dropout: 0.0,
        ..Config::default()
    }
}

fn norm() -> Normalization {
    Normalization {
        state_mean: [5.0, 5.0, 0.0, 0.0],
        state_scale: [2.5, 2.5, 0.3, 0.3],
        action_mean: [0.0; 2],
        action_scale: [0.1; 2],
    }
}

#[test]
fn a_round_labels_the_policys_own_prefix_with_a_verified_continuation() {
    let data = batch::load(&[PAPER.into()]).unwrap();
    let scenario = Scenario::from_toml(&data.scenario_text).unwrap();
    let device = Device::flex();
    let model = Model::new(&tiny(), &norm(), 4, &device).unwrap();
    let settings = Dagger {
        rounds: 1,
        rollouts: 3,
        labels: 2,
        ..Dagger::default()
    };
    let run = || {
        dagger::round(
            &model,
            &data.scenario_text,
            &data.spec_names,
            &settings,
            7,
            0,
        )
    };
    let (labels, stats) = run().unwrap();
    assert_eq!(stats.rollouts, 9);
    assert_eq!(stats.asked + stats.out_of_bounds, 18);
    let failed = stats.failed.infeasible + stats.failed.capped + stats.failed.rejected;
    assert_eq!(stats.kept as u64 + failed, stats.asked as u64);
    assert_eq!(labels.records.len(), stats.kept);
    assert!(stats.kept > 0, "{stats:?}");
    let (again, _) = run().unwrap();
    assert_eq!(
        again.records, labels.records,
        "a round is a function of its seed"
    );

    let u_max = scenario.dynamics.max_accel;
    let margin = scenario.recovery.min_robustness;
    // The data's margin first: the labels kept only at the recoveries' margin are counted.
    let mut at_expert_margin = 0;
    for record in &labels.records {
        let t = &record.trajectory;
        let k = record.perturbed.unwrap() + 1;
        // The mask: the expert's steps are k.., the policy's before.
        let mask = record.mask();
        assert!(mask.iter().enumerate().all(|(s, &m)| m == (s >= k)));
        // The prefix is what the policy did: its action at s_t for every t < k (clipped).
        let states: Vec<f32> = t.states.iter().flatten().map(|&v| v as f32).collect();
        let actions: Vec<f32> = t.actions.iter().flatten().map(|&v| v as f32).collect();
        let (s, a) = (
            Tensor::<3>::from_data(TensorData::new(states, [1, 31, 4]), &device),
            Tensor::<3>::from_data(TensorData::new(actions, [1, 31, 2]), &device),
        );
        let tokens = batch::spec_tokens(
            &scenario,
            &scenario.formula(&data.spec_names[record.spec]).unwrap(),
        )
        .unwrap();
        let spec = batch::spec_tensors(&[&tokens], &device);
        let out = model.decode(&s, &a, model.encode_spec(&spec)).unwrap();
        let u = model
            .denormalize_actions(out.action)
            .try_into_vec_as::<f32>()
            .unwrap();
        // To float rounding, not bit for bit: the round decodes its rollouts as one batch and
        // this a batch of one, and burn's kernels pick their paths by shape and by the CPU's
        // vector units (seen here: 6 f32 ulps apart at step 2 on one machine, equal on another).
        for step in 0..k {
            for c in 0..2 {
                let policy = f64::from(u[step * 2 + c]).clamp(-u_max, u_max);
                let diff = (t.actions[step][c] - policy).abs();
                assert!(
                    diff <= 1e-6,
                    "step {step} of a label at {k}: {} against {policy} (|Δ| {diff:e})",
                    t.actions[step][c]
                );
            }
        }
        // The whole trajectory follows the dynamics and satisfies the spec with the margin.
        for step in 0..30 {
            assert_eq!(
                t.states[step + 1],
                scenario.dynamics.step(t.states[step], t.actions[step])
            );
        }
        let signal = t.signal();
        let trace = Trace::new(&signal, CHANNELS.len()).unwrap();
        let formula = scenario.formula(&data.spec_names[record.spec]).unwrap();
        let rho = robustness::evaluate_vec(&formula, &trace).unwrap()[0];
        assert!(rho >= margin - 1e-6 && rho == t.robustness, "ρ = {rho}");
        at_expert_margin += usize::from(rho >= scenario.expert.min_robustness - 1e-6);
    }
    assert!(scenario.expert.min_robustness > margin);
    assert!(
        at_expert_margin >= stats.kept - stats.at_fallback,
        "{at_expert_margin} labels at the expert's margin, {stats:?}"
    );

    // The written file reads back: the same records, rounded to f32, and batch loads it.
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("labels.safetensors");
    dataset::write(&path, &labels).unwrap();
    let back = dataset::read_file(&path).unwrap();
    assert_eq!(back.records.len(), labels.records.len());
    for (a, b) in back.records.iter().zip(&labels.records) {
        assert_eq!(
            (a.spec, a.index, a.perturbed),
            (b.spec, b.index, b.perturbed)
        );
        assert_eq!(a.mask(), b.mask());
        let first = |r: &dataset::Record| r.trajectory.states[1][0];
        assert_eq!(first(a), f64::from(first(b) as f32));
    }
    let loaded = batch::load(&[PAPER.into(), path]).unwrap();
    assert_eq!(loaded.examples.len(), 600 + labels.records.len());
}

#[test]
fn a_run_with_dagger_rounds_resumes_exactly() {
    let settings = Settings {
        data: vec![PAPER.into()],
        model: tiny(),
        epochs: 3,
        batch: 128,
        lr: 3e-3,
        eval_n: 1,
        dagger: Dagger {
            rounds: 2,
            rollouts: 2,
            labels: 2,
            ..Dagger::default()
        },
        ..Settings::default()
    };
    let whole = tempfile::tempdir().unwrap();
    let a = train::run(&settings, whole.path(), &Session::default()).unwrap();
    assert!(a.finished);
    assert_eq!(a.meta.dagger_rounds, 2);
    let labels: Vec<usize> = (0..2)
        .map(|r| {
            dataset::read_file(&train::dagger_path(whole.path(), r))
                .unwrap()
                .records
                .len()
        })
        .collect();
    // 540 training records of the committed 600 make 5 steps an epoch at batch 128; the
    // labels of round 1 (after epoch 1) lengthen epoch 2 by whatever they need.
    let extra_2 = (540 + labels[0]).div_ceil(128) - 5;
    let extra_3 = (540 + labels[0] + labels[1]).div_ceil(128) - 5;
    assert_eq!(a.meta.step as usize, 15 + extra_2 + extra_3);

    // Interrupted just after the first round (step 5 ends epoch 1), then resumed to the end.
    let parts = tempfile::tempdir().unwrap();
    let first = train::run(
        &settings,
        parts.path(),
        &Session {
            max_steps: Some(6),
            ..Session::default()
        },
    )
    .unwrap();
    assert_eq!((first.meta.step, first.meta.dagger_rounds), (6, 1));
    let rest = train::run(
        &Settings::default(),
        parts.path(),
        &Session {
            resume: true,
            ..Session::default()
        },
    )
    .unwrap();
    assert!(rest.finished);
    assert_eq!(rest.meta.step, a.meta.step);
    let device = Device::flex();
    let (ma, _) =
        train::load_model(&train::checkpoint_dir(whole.path()).unwrap(), &device).unwrap();
    let (mb, _) =
        train::load_model(&train::checkpoint_dir(parts.path()).unwrap(), &device).unwrap();
    let data = batch::load(&[PAPER.into()]).unwrap();
    let (input, _) = batch::batch(&data, &[0, 300], &device).unwrap();
    let values = |m: &Model| {
        m.forward(&input)
            .unwrap()
            .action
            .try_into_vec_as::<f32>()
            .unwrap()
    };
    assert_eq!(values(&ma), values(&mb));
    for r in 0..2 {
        let read = |dir: &std::path::Path| {
            dataset::read_file(&train::dagger_path(dir, r))
                .unwrap()
                .records
        };
        assert_eq!(read(whole.path()), read(parts.path()), "round {r}");
    }
}
