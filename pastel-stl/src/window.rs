//! Sliding-window min and max in O(1) per output, whatever the window width.
//!
//! The van Herk–Gil-Werman scheme: cut the input into blocks of the window width `w`; every
//! window of width `w` is a suffix of one block followed by a prefix of the next, so
//! `out[i] = op(suffix[i], prefix[i + w - 1])`. That is three `op`s per output in the worst
//! case, with no data-dependent branches, against `w - 1` for the naive scan.

use crate::Real;

/// `out[i] = op(x[i], …, x[i + w - 1])` for every `i < out.len()`.
///
/// Reads `x[.. out.len() + w - 1]`; `suffix` is scratch of at least that length. `w >= 1`.
pub(crate) fn sliding<F: Real>(
    x: &[F],
    w: usize,
    out: &mut [F],
    suffix: &mut [F],
    op: fn(F, F) -> F,
) {
    if out.is_empty() {
        return;
    }
    if w == 1 {
        out.copy_from_slice(&x[..out.len()]);
        return;
    }
    let m = out.len() + w - 1;
    let (x, suffix) = (&x[..m], &mut suffix[..m]);
    // Suffix aggregate within each block, scanning backwards.
    suffix[m - 1] = x[m - 1];
    for j in (0..m - 1).rev() {
        suffix[j] = if (j + 1) % w == 0 {
            x[j]
        } else {
            op(x[j], suffix[j + 1])
        };
    }
    // Prefix aggregate within each block, scanning forwards, combined as it goes.
    let mut prefix = x[0];
    for j in 0..m {
        prefix = if j % w == 0 { x[j] } else { op(prefix, x[j]) };
        if j + 1 >= w {
            let i = j + 1 - w;
            out[i] = op(suffix[i], prefix);
        }
    }
}

/// `out[i] = op(x[i], …, x[x.len() - 1])`: the aggregate of every suffix.
pub(crate) fn suffixes<F: Real>(x: &[F], out: &mut [F], op: fn(F, F) -> F) {
    let n = out.len();
    if n == 0 {
        return;
    }
    let mut acc = x[x.len() - 1];
    for j in (n..x.len()).rev() {
        acc = op(acc, x[j]);
    }
    for i in (0..n).rev() {
        acc = op(acc, x[i]);
        out[i] = acc;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sliding_matches_naive_for_every_width() {
        let x: [f64; 23] = core::array::from_fn(|i| ((i * 7919) % 23) as f64 - 11.0);
        for w in 1..=x.len() {
            let n = x.len() + 1 - w;
            let mut out = [0.0; 23];
            let mut scratch = [0.0; 23];
            sliding(&x, w, &mut out[..n], &mut scratch, f64::min);
            for i in 0..n {
                let naive = x[i..i + w].iter().copied().fold(f64::INFINITY, f64::min);
                assert_eq!(out[i], naive, "w={w} i={i}");
            }
        }
    }

    #[test]
    fn suffixes_match_naive() {
        let x = [3.0, -1.0, 4.0, 1.0, -5.0, 9.0];
        let mut out = [0.0; 4];
        suffixes(&x, &mut out, f64::max);
        assert_eq!(out, [9.0, 9.0, 9.0, 9.0]);
        suffixes(&x, &mut out, f64::min);
        assert_eq!(out, [-5.0, -5.0, -5.0, -5.0]);
    }
}
