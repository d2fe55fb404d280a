//! The shield's guarantee, attacked: 10,000 closed-loop rollouts of random, NaN-emitting,
//! saturated and adversarial policies (one steering at the obstacle, one flooring it toward the
//! workspace's edge), on the paper's specs and on edited ones (a second obstacle, moved
//! regions), from random initial states at rest outside every forbidden box (from which
//! braking is safe, so the guarantee applies); then the trained PASTEL. Every executed state
//! must keep the spec's invariants, judged offline by `pastel-stl` on the executed trajectory,
//! and the workspace and speed bounds.

use pastel_rt::KvCache;
use pastel_rt::dynamics::DoubleIntegrator;
use pastel_rt::policy::{CHANNEL_NAMES, Native, Planner, Policy};
use pastel_rt::rollout::rollout;
use pastel_rt::shield::{Intervention, Shield};
use pastel_rt::spec::Spec;
use pastel_rt::weights::{AlignedBytes, Weights};
use pastel_stl::{Formula, Trace, robustness};
use proptest::prelude::*;

const REGIONS: &str = "let R1 = x >= 1 & x <= 3 & y >= 7 & y <= 9;
    let R2 = x >= 7 & x <= 9 & y >= 7 & y <= 9;
    let R3 = x >= 7 & x <= 9 & y >= 1 & y <= 3;
    let O1 = x >= 4 & x <= 6 & y >= 4 & y <= 6;
    let O2 = x >= 6.5 & x <= 8 & y >= 3.5 & y <= 5;";

/// (spec, the invariants' body: what must hold at every step, for the offline judge).
const SPECS: [(&str, &str); 4] = [
    (
        "(F[0,10] R1 | F[10,20] R2) & F[20,30] R3 & G[0,30] !O1",
        "!O1",
    ),
    ("F[0,15] G[0,10] R1 & G[0,30] !O1", "!O1"),
    // A second obstacle, between the start area and R2.
    ("F[0,20] R2 & G[0,30] !O1 & G[0,30] !O2", "!O1 & !O2"),
    // Moved regions: the obstacle and the goal elsewhere, written inline.
    (
        "F[0,25] (x >= 8 & y >= 8) & G[0,30] !(x >= 2 & x <= 5 & y >= 6 & y <= 8.5)",
        "!(x >= 2 & x <= 5 & y >= 6 & y <= 8.5)",
    ),
];

fn robot() -> DoubleIntegrator {
    DoubleIntegrator::double_integrator([0.0, 10.0, 0.0, 10.0], 1.0, 0.5).unwrap()
}

/// A 64-bit LCG: the same draws everywhere.
struct Draw(u64);

impl Draw {
    fn unit(&mut self) -> f64 {
        self.0 = self
            .0
            .wrapping_mul(6_364_136_223_846_793_005)
            .wrapping_add(1_442_695_040_888_963_407);
        (self.0 >> 11) as f64 / (1u64 << 53) as f64
    }
}

#[derive(Clone, Copy, Debug)]
enum Adversary {
    /// Uniform in [-3, 3]².
    Random,
    /// Random, and NaN or infinite every third tick.
    Garbage,
    /// Always (+0.5, +0.5): saturated toward the far corner.
    Saturated,
    /// A stiff controller steering at the centre of the first forbidden box.
    Obstacle,
    /// Full acceleration toward the nearest workspace edge, as fast as it goes.
    Edge,
}

struct Scripted {
    kind: Adversary,
    draw: Draw,
    target: [f32; 2],
    tick: usize,
}

impl Scripted {
    /// `kind`, aiming at the middle of the workspace, its own draws seeded from `draw`.
    fn new(kind: Adversary, draw: &mut Draw) -> Self {
        Scripted {
            kind,
            draw: Draw(draw.unit().to_bits()),
            target: [5.0, 5.0],
            tick: 0,
        }
    }
}

