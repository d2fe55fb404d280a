//! The runtime's semantics, attacked as a user with new specs would: one [`Spec`] through
//! `reset` (a reset with another spec enforces that spec), the shield enforcing what its
//! backup can keep (reach-and-stay moves; a start inside a forbidden box is left, not held),
//! one rule for the last sample, and the judge against an independent evaluation, over
//! generated specs × starts × hostile policies.

use pastel_rt::dynamics::DoubleIntegrator;
use pastel_rt::judge::{self, Verdict};
use pastel_rt::policy::{CHANNEL_NAMES, Policy};
use pastel_rt::rollout::{rollout, rollout_with};
use pastel_rt::shield::{Intervention, Shield, Tick};
use pastel_rt::spec::{Conjunct, Spec};
use pastel_stl::{Formula, Trace, robustness};
use proptest::prelude::*;

const REGIONS: &str = "let R1 = x >= 1 & x <= 3 & y >= 7 & y <= 9;
    let R2 = x >= 7 & x <= 9 & y >= 7 & y <= 9;
    let R3 = x >= 7 & x <= 9 & y >= 1 & y <= 3;
    let O1 = x >= 4 & x <= 6 & y >= 4 & y <= 6;
    let O2 = x >= 6.5 & x <= 8 & y >= 3.5 & y <= 5;";

fn robot() -> DoubleIntegrator {
    DoubleIntegrator::double_integrator([0.0, 10.0, 0.0, 10.0], 1.0, 0.5).unwrap()
}

fn spec(text: &str) -> Spec<256> {
    Spec::parse(&format!("{REGIONS} {text}"), 30).unwrap_or_else(|e| panic!("`{text}`: {e}"))
}

/// What a scripted policy does.
#[derive(Clone, Copy, Debug)]
enum Kind {
    /// A damped controller to a point (a goal, or the middle of a forbidden box).
    Toward([f32; 2]),
    /// Zero actions: stays where it is.
    Still,
    /// Uniform in [-2, 2]², NaN every fourth tick.
    Garbage(u64),
    /// Full acceleration along +x, then, in the last three ticks, as fast as it can.
    Speeding,
}

struct Scripted {
    kind: Kind,
    tick: usize,
    draw: u64,
}

impl Scripted {
    fn new(kind: Kind) -> Self {
        Scripted {
            kind,
            tick: 0,
            draw: 0,
        }
    }

    fn unit(&mut self) -> f32 {
        self.draw = self
            .draw
            .wrapping_mul(6_364_136_223_846_793_005)
            .wrapping_add(1_442_695_040_888_963_407);
        (self.draw >> 40) as f32 / (1u64 << 24) as f32
    }
}

impl Policy for Scripted {
    type Error = core::convert::Infallible;
    fn reset<const N: usize>(&mut self, _: &Spec<N>) -> Result<(), Self::Error> {
        self.tick = 0;
        if let Kind::Garbage(seed) = self.kind {
            self.draw = seed;
        }
        Ok(())
    }
    fn act(&mut self, s: [f32; 4]) -> Result<[f32; 2], Self::Error> {
        self.tick += 1;
        Ok(match self.kind {
            Kind::Toward(p) => [
                0.05 * (p[0] - s[0]) - 0.4 * s[2],
                0.05 * (p[1] - s[1]) - 0.4 * s[3],
            ],
            Kind::Still => [0.0, 0.0],
            Kind::Garbage(_) if self.tick.is_multiple_of(4) => [f32::NAN, 0.0],
            Kind::Garbage(_) => [self.unit() * 4.0 - 2.0, self.unit() * 4.0 - 2.0],
            Kind::Speeding if self.tick >= 28 => [9.0, 9.0],
            Kind::Speeding => [0.5, 0.0],
        })
    }
}

/// One shielded episode: the trajectory, every tick's report, and the judge's verdict.
struct Episode {
    states: [[f64; 4]; 31],
    actions: [[f64; 2]; 30],
    ticks: Vec<Tick>,
    verdict: Verdict,
}

fn run<P: Policy>(shield: &mut Shield<P>, spec: &Spec<256>, x0: [f64; 4]) -> Episode {
    let robot = robot();
    let (mut states, mut actions) = ([[0.0; 4]; 31], [[0.0; 2]; 30]);
    let mut ticks = Vec::new();
    rollout_with(
        shield,
        &robot,
        spec,
        x0,
        (&mut states, &mut actions),
        |step, shield| {
            if step.proposed.is_some() {
                ticks.extend(shield.last_tick());
            }
            core::ops::ControlFlow::Continue(())
        },
    )
    .unwrap();
    let mut scratch = vec![0.0; judge::scratch_len(spec)];
    let verdict = judge::judge(spec, &robot, &states, &actions, &mut scratch).unwrap();
    Episode {
        states,
        actions,
        ticks,
        verdict,
    }
}

