//! The model: causality, save and load, a training step that learns, resume.

use burn::tensor::{Device, Tensor, TensorData};
use pastel_export::batch;
use pastel_export::model::{Config, Model, Normalization};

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
    for spec in [true, false] {
        let model = Model::new(&tiny(spec), &Normalization::identity(), 1, &device).unwrap();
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
