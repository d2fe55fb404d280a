//! The signal both benchmarks run on.

use pastel_stl::Real;

/// A deterministic random walk of (x, y) in the 10 × 10 workspace, row-major; x may dip to −1,
/// so that `x > 0` is sometimes violated.
pub fn walk<F: Real>(n: usize) -> Vec<F> {
    let mut state = 0x2545_f491_4f6c_dd1d_u64;
    let mut next = || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        (state >> 11) as f64 / (1u64 << 53) as f64 - 0.5
    };
    let (mut x, mut y) = (5.0_f64, 5.0_f64);
    let mut out = Vec::with_capacity(2 * n);
    for _ in 0..n {
        x = (x + next()).clamp(-1.0, 10.0);
        y = (y + next()).clamp(0.0, 10.0);
        out.push(F::from_f64(x));
        out.push(F::from_f64(y));
    }
    out
}