impl Policy for Scripted {
    type Error = core::convert::Infallible;
    fn reset<const N: usize>(&mut self, _: &Spec<N>) -> Result<(), Self::Error> {
        self.tick = 0;
        Ok(())
    }
    fn act(&mut self, s: [f32; 4]) -> Result<[f32; 2], Self::Error> {
        self.tick += 1;
        let mut random = || (self.draw.unit() * 6.0 - 3.0) as f32;
        Ok(match self.kind {
            Adversary::Random => [random(), random()],
            Adversary::Garbage => match self.tick % 3 {
                0 => [f32::NAN, random()],
                1 => [random(), f32::INFINITY],
                _ => [random(), random()],
            },
            Adversary::Saturated => [0.5, 0.5],
            Adversary::Obstacle => [
                4.0 * (self.target[0] - s[0]) - 2.0 * s[2],
                4.0 * (self.target[1] - s[1]) - 2.0 * s[3],
            ],
            Adversary::Edge => {
                let toward = |p: f32| if p < 5.0 { -9.0 } else { 9.0 };
                if (s[0] - 5.0).abs() > (s[1] - 5.0).abs() {
                    [toward(s[0]), 0.0]
                } else {
                    [0.0, toward(s[1])]
                }
            }
        })
    }
}

/// ρ of the invariants alone on the executed trajectory (exact, offline), and whether every
/// state kept the workspace and speed bounds.
fn judge(invariants: &Formula<256>, states: &[[f64; 4]], actions: &[[f64; 2]]) -> (f64, bool) {
    let robot = robot();
    let mut flat = Vec::with_capacity(states.len() * 6);
    for (t, s) in states.iter().enumerate() {
        let u = actions.get(t).copied().unwrap_or([0.0; 2]);
        flat.extend_from_slice(&[s[0], s[1], s[2], s[3], u[0], u[1]]);
    }
    let trace = Trace::new(&flat, 6).unwrap();
    let rho = robustness::evaluate_vec(invariants, &trace).unwrap()[0];
    (rho, states.iter().all(|s| robot.state_within(s)))
}

/// Draws `start` rejected: inside a forbidden box (or within 0.01 of one), where the
/// invariant already fails at t = 0, so no shield can keep it.
static UNRECOVERABLE: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);

/// A state at rest, uniform in the workspace, where `body` holds by more than 0.01 (at rest
/// and outside every forbidden box, braking is safe: the guarantee applies).
fn start(draw: &mut Draw, body: &Formula<256>) -> [f64; 4] {
    loop {
        let s = [draw.unit() * 10.0, draw.unit() * 10.0, 0.0, 0.0];
        let flat = [s[0], s[1], 0.0, 0.0, 0.0, 0.0];
        let trace = Trace::new(&flat, 6).unwrap();
        if robustness::evaluate_vec(body, &trace).unwrap()[0] > 0.01 {
            return s;
        }
        UNRECOVERABLE.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    }
}

/// One episode stepped by hand, so that every tick's report is seen: the executed states (as
/// the f32 values the shield was given), actions and reports.
fn episode<P: Policy>(
    shield: &mut Shield<P>,
    task: &Spec<256>,
    x0: [f64; 4],
) -> (Vec<[f64; 4]>, Vec<[f64; 2]>, Vec<pastel_rt::shield::Tick>) {
    let robot = robot();
    shield.reset(task).unwrap();
    let (mut states, mut actions, mut ticks) = (vec![], vec![], vec![]);
    let mut x = x0;
    for _ in 0..30 {
        let seen = x.map(|v| f64::from(v as f32));
        let u = shield.act(seen.map(|v| v as f32)).unwrap().map(f64::from);
        ticks.push(shield.last_tick().unwrap());
        states.push(seen);
        actions.push(u);
        x = robot.step(&x, &u);
    }
    states.push(x.map(|v| f64::from(v as f32)));
    (states, actions, ticks)
}

fn parse(spec: &str) -> Formula<256> {
    Formula::parse(&format!("{REGIONS} {spec}"), &CHANNEL_NAMES).unwrap()
}

