//! Sliding-window min and max in O(1) per output, whatever the window width.
//!
//! The van Herk–Gil-Werman scheme: cut the input into blocks of the window width `w`; every
//! window of width `w` is a suffix of one block followed by a prefix of the next, so
//! `out[i] = op(suffix[i], prefix[i + w - 1])`. That is three `op`s per output in the worst
//! case, with no data-dependent branches, against `w - 1` for the naive scan.

use crate::Real;

/// `out[i] = op(x[i], …, x[i + w - 1])` for every `i < out.len()`: min or max for exact
/// robustness, their log-sum-exp for the smooth one (`gradient`).
///
/// The scheme only ever combines neighbouring runs, each value once, so it is exact for any
/// associative `op`. Reads `x[.. out.len() + w - 1]`; `suffix` is scratch of at least that
/// length. `w >= 1`.
#[inline(always)]
pub(crate) fn sliding<F: Copy>(
    x: &[F],
    w: usize,
    out: &mut [F],
    suffix: &mut [F],
    op: impl Fn(F, F) -> F,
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
    // Suffix aggregate within each block (the last one may be partial), scanning backwards.
    for start in (0..m).step_by(w) {
        let end = (start + w).min(m);
        suffix[end - 1] = x[end - 1];
        for j in (start..end - 1).rev() {
            suffix[j] = op(x[j], suffix[j + 1]);
        }
    }
    // Prefix aggregate within each block, scanning forwards, combined as it goes. A window
    // that starts a block is that whole block: its prefix alone (combining it with the
    // block's suffix would count the block twice, harmless for min and max, not for a sum).
    let mut prefix = x[0];
    let mut in_block = 0; // j % w, without the division
    for (j, &v) in x.iter().enumerate() {
        prefix = if in_block == 0 { v } else { op(prefix, v) };
        let block_ends = in_block + 1 == w;
        in_block = if block_ends { 0 } else { in_block + 1 };
        if j + 1 >= w {
            let i = j + 1 - w;
            out[i] = if block_ends {
                prefix
            } else {
                op(suffix[i], prefix)
            };
        }
    }
}

/// `out[i] = op(x[i], …, x[x.len() - 1])`: the aggregate of every suffix, for any associative
/// `op`.
#[inline(always)]
pub(crate) fn suffixes<F: Copy>(x: &[F], out: &mut [F], op: impl Fn(F, F) -> F) {
    let n = out.len();
    if n == 0 {
        return;
    }
    // Each value enters the aggregate once (so `op` need not be idempotent).
    let last = x.len() - 1;
    let mut acc = x[last];
    for &v in x[n.min(last)..last].iter().rev() {
        acc = op(v, acc);
    }
    if n == x.len() {
        out[last] = acc;
    }
    for i in (0..n.min(last)).rev() {
        acc = op(x[i], acc);
        out[i] = acc;
    }
}

/// Buffer length (values) that a [`Streaming`] window of width `w` needs (saturating, so that
/// an absurd width reads as "too large" rather than wrapping).
pub(crate) const fn streaming_len(w: usize) -> usize {
    if w <= 1 { 0 } else { w.saturating_mul(2) }
}

/// `min` (`MAX = false`) or `max` (`MAX = true`), chosen at compile time so it inlines.
#[inline(always)]
pub(crate) fn op<F: Real, const MAX: bool>(a: F, b: F) -> F {
    if MAX { a.max2(b) } else { a.min2(b) }
}

/// A sliding min/max over the last `w` pushed values with **worst-case** O(1) work per push.
///
/// van Herk–Gil-Werman de-amortised: blocks of `s = ⌊w/2⌋` values, so `w` is `2s` or `2s + 1`
/// and the window ending in block `b` always starts in block `b − 2` (or at the start of
/// `b − 1`). It is then a suffix of block `b − 2`, the whole block `b − 1` and a prefix of
/// block `b`: two kept block totals, one running prefix, one suffix aggregate. The suffix
/// aggregates of each block are computed one per push while the *next* block arrives, and are
/// first read after that. So every push does one suffix step, one prefix step and at most
/// three min/max, with no loop and no division. The values live in a caller-given buffer of
/// [`streaming_len`]`(w)`: `values (w) | suffixes (w)`.
///
/// The state is four `u32` and three scalars (28 bytes for `f32`, on any target): the block
/// length `s = w / 2` and "a previous block exists" (`count >= s`) are derived, not stored.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Streaming<F> {
    w: u32,
    /// Values pushed, saturating at `w − 1` (the push that fills the window does not count).
    count: u32,
    /// Ring position of the next value, and its position in its block.
    pos: u32,
    j: u32,
    /// Aggregate of the current block so far, and totals of the two blocks before it.
    prefix: F,
    previous: F,
    before_previous: F,
}

