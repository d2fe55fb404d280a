//! Optimiser steps per second at the default size (d = 128, 4 layers, 4 heads), batch 64 of the
//! committed dataset, for PASTEL (93 tokens) and PACT (62 tokens), on burn's `flex` backend.
//! Also the cost of one closed-loop evaluation (30 rollouts) and the parameter counts.
//!
//! `cargo bench -p pastel-export --bench train_step [-- STEPS]` (default 10 timed steps after one
//! warm-up step).

use std::time::Instant;

use burn::module::Module;
use burn::tensor::Device;
use pastel_export::data::scenario::Scenario;
use pastel_export::learn::batch;
use pastel_export::learn::evaluate::{self, Options};
use pastel_export::learn::model::{Config, Model, Normalization};
use pastel_export::learn::train::{self, Settings};

fn main() {
    pastel_export::learn::heap::keep_freed_blocks(); // as `pastel-export train` does
    let steps: u64 = std::env::args()
        .skip(1)
        .find_map(|a| a.parse().ok())
        .unwrap_or(10);
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../data/paper-300.safetensors");
    let data = batch::load(&[path.into()]).unwrap();
    let scenario = Scenario::from_toml(&data.scenario_text).unwrap();
    let device = Device::flex().autodiff();
    let n = data.examples.len();
    let indices: Vec<usize> = (0..64).map(|i| i * n / 64).collect();
    let (input, mask) = batch::batch(&data, &indices, &device).unwrap();
    println!(
        "| model | parameters | tokens | steps/s (batch 64) | s / evaluation (3 × 10 rollouts) |"
    );
    println!("|---|---|---|---|---|");
    for config in [Config::default(), Config::pact()] {
        let settings = Settings {
            model: config.clone(),
            ..Settings::default()
        };
        let mut model = Model::new(&config, &Normalization::identity(), 0, &device).unwrap();
        let params = model.num_params() - 12; // less the untrained normalisation
        let mut optim = train::optimizer(&settings);
        let mut k = 0;
        let mut one = |model: Model| {
            k += 1;
            train::step(model, &mut optim, &input, &mask, &settings, 1e-4, k)
                .unwrap()
                .0
        };
        model = one(model); // warm-up
        let started = Instant::now();
        for _ in 0..steps {
            model = one(model);
        }
        let rate = steps as f64 / started.elapsed().as_secs_f64();
        let options = Options {
            n: 10,
            ..Options::default()
        };
        let started = Instant::now();
        evaluate::evaluate(&model, &scenario, &data.spec_names, &options).unwrap();
        println!(
            "| {} | {params} | {} | {rate:.2} | {:.1} |",
            if config.spec { "PASTEL" } else { "PACT" },
            31 * config.tokens_per_step(),
            started.elapsed().as_secs_f64()
        );
    }
}