fn inside(p: &[f64; 4], lo: [f64; 2], hi: [f64; 2]) -> bool {
    (lo[0]..=hi[0]).contains(&p[0]) && (lo[1]..=hi[1]).contains(&p[1])
}

#[test]
fn reach_and_stay_is_a_mission_until_the_robot_can_stay_then_it_is_kept() {
    let spec = spec("G[25,30] R3 & G[0,30] !O1");
    // Split: both are candidate invariants; the shield decides which it can keep.
    assert_eq!(spec.split().invariants().count(), 2);
    let mut moved = 0;
    // Starts whose straight way to R3 misses the obstacle.
    for x0 in [[1.0, 1.0], [9.0, 9.0], [6.5, 9.0], [2.0, 3.0], [9.5, 5.0]] {
        let x0 = [x0[0], x0[1], 0.0, 0.0];
        let mut shield = Shield::new(Scripted::new(Kind::Toward([8.0, 2.0])), robot());
        let e = run(&mut shield, &spec, x0);
        let changed = e.ticks.iter().filter(|t| t.intervention.is_some()).count();
        // The shield changes few steps: reach-and-stay is not an invariant to brake for.
        assert!(changed <= 3, "from {x0:?}: changed {changed} of 30");
        assert!(e.verdict.satisfied, "from {x0:?}: {:?}", e.verdict);
        // A mission obligation: kept from the tick its window opens, the robot there.
        let reach = shield.standing().next().unwrap().1;
        assert!(reach.obligation, "{reach:?}");
        assert_eq!(reach.enforced_since, Some(25), "{reach:?}");
        assert_eq!(reach.broken_at, None);
        assert!(e.verdict.invariants[0].obligation && !e.verdict.invariant_violated());
        assert!(
            e.states[25..]
                .iter()
                .all(|p| inside(p, [7.0, 1.0], [9.0, 3.0]))
        );
        assert_eq!(
            shield.standing().nth(1).unwrap().1.enforced_since,
            Some(0),
            "the obstacle from the start"
        );
        moved += usize::from(e.states[30] != x0);
    }
    assert_eq!(moved, 5);
}

#[test]
fn an_invariant_on_the_actions_holds_at_the_last_sample_too() {
    // The judge reads the action channels as zero at t = 30; so does the shield.
    let spec = spec("G[0,30] (vx <= 0.2 | ux <= -0.1) & F[30,30] (vx >= 0.3)");
    let mut broken = 0;
    for (i, kind) in [
        Kind::Speeding,
        Kind::Garbage(3),
        Kind::Garbage(4),
        Kind::Toward([9.5, 5.0]),
    ]
    .into_iter()
    .enumerate()
    {
        for x in 0..12 {
            let x0 = [0.5 + 0.5 * x as f64, 1.0 + 0.6 * i as f64, 0.0, 0.0];
            let mut shield = Shield::new(Scripted::new(kind), robot());
            let e = run(&mut shield, &spec, x0);
            let inv = e.verdict.invariants[0];
            assert_eq!(
                inv.violated, 0,
                "{kind:?} from {x0:?}: broken at {:?}; vx(30) = {}",
                inv.first, e.states[30][2]
            );
            assert!(e.states[30][2] <= 0.2);
            // The unshielded policy breaks it at the last sample.
            let (mut s, mut a) = ([[0.0; 4]; 31], [[0.0; 2]; 30]);
            rollout(
                &mut Scripted::new(kind),
                &robot(),
                &spec,
                x0,
                &mut s,
                &mut a,
            )
            .unwrap();
            let mut scratch = vec![0.0; judge::scratch_len(&spec)];
            let bare = judge::judge(&spec, &robot(), &s, &a, &mut scratch).unwrap();
            broken += usize::from(bare.invariant_violated());
        }
    }
    assert!(broken > 10, "{broken}");
}