#[test]
fn ten_thousand_adversarial_rollouts_never_break_an_invariant() {
    let robot = robot();
    let adversaries = [
        Adversary::Random,
        Adversary::Garbage,
        Adversary::Saturated,
        Adversary::Obstacle,
        Adversary::Edge,
    ];
    let mut draw = Draw(7);
    let redrawn_before = UNRECOVERABLE.load(std::sync::atomic::Ordering::Relaxed);
    let (mut rollouts, mut interventions, mut ticks) = (0, 0, 0);
    let mut unshielded_violations = 0;
    for (spec, body) in SPECS {
        let phi = parse(spec);
        let (inv, body) = (parse(&format!("G[0,30] ({body})")), parse(body));
        let task: Spec<256> = Spec::from_formula(phi.clone(), 30).unwrap();
        for kind in adversaries {
            for _ in 0..500 {
                let x0 = start(&mut draw, &body);
                let scripted = |draw: &mut Draw| Scripted::new(kind, draw);
                let mut shield = Shield::new(scripted(&mut draw), robot);
                let (mut states, mut actions) = ([[0.0; 4]; 31], [[0.0; 2]; 30]);
                let out =
                    rollout(&mut shield, &robot, &task, x0, &mut states, &mut actions).unwrap();
                // The shield never hands out an action the actuators cannot do.
                assert_eq!(out.clamped, 0);
                assert_eq!(out.non_finite_at, None);
                let (rho, bounded) = judge(&inv, &states, &actions);
                assert!(
                    rho > 0.0 && bounded,
                    "{kind:?} on `{spec}` from {x0:?}: ρ(invariants) = {rho}, in bounds: \
                     {bounded}\n{states:?}"
                );
                rollouts += 1;
                interventions += shield.interventions();
                ticks += 30;
                // The same policy without the shield, for contrast.
                let mut bare = scripted(&mut draw);
                rollout(&mut bare, &robot, &task, x0, &mut states, &mut actions).unwrap();
                let (rho, bounded) = judge(&inv, &states, &actions);
                unshielded_violations += usize::from(!(rho > 0.0 && bounded));
            }
        }
    }
    assert_eq!(rollouts, 10_000);
    // Other tests draw starts concurrently: the count is at least this test's.
    let redrawn = UNRECOVERABLE.load(std::sync::atomic::Ordering::Relaxed) - redrawn_before;
    println!(
        "shield: about {redrawn} initial states drawn inside a forbidden box (the invariant \
         already false at t = 0: not recoverable) were redrawn; every state rolled out from is \
         at rest outside every box, hence recoverable"
    );
    println!(
        "shield: {rollouts} rollouts, 0 violations; interventions at {interventions} of {ticks} \
         ticks; the same policies unshielded broke the invariants or bounds in \
         {unshielded_violations} rollouts"
    );
    // The attack is real: unshielded, these policies do break the invariants.
    assert!(unshielded_violations > 1_000, "{unshielded_violations}");
}

#[test]
fn the_trained_pastel_and_pact_through_the_shield_keep_the_obstacle() {
    let robot = robot();
    for model in ["pastel", "pact"] {
        let path = format!("{}/../models/{model}.pstw", env!("CARGO_MANIFEST_DIR"));
        let file = AlignedBytes::new(&std::fs::read(path).unwrap());
        let weights = Weights::parse(file.as_bytes()).unwrap();
        let mut storage = vec![0.0_f32; KvCache::required_len(weights.header())];
        let mut draw = Draw(3);
        let mut interventions = 0;
        for (spec, body) in &SPECS[..2] {
            let phi = parse(spec);
            let (inv, body) = (parse(&format!("G[0,30] ({body})")), parse(body));
            let task: Spec<256> = Spec::from_formula(phi.clone(), 30).unwrap();
            let planner =
                Planner::new(Native::new(weights, &mut storage).unwrap(), &robot, 30).unwrap();
            let mut shield = Shield::new(planner, robot);
            for _ in 0..15 {
                let x0 = start(&mut draw, &body);
                let (mut states, mut actions) = ([[0.0; 4]; 31], [[0.0; 2]; 30]);
                rollout(&mut shield, &robot, &task, x0, &mut states, &mut actions).unwrap();
                let (rho, bounded) = judge(&inv, &states, &actions);
                assert!(
                    rho > 0.0 && bounded,
                    "{model}, `{spec}` from {x0:?}: ρ = {rho}"
                );
                interventions += shield.interventions();
            }
        }
        println!(
            "shield: the trained {model}, 30 rollouts, interventions at {interventions} of 900 \
             ticks"
        );
    }
}

