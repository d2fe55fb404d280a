//! Exercises the no_std API end to end: parse, evaluate offline and online in `f32`, in
//! fixed memory; read a weight file's header.
//! Exit status 0 means every value came out as expected.

#![no_std]
#![no_main]

use core::panic::PanicInfo;

use pastel_stl::{Formula, Monitor, Trace, robustness};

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
    if count != 2 || online != [1.0, 1.0] || !monitor.push(&[f32::NAN, 0.0]).is_err() {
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
    file[8] = 1;
    file[16..24].copy_from_slice(&256_u64.to_le_bytes());
    match pastel_rt::weights::Weights::parse(&file) {
        Err(pastel_rt::weights::WeightsError::Checksum { stored: 0, .. }) => Ok(()),
        _ => Err(9),
    }
}

// SAFETY: called once by the C runtime with the usual `argc`/`argv`; we read neither.
#[unsafe(no_mangle)]
pub extern "C" fn main(_argc: i32, _argv: *const *const u8) -> i32 {
    match check() {
        Ok(()) => 0,
        Err(code) => code as i32,
    }
}