impl<F: Real> Streaming<F> {
    /// A window over the last `w` values (`w <= 1`: every value is its own aggregate).
    pub(crate) const fn new(w: u32) -> Self {
        Streaming {
            w,
            count: 0,
            pos: 0,
            j: 0,
            prefix: F::ZERO,
            previous: F::ZERO,
            before_previous: F::ZERO,
        }
    }

    pub(crate) fn reset(&mut self) {
        *self = Self::new(self.w);
    }

    pub(crate) fn width(&self) -> usize {
        self.w as usize
    }

    /// Pushes `v`; once `w` values have arrived, returns min (or max) over the newest `w`.
    #[inline(always)]
    pub(crate) fn push<const MAX: bool>(&mut self, buf: &mut [F], v: F) -> Option<F> {
        let w = self.w as usize;
        if w <= 1 {
            return Some(v);
        }
        let (values, suffix) = buf[..2 * w].split_at_mut(w);
        // Blocks of s values (a shift, not a division); the first block has ended once s
        // values have been counted.
        let s = w / 2;
        let (p, j) = (self.pos as usize, self.j as usize);
        let after_first_block = self.count as usize >= s;
        values[p] = v;
        // The aggregates are read once and written once, at the end: storing `prefix` and then
        // reading it back beside `previous` made LLVM load the pair as one 16-byte value right
        // after the 8-byte store, a failed store-to-load forward (12.7 → 20 ns per push for
        // `G[0,10]` on x86-64 when the pair straddled a cache line).
        let (previous, before_previous) = (self.previous, self.before_previous);
        let prefix = if j == 0 {
            v
        } else {
            op::<F, MAX>(self.prefix, v)
        };
        // One step of the previous block's suffix aggregates, last element first: element
        // `block*s - 1 - j` sits at ring position `p - 1 - 2j` (2j <= w - 2, so one wrap).
        if after_first_block {
            let mut q = p + w - 1 - 2 * j;
            if q >= w {
                q -= w;
            }
            suffix[q] = if j == 0 {
                values[q]
            } else {
                let next = if q + 1 == w { 0 } else { q + 1 };
                op::<F, MAX>(values[q], suffix[next])
            };
        }
        let next = if p + 1 == w { 0 } else { p + 1 };
        self.pos = next as u32;
        let block_ends = j + 1 == s;
        let full = self.count as usize + 1 >= w;
        let result = full.then(|| {
            // The oldest value of the window is at ring position `next` (c + 1 − w ≡ c + 1).
            // It starts at offset j (w odd) or j + 1 (w even) of block b − 2; offset 0 means
            // that block is whole, s (w even, block end) means it starts at block b − 1.
            let whole_previous = op::<F, MAX>(previous, prefix);
            match (w % 2 == 1, j) {
                (true, 0) => op::<F, MAX>(before_previous, whole_previous),
                (false, _) if block_ends => whole_previous,
                _ => op::<F, MAX>(suffix[next], whole_previous),
            }
        });
        if !full {
            self.count += 1;
        }
        self.prefix = prefix;
        if block_ends {
            self.before_previous = previous;
            self.previous = prefix;
            self.j = 0;
        } else {
            self.j = j as u32 + 1;
        }
        result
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
    fn an_associative_op_counts_every_value_once() {
        // A sum is associative but not idempotent: a value counted twice shows.
        let x: [f64; 17] = core::array::from_fn(|i| (1u64 << i) as f64);
        for w in 1..=x.len() {
            let n = x.len() + 1 - w;
            let (mut out, mut scratch) = ([0.0; 17], [0.0; 17]);
            sliding(&x, w, &mut out[..n], &mut scratch, |a, b| a + b);
            for i in 0..n {
                assert_eq!(out[i], x[i..i + w].iter().sum::<f64>(), "w={w} i={i}");
            }
        }
        for n in 1..=x.len() {
            let mut out = [0.0; 17];
            suffixes(&x, &mut out[..n], |a, b| a + b);
            for i in 0..n {
                assert_eq!(out[i], x[i..].iter().sum::<f64>(), "n={n} i={i}");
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
            for max in [false, true] {
                let op = if max { f64::max } else { f64::min };
                let mut win = Streaming::new(w as u32);
                for (c, &v) in x.iter().enumerate() {
                    let got = if max {
                        win.push::<true>(&mut buf, v)
                    } else {
                        win.push::<false>(&mut buf, v)
                    };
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