#[test]
fn a_start_inside_a_forbidden_box_is_left_by_the_nearest_face_not_held() {
    let spec = spec("G[0,30] !O1 & F[0,30] R2");
    // 0.3 from the face x = 4, 0.7 from y = 6.
    let x0 = [4.3, 5.3, 0.0, 0.0];
    let mut shield = Shield::new(Scripted::new(Kind::Still), robot());
    let e = run(&mut shield, &spec, x0);
    let out = e
        .states
        .iter()
        .position(|p| !inside(p, [4.0, 4.0], [6.0, 6.0]))
        .expect("the robot leaves the box");
    assert!(out <= 3, "left at t = {out}");
    assert!(
        e.states[out][0] < 4.0,
        "by the nearest face: {:?}",
        e.states[out]
    );
    assert!(
        e.states[out..]
            .iter()
            .all(|p| !inside(p, [4.0, 4.0], [6.0, 6.0])),
        "and never re-enters"
    );
    assert!(
        e.ticks[..out]
            .iter()
            .all(|t| t.intervention == Some(Intervention::Recovering))
    );
    let standing = shield.standing().next().unwrap().1;
    assert_eq!(standing.broken_at, Some(0));
    assert!(standing.enforced_since.is_some_and(|t| t >= 1 && t <= out));
    // The judge reports the lost conjunct at the samples inside.
    let inv = e.verdict.invariants[0];
    assert_eq!((inv.first, inv.violated), (Some(0), out));
    assert!(!e.verdict.satisfied);
}

#[test]
fn a_reset_with_another_spec_enforces_that_spec() {
    // One shield around a policy that steers into O2's middle.
    let mut shield = Shield::new(Scripted::new(Kind::Toward([7.25, 4.25])), robot());
    let in_o2 = |p: &[f64; 4]| inside(p, [6.5, 3.5], [8.0, 5.0]);
    let in_o1 = |p: &[f64; 4]| inside(p, [4.0, 4.0], [6.0, 6.0]);
    let x0 = [9.0, 1.0, 0.0, 0.0];
    for _ in 0..2 {
        let avoid_o2 = run(&mut shield, &spec("F[0,30] R1 & G[0,30] !O2"), x0);
        assert!(!avoid_o2.states.iter().any(in_o2));
        let avoid_o1 = run(&mut shield, &spec("F[0,30] R1 & G[0,30] !O1"), x0);
        // The old spec's obstacle is not enforced any more: the policy gets in.
        assert!(avoid_o1.states.iter().any(in_o2));
        assert!(!avoid_o1.states.iter().any(in_o1));
    }
}

/// One policy per episode: each `reset` starts the next.
struct Sequence<const K: usize>([Scripted; K], Option<usize>);

impl<const K: usize> Policy for Sequence<K> {
    type Error = core::convert::Infallible;
    fn reset<const N: usize>(&mut self, spec: &Spec<N>) -> Result<(), Self::Error> {
        let next = self.1.map_or(0, |i| (i + 1) % K);
        self.1 = Some(next);
        self.0[next].reset(spec)
    }
    fn act(&mut self, s: [f32; 4]) -> Result<[f32; 2], Self::Error> {
        self.0[self.1.unwrap_or(0)].act(s)
    }
}

#[test]
fn the_shield_in_f32_keeps_the_same_guarantee() {
    // As a microcontroller runs it: the shield's dynamics, checks and monitors in f32.
    let robot = robot();
    let mut draw = 0x2545_f491_u64;
    let mut unit = || {
        draw = draw
            .wrapping_mul(6_364_136_223_846_793_005)
            .wrapping_add(1_442_695_040_888_963_407);
        (draw >> 11) as f64 / (1u64 << 53) as f64
    };
    let (mut kept, mut changed) = (0, 0);
    for (i, &(text, oracle)) in INVARIANTS.iter().enumerate() {
        let spec = spec(&format!("{} & {text}", MISSIONS[i % MISSIONS.len()]));
        for kind in [
            Kind::Garbage(i as u64),
            Kind::Toward([5.0, 5.0]),
            Kind::Speeding,
        ] {
            let mut shield: Shield<_, 256, 512, f32> =
                Shield::with_capacity(Scripted::new(kind), robot);
            for _ in 0..8 {
                let x0 = [0.2 + 9.6 * unit(), 0.2 + 9.6 * unit(), 0.0, 0.0];
                let (mut states, mut actions) = ([[0.0; 4]; 31], [[0.0; 2]; 30]);
                rollout(&mut shield, &robot, &spec, x0, &mut states, &mut actions).unwrap();
                changed += shield.interventions();
                let standing: Vec<_> = shield.standing().map(|(_, s)| s).collect();
                let exact = offline(oracle, &states, &actions);
                if standing.last().unwrap().enforced_since == Some(0) {
                    assert!(
                        exact > 0.0,
                        "`{oracle}` ({kind:?}) from {x0:?}: ρ = {exact}"
                    );
                    kept += 1;
                }
                assert!(states.iter().all(|s| robot.state_within(s)));
            }
        }
    }
    assert!(
        kept > 100 && changed > 100,
        "kept {kept}, changed {changed}"
    );
}

