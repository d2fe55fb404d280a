//! The decoder's kernels: dense layers, LayerNorm, the exact GELU, softmax and one attention
//! head, over plain slices, output first (as llama2.c's `matmul(out, x, w, n, d)`).

use libm::{erff, expf, sqrtf};

/// `out = x · W + b`, `W` `(n_in, n_out)` row-major as the file stores it (burn's layout): the
/// inner loop runs over the output, contiguous in `W`, so it vectorises.
pub(crate) fn dense(out: &mut [f32], x: &[f32], w: &[f32], b: &[f32]) {
    out.copy_from_slice(b);
    let n_out = out.len();
    for (xi, row) in x.iter().zip(w.chunks_exact(n_out)) {
        for (o, wij) in out.iter_mut().zip(row) {
            *o += xi * wij;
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

/// The exact GELU, `x · (1 + erf(x / √2)) / 2`, as burn's.
pub(crate) fn gelu(x: &mut [f32]) {
    for v in x {
        *v = 0.5 * *v * (1.0 + erff(*v / core::f32::consts::SQRT_2));
    }
}

/// Softmax in place.
pub(crate) fn softmax(x: &mut [f32]) {
    let max = x.iter().fold(f32::NEG_INFINITY, |m, &v| m.max(v));
    let mut sum = 0.0;
    for v in x.iter_mut() {
        *v = expf(*v - max);
        sum += *v;
    }
    for v in x.iter_mut() {
        *v /= sum;
    }
}

pub(crate) fn add(x: &mut [f32], y: &[f32]) {
    for (a, b) in x.iter_mut().zip(y) {
        *a += b;
    }
}

/// One head: `out = softmax(q · K^T · scale) · V` over the `rows` rows of `keys` and `values`
/// (each `(rows, head_dim)`), `scores` the scratch of `rows` values.
pub(crate) fn attend(
    out: &mut [f32],
    q: &[f32],
    keys: &[f32],
    values: &[f32],
    scores: &mut [f32],
    scale: f32,
) {
    let hd = q.len();
    for (s, k) in scores.iter_mut().zip(keys.chunks_exact(hd)) {
        *s = q.iter().zip(k).map(|(a, b)| a * b).sum::<f32>() * scale;
    }
    softmax(scores);
    out.fill(0.0);
    for (s, v) in scores.iter().zip(values.chunks_exact(hd)) {
        for (o, vi) in out.iter_mut().zip(v) {
            *o += s * vi;
        }
    }
}
