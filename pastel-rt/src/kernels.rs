//! The decoder's kernels: dense layers, LayerNorm, the exact GELU, softmax and one attention
//! head, over plain slices, output first (as llama2.c's `matmul(out, x, w, n, d)`).

use libm::sqrtf;

use crate::weights::Values;

/// `out = x · W + b`, `W` `(n_in, n_out)` row-major as the file stores it (burn's layout): the
/// inner loop runs over the output, contiguous in `W`, so it vectorises.
pub(crate) fn dense(out: &mut [f32], x: &[f32], w: Values<'_>, b: &[f32]) {
    dense_rows(out, x, w, b);
}

/// [`dense`] of `m` rows at once: `out` `(m, n_out)`, `x` `(m, n_in)`, `n_out = b.len()`, `W`
/// in any of the file's encodings, widened to f32 as it is read.
///
/// The weights are most of a token's memory traffic, so each tile of columns of `W` is read
/// once for up to three rows, their sums held in registers across the whole input: `3 × 32`
/// accumulators (12 of AVX2's 16 registers) in the portable and AVX2 builds, `3 × 128` (24 of
/// AVX-512's 32) in the AVX-512 build, whose row of a tile is 512 contiguous bytes of `W`
/// (the main job 0.76× the time of 32-column tiles on this project's AMD EPYC). Every output
/// still sums in one order, `b` first and then `x_i · w_ij` for i = 0, 1, …, each a multiply
/// then an add (no fused multiply-add), so the results are those of one row alone, bit for
/// bit, on every target and with every tile: the AVX-512 and AVX2 builds (picked at run time
/// with `std`) and the portable one agree exactly.
/// An int8 matrix sums `x_i · q_ij` from zero and adds `b_j + s_j · sum` at the end: its
/// scale is applied once per output, not once per weight.
pub(crate) fn dense_rows(out: &mut [f32], x: &[f32], w: Values<'_>, b: &[f32]) {
    match w {
        Values::F32(w) => dense_f32(out, x, w, b),
        Values::F16(w) => dense_f16(out, x, bytemuck::cast_slice(w), b),
        Values::Int8 { scales, values } => dense_i8(out, x, values, scales, b),
    }
}

/// Whether this build of a kernel has AVX-512's 32 vector registers for [`WIDE_TILE`]: the
/// build `multiversion` selected at run time with `std`, the compile-time target without.
#[cfg(feature = "std")]
macro_rules! wide_tiles {
    () => {
        multiversion::target::selected_target!().supports_feature_str("avx512f")
    };
}
#[cfg(not(feature = "std"))]
macro_rules! wide_tiles {
    () => {
        cfg!(target_feature = "avx512f")
    };
}

#[cfg_attr(
    feature = "std",
    multiversion::multiversion(targets("x86_64+avx512f+avx512vl+avx2+fma", "x86_64+avx2+fma"))
)]
fn dense_f32(out: &mut [f32], x: &[f32], w: &[f32], b: &[f32]) {
    rows_in(wide_tiles!(), out, x, w, None, b);
}

#[cfg_attr(
    feature = "std",
    multiversion::multiversion(targets("x86_64+avx512f+avx512vl+avx2+fma", "x86_64+avx2+fma"))
)]
fn dense_f16(out: &mut [f32], x: &[f32], w: &[u16], b: &[f32]) {
    rows_in(wide_tiles!(), out, x, w, None, b);
}

#[cfg_attr(
    feature = "std",
    multiversion::multiversion(targets("x86_64+avx512f+avx512vl+avx2+fma", "x86_64+avx2+fma"))
)]
fn dense_i8(out: &mut [f32], x: &[f32], w: &[i8], scales: &[f32], b: &[f32]) {
    rows_in(wide_tiles!(), out, x, w, Some(scales), b);
}

/// A stored weight, widened to f32 where it is used.
trait Weight: Copy {
    fn widen(self) -> f32;
}

impl Weight for f32 {
    #[inline(always)]
    fn widen(self) -> f32 {
        self
    }
}

impl Weight for i8 {
    #[inline(always)]
    fn widen(self) -> f32 {
        f32::from(self)
    }
}

