//! What every firmware of the check needs from the board: the stack painter that measures a
//! call's stack, the free stack, the tiny model in flash, and the panic and fault handlers
//! (which print over semihosting and end QEMU).

use core::panic::PanicInfo;
use core::ptr::{read_volatile, write_volatile};
use core::sync::atomic::{Ordering, compiler_fence};

use cortex_m_rt::{ExceptionFrame, exception};
use cortex_m_semihosting::{debug, hprintln};

/// The tiny PASTEL of the rollouts, in flash, aligned so that its tensors are read in place.
#[repr(C, align(64))]
pub struct Aligned<T: ?Sized>(pub T);

pub static TINY: &Aligned<[u8]> = &Aligned(*include_bytes!("../tiny-rollout.pstw"));

/// `KvCache::required_len` of the tiny model (checked at run time).
pub const CACHE_LEN: usize = 1_721;

/// The word painted below the stack pointer before a measured call.
const PAINT: u32 = 0xA5A5_A5A5;

// The bottom of the stack (the end of the statics), from cortex-m-rt's `link.x`.
unsafe extern "C" {
    static _stack_end: u32;
}

/// The lowest address the stack may reach.
fn stack_floor() -> usize {
    // Only the symbol's address is taken (safe); it is never read.
    &raw const _stack_end as usize
}

/// Bytes between the stack floor and the stack pointer here.
pub fn stack_available() -> usize {
    cortex_m::register::msp::read() as usize - stack_floor()
}

/// Runs `f` and returns its result with the bytes of stack it used below this frame (which
/// holds the result): paints the free stack, runs `f`, finds the deepest overwritten word.
#[inline(never)]
pub fn measure<R>(f: impl FnOnce() -> R) -> (R, usize) {
    let floor = stack_floor();
    let top = cortex_m::register::msp::read() as usize & !3;
    let mut at = floor;
    while at < top {
        // SAFETY: [floor, top) lies between the end of the statics and the stack pointer: no
        // object lives there and no interrupt is enabled to push onto it. Volatile, so the
        // writes happen even though nothing in the program reads them back.
        unsafe { write_volatile(at as *mut u32, PAINT) };
        at += 4;
    }
    compiler_fence(Ordering::SeqCst);
    let result = opaque(f);
    compiler_fence(Ordering::SeqCst);
    let mut deepest = floor;
    // SAFETY: as above; the words below the stack pointer are plain RAM, read volatile.
    while deepest < top && unsafe { read_volatile(deepest as *const u32) } == PAINT {
        deepest += 4;
    }
    if deepest == floor {
        hprintln!("stack overflow: a call used all {} bytes", top - floor);
    }
    (result, top - deepest)
}

/// Calls `f` in a frame of its own, below the caller's stack pointer.
#[inline(never)]
fn opaque<R>(f: impl FnOnce() -> R) -> R {
    f()
}

/// Ends the firmware: prints `error …` for a failure, then `done`, and exits QEMU with the
/// matching status (what the host test reads).
pub fn finish(result: Result<(), impl core::fmt::Display>) -> ! {
    let code = match result {
        Ok(()) => debug::EXIT_SUCCESS,
        Err(e) => {
            hprintln!("error {}", e);
            debug::EXIT_FAILURE
        }
    };
    hprintln!("done");
    debug::exit(code);
    loop {}
}

#[panic_handler]
fn panic(info: &PanicInfo) -> ! {
    hprintln!("panic {}", info);
    debug::exit(debug::EXIT_FAILURE);
    loop {}
}

#[exception]
unsafe fn HardFault(frame: &ExceptionFrame) -> ! {
    // Reached only while the stack can still take the exception frame. A stack overflow past
    // the RAM cannot: the core locks up (QEMU aborts with "Lockup: can't escalate 3 to
    // HardFault"; a real chip spins), which is why the host bounds every run with a timeout.
    hprintln!("hardfault pc={:#010x}", frame.pc());
    debug::exit(debug::EXIT_FAILURE);
    loop {}
}
