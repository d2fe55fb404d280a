//! Large values built on a stack of their own. The runtime's monitors, planners, shields and
//! specs are built by value before they are boxed, so building one takes more stack than a
//! Python thread may have: in a thread of musl's default stack (128 KiB) or of
//! `threading.stack_size(512 * 1024)`, `Monitor(...)`, `Planner(...)`, `rollout(...)` and
//! `spec_tokens(...)` overflowed it and the interpreter died of SIGSEGV (the deepest build, a
//! monitor, takes about 1 MiB). [`big_stack`] builds them where they fit: at once when the
//! calling thread's stack has [`ROOM`] left ([`has_room`]), else on a helper thread of
//! [`STACK`] bytes of stack, which costs its start and the faulting-in of the stack it uses
//! (some hundreds of microseconds), in small threads only.
//!
//! The rest (parsing, evaluating, pushing, acting, resetting, the scenario) runs in a thread
//! of 128 KiB; docs/python.md states that floor.

use std::cell::Cell;

use pyo3::exceptions::PyRuntimeError;
use pyo3::prelude::*;
use pyo3::sync::PyOnceLock;

/// The helper thread's stack: an order of magnitude above the deepest build measured.
/// Reserved, touched only as deep as used.
const STACK: usize = 16 << 20;

/// Stack left that lets a build run on the calling thread.
const ROOM: usize = 4 << 20;

/// What a thread's stack is, once found.
#[derive(Clone, Copy)]
enum Stack {
    /// Python's main thread: the process's stack (`ulimit -s`), as CPython itself assumes.
    Main,
    /// A thread stack whose lowest byte is this.
    Floor(usize),
    /// Not found: the helper thread builds.
    Unknown,
}

thread_local! {
    /// This OS thread's stack, once asked.
    static STACK_OF_THREAD: Cell<Option<Stack>> = const { Cell::new(None) };
}

/// Address of a byte on the caller's stack, now.
#[inline(never)]
fn here() -> usize {
    let probe = 0_u8;
    std::hint::black_box(std::ptr::addr_of!(probe)) as usize
}

/// Whether the calling thread is Python's main thread (`threading.main_thread()`); false
/// when it cannot be known.
fn on_main_thread(py: Python<'_>) -> bool {
    static MAIN_THREAD: PyOnceLock<Py<PyAny>> = PyOnceLock::new();
    static GET_IDENT: PyOnceLock<Py<PyAny>> = PyOnceLock::new();
    (|| -> PyResult<bool> {
        let main = MAIN_THREAD
            .import(py, "threading", "main_thread")?
            .call0()?;
        let ident = GET_IDENT.import(py, "_thread", "get_ident")?.call0()?;
        main.getattr("ident")?.eq(ident)
    })()
    .unwrap_or(false)
}

/// The lowest byte of the calling thread's stack, read from `/proc/self/maps`: the mapping
/// that holds the stack, when a guard page (a mapping of no access) lies right below it, as
/// glibc and musl lay a thread's stack out. None for anything else (a stack of the
/// program's own making, another system): then the helper thread builds.
fn thread_stack_floor() -> Option<usize> {
    if !cfg!(target_os = "linux") {
        return None;
    }
    let at = here();
    let maps = std::fs::read_to_string("/proc/self/maps").ok()?;
    let mut below: Option<(usize, bool)> = None; // the previous mapping's end, and no access
    for line in maps.lines() {
        let mut fields = line.split_whitespace();
        let (start, end) = fields.next()?.split_once('-')?;
        let (start, end) = (
            usize::from_str_radix(start, 16).ok()?,
            usize::from_str_radix(end, 16).ok()?,
        );
        let guard = fields.next()?.starts_with("---");
        if (start..end).contains(&at) {
            return below
                .is_some_and(|(below_end, no_access)| no_access && below_end == start)
                .then_some(start);
        }
        below = Some((end, guard));
    }
    None
}

/// Whether the calling thread's stack has [`ROOM`] left: Python's main thread, or a thread
/// stack found with that much below the caller (what the stack is, kept per thread).
pub fn has_room(py: Python<'_>) -> bool {
    let stack = STACK_OF_THREAD.get().unwrap_or_else(|| {
        let stack = if on_main_thread(py) {
            Stack::Main
        } else {
            thread_stack_floor().map_or(Stack::Unknown, Stack::Floor)
        };
        STACK_OF_THREAD.set(Some(stack));
        stack
    });
    match stack {
        Stack::Main => true,
        Stack::Floor(floor) => here().saturating_sub(floor) >= ROOM,
        Stack::Unknown => false,
    }
}

/// `f()` in a frame of its own: never inlined, so that the large values `f` builds are not in
/// the frame of a caller that sends `f` to the helper thread (a frame is allocated whole on
/// entry: it overflowed a small stack before the helper was asked).
#[inline(never)]
fn here_and_now<T>(f: impl FnOnce() -> T) -> T {
    f()
}

/// `f()`: at once when the caller's stack has room (`room`, from [`has_room`]), else on a
/// scoped thread of [`STACK`] bytes of stack that the caller waits for (`f` is `Send`: it
/// takes no Python object). A panic in `f` resumes in the caller.
///
/// # Errors
/// RuntimeError if the thread cannot be started (the system's limit on threads or memory).
pub fn big_stack<T: Send>(room: bool, f: impl FnOnce() -> T + Send) -> PyResult<T> {
    if room {
        return Ok(here_and_now(f));
    }
    std::thread::scope(|scope| {
        let worker = std::thread::Builder::new()
            .name("pastel-build".into())
            .stack_size(STACK)
            .spawn_scoped(scope, f)
            .map_err(|e| {
                PyRuntimeError::new_err(format!(
                    "cannot start the thread that builds the value (its {} MiB stack): {e}",
                    STACK >> 20
                ))
            })?;
        worker
            .join()
            .map_err(|panic| std::panic::resume_unwind(panic))
    })
}