/// IEEE half-precision bits, as `half::f16::to_f32` for every finite value (the reader refuses
/// the others), but branch-free so that it vectorises: the exponent and mantissa move to
/// f32's places and one multiply by 2^112 moves the bias from 15 to 127, subnormals included.
impl Weight for u16 {
    #[inline(always)]
    fn widen(self) -> f32 {
        let bits = u32::from(self);
        let magnitude = f32::from_bits((bits & 0x7fff) << 13) * f32::from_bits(0x7780_0000);
        f32::from_bits(magnitude.to_bits() | ((bits & 0x8000) << 16))
    }
}

/// [`rows`] with the tile this build has the registers for (`wide`: [`WIDE_TILE`]).
#[inline(always)]
fn rows_in<W: Weight>(
    wide: bool,
    out: &mut [f32],
    x: &[f32],
    w: &[W],
    scales: Option<&[f32]>,
    b: &[f32],
) {
    if wide {
        rows::<WIDE_TILE, W>(out, x, w, scales, b);
    } else {
        rows::<TILE, W>(out, x, w, scales, b);
    }
}

/// The body of [`dense_rows`] for one encoding: `scales` for int8, `None` for the others.
#[inline(always)]
fn rows<const T: usize, W: Weight>(
    out: &mut [f32],
    x: &[f32],
    w: &[W],
    scales: Option<&[f32]>,
    b: &[f32],
) {
    let n_out = b.len();
    debug_assert!(
        n_out > 0 && out.len().is_multiple_of(n_out),
        "whole output rows"
    );
    if n_out == 0 || out.len() < n_out {
        return;
    }
    let rows = out.len() / n_out;
    let n_in = x.len() / rows;
    debug_assert!(x.len() == rows * n_in && w.len() >= n_in * n_out, "shapes");
    if n_in == 0 || w.len() < n_in * n_out || scales.is_some_and(|s| s.len() != n_out) {
        for o in out.chunks_exact_mut(n_out) {
            o.copy_from_slice(b);
        }
        return;
    }
    // Tiles where there are vector registers to hold them; elsewhere (a Cortex-M) their
    // accumulators would live on the stack for nothing, and the columns run one by one.
    let tiled = if TILED { n_out / T * T } else { 0 };
    for j in (0..tiled).step_by(T) {
        let mut r = 0;
        while r < rows {
            match rows - r {
                1 => tile::<1, T, W>(out, x, (w, scales), b, (n_in, n_out), (r, j)),
                2 => tile::<2, T, W>(out, x, (w, scales), b, (n_in, n_out), (r, j)),
                _ => tile::<3, T, W>(out, x, (w, scales), b, (n_in, n_out), (r, j)),
            }
            r += 3;
        }
    }
    // Columns past the last whole tile (all of them untiled), row by row of `W`.
    for (o, x) in out.chunks_exact_mut(n_out).zip(x.chunks_exact(n_in)) {
        let o = &mut o[tiled..];
        match scales {
            None => o.copy_from_slice(&b[tiled..]),
            Some(_) => o.fill(0.0),
        }
        for (xi, row) in x.iter().zip(w.chunks_exact(n_out)) {
            for (o, wij) in o.iter_mut().zip(&row[tiled..]) {
                *o += xi * wij.widen();
            }
        }
        if let Some(s) = scales {
            for ((o, s), b) in o.iter_mut().zip(&s[tiled..]).zip(&b[tiled..]) {
                *o = b + s * *o;
            }
        }
    }
}

/// Columns of `W` a tile holds: four AVX2 vectors; on 32-bit Arm eight of the FPU's 32
/// single-precision registers per row.
const TILE: usize = if cfg!(target_arch = "arm") { 8 } else { 32 };

/// Columns of `W` a tile holds where AVX-512 is: eight of its vectors per row.
const WIDE_TILE: usize = 128;

/// Whether [`dense_rows`] tiles: on targets with vector registers, or an FPU's register file.
const TILED: bool = cfg!(any(
    target_arch = "x86_64",
    target_arch = "aarch64",
    all(target_arch = "arm", target_feature = "fpregs")
));

