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

/// Block totals kept by [`Streaming`]: a window touches at most 5 blocks.
const TOTALS: usize = 8;

/// Buffer length (values) that a [`Streaming`] window of width `w` needs.
pub(crate) const fn streaming_len(w: usize) -> usize {
    if w <= 1 { 0 } else { 2 * w + TOTALS }
}

/// A sliding min/max over the last `w` pushed values with **worst-case** O(1) work per push.
///
/// van Herk–Gil-Werman de-amortised: blocks of `s = ⌊w/2⌋` values. A window of width `w >= 2s`
/// is a suffix of an old block, at most a few whole blocks (their totals are kept), and a
/// prefix of the current block (a running aggregate). The suffix aggregates of each block are
/// computed one per push while the *next* block arrives, and are first needed only after that,
/// so no push ever does more than: one suffix step, one prefix step and at most five combines.
/// The values live in a caller-given buffer of [`streaming_len`]`(w)`:
/// `values (w) | suffixes (w) | block totals (8)`.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Streaming<F> {
    w: usize,
    s: usize,
    count: usize,
    prefix: F,
}

impl<F: Real> Streaming<F> {
    pub(crate) fn new(w: usize) -> Self {
        Streaming {
            w,
            s: (w / 2).max(1),
            count: 0,
            prefix: F::ZERO,
        }
    }

    pub(crate) fn reset(&mut self) {
        self.count = 0;
    }

    pub(crate) fn width(&self) -> usize {
        self.w
    }

    /// Pushes `v`; once `w` values have arrived, returns `op` over the newest `w`.
    #[inline]
    pub(crate) fn push(&mut self, buf: &mut [F], v: F, op: fn(F, F) -> F) -> Option<F> {
        let (w, s, c) = (self.w, self.s, self.count);
        self.count = c + 1;
        if w <= 1 {
            return Some(v);
        }
        let (values, rest) = buf.split_at_mut(w);
        let (suffix, totals) = rest.split_at_mut(w);
        values[c % w] = v;
        let (block, j) = (c / s, c % s);
        self.prefix = if j == 0 { v } else { op(self.prefix, v) };
        if j == s - 1 {
            totals[block % TOTALS] = self.prefix;
        }
        // One step of the previous block's suffix aggregates, last element first.
        if block >= 1 {
            let idx = block * s - 1 - j;
            let p = idx % w;
            suffix[p] = if j == 0 {
                values[p]
            } else {
                op(values[p], suffix[(idx + 1) % w])
            };
        }
        if c + 1 < w {
            return None;
        }
        // Window [start, c]: a suffix (or whole) of block `first`, whole blocks, then the prefix.
        let start = c + 1 - w;
        let first = start / s;
        let head = if start % s == 0 {
            totals[first % TOTALS]
        } else {
            suffix[start % w]
        };
        let mut acc = op(head, self.prefix);
        for b in first + 1..block {
            acc = op(acc, totals[b % TOTALS]);
        }
        Some(acc)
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

    #[test]
    fn streaming_matches_naive_for_every_width() {
        let x: [f64; 200] = core::array::from_fn(|i| ((i * 7919 + 13) % 101) as f64 - 50.0);
        let mut buf = [0.0; 2 * 64 + 8];
        for w in 1..=64 {
            for op in [f64::min as fn(f64, f64) -> f64, f64::max] {
                let mut win = Streaming::new(w);
                for (c, &v) in x.iter().enumerate() {
                    let got = win.push(&mut buf, v, op);
                    if c + 1 < w {
                        assert_eq!(got, None);
                    } else {
                        let naive = x[c + 1 - w..=c].iter().copied().reduce(op).unwrap();
                        assert_eq!(got, Some(naive), "w={w} c={c}");
                    }
                }
            }
        }
    }
}