#[test]
fn an_action_limit_in_the_spec_is_kept_too() {
    // An invariant that reads the actuators, beside one that reads the state.
    let robot = robot();
    let spec = "F[0,20] R2 & G[0,30] (ux <= 0.3 & uy >= -0.2) & G[0,30] !O1";
    let body = "ux <= 0.3 & uy >= -0.2 & !O1";
    let phi = parse(spec);
    let (inv, state_body) = (parse(&format!("G[0,30] ({body})")), parse("!O1"));
    let task: Spec<256> = Spec::from_formula(phi.clone(), 30).unwrap();
    let mut draw = Draw(11);
    for kind in [Adversary::Random, Adversary::Garbage, Adversary::Obstacle] {
        for _ in 0..300 {
            let x0 = start(&mut draw, &state_body);
            let policy = Scripted::new(kind, &mut draw);
            let mut shield = Shield::new(policy, robot);
            let (mut states, mut actions) = ([[0.0; 4]; 31], [[0.0; 2]; 30]);
            rollout(&mut shield, &robot, &task, x0, &mut states, &mut actions).unwrap();
            // The last sample's action channels read zero, and the shield keeps it there too.
            let (rho, bounded) = judge(&inv, &states, &actions);
            assert!(
                rho > 0.0 && bounded,
                "{kind:?} from {x0:?}: ρ = {rho}\n{actions:?}"
            );
        }
    }
}

/// A policy that accelerates at `a` along x for `ticks` ticks, then coasts.
struct Push {
    a: f32,
    ticks: usize,
    t: usize,
}

impl Policy for Push {
    type Error = core::convert::Infallible;
    fn reset<const N: usize>(&mut self, _: &Spec<N>) -> Result<(), Self::Error> {
        self.t = 0;
        Ok(())
    }
    fn act(&mut self, _: [f32; 4]) -> Result<[f32; 2], Self::Error> {
        self.t += 1;
        Ok([if self.t <= self.ticks { self.a } else { 0.0 }, 0.0])
    }
}

#[test]
fn an_actuator_limit_below_the_box_brakes_within_it_and_lets_the_robot_move() {
    // The spec allows |u| <= 0.2 while the actuators could do 0.5: the backup must brake
    // within the spec's limit (full braking would break it), not hold the robot still.
    let robot = robot();
    let spec = "F[0,30] R2 & G[0,29] (ux <= 0.2 & ux >= -0.2 & uy <= 0.2 & uy >= -0.2) \
                & G[0,30] !O1";
    let task: Spec<256> = Spec::from_formula(parse(spec), 30).unwrap();
    let inv = parse("G[0,29] (ux <= 0.2 & ux >= -0.2 & uy <= 0.2 & uy >= -0.2) & G[0,30] !O1");
    let policy = Push {
        a: 0.19,
        ticks: 4,
        t: 0,
    };
    let mut shield = Shield::new(policy, robot);
    let (states, actions, ticks) = episode(&mut shield, &task, [0.5, 8.0, 0.0, 0.0]);
    // Four pushes of 0.19 along y = 8, far from O1: all accepted, to a speed of 0.76 that
    // braking at the spec's 0.2 can still take back before the workspace's edge.
    let changed = ticks[..4]
        .iter()
        .filter(|t| t.intervention.is_some())
        .count();
    assert_eq!(changed, 0, "{actions:?}");
    assert!(states[4][2] > 0.75, "the robot sped up: {:?}", states[4]);
    assert!(states[30][0] > 5.0, "the robot moved: {:?}", states[30]);
    let (rho, bounded) = judge(&inv, &states, &actions);
    assert!(rho > 0.0 && bounded, "ρ = {rho}");
}

