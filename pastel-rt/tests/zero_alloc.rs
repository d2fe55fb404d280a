//! A counting global allocator proves that the runtime's whole control loop allocates
//! nothing: parsing the weight file, making the cache, encoding a spec on board, every decode
//! step, the planner's `reset` / `act` / `executed`, refused inputs, a look-ahead copy of the
//! cache, and a full closed-loop rollout, bare, through the safety shield, and with mission
//! guidance inside the shield, and with receding-horizon repair inside it.

#[path = "../../pastel-stl/tests/support/counting.rs"]
mod counting;
use counting::allocations;

use pastel_rt::dynamics::DoubleIntegrator;
use pastel_rt::policy::{Native, Planner, Policy};
use pastel_rt::rollout::rollout;
use pastel_rt::spec::Spec;
use pastel_rt::weights::{AlignedBytes, Weights};
use pastel_rt::{Decoder, KvCache, Token};

const PHI1: &str = "let R1 = x >= 1 & x <= 3 & y >= 7 & y <= 9;
    let R2 = x >= 7 & x <= 9 & y >= 7 & y <= 9;
    let R3 = x >= 7 & x <= 9 & y >= 1 & y <= 3;
    let O1 = x >= 4 & x <= 6 & y >= 4 & y <= 6;
    (F[0,10] R1 | F[10,20] R2) & F[20,30] R3 & G[0,30] !O1";

#[test]
fn the_control_loop_allocates_nothing() {
    // Everything the test itself needs is made before counting starts.
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../models/pastel.pstw");
    let file = AlignedBytes::new(&std::fs::read(path).unwrap());
    let mut storage = vec![0.0_f32; 200_000];
    let mut look_ahead = vec![0.0_f32; 200_000];
    let mut imagined = vec![0.0_f32; 200_000];
    let (mut states, mut actions) = ([[0.0_f64; 4]; 31], [[0.0_f64; 2]; 30]);

    let before = allocations();
    let weights = Weights::parse(file.as_bytes()).unwrap();
    let n = KvCache::required_len(weights.header());
    let robot = DoubleIntegrator::double_integrator([0.0, 10.0, 0.0, 10.0], 1.0, 0.5).unwrap();
    // The spec is parsed, split and tokenized on board, into storage the caller owns.
    let mut spec: Spec = Spec::empty();
    spec.load(PHI1, 30).unwrap();
    let bounds = robot.channel_bounds();
    let scale =
        pastel_stl::tokens::Scale::new(30, bounds.map(|b| b.0), bounds.map(|b| b.1)).unwrap();

    // The decoder by hand: spec on board, every token of a sequence, refusals, a copy.
    let decoder = Decoder::new(weights);
    let mut cache = KvCache::new(decoder.header(), &mut storage[..n]).unwrap();
    decoder
        .load_spec(&mut cache, spec.tokens(), &scale)
        .unwrap();
    let mut finite = true;
    for t in 0..31 {
        decoder.step(&mut cache, Token::Spec).unwrap();
        let p = decoder
            .step(&mut cache, Token::State([t as f32 * 0.2, 1.0, 0.1, 0.0]))
            .unwrap();
        assert!(
            decoder
                .step(&mut cache, Token::State([f32::NAN; 4]))
                .is_err()
        );
        let q = decoder.step(&mut cache, Token::Action(p.action)).unwrap();
        finite &= p.action.iter().chain(&q.next_state).all(|v| v.is_finite());
    }
    assert!(decoder.step(&mut cache, Token::Spec).is_err());
    let mut copy = KvCache::new(decoder.header(), &mut look_ahead[..n]).unwrap();
    cache.copy_into(&mut copy).unwrap();

    // The planner and a closed-loop rollout, judged.
    let mut scratch = [0.0_f64; 4096];
    let mut policy =
        Planner::new(Native::new(weights, &mut storage[..n]).unwrap(), &robot, 30).unwrap();
    let outcome = rollout(
        &mut policy,
        &robot,
        &spec,
        [5.0, 1.0, 0.0, 0.0],
        &mut states,
        &mut actions,
    )
    .unwrap();
    let judged = pastel_rt::judge::judge(&spec, &robot, &states, &actions, &mut scratch).unwrap();
    policy.reset(&spec).unwrap();
    assert!(policy.act([f32::INFINITY, 0.0, 0.0, 0.0]).is_err());
    // The same loop through the safety shield.
    let mut shield = pastel_rt::shield::Shield::new(policy, robot);
    let shielded = rollout(
        &mut shield,
        &robot,
        &spec,
        [5.0, 1.0, 0.0, 0.0],
        &mut states,
        &mut actions,
    )
    .unwrap();
    // Mission guidance inside the shield: candidates imagined on a second cache.
    let policy = shield.into_policy();
    let imagine = Planner::new(
        Native::new(weights, &mut imagined[..n]).unwrap(),
        &robot,
        30,
    )
    .unwrap();
    let guided = pastel_rt::guidance::Guided::new(policy, imagine, robot, (4, 0.2, 1)).unwrap();
    let mut shield = pastel_rt::shield::Shield::new(guided, robot);
    rollout(
        &mut shield,
        &robot,
        &spec,
        [5.0, 1.0, 0.0, 0.0],
        &mut states,
        &mut actions,
    )
    .unwrap();
    // Receding-horizon repair inside the shield, warm-started by the model's completion.
    drop(shield);
    let main = Planner::new(Native::new(weights, &mut storage[..n]).unwrap(), &robot, 30).unwrap();
    let imagine = Planner::new(
        Native::new(weights, &mut imagined[..n]).unwrap(),
        &robot,
        30,
    )
    .unwrap();
    let mut repaired: pastel_rt::repair::Repaired<_> =
        pastel_rt::repair::Repaired::new(main, imagine, robot, Default::default());
    let mut shield = pastel_rt::shield::Shield::new(&mut repaired, robot);
    rollout(
        &mut shield,
        &robot,
        &spec,
        [5.0, 1.0, 0.0, 0.0],
        &mut states,
        &mut actions,
    )
    .unwrap();
    let repaired_verdict =
        pastel_rt::judge::judge(&spec, &robot, &states, &actions, &mut scratch).unwrap();
    let after = allocations();

    assert_eq!(after - before, 0, "allocations in the control loop");
    assert!(finite, "a prediction was not finite");
    assert!(judged.robustness.is_finite());
    assert_eq!(outcome.non_finite_at, None);
    assert_eq!(shielded.clamped, 0);
    assert!(states.iter().flatten().all(|v| v.is_finite()));
    assert!(repaired_verdict.satisfied, "{repaired_verdict:?}");
}

#[test]
fn the_counter_counts() {
    let before = allocations();
    let v = std::hint::black_box(vec![1u8; 16]);
    assert!(
        allocations() > before,
        "the counting allocator is not in effect"
    );
    drop(v);
}