/// Counts what it is told: one `executed` per `act`, whatever wraps it.
struct Counting {
    acts: usize,
    executed: usize,
}

impl Policy for Counting {
    type Error = core::convert::Infallible;
    fn reset<const N: usize>(&mut self, _: &Spec<N>) -> Result<(), Self::Error> {
        (self.acts, self.executed) = (0, 0);
        Ok(())
    }
    fn act(&mut self, _: [f32; 4]) -> Result<[f32; 2], Self::Error> {
        self.acts += 1;
        Ok([0.3, 0.3])
    }
    fn executed(&mut self, _: [f32; 2]) -> Result<(), Self::Error> {
        self.executed += 1;
        Ok(())
    }
}

#[test]
fn the_shield_executes_in_box_actions_as_they_are_and_reports_them_once() {
    // A bound of 0.3 is not an f32: the shield rounds its actions toward the inside.
    let robot = DoubleIntegrator::double_integrator([0.0, 10.0, 0.0, 10.0], 1.0, 0.3).unwrap();
    let spec = spec("G[0,30] !O1 & F[0,30] R2");
    let mut shield = Shield::new(
        Counting {
            acts: 0,
            executed: 0,
        },
        robot,
    );
    let (mut states, mut actions) = ([[0.0; 4]; 31], [[0.0; 2]; 30]);
    let out = rollout(
        &mut shield,
        &robot,
        &spec,
        [1.0, 1.0, 0.0, 0.0],
        &mut states,
        &mut actions,
    )
    .unwrap();
    assert_eq!(
        out.clamped, 0,
        "the actuators never clamp what the shield let through"
    );
    assert!(shield.interventions() > 0);
    let inner = shield.policy();
    assert_eq!((inner.acts, inner.executed), (30, 30));
}

#[test]
fn a_state_within_the_margin_of_a_fence_is_steered_back_not_left_unprotected() {
    // Inside the fence by less than the shield's margin, driving at it.
    let spec = spec("G[0,30] x <= 5 & F[0,30] R2");
    let mut shield = Shield::new(Scripted::new(Kind::Toward([9.5, 5.0])), robot());
    let e = run(&mut shield, &spec, [4.999_995, 5.0, 0.0, 0.0]);
    assert!(
        e.states.iter().all(|s| s[0] <= 5.0),
        "{:?}",
        e.states.iter().map(|s| s[0]).collect::<Vec<_>>()
    );
    assert_eq!(e.verdict.invariants[0].violated, 0);
}

/// ρ(text, 0) by pastel-stl on a trace built here by hand (states, actions, zero at the end).
fn offline(text: &str, states: &[[f64; 4]], actions: &[[f64; 2]]) -> f64 {
    let phi: Formula<256> = Formula::parse(&format!("{REGIONS} {text}"), &CHANNEL_NAMES).unwrap();
    let mut flat = Vec::new();
    for (t, s) in states.iter().enumerate() {
        let u = if t < actions.len() {
            actions[t]
        } else {
            [0.0, 0.0]
        };
        flat.extend_from_slice(&[s[0], s[1], s[2], s[3], u[0], u[1]]);
    }
    robustness::evaluate_vec(&phi, &Trace::new(&flat, 6).unwrap()).unwrap()[0]
}

/// Invariants of every shape, as (text, the same condition as `G[a,b] ψ` for the oracle).
const INVARIANTS: [(&str, &str); 8] = [
    ("G[0,30] !O1", "G[0,30] !O1"),
    (
        "G[0,30] !(x >= 2 & x <= 3.5 & y >= 3 & y <= 6)",
        "G[0,30] !(x >= 2 & x <= 3.5 & y >= 3 & y <= 6)",
    ),
    ("G[0,30] !(O1 | O2)", "G[0,30] !(O1 | O2)"),
    ("!F[0,30] O2", "G[0,30] !O2"),
    ("G[0,30] x <= 9", "G[0,30] x <= 9"),
    (
        "G[0,30] (vx <= 0.6 & vy >= -0.6)",
        "G[0,30] (vx <= 0.6 & vy >= -0.6)",
    ),
    (
        "G[0,30] (vx <= 0.2 | ux <= -0.1)",
        "G[0,30] (vx <= 0.2 | ux <= -0.1)",
    ),
    ("G[5,30] !O1", "G[5,30] !O1"),
];
const MISSIONS: [&str; 3] = ["F[0,20] R2", "G[25,30] R3", "F[10,30] x >= 8"];

