//! Exercises the no_std API end to end: parse, evaluate offline and online in `f32`, in
//! fixed memory; read a weight file and decode with it; plan a closed-loop rollout, bare and
//! through the safety shield.
//! Exit status 0 means every value came out as expected.

#![no_std]
#![no_main]

use core::panic::PanicInfo;

use pastel_stl::{Formula, Monitor, Trace, gradient, robustness};

#[panic_handler]
fn panic(_: &PanicInfo) -> ! {
    loop {}
}

// SAFETY: the symbol is referenced by the precompiled `core` for unwinding tables only; with
// `panic = "abort"` it is never called.
#[unsafe(no_mangle)]
pub extern "C" fn rust_eh_personality() {}

fn check() -> Result<(), u8> {
    let channels = ["x", "y"];
    let spec = "let R1 = x >= 1 & x <= 3 & y >= 7 & y <= 9;
                F[0,3] R1 & G[0,3] !(x >= 4 & x <= 6 & y >= 4 & y <= 6)";
    let phi: Formula<64> = Formula::parse(spec, &channels).map_err(|_| 1)?;
    let samples: [f32; 10] = [0.0, 5.0, 1.0, 6.0, 2.0, 7.5, 2.0, 8.0, 2.5, 8.5];
    let trace = Trace::new(&samples, 2).map_err(|_| 2)?;
    let mut scratch = [0.0_f32; 256];
    let rho = robustness::evaluate(&phi, &trace, &mut scratch).map_err(|_| 3)?;
    // Defined at t = 0, 1; R1 is reached with margin 1 (at (2, 8)), the obstacle never touched.
    if rho != [1.0, 1.0] {
        return Err(4);
    }
    // Its gradient without a heap: ρ = 1 is R1's `x >= 1` at sample 3 (a four-way tie there,
    // broken to the left), so the subgradient is 1 on that one value. The smooth value lies
    // within its bound below; at the centre of R1 its four faces' pulls cancel, and the
    // runner-up sample 2 (y = 7.5, half a unit inside) is pulled up into R1.
    let mut grad = [0.0_f32; 10];
    let mut big = [0.0_f32; 1024];
    let exact = gradient::exact(&phi, &trace, &mut grad, &mut big).map_err(|_| 40)?;
    let one_value = grad.iter().filter(|&&g| g != 0.0).count() == 1;
    if exact.rho != 1.0 || grad[6] != 1.0 || !one_value {
        return Err(41);
    }
    let soft = gradient::smooth(&phi, &trace, 0.05, &mut grad, &mut big).map_err(|_| 42)?;
    let bound = gradient::smooth_bound(&phi, 5, 0.05) as f32;
    let finite = grad.iter().all(|g| g.is_finite());
    if !(soft <= 1.0 && soft >= 1.0 - bound && grad[5] > 0.0 && finite) {
        return Err(43);
    }
    // The online monitor, in fixed memory: the same values, one sample at a time.
    let mut monitor: Monitor<f32, 64, 128> = Monitor::new(&phi).map_err(|_| 6)?;
    let mut online = [0.0_f32; 2];
    let mut count = 0;
    for sample in samples.chunks_exact(2) {
        if let Some((t, r)) = monitor.push(sample).map_err(|_| 7)?.robustness {
            online[t] = r;
            count += 1;
        }
    }
    if count != 2 || online != [1.0, 1.0] || monitor.push(&[f32::NAN, 0.0]).is_ok() {
        return Err(8);
    }
    // Errors still work without `std`: an unknown channel is positioned.
    match pastel_stl::parse("G[0,5] (x > 0 & z < 1)", &channels) {
        Err(e) if e.offset == 16 => {}
        _ => return Err(5),
    }
    // The runtime's weight reader: a header of the right magic, version and length whose
    // checksum is wrong is refused by the checksum, without an allocator.
    let mut file = [0_u8; 256];
    file[..8].copy_from_slice(&pastel_rt::weights::MAGIC);
    file[8..12].copy_from_slice(&pastel_rt::weights::VERSION.to_le_bytes());
    file[16..24].copy_from_slice(&256_u64.to_le_bytes());
    match pastel_rt::weights::Weights::parse(&file) {
        Err(pastel_rt::weights::WeightsError::Checksum { stored: 0, .. }) => {}
        _ => return Err(9),
    }
    decode()
}

/// A weight file in flash, aligned so that its tensors are read in place: a tiny PASTEL
/// (d = 4, 2 layers, 3 steps; a seed of the weights fuzz corpus).
#[repr(C, align(64))]
struct Aligned<T: ?Sized>(T);

static TINY_PASTEL: &Aligned<[u8]> = &Aligned(*include_bytes!("../tiny-pastel.pstw"));

/// The native decoder without `std` or a heap: a tiny PASTEL's spec and three steps of
/// tokens, the cache on the stack; every prediction finite, the full cache refused.
fn decode() -> Result<(), u8> {
    use pastel_rt::{Decoder, KvCache, Token, weights::Weights};
    let weights = Weights::parse(&TINY_PASTEL.0).map_err(|_| 10)?;
    let decoder = Decoder::new(weights);
    let mut storage = [0.0_f32; 1024];
    let n = KvCache::required_len(decoder.header());
    let mut cache =
        KvCache::new(decoder.header(), storage.get_mut(..n).ok_or(11)?).map_err(|_| 12)?;
    decoder
        .set_spec(&mut cache, &[0.1, -0.2, 0.3, 0.05])
        .map_err(|_| 13)?;
    for t in 0..3 {
        decoder.step(&mut cache, Token::Spec).map_err(|_| 14)?;
        let p = decoder
            .step(&mut cache, Token::State([t as f32, 2.0, 0.0, 0.0]))
            .map_err(|_| 15)?;
        let q = decoder
            .step(&mut cache, Token::Action(p.action))
            .map_err(|_| 16)?;
        if !p.action.iter().chain(&q.next_state).all(|v| v.is_finite()) {
            return Err(17);
        }
    }
    match decoder.step(&mut cache, Token::Spec) {
        Err(pastel_rt::DecodeError::CacheFull { capacity: 9 }) => {}
        _ => return Err(18),
    }
    rollout()
}

