//! The process heap while training. burn's CPU backend (`flex`) allocates a new buffer for
//! every tensor op, megabytes each at training sizes (a batch of 64 PASTEL sequences: 12 MB for
//! one MLP activation). glibc's malloc serves blocks that large with `mmap` and hands them back
//! to the kernel when they are freed, so the next op takes fresh pages: page faults and
//! zeroing, 13 % of a training step on this project's machine. With the thresholds raised, the
//! freed blocks stay in the heap and the next op reuses them.

/// The largest block glibc serves from its heap instead of `mmap`: its ceiling on 64-bit
/// targets (`HEAP_MAX_SIZE / 2`); a value above it is refused.
#[cfg(all(target_os = "linux", target_env = "gnu"))]
const MMAP_THRESHOLD: libc::c_int = 32 << 20;

/// Free memory at the top of the heap that glibc keeps instead of returning it: more than a
/// training step's working set at the default size.
#[cfg(all(target_os = "linux", target_env = "gnu"))]
const TRIM_THRESHOLD: libc::c_int = 1 << 30;

/// Keeps freed blocks up to 32 MiB in this process's heap for reuse (glibc's `mallopt`).
/// Process-wide, so the binaries call it first thing (`pastel-export`'s `train` and
/// `evaluate`, the training-step bench); a program that links the crate decides for itself.
/// Returns whether the allocator took both settings: `false` without glibc, where there is
/// nothing to set.
pub fn keep_freed_blocks() -> bool {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    {
        // SAFETY: `mallopt` only sets two of glibc's thresholds, validates its arguments
        // (returning 0 for one it refuses) and is safe to call at any time.
        let mmap = unsafe { libc::mallopt(libc::M_MMAP_THRESHOLD, MMAP_THRESHOLD) };
        // SAFETY: as above.
        let trim = unsafe { libc::mallopt(libc::M_TRIM_THRESHOLD, TRIM_THRESHOLD) };
        mmap == 1 && trim == 1
    }
    #[cfg(not(all(target_os = "linux", target_env = "gnu")))]
    {
        false
    }
}

#[cfg(test)]
mod tests {
    #[test]
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    fn glibc_takes_both_thresholds() {
        assert!(super::keep_freed_blocks());
    }
}
