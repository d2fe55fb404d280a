//! The property the `scenario` fuzz target checks, shared with the corpus-replay test
//! (`pastel-export/tests/fuzz_scenario.rs`) so that CI exercises it on stable.
//!
//! Any input: loading returns an error or a scenario (never panics, hangs, or allocates
//! without bound). A scenario that loads keeps its promises: layouts are drawn or refused
//! with an error, initial states exist and lie inside the workspace and outside every box,
//! and every spec, written with a drawn layout, parses and compiles from a drawn state.

use pastel_export::data::micp;
use pastel_export::data::scenario::Scenario;
use rand::SeedableRng;

pub fn load(data: &[u8]) {
    let Ok(text) = core::str::from_utf8(data) else {
        return;
    };
    let Ok(scenario) = Scenario::from_toml(text) else {
        return;
    };
    let w = scenario.dynamics.workspace;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(data.len() as u64);
    for _ in 0..3 {
        // A layout may not fit (that is an error, not a broken promise).
        let Ok(layout) = scenario.draw_layout(&mut rng) else {
            continue;
        };
        let x0 = match scenario.sample_initial_in(&layout, &mut rng) {
            Ok(x0) => x0,
            Err(e) => panic!("a scenario that loads has initial states: {e}"),
        };
        assert!(w.contains(x0[0], x0[1]), "{x0:?} outside the workspace");
        assert!(
            !layout.values().any(|r| r.contains(x0[0], x0[1])),
            "{x0:?} inside a box"
        );
        for name in scenario.specs.keys() {
            let phi = match scenario.formula_in(name, &layout) {
                Ok(phi) => phi,
                Err(e) => panic!("spec {name} loaded but does not parse with a drawn layout: {e}"),
            };
            if let Err(e) =
                micp::encode(&phi, &scenario.dynamics, x0, scenario.expert.min_robustness)
            {
                panic!("spec {name} loaded but does not compile from {x0:?}: {e}");
            }
        }
    }
}