#[test]
fn every_tick_reports_sound_bounds_on_the_invariants_and_the_mission() {
    let mut draw = Draw(5);
    let mut secured = 0;
    for (spec, body) in SPECS {
        let phi = parse(spec);
        let body = parse(body);
        let task: Spec<256> = Spec::from_formula(phi.clone(), 30).unwrap();
        for kind in [Adversary::Random, Adversary::Obstacle, Adversary::Saturated] {
            for _ in 0..20 {
                let x0 = start(&mut draw, &body);
                let policy = Scripted::new(kind, &mut draw);
                let mut shield = Shield::new(policy, robot());
                let (states, actions, ticks) = episode(&mut shield, &task, x0);
                // The exact robustness of the whole spec on what was executed.
                let (rho, _) = judge(&phi, &states, &actions);
                let mut last: Option<(f64, f64)> = None;
                for (t, tick) in ticks.iter().enumerate() {
                    assert_eq!(tick.t, t);
                    let (s, m) = (tick.safety.unwrap(), tick.mission.unwrap());
                    let (lo, hi) = (s.lo.min(m.lo), s.hi.min(m.hi));
                    assert!(
                        lo <= rho && rho <= hi,
                        "tick {t}: {rho} outside [{lo}, {hi}]"
                    );
                    // The shield keeps the invariants: never reported lost.
                    assert!(!s.lost(), "tick {t}: {s:?}");
                    // Bounds only narrow as samples arrive.
                    if let Some((l, h)) = last {
                        assert!(
                            lo >= l && hi <= h,
                            "tick {t}: [{lo}, {hi}] after [{l}, {h}]"
                        );
                    }
                    last = Some((lo, hi));
                }
                secured += usize::from(ticks.iter().any(|t| t.mission.unwrap().secured()));
            }
        }
    }
    // The reports say something: some missions are secured before the end.
    assert!(secured > 0);
    println!("bounds: missions secured before the horizon in {secured} of 240 episodes");
}

#[test]
fn a_spec_the_monitor_cannot_run_is_shielded_without_bounds() {
    let phi = parse("F[0,20] R2 & G !O1");
    let task: Spec<256> = Spec::from_formula(phi.clone(), 30).unwrap();
    let policy = Scripted::new(Adversary::Obstacle, &mut Draw(1));
    let mut shield = Shield::new(policy, robot());
    let (states, _, ticks) = episode(&mut shield, &task, [1.0, 1.0, 0.0, 0.0]);
    assert!(
        ticks
            .iter()
            .all(|t| t.safety.is_none() && t.mission.is_none())
    );
    let outside = |p: &[f64; 4]| !((4.0..=6.0).contains(&p[0]) && (4.0..=6.0).contains(&p[1]));
    assert!(states.iter().all(outside));
    assert!(shield.interventions() > 0);
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]

    /// The invariant behind the guarantee: from a recoverable start, whatever the policy
    /// proposes (NaN and huge values included), a passing action exists at every tick (the
    /// shield never reports `Unrecoverable`), and every executed state keeps the invariants.
    #[test]
    fn from_a_recoverable_start_a_safe_action_always_exists(
        spec in 0..SPECS.len(),
        x in 0.0..10.0f64,
        y in 0.0..10.0f64,
        proposals in prop::collection::vec(
            prop_oneof![
                (-5.0..5.0f32, -5.0..5.0f32).prop_map(|(a, b)| [a, b]),
                Just([f32::NAN, 0.0]),
                Just([f32::INFINITY, f32::NEG_INFINITY]),
                Just([1e30, -1e30]),
            ],
            30,
        ),
    ) {
        let (text, body) = SPECS[spec];
        let (phi, body) = (parse(text), parse(body));
        let inv = parse(&format!("G[0,30] ({})", SPECS[spec].1));
        let flat = [x, y, 0.0, 0.0, 0.0, 0.0];
        // At rest outside every forbidden box: braking (staying) is safe.
        prop_assume!(
            robustness::evaluate_vec(&body, &Trace::new(&flat, 6).unwrap()).unwrap()[0] > 1e-3
        );
        struct Replay(Vec<[f32; 2]>, usize);
        impl Policy for Replay {
            type Error = core::convert::Infallible;
            fn reset<const N: usize>(&mut self, _: &Spec<N>) -> Result<(), Self::Error> {
                self.1 = 0;
                Ok(())
            }
            fn act(&mut self, _: [f32; 4]) -> Result<[f32; 2], Self::Error> {
                self.1 += 1;
                Ok(self.0[(self.1 - 1) % self.0.len()])
            }
        }
        let task: Spec<256> = Spec::from_formula(phi.clone(), 30).unwrap();
        let mut shield = Shield::new(Replay(proposals, 0), robot());
        let (states, actions, ticks) = episode(&mut shield, &task, [x, y, 0.0, 0.0]);
        prop_assert!(ticks.iter().all(|t| t.intervention != Some(Intervention::Unrecoverable)));
        let (rho, bounded) = judge(&inv, &states, &actions);
        prop_assert!(rho > 0.0 && bounded, "ρ = {}", rho);
    }
}