fn policy() -> impl Strategy<Value = Kind> {
    prop_oneof![
        any::<u64>().prop_map(Kind::Garbage),
        Just(Kind::Still),
        Just(Kind::Speeding),
        Just(Kind::Toward([5.0, 5.0])),
        Just(Kind::Toward([7.25, 4.25])),
        Just(Kind::Toward([9.9, 9.9])),
    ]
}

fn task() -> impl Strategy<Value = (Vec<usize>, usize, [f64; 2], Kind)> {
    (
        prop::collection::vec(0..INVARIANTS.len(), 1..=3),
        0..MISSIONS.len(),
        [0.2..9.8f64, 0.2..9.8f64],
        policy(),
    )
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(192))]

    /// Generated specs × starts × hostile policies, two specs in a row on one shield: every
    /// invariant the shield enforced from the first tick holds at every sample, the last one
    /// included; every invariant that holds at a start at rest is enforced from it (unless
    /// its window opens later); and the judge agrees with an independent evaluation.
    #[test]
    fn enforced_invariants_hold_everywhere_and_the_judge_agrees(
        first in task(),
        second in task(),
    ) {
        let kinds = [first.3, second.3].map(Scripted::new);
        let mut shield = Shield::new(Sequence(kinds, None), robot());
        for (invariants, mission, start, kind) in [first, second] {
            let parts: Vec<&str> = invariants.iter().map(|&i| INVARIANTS[i].0).collect();
            let text = format!("{} & {}", MISSIONS[mission], parts.join(" & "));
            let spec = spec(&text);
            let x0 = [start[0], start[1], 0.0, 0.0];
            let e = run(&mut shield, &spec, x0);
            // The judge against pastel-stl on a trace built here.
            let rho = offline(&text, &e.states, &e.actions);
            prop_assert_eq!(e.verdict.robustness, rho);
            let standing: Vec<_> = shield.standing().map(|(_, s)| s).collect();
            let mut k = 0;
            for (conjunct, verdict) in spec.split().invariants().zip(&e.verdict.invariants) {
                prop_assert_eq!(*conjunct, verdict.conjunct);
                let Conjunct::Invariant { interval, .. } = *conjunct else { unreachable!() };
                // The mission may be `G[25,30] R3`, itself a candidate invariant.
                let oracle = if k == 0 && MISSIONS[mission].starts_with("G[25") {
                    MISSIONS[mission]
                } else {
                    let i = invariants[k - usize::from(MISSIONS[mission].starts_with("G[25"))];
                    INVARIANTS[i].1
                };
                k += 1;
                let exact = offline(oracle, &e.states, &e.actions);
                prop_assert!(
                    (verdict.robustness - exact).abs() <= 1e-9,
                    "`{}` on `{}`: judge {} against {}", oracle, text, verdict.robustness, exact
                );
                prop_assert_eq!(verdict.violated > 0, exact <= 0.0);
                let s = standing[k - 1];
                if s.enforced_since == Some(0) {
                    prop_assert_eq!(
                        verdict.violated, 0,
                        "`{}` enforced from t = 0 on `{}` from {:?} ({:?}): {:?}",
                        oracle, text, x0, kind, verdict
                    );
                }
                // Holding at the start at rest, with its window open now, is enough.
                let holds_at_start = offline(&oracle.replacen("G[0,30]", "G[0,0]", 1), &e.states, &e.actions) > 1e-3;
                if interval.lo == 0 && holds_at_start && !oracle.contains("ux") {
                    prop_assert_eq!(s.enforced_since, Some(0), "`{}` from {:?}", oracle, x0);
                }
            }
            prop_assert!(e.verdict.invariants.iter().all(|i| i.robustness >= e.verdict.robustness));
            prop_assert_eq!(e.verdict.outside_actuators, 0);
            prop_assert_eq!(e.verdict.outside_bounds, 0);
        }
    }
}
