//! Mission guidance on the microcontroller check's tiny PASTEL (fast): with one candidate it is
//! exactly the bare planner; with several it executes only actions inside the actuator box,
//! never panics on hostile states, and inside the shield keeps the invariants.

use pastel_rt::KvCache;
use pastel_rt::dynamics::DoubleIntegrator;
use pastel_rt::guidance::{GuidanceError, Guided};
use pastel_rt::policy::{Native, Planner, Policy};
use pastel_rt::rollout::rollout;
use pastel_rt::shield::Shield;
use pastel_rt::spec::Spec;
use pastel_rt::weights::{AlignedBytes, Weights};
use pastel_stl::MonitorError;

const TINY: &[u8] = include_bytes!("../../mcu-check/tiny-rollout.pstw");
const SPEC: &str = "let O1 = x >= 4 & x <= 6 & y >= 4 & y <= 6;
    F[0,15] (x >= 7 & y >= 7) & G[0,30] !O1";

fn robot() -> DoubleIntegrator {
    DoubleIntegrator::double_integrator([0.0, 10.0, 0.0, 10.0], 1.0, 0.5).unwrap()
}

#[test]
fn one_candidate_is_the_bare_planner_and_more_stay_in_the_box() {
    let file = AlignedBytes::new(TINY);
    let weights = Weights::parse(file.as_bytes()).unwrap();
    let n = KvCache::required_len(weights.header());
    let (mut a, mut b, mut c) = (vec![0.0_f32; n], vec![0.0_f32; n], vec![0.0_f32; n]);
    let robot = robot();
    let spec: Spec = Spec::parse(SPEC, 30).unwrap();
    let x0 = [1.0, 1.0, 0.0, 0.0];

    let mut bare = Planner::new(Native::new(weights, &mut a).unwrap(), &robot, 30).unwrap();
    let (mut s1, mut u1) = ([[0.0; 4]; 31], [[0.0; 2]; 30]);
    rollout(&mut bare, &robot, &spec, x0, &mut s1, &mut u1).unwrap();

    for (k, sigma) in [(1, 0.2), (6, 0.3), (3, f64::NAN), (4, 1e9)] {
        let main = Planner::new(Native::new(weights, &mut b).unwrap(), &robot, 30).unwrap();
        let imagine = Planner::new(Native::new(weights, &mut c).unwrap(), &robot, 30).unwrap();
        let mut guided = Guided::new(main, imagine, robot, (k, sigma, 5)).unwrap();
        let (mut s2, mut u2) = ([[0.0; 4]; 31], [[0.0; 2]; 30]);
        let out = rollout(&mut guided, &robot, &spec, x0, &mut s2, &mut u2).unwrap();
        assert_eq!(
            out.clamped, 0,
            "K = {k}: guidance executes actuator-box actions only"
        );
        if k == 1 {
            assert_eq!((s1, u1), (s2, u2), "one candidate is no guidance");
        }
        // Hostile states are refused, and past the horizon there is no episode.
        guided.reset(&spec).unwrap();
        assert!(matches!(
            guided.act([f32::NAN, 0.0, 0.0, 0.0]),
            Err(GuidanceError::Policy(_))
        ));
        for _ in 0..30 {
            guided.act([1.0, 1.0, 0.0, 0.0]).unwrap();
        }
        assert_eq!(
            guided.act([1.0, 1.0, 0.0, 0.0]),
            Err(GuidanceError::NoEpisode)
        );
    }
    // Inside the shield: the obstacle is never entered.
    let main = Planner::new(Native::new(weights, &mut b).unwrap(), &robot, 30).unwrap();
    let imagine = Planner::new(Native::new(weights, &mut c).unwrap(), &robot, 30).unwrap();
    let guided = Guided::new(main, imagine, robot, (8, 0.2, 1)).unwrap();
    let mut shield = Shield::new(guided, robot);
    for x0 in [
        [1.0, 1.0, 0.0, 0.0],
        [3.5, 3.5, 0.0, 0.0],
        [9.0, 2.0, 0.0, 0.0],
    ] {
        let (mut s, mut u) = ([[0.0; 4]; 31], [[0.0; 2]; 30]);
        rollout(&mut shield, &robot, &spec, x0, &mut s, &mut u).unwrap();
        let outside = |p: &[f64; 4]| !((4.0..=6.0).contains(&p[0]) && (4.0..=6.0).contains(&p[1]));
        assert!(
            s.iter().all(|p| robot.state_within(p) && outside(p)),
            "{s:?}"
        );
    }
}

#[test]
fn a_spec_guidance_cannot_run_is_refused_at_reset() {
    let file = AlignedBytes::new(TINY);
    let weights = Weights::parse(file.as_bytes()).unwrap();
    let n = KvCache::required_len(weights.header());
    let (mut b, mut c) = (vec![0.0_f32; n], vec![0.0_f32; n]);
    let robot = robot();
    let main = Planner::new(Native::new(weights, &mut b).unwrap(), &robot, 30).unwrap();
    let imagine = Planner::new(Native::new(weights, &mut c).unwrap(), &robot, 30).unwrap();
    let mut guided = Guided::new(main, imagine, robot, (4, 0.2, 0)).unwrap();
    // An episode longer than guidance imagines (the tiny model plans 31 steps: 30 of them).
    let long: Spec = Spec::parse("F[0,100] x >= 7", 100).unwrap();
    assert!(matches!(
        guided.reset(&long),
        Err(GuidanceError::Policy(_) | GuidanceError::Capacity)
    ));
    // A spec the online monitor cannot run (unbounded) is refused with the monitor's reason,
    // which says where.
    let unbounded: Spec = Spec::parse("F x >= 7", 30).unwrap();
    let err = guided.reset(&unbounded).err();
    assert!(
        matches!(
            err,
            Some(GuidanceError::Monitor(MonitorError::Unbounded {
                operator: "F",
                offset: 0
            }))
        ),
        "{err:?}"
    );
    assert!(err.unwrap().to_string().contains("unbounded"));
    // Then a good spec works on the same guidance: nothing of the refused one survives.
    guided.reset(&Spec::<64>::parse(SPEC, 30).unwrap()).unwrap();
    assert!(guided.act([1.0, 1.0, 0.0, 0.0]).is_ok());
    // A huge candidate count is refused, not a tick that never ends.
    let main = Planner::new(Native::new(weights, &mut b).unwrap(), &robot, 30).unwrap();
    let imagine = Planner::new(Native::new(weights, &mut c).unwrap(), &robot, 30).unwrap();
    let err = Guided::new(main, imagine, robot, (usize::MAX, 0.2, 0)).err();
    assert_eq!(err, Some(GuidanceError::TooManyCandidates));
    assert!(err.unwrap().to_string().contains("64"));
}