/// The microcontroller check's tiny PASTEL (d = 4, 31 steps, 32 spec tokens).
static TINY_ROLLOUT: &Aligned<[u8]> =
    &Aligned(*include_bytes!("../../mcu-check/tiny-rollout.pstw"));

/// A full closed-loop rollout through the native decoder without `std` or a heap: the spec
/// tokenized and encoded on board, 30 ticks of the planner through the double integrator,
/// every executed state finite and inside the workspace.
fn rollout() -> Result<(), u8> {
    use pastel_rt::dynamics::DoubleIntegrator;
    use pastel_rt::policy::{Native, Planner};
    use pastel_rt::shield::Shield;
    use pastel_rt::spec::Spec;
    let weights = pastel_rt::weights::Weights::parse(&TINY_ROLLOUT.0).map_err(|_| 20)?;
    let mut storage = [0.0_f32; 1_721];
    let native = Native::new(weights, &mut storage).map_err(|_| 21)?;
    let robot =
        DoubleIntegrator::double_integrator([0.0, 10.0, 0.0, 10.0], 1.0, 0.5).map_err(|_| 22)?;
    let mut policy = Planner::new(native, &robot, 30).map_err(|_| 23)?;
    // Parsed, split and tokenized on board into one value every policy is reset with.
    let spec: Spec<64> = Spec::parse(
        "let R1 = x >= 1 & x <= 3 & y >= 7 & y <= 9;
         let O1 = x >= 4 & x <= 6 & y >= 4 & y <= 6;
         F[0,15] G[0,10] R1 & G[0,30] !O1",
        30,
    )
    .map_err(|_| 24)?;
    let (mut states, mut actions) = ([[0.0_f64; 4]; 31], [[0.0_f64; 2]; 30]);
    let outcome = pastel_rt::rollout::rollout(
        &mut policy,
        &robot,
        &spec,
        [5.0, 1.0, 0.0, 0.0],
        &mut states,
        &mut actions,
    )
    .map_err(|_| 26)?;
    let moved = actions.iter().any(|a| a != &[0.0, 0.0]);
    // The same planner through the safety shield: no state in the obstacle or out of bounds.
    let mut shield: Shield<_, 64, 256> = Shield::with_capacity(policy, robot);
    pastel_rt::rollout::rollout(
        &mut shield,
        &robot,
        &spec,
        [5.0, 1.0, 0.0, 0.0],
        &mut states,
        &mut actions,
    )
    .map_err(|_| 29)?;
    let outside = |s: &[f64; 4]| !(4.0..=6.0).contains(&s[0]) || !(4.0..=6.0).contains(&s[1]);
    if !states.iter().all(|s| robot.state_within(s) && outside(s)) {
        return Err(30);
    }
    // Mission guidance inside the shield: two candidates per tick, imagined on a second cache
    // and a copy of the spec's online monitor.
    let policy = shield.into_policy();
    let mut imagined = [0.0_f32; 1_721];
    let native = Native::new(weights, &mut imagined).map_err(|_| 31)?;
    let imagine = Planner::new(native, &robot, 30).map_err(|_| 32)?;
    let guided: pastel_rt::guidance::Guided<_, 64, 256> =
        pastel_rt::guidance::Guided::with_capacity(policy, imagine, robot, (2, 0.2, 1))
            .map_err(|_| 33)?;
    let mut shield: Shield<_, 64, 256> = Shield::with_capacity(guided, robot);
    pastel_rt::rollout::rollout(
        &mut shield,
        &robot,
        &spec,
        [5.0, 1.0, 0.0, 0.0],
        &mut states,
        &mut actions,
    )
    .map_err(|_| 35)?;
    // The last tick still scored its candidates (with nothing left to imagine).
    let scored = shield
        .policy()
        .last_look_ahead()
        .is_some_and(|look| look.candidates > 0 && look.best.is_some());
    if !states.iter().all(|s| robot.state_within(s) && outside(s)) || !scored {
        return Err(36);
    }
    let finite = states.iter().flatten().all(|v| v.is_finite());
    if outcome.non_finite_at.is_some() || !moved || !finite {
        return Err(27);
    }
    // The judge, in scratch this function owns: the obstacle's invariant kept.
    let mut scratch = [0.0_f64; 4096];
    let verdict =
        pastel_rt::judge::judge(&spec, &robot, &states, &actions, &mut scratch).map_err(|_| 37)?;
    if verdict.invariant_violated() || verdict.outside_bounds != 0 {
        return Err(38);
    }
    Ok(())
}

// SAFETY: called once by the C runtime with the usual `argc`/`argv`; we read neither.
#[unsafe(no_mangle)]
pub extern "C" fn main(_argc: i32, _argv: *const *const u8) -> i32 {
    match check() {
        Ok(()) => 0,
        Err(code) => code as i32,
    }
}
