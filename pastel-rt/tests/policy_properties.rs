//! Hostile call sequences against the native planner (the microcontroller check's tiny
//! PASTEL, so that thousands of episodes run fast): any mix of `reset`, `act` and `executed`
//! with any values, NaN, infinities and huge numbers included, ends in a result or an error,
//! never a panic; and every refused call changes nothing: replaying only the accepted calls on
//! a fresh planner gives the same outputs, bit for bit.

use pastel_rt::dynamics::DoubleIntegrator;
use pastel_rt::policy::{Native, Planner, Policy};
use pastel_rt::spec::Spec;
use pastel_rt::weights::{AlignedBytes, Weights};
use pastel_rt::{KvCache, Prediction};
use proptest::prelude::*;

const TINY: &[u8] = include_bytes!("../../mcu-check/tiny-rollout.pstw");

const SPECS: [&str; 3] = [
    "F[0,10] (x >= 7 & y >= 7) & G !(x >= 4 & x <= 6 & y >= 4 & y <= 6)",
    "G[0,5] vx <= 0.5",
    "(x > 1 U[2,9] y < 3) | F[0,30] ux >= 0.1",
];

#[derive(Clone, Debug)]
enum Call {
    Reset(usize),
    Act([f32; 4]),
    Executed([f32; 2]),
}

/// Mostly ordinary numbers, sometimes the extremes.
fn value() -> impl Strategy<Value = f32> {
    prop_oneof![
        8 => -12.0_f32..12.0,
        1 => Just(f32::NAN),
        1 => Just(f32::INFINITY),
        1 => Just(f32::NEG_INFINITY),
        1 => Just(f32::MAX),
        1 => Just(-0.0_f32),
    ]
}

fn call() -> impl Strategy<Value = Call> {
    prop_oneof![
        1 => (0..SPECS.len()).prop_map(Call::Reset),
        6 => [value(), value(), value(), value()].prop_map(Call::Act),
        4 => [value(), value()].prop_map(Call::Executed),
    ]
}

/// What a call returned: an action, nothing, or an error (its text).
#[derive(Debug, PartialEq)]
enum Out {
    Action([u32; 2]),
    Done,
    Refused(String),
}

fn apply<P: Policy>(p: &mut P, specs: &[Spec], call: &Call) -> Out {
    let out = match call {
        Call::Reset(i) => p.reset(&specs[*i]).map(|()| Out::Done),
        Call::Act(s) => p.act(*s).map(|a| Out::Action(a.map(f32::to_bits))),
        Call::Executed(a) => p.executed(*a).map(|()| Out::Done),
    };
    out.unwrap_or_else(|e| Out::Refused(e.to_string()))
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 2_000, ..ProptestConfig::default() })]

    #[test]
    fn refused_calls_change_nothing(calls in proptest::collection::vec(call(), 1..120)) {
        let file = AlignedBytes::new(TINY);
        let weights = Weights::parse(file.as_bytes()).unwrap();
        let robot = DoubleIntegrator::double_integrator([0.0, 10.0, 0.0, 10.0], 1.0, 0.5).unwrap();
        // Episodes of 31 steps: the tiny model's whole horizon, so `act` can run past it.
        let specs: Vec<Spec> = SPECS.iter().map(|s| Spec::parse(s, 31).unwrap()).collect();
        let n = KvCache::required_len(weights.header());
        let (mut a, mut b) = (vec![0.0_f32; n], vec![0.0_f32; n]);
        let mut hostile = Planner::new(Native::new(weights, &mut a).unwrap(), &robot, 30).unwrap();
        let mut clean = Planner::new(Native::new(weights, &mut b).unwrap(), &robot, 30).unwrap();
        for call in &calls {
            let out = apply(&mut hostile, &specs, call);
            if !matches!(out, Out::Refused(_)) {
                // The same accepted call on a planner that never saw a refused one.
                prop_assert_eq!(&apply(&mut clean, &specs, call), &out, "{:?}", call);
                let (x, y): (Option<Prediction>, Option<Prediction>) =
                    (hostile.last_prediction(), clean.last_prediction());
                prop_assert_eq!(
                    x.map(|p| p.next_state.map(f32::to_bits)),
                    y.map(|p| p.next_state.map(f32::to_bits))
                );
            }
        }
    }
}