/// Rows `r..r + R` by columns `j..j + T` of [`dense_rows`], the sums in registers.
#[inline(always)]
fn tile<const R: usize, const T: usize, W: Weight>(
    out: &mut [f32],
    x: &[f32],
    (w, scales): (&[W], Option<&[f32]>),
    b: &[f32],
    (n_in, n_out): (usize, usize),
    (r, j): (usize, usize),
) {
    let mut acc = [[0.0_f32; T]; R];
    if scales.is_none() {
        for a in &mut acc {
            a.copy_from_slice(&b[j..j + T]);
        }
    }
    let x = &x[r * n_in..(r + R) * n_in];
    for (i, row) in w.chunks_exact(n_out).take(n_in).enumerate() {
        // Widened once for the R rows.
        let mut wide = [0.0_f32; T];
        for (v, wij) in wide.iter_mut().zip(&row[j..j + T]) {
            *v = wij.widen();
        }
        for (k, a) in acc.iter_mut().enumerate() {
            let xi = x[k * n_in + i];
            for (a, wij) in a.iter_mut().zip(&wide) {
                *a += xi * wij;
            }
        }
    }
    for (k, a) in acc.iter().enumerate() {
        let o = &mut out[(r + k) * n_out + j..(r + k) * n_out + j + T];
        match scales {
            None => o.copy_from_slice(a),
            Some(s) => {
                for (((o, a), s), b) in o.iter_mut().zip(a).zip(&s[j..j + T]).zip(&b[j..]) {
                    *o = b + s * a;
                }
            }
        }
    }
}

/// LayerNorm over `x` into `out`: `(x − mean) / √(var + eps) · g + b`, biased variance.
pub(crate) fn layer_norm(out: &mut [f32], x: &[f32], g: &[f32], b: &[f32], eps: f32) {
    let n = x.len() as f32;
    let mean = x.iter().sum::<f32>() / n;
    let var = x.iter().map(|v| (v - mean) * (v - mean)).sum::<f32>() / n;
    let inv = 1.0 / sqrtf(var + eps);
    for (((o, v), g), b) in out.iter_mut().zip(x).zip(g).zip(b) {
        *o = (v - mean) * inv * g + b;
    }
}

/// The exact GELU, `x · (1 + erf(x / √2)) / 2`, as burn's, with [`erf`] in place of a libm
/// call so that the loop vectorises.
#[cfg_attr(
    feature = "std",
    multiversion::multiversion(targets("x86_64+avx512f+avx512vl+avx2+fma", "x86_64+avx2+fma"))
)]
pub(crate) fn gelu(x: &mut [f32]) {
    for v in x {
        *v = 0.5 * *v * (1.0 + erf(*v / core::f32::consts::SQRT_2));
    }
}

/// Softmax in place (compiled for AVX-512 and AVX2 with `std`; [`attend`] inlines its body).
#[cfg_attr(
    feature = "std",
    multiversion::multiversion(targets("x86_64+avx512f+avx512vl+avx2+fma", "x86_64+avx2+fma"))
)]
pub(crate) fn softmax(x: &mut [f32]) {
    softmax_inline(x);
}

/// [`softmax`]'s body: the exponentials in one branch-free loop that vectorises, then their
/// sum in order (one chain, as before: the same sum of the same values on every build).
#[inline(always)]
fn softmax_inline(x: &mut [f32]) {
    let max = x.iter().fold(f32::NEG_INFINITY, |m, &v| m.max(v));
    for v in x.iter_mut() {
        *v = exp(*v - max);
    }
    let sum: f32 = x.iter().fold(0.0, |sum, v| sum + v);
    for v in x.iter_mut() {
        *v /= sum;
    }
}

/// `e^x` without a branch, so that a loop of it vectorises (libm's `expf` branches per
/// value): Cephes' `expf` (Cody–Waite reduction by `n · ln 2` in two parts, a degree-6
/// polynomial on `|r| ≤ ln 2 / 2`, then `· 2^n` built from the exponent bits), within two
/// units in the last place of libm's on `[−87, 88]`. Below −87 it is 0 (e^−87 ≈ 1.6e−38 is at
/// f32's smallest normal), above 88 it is e^88, and NaN stays NaN. Plain multiplies and adds
/// (no fused multiply-add) so that every target computes the same bits.
#[inline(always)]
pub(crate) fn exp(x: f32) -> f32 {
    // `clamp` compares and selects, so NaN stays NaN (`max`/`min` would drop it).
    let c = x.clamp(-87.0, 88.0);
    // Round `c / ln 2` to the nearest integer: adding 1.5 · 2^23 leaves no fraction bits.
    const ROUND: f32 = 12_582_912.0;
    let n = (c * core::f32::consts::LOG2_E + ROUND) - ROUND;
    // ln 2 = 355/512 (9 bits, so n · it is exact) − 2.12194440e−4.
    const LN2_HI: f32 = 355.0 / 512.0;
    let r = c - n * LN2_HI;
    let r = r - n * -2.121_944_4e-4;
    let mut p = 1.987_569_1e-4;
    p = p * r + 1.398_199_9e-3;
    p = p * r + 8.333_452e-3;
    p = p * r + 4.166_579_6e-2;
    p = p * r + 1.666_666_6e-1;
    p = p * r + 0.5;
    let y = p * (r * r) + r + 1.0;
    // n ∈ [−126, 127], so 2^n is a normal number; NaN gives n = 0 and stays NaN in y.
    let scale = f32::from_bits(((n as i32 + 127) as u32) << 23);
    if x < -87.0 { 0.0 } else { y * scale }
}