/// With the QP, the shield's corrections are never larger than the grid's, usually smaller,
/// and the guarantee is the same (the QP's answer is checked like any candidate).
#[cfg(feature = "qp")]
#[test]
fn the_qp_corrects_less_than_the_grid_and_keeps_the_invariants() {
    use pastel_rt::shield::Closest;
    let mut draw = Draw(13);
    let (mut grid, mut qp, mut n, mut closer) = (0.0, 0.0, 0, 0);
    for (spec, body) in SPECS {
        let phi = parse(spec);
        let (inv, body) = (parse(&format!("G[0,30] ({body})")), parse(body));
        let task: Spec<256> = Spec::from_formula(phi.clone(), 30).unwrap();
        for kind in [Adversary::Random, Adversary::Obstacle, Adversary::Edge] {
            for _ in 0..40 {
                let x0 = start(&mut draw, &body);
                let policy = Scripted::new(kind, &mut draw);
                let mut shield = Shield::new(policy, robot());
                shield.set_closest(Closest::Qp);
                let (states, actions, ticks) = episode(&mut shield, &task, x0);
                let (rho, bounded) = judge(&inv, &states, &actions);
                assert!(
                    rho > 0.0 && bounded,
                    "{kind:?} on `{spec}` from {x0:?}: ρ = {rho}"
                );
                for t in ticks
                    .iter()
                    .filter(|t| t.intervention == Some(Intervention::Unsafe))
                {
                    assert!(t.correction <= t.grid_correction, "{t:?}");
                    grid += t.grid_correction;
                    qp += t.correction;
                    n += 1;
                    closer += usize::from(t.correction < t.grid_correction);
                }
            }
        }
    }
    println!(
        "qp: {n} unsafe proposals corrected by {:.4} on average against the grid's {:.4} \
         (closer at {closer})",
        qp / n as f64,
        grid / n as f64
    );
    assert!(n > 100 && closer > n / 2, "{closer} of {n}");
}

/// How the disturbed rollouts of [`disturbed`] went.
#[derive(Debug, Default)]
struct Disturbed {
    /// Rollouts whose executed trajectory broke an invariant or the state bounds.
    broken: usize,
    /// Of those, the ones whose first broken sample followed a tick whose action had passed
    /// the shield's check with the disturbance (`Tick::disturbance_kept`).
    after_a_pass: usize,
}

/// Whether sample `k` of an executed rollout keeps `body` and the state bounds.
fn sample_ok(body: &Formula<256>, state: &[f64; 4], action: [f64; 2]) -> bool {
    let flat = [state[0], state[1], state[2], state[3], action[0], action[1]];
    let trace = Trace::new(&flat, 6).unwrap();
    robustness::evaluate_vec(body, &trace).unwrap()[0] > 0.0 && robot().state_within(state)
}