#[test]
fn a_look_ahead_copies_only_the_new_rows_and_the_monitors_run() {
    let file = AlignedBytes::new(TINY);
    let weights = Weights::parse(file.as_bytes()).unwrap();
    let h = weights.header();
    let n = KvCache::required_len(h);
    let (mut b, mut c) = (vec![0.0_f32; n], vec![0.0_f32; n]);
    let robot = robot();
    let spec: Spec = Spec::parse(SPEC, 30).unwrap();
    let main = Planner::new(Native::new(weights, &mut b).unwrap(), &robot, 30).unwrap();
    let imagine = Planner::new(Native::new(weights, &mut c).unwrap(), &robot, 30).unwrap();
    let k = 4;
    let mut guided = Guided::new(main, imagine, robot, (k, 0.2, 3)).unwrap();
    guided.reset(&spec).unwrap();
    // A cache row of every layer's keys and values and the cross-attention's, in bytes.
    let row = (h.n_layers as usize * 2 + 2) * h.d_model as usize * 4;
    let mut x = [1.0, 1.0, 0.0, 0.0];
    let mut monitor_bytes = None;
    for t in 0..29 {
        let u = guided.act(x.map(|v| v as f32)).unwrap();
        let look = guided.last_look_ahead().unwrap();
        // From the second tick on, the policy's own action carries its score over.
        let imagined = if t == 0 { k } else { k - 1 };
        assert_eq!(look.reused, t > 0, "tick {t}");
        assert_eq!(look.candidates, imagined);
        assert_eq!(look.imagined_ticks, imagined * (29 - t), "tick {t}");
        assert!(look.best.is_some_and(f64::is_finite));
        // The rows the acting cache decoded since the last tick (three, the first tick's two
        // and the spec), once per tick, and the monitor's run per candidate.
        let rows = if t == 0 {
            2 * h.d_model as usize * 4 + 2 * row
        } else {
            3 * row
        };
        let run = (look.bytes_copied - rows) / imagined;
        assert_eq!(look.bytes_copied, rows + imagined * run, "tick {t}");
        // The run grows with nothing but the samples seen: a fixed size per spec.
        assert_eq!(*monitor_bytes.get_or_insert(run), run);
        x = robot.step(&x, &u.map(f64::from));
    }
    let full = KvCache::required_len(h) * 4;
    let run = monitor_bytes.unwrap();
    println!(
        "look-ahead: {} bytes per imagined candidate at K = {k} (cache rows once per tick, \
         the monitor's run of {run} bytes each) against a {full}-byte cache buffer",
        (3 * row) / (k - 1) + run
    );
    assert!(run < core::mem::size_of::<pastel_stl::Monitor<f64>>() / 4);
}

#[test]
fn enough_ends_the_search_once_a_candidate_is_predicted_to_satisfy() {
    let file = AlignedBytes::new(TINY);
    let weights = Weights::parse(file.as_bytes()).unwrap();
    let n = KvCache::required_len(weights.header());
    let (mut b, mut c) = (vec![0.0_f32; n], vec![0.0_f32; n]);
    let robot = robot();
    // A spec every plan satisfies: after the first tick nothing is imagined again.
    let spec: Spec = Spec::parse("G[0,30] x >= -1", 30).unwrap();
    let main = Planner::new(Native::new(weights, &mut b).unwrap(), &robot, 30).unwrap();
    let imagine = Planner::new(Native::new(weights, &mut c).unwrap(), &robot, 30).unwrap();
    let mut guided = Guided::new(main, imagine, robot, (8, 0.2, 3)).unwrap();
    guided.set_enough(0.5);
    let (mut s, mut u) = ([[0.0; 4]; 31], [[0.0; 2]; 30]);
    let mut imagined = 0;
    guided.reset(&spec).unwrap();
    let mut x = [1.0, 1.0, 0.0, 0.0];
    for t in 0..30 {
        let a = guided.act(x.map(|v| v as f32)).unwrap();
        let look = guided.last_look_ahead().unwrap();
        // The first tick imagines the model's own action only; later ticks carry it over.
        assert_eq!(look.candidates, usize::from(t == 0), "tick {t}");
        imagined += look.imagined_ticks;
        x = robot.step(&x, &a.map(f64::from));
    }
    assert_eq!(imagined, 29);
    // NaN is the default: every candidate.
    guided.set_enough(f64::NAN);
    rollout(
        &mut guided,
        &robot,
        &spec,
        [1.0, 1.0, 0.0, 0.0],
        &mut s,
        &mut u,
    )
    .unwrap();
    assert_eq!(guided.last_look_ahead().unwrap().candidates, 7);
}