/// `erf(x)` without a branch or a call, so that GELU's loop vectorises: the rational minimax
/// approximation Eigen and XLA use for f32 (`x · P(x²) / Q(x²)` on `x` clamped to `[−4, 4]`,
/// where erf is ±1 in f32), within 1e−6 of libm's `erff` everywhere, the result kept within
/// `[−1, 1]`; NaN stays NaN.
#[inline(always)]
pub(crate) fn erf(x: f32) -> f32 {
    let x = x.clamp(-4.0, 4.0);
    let x2 = x * x;
    let mut p = -2.726_142_4e-10;
    p = p * x2 + 2.770_681_5e-8;
    p = p * x2 + -2.101_024e-6;
    p = p * x2 + -5.692_506_2e-5;
    p = p * x2 + -7.349_906_4e-4;
    p = p * x2 + -2.954_6e-3;
    p = p * x2 + -1.609_603_3e-2;
    let mut q = -1.456_607_15e-5;
    q = q * x2 + -2.133_740_5e-4;
    q = q * x2 + -1.682_827e-3;
    q = q * x2 + -7.373_329_3e-3;
    q = q * x2 + -1.426_473_9e-2;
    (x * p / q).clamp(-1.0, 1.0)
}

pub(crate) fn add(x: &mut [f32], y: &[f32]) {
    for (a, b) in x.iter_mut().zip(y) {
        *a += b;
    }
}

/// Key rows whose scores [`attend`] sums side by side.
const ROWS: usize = 8;