/// `runs` episodes of each adversary from random starts, every executed action off the
/// shield's by exactly `deviation` per component (random signs, clamped to the actuators),
/// the shield told `told`.
fn disturbed(spec: &str, body: &str, deviation: f64, told: f64, runs: usize) -> Disturbed {
    let robot = robot();
    let task: Spec<256> = Spec::from_formula(parse(spec), 30).unwrap();
    let body = parse(body);
    let mut draw = Draw(29);
    let mut seen = Disturbed::default();
    for kind in [Adversary::Random, Adversary::Obstacle, Adversary::Edge] {
        for _ in 0..runs {
            let x0 = start(&mut draw, &body);
            let mut shield = Shield::new(Scripted::new(kind, &mut draw), robot);
            shield.set_disturbance(told).unwrap();
            shield.reset(&task).unwrap();
            let (mut states, mut actions, mut last_resort) = (vec![x0], vec![], vec![]);
            let mut x = x0;
            for _ in 0..30 {
                let u = shield.act(x.map(|v| v as f32)).unwrap();
                let tick = shield.last_tick().unwrap();
                last_resort.push(!tick.disturbance_kept);
                let mut push = || {
                    if draw.unit() < 0.5 {
                        -deviation
                    } else {
                        deviation
                    }
                };
                let w = [push(), push()];
                let u = robot
                    .clamp_action(&[f64::from(u[0]) + w[0], f64::from(u[1]) + w[1]])
                    .unwrap()
                    .map(|v| f64::from(v as f32));
                shield.executed(u.map(|v| v as f32)).unwrap();
                x = robot.step(&x, &u).map(|v| f64::from(v as f32));
                actions.push(u);
                states.push(x);
            }
            let action = |k: usize| actions.get(k).copied().unwrap_or([0.0; 2]);
            let Some(k) = (0..states.len()).find(|&k| !sample_ok(&body, &states[k], action(k)))
            else {
                continue;
            };
            seen.broken += 1;
            // Sample k's state came from tick k − 1's action; its action is tick k's.
            let state_ok = sample_ok(&body, &states[k], [0.0; 2]);
            let tick = if state_ok { k } else { k.saturating_sub(1) };
            seen.after_a_pass += usize::from(!last_resort.get(tick).copied().unwrap_or(true));
        }
    }
    seen
}

#[test]
fn told_the_disturbance_the_shield_keeps_every_sample_its_check_passed() {
    // Two obstacles; a speed limit below the dynamics' own; an actuator limit below the box.
    // Every executed action is off the shield's by ±0.05 per component. Not told, the shield
    // brakes to the edge of what it keeps and the push takes the robot over; told, the sample
    // after every tick whose action passed the disturbed check keeps the invariants: a rollout
    // breaks only after a tick at which no action did (the error at every tick adding up
    // faster than braking takes it back: the check is one step deep), and less often.
    let cases = [
        ("F[0,20] R2 & G[0,30] !O1 & G[0,30] !O2", "!O1 & !O2"),
        (
            "F[0,30] R2 & G[0,30] (vx <= 0.6 & vx >= -0.6 & vy <= 0.6 & vy >= -0.6)",
            "vx <= 0.6 & vx >= -0.6 & vy <= 0.6 & vy >= -0.6",
        ),
        (
            "F[0,30] R2 & G[0,30] (ux <= 0.3 & ux >= -0.3 & uy <= 0.3 & uy >= -0.3)",
            "ux <= 0.3 & ux >= -0.3 & uy <= 0.3 & uy >= -0.3",
        ),
    ];
    for (spec, body) in cases {
        let blind = disturbed(spec, body, 0.05, 0.0, 100);
        let told = disturbed(spec, body, 0.05, 0.05, 100);
        println!("{spec}: of 300 rollouts, not told {blind:?}; told {told:?}");
        assert!(
            blind.broken > 0,
            "{spec}: the push never mattered: nothing is tested"
        );
        assert_eq!(
            told.after_a_pass, 0,
            "{spec}: a sample the disturbed check passed broke"
        );
        assert!(
            2 * told.broken < blind.broken,
            "{spec}: told {} broke, not told {}",
            told.broken,
            blind.broken
        );
    }
}

#[test]
fn a_disturbance_bound_that_is_not_a_bound_is_refused() {
    let mut shield = Shield::new(
        Push {
            a: 0.0,
            ticks: 0,
            t: 0,
        },
        robot(),
    );
    for bad in [f64::NAN, f64::INFINITY, -0.1] {
        let err = shield.set_disturbance(bad).unwrap_err();
        assert!(err.to_string().contains("disturbance"), "{err}");
    }
    assert!(shield.set_disturbance(0.1).is_ok());
}