/// One head: `out = softmax(q · K^T · scale) · V` over the `rows` rows of `keys` and `values`
/// (each `(rows, head_dim)`), `scores` the scratch of `rows` values. Compiled as
/// [`dense_rows`] is (the same operations in the same order on every build).
#[cfg_attr(
    feature = "std",
    multiversion::multiversion(targets("x86_64+avx512f+avx512vl+avx2+fma", "x86_64+avx2+fma"))
)]
pub(crate) fn attend(
    out: &mut [f32],
    q: &[f32],
    keys: &[f32],
    values: &[f32],
    scores: &mut [f32],
    scale: f32,
) {
    let hd = q.len();
    if hd == 0 {
        return;
    }
    // Each score sums its products in order, as `Iterator::sum` does (from −0.0), but eight
    // rows' sums run side by side: eight independent chains instead of one long one, and the
    // same bits.
    let rows = scores.len().min(keys.len() / hd);
    let whole = rows / ROWS * ROWS;
    for (s, k) in scores[..whole]
        .chunks_exact_mut(ROWS)
        .zip(keys.chunks_exact(ROWS * hd))
    {
        let mut sums = [-0.0_f32; ROWS];
        for (i, qi) in q.iter().enumerate() {
            for (r, sum) in sums.iter_mut().enumerate() {
                *sum += qi * k[r * hd + i];
            }
        }
        for (s, sum) in s.iter_mut().zip(sums) {
            *s = sum * scale;
        }
    }
    for (s, k) in scores[whole..rows]
        .iter_mut()
        .zip(keys[whole * hd..].chunks_exact(hd))
    {
        *s = q.iter().zip(k).map(|(a, b)| a * b).sum::<f32>() * scale;
    }
    softmax_inline(scores);
    out.fill(0.0);
    for (s, v) in scores.iter().zip(values.chunks_exact(hd)) {
        for (o, vi) in out.iter_mut().zip(v) {
            *o += s * vi;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use alloc::vec::Vec;
    use proptest::prelude::*;

    /// One row at a time, one output at a time: the order every output must sum in.
    fn reference(x: &[f32], w: &[f32], b: &[f32]) -> Vec<f32> {
        let n_out = b.len();
        (0..n_out)
            .map(|j| {
                let mut sum = b[j];
                for (i, xi) in x.iter().enumerate() {
                    sum += xi * w[i * n_out + j];
                }
                sum
            })
            .collect()
    }

    proptest! {
        /// Tiled or not, any number of rows, any width (whole tiles of 32 or of 128 columns, a
        /// remainder, neither):
        /// every row equals the reference bit for bit.
        #[test]
        fn dense_rows_is_each_row_alone(
            rows in 1_usize..9,
            n_in in 1_usize..70,
            n_out in 1_usize..300,
            seed in 0_u32..1000,
        ) {
            let value = |k: usize| {
                let h = (k as u32).wrapping_mul(2_654_435_761).wrapping_add(seed * 97);
                (h % 2001) as f32 / 1000.0 - 1.0
            };
            let x: Vec<f32> = (0..rows * n_in).map(value).collect();
            let w: Vec<f32> = (0..n_in * n_out).map(|k| value(k + 7)).collect();
            let b: Vec<f32> = (0..n_out).map(|k| value(k + 3)).collect();
            let mut out = alloc::vec![f32::NAN; rows * n_out];
            dense_rows(&mut out, &x, Values::F32(&w), &b);
            for (r, out) in out.chunks_exact(n_out).enumerate() {
                let expected = reference(&x[r * n_in..(r + 1) * n_in], &w, &b);
                prop_assert_eq!(out, &expected[..]);
            }

            // f16: widened as it is read, so exactly the f32 kernel on the widened matrix.
            let halves: Vec<half::f16> = w.iter().map(|&v| half::f16::from_f32(v)).collect();
            let widened: Vec<f32> = halves.iter().map(|h| h.to_f32()).collect();
            let mut f16_out = alloc::vec![f32::NAN; rows * n_out];
            dense_rows(&mut f16_out, &x, Values::F16(&halves), &b);
            for (r, out) in f16_out.chunks_exact(n_out).enumerate() {
                let expected = reference(&x[r * n_in..(r + 1) * n_in], &widened, &b);
                prop_assert_eq!(out, &expected[..]);
            }

            // int8: `b_j + s_j · Σ x_i q_ij`, every row and column alike, tiled or not.
            let q: Vec<i8> = w.iter().map(|&v| (v * 127.0) as i8).collect();
            let scales: Vec<f32> = (0..n_out).map(|j| 0.01 + value(j + 11).abs() / 50.0).collect();
            let mut int8_out = alloc::vec![f32::NAN; rows * n_out];
            dense_rows(&mut int8_out, &x, Values::Int8 { scales: &scales, values: &q }, &b);
            for (r, out) in int8_out.chunks_exact(n_out).enumerate() {
                let x = &x[r * n_in..(r + 1) * n_in];
                for (j, got) in out.iter().enumerate() {
                    let mut sum = 0.0_f32;
                    for (i, xi) in x.iter().enumerate() {
                        sum += xi * f32::from(q[i * n_out + j]);
                    }
                    prop_assert_eq!(*got, b[j] + scales[j] * sum);
                }
            }
        }
    }

    proptest! {
        /// Eight rows' scores side by side are each row's sum alone, bit for bit.
        #[test]
        fn attend_is_the_plain_sum_per_row(rows in 1_usize..40, hd in 1_usize..40, seed in 0_u32..500) {
            let value = |k: usize| {
                let h = (k as u32).wrapping_mul(2_246_822_519).wrapping_add(seed * 31);
                (h % 2001) as f32 / 500.0 - 2.0
            };
            let q: Vec<f32> = (0..hd).map(value).collect();
            let keys: Vec<f32> = (0..rows * hd).map(|k| value(k + 101)).collect();
            let values: Vec<f32> = (0..rows * hd).map(|k| value(k + 707)).collect();
            let mut scores = alloc::vec![0.0; rows];
            let mut out = alloc::vec![f32::NAN; hd];
            attend(&mut out, &q, &keys, &values, &mut scores, 0.3);
            let mut expected: Vec<f32> = keys
                .chunks_exact(hd)
                .map(|k| q.iter().zip(k).map(|(a, b)| a * b).sum::<f32>() * 0.3)
                .collect();
            softmax(&mut expected);
            prop_assert_eq!(&scores, &expected);
            let mut o = alloc::vec![0.0_f32; hd];
            for (s, v) in expected.iter().zip(values.chunks_exact(hd)) {
                for (o, vi) in o.iter_mut().zip(v) {
                    *o += s * vi;
                }
            }
            prop_assert_eq!(out, o);
        }
    }

    /// The branch-free `exp` is libm's within 2 units in the last place on its whole range
    /// (a sweep of 2^20 points), 0 below −87, e^88 above 88; NaN stays NaN.
    #[test]
    fn exp_is_libms_within_two_ulp() {
        let steps = 1 << 20;
        for k in 0..=steps {
            let x = -87.0 + 175.0 * k as f32 / steps as f32;
            let (got, want) = (exp(x), libm::expf(x));
            let ulp = (got.to_bits() as i64 - want.to_bits() as i64).abs();
            assert!(ulp <= 2, "exp({x}) = {got}, libm {want}: {ulp} ulp");
        }
        assert_eq!(exp(0.0), 1.0);
        assert_eq!(exp(-87.01), 0.0);
        assert_eq!(exp(f32::NEG_INFINITY), 0.0);
        assert_eq!(exp(f32::INFINITY), exp(88.0));
        assert!(exp(88.0).is_finite());
        assert!(exp(f32::NAN).is_nan());
    }

    /// The branch-free `erf` is within 1e−6 of libm's everywhere, odd, within [−1, 1], and
    /// NaN stays NaN; GELU follows it (`gelu(−∞)` is NaN as `erff`'s would be: −∞ · 0).
    #[test]
    fn erf_is_libms_within_1e_6() {
        let steps = 1 << 20;
        for k in 0..=steps {
            let x = -6.0 + 12.0 * k as f32 / steps as f32;
            let (got, want) = (erf(x), libm::erff(x));
            assert!((got - want).abs() <= 1e-6, "erf({x}) = {got}, libm {want}");
            assert!((-1.0..=1.0).contains(&got));
            assert_eq!(erf(-x), -got);
        }
        assert_eq!((erf(f32::INFINITY), erf(f32::NEG_INFINITY)), (1.0, -1.0));
        assert!(erf(f32::NAN).is_nan());
        let mut g = [0.0, 1.0, -1.0, 40.0, -40.0, f32::INFINITY, f32::NAN];
        gelu(&mut g);
        for (got, want) in g.iter().zip([0.0, 0.841_344_7, -0.158_655_3, 40.0, 0.0]) {
            assert!((got - want).abs() < 1e-6, "{got} against {want}");
        }
        assert_eq!(g[5], f32::INFINITY);
        assert!(g[6].is_nan());
    }

    /// Softmax sums to one, keeps order, survives −∞ scores and gives NaN for NaN.
    #[test]
    fn softmax_is_a_distribution() {
        let mut x = [1.0, 2.0, 3.0, f32::NEG_INFINITY, -200.0];
        softmax(&mut x);
        assert!((x.iter().sum::<f32>() - 1.0).abs() < 1e-6);
        assert!(x[0] < x[1] && x[1] < x[2] && x[3] == 0.0 && x[4] == 0.0);
        let mut y = [1.0, f32::NAN];
        softmax(&mut y);
        assert!(y.iter().all(|v| v.is_nan()));
    }

    /// The kernel's branch-free widening is `half`'s for every finite f16.
    #[test]
    fn f16_widening_is_exact_for_every_finite_value() {
        for bits in 0..=u16::MAX {
            let h = half::f16::from_bits(bits);
            if h.is_finite() {
                assert_eq!(bits.widen().to_bits(), h.to_f32().to_bits(), "{bits:#06x}");
            }
        }
    }

    /// A scale list of the wrong length (never from a validated file) gives the bias, not a
    /// panic.
    #[test]
    fn int8_without_a_scale_per_column_gives_the_bias() {
        let mut out = [f32::NAN; 2];
        let b = [0.5, -0.5];
        dense_rows(
            &mut out,
            &[1.0, 2.0],
            Values::Int8 {
                scales: &[1.0],
                values: &[1, 2, 3, 4],
            },
            &b,
        );
        assert_eq!(out, b);
    }
}
