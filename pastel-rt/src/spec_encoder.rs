//! PASTEL's spec encoder on board: a spec's token features in, its embedding out, so that a
//! controller can load a new spec without a workstation.
//!
//! The same recipe as the exported `NAME-spec.onnx` and burn's `SpecEncoder`: each token's
//! features through `spec.embed` plus its learned position; bidirectional pre-LN blocks over
//! the real tokens (or residual graph convolutions over the normalised syntax graph); a final
//! LayerNorm; the mean over the tokens; `spec.out(GELU(spec.fc(mean)))`. Only the real tokens
//! are computed: padding, which the graphs mask, changes nothing.

use libm::sqrtf;
use pastel_stl::tokens::{KINDS, Kind, Scale, Token, feature_len};

use crate::kernels::{add, dense, gelu, layer_norm, softmax};
use crate::weights::{Header, ModelKind, SpecEncoder, Values, Weights};

/// Why a spec could not be encoded.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[non_exhaustive]
pub enum SpecError {
    /// PACT has no spec encoder.
    NotPastel,
    /// No token, or more than the model's `max_spec_tokens`.
    TokenCount {
        /// Tokens given.
        got: usize,
        /// The model's most.
        max: usize,
    },
    /// A buffer of the wrong length (features, adjacency, scratch or output).
    Length {
        /// Which buffer.
        buffer: &'static str,
        /// Its length.
        got: usize,
        /// What it must be.
        expected: usize,
    },
    /// The graph encoder needs the adjacency; the transformer takes none.
    Adjacency,
    /// A feature or adjacency value is NaN or infinite.
    NonFinite,
    /// The tokens are not a well-formed prefix sequence (an operand missing, or nested deeper
    /// than the encoder's graph builder follows).
    Malformed,
}

impl core::fmt::Display for SpecError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            SpecError::NotPastel => write!(f, "PACT has no spec encoder"),
            SpecError::TokenCount { got, max } => {
                write!(f, "a spec of {got} tokens: the encoder reads 1..={max}")
            }
            SpecError::Length {
                buffer,
                got,
                expected,
            } => write!(
                f,
                "the {buffer} buffer holds {got} values; it must hold {expected}"
            ),
            SpecError::Adjacency => write!(
                f,
                "the graph encoder needs the syntax graph's adjacency, the transformer takes none"
            ),
            SpecError::NonFinite => write!(f, "a spec feature or adjacency value is not finite"),
            SpecError::Malformed => {
                write!(f, "the spec tokens are not a well-formed prefix sequence")
            }
        }
    }
}

impl core::error::Error for SpecError {}

/// Numbers per token the model reads for `C` channels: [`Scale::features`], then a one-hot of
/// the token's kind.
pub const fn features_per_token(channels: usize) -> usize {
    feature_len(channels) + KINDS
}

/// Writes the model's input for `tokens` into `out` (`tokens.len() × features_per_token(C)`,
/// row-major): each token's [`Scale::features`], then a one-hot of its kind.
///
/// # Errors
/// [`SpecError::Length`] for an `out` of another length, [`SpecError::NonFinite`] if a number
/// overflows.
pub fn features<const C: usize>(
    tokens: &[Token<C>],
    scale: &Scale<C>,
    out: &mut [f32],
) -> Result<(), SpecError> {
    let (fixed, per) = (feature_len(C), features_per_token(C));
    if out.len() != tokens.len() * per {
        return Err(SpecError::Length {
            buffer: "features",
            got: out.len(),
            expected: tokens.len() * per,
        });
    }
    for (token, row) in tokens.iter().zip(out.chunks_exact_mut(per)) {
        scale
            .features(token, &mut row[..fixed])
            .map_err(|_| SpecError::NonFinite)?;
        row[fixed..].fill(0.0);
        row[fixed + token.kind as usize] = 1.0;
    }
    Ok(())
}

/// Deepest operator nesting [`adjacency`] follows.
const MAX_OPEN: usize = 128;

/// Writes the normalised syntax graph of `tokens` into `out` (`n × n`, row-major), what the
/// graph encoder reads: an edge from each operator to each of its operands (prefix order and
/// arity) and from each reference to its target, undirected, with self-loops, as a GCN's
/// `D^-1/2 (A + I) D^-1/2`.
///
/// # Errors
/// [`SpecError::Length`] for an `out` of another length, [`SpecError::Malformed`] for a
/// sequence that is not well formed.
pub fn adjacency<const C: usize>(tokens: &[Token<C>], out: &mut [f32]) -> Result<(), SpecError> {
    let n = tokens.len();
    if out.len() != n * n {
        return Err(SpecError::Length {
            buffer: "adjacency",
            got: out.len(),
            expected: n * n,
        });
    }
    out.fill(0.0);
    let mut link = |u: usize, v: usize| {
        if u != v && u < n && v < n {
            out[u * n + v] = 1.0;
            out[v * n + u] = 1.0;
        }
    };
    // Operators still missing operands: (token, operands to come).
    let mut open: heapless::Vec<(usize, u16), MAX_OPEN> = heapless::Vec::new();
    for (i, token) in tokens.iter().enumerate() {
        if let Some((parent, missing)) = open.last_mut() {
            link(*parent, i);
            *missing -= 1;
        } else if i > 0 {
            return Err(SpecError::Malformed);
        }
        if token.kind == Kind::Reference {
            link(i, usize::from(token.target));
        }
        if token.arity > 0 {
            open.push((i, token.arity))
                .map_err(|_| SpecError::Malformed)?;
        }
        while open.last().is_some_and(|&(_, missing)| missing == 0) {
            open.pop();
        }
    }
    if !open.is_empty() {
        return Err(SpecError::Malformed);
    }
    // Degrees (self-loop included) on the diagonal, then D^-1/2 (A + I) D^-1/2.
    for i in 0..n {
        out[i * n + i] = 1.0 + out[i * n..(i + 1) * n].iter().sum::<f32>();
    }
    for i in 0..n {
        for j in 0..n {
            if i != j && out[i * n + j] != 0.0 {
                out[i * n + j] = 1.0 / sqrtf(out[i * n + i] * out[j * n + j]);
            }
        }
    }
    for i in 0..n {
        out[i * n + i] = 1.0 / out[i * n + i];
    }
    Ok(())
}

/// The spec encoder graph's inputs for `tokens`, padded to `padding.len()` rows (the graph's
/// `S`, the model's `max_spec_tokens`): `features` (`S × features_per_token(C)`) the
/// [`features`] of each token and zero rows after the last, `padding` true after the last
/// token, and, for the graph encoder, `adjacency` (`S × S`) the [`adjacency`] of the tokens
/// with a 1 on the diagonal of every padding row. What the ONNX backends feed
/// `NAME-spec.onnx`, and what `pastel-export tokens` writes for callers outside Rust.
///
/// # Errors
/// [`SpecError::TokenCount`] for no token or more than `S`, [`SpecError::Length`] for a
/// buffer of another length, and the errors of [`features`] and [`adjacency`].
pub fn encoder_input<const C: usize>(
    tokens: &[Token<C>],
    scale: &Scale<C>,
    features_out: &mut [f32],
    padding: &mut [bool],
    adjacency_out: Option<&mut [f32]>,
) -> Result<(), SpecError> {
    let (s, n, per) = (padding.len(), tokens.len(), features_per_token(C));
    if n == 0 || n > s {
        return Err(SpecError::TokenCount { got: n, max: s });
    }
    if features_out.len() != s * per {
        return Err(SpecError::Length {
            buffer: "features",
            got: features_out.len(),
            expected: s * per,
        });
    }
    features(tokens, scale, &mut features_out[..n * per])?;
    features_out[n * per..].fill(0.0);
    for (i, p) in padding.iter_mut().enumerate() {
        *p = i >= n;
    }
    let Some(out) = adjacency_out else {
        return Ok(());
    };
    if out.len() != s * s {
        return Err(SpecError::Length {
            buffer: "adjacency",
            got: out.len(),
            expected: s * s,
        });
    }
    // The n × n graph first, then its rows moved to their stride of s, the last row first
    // (row i's destination starts at i·s ≥ i·n, past every earlier row's source).
    adjacency(tokens, &mut out[..n * n])?;
    for i in (1..n).rev() {
        out.copy_within(i * n..(i + 1) * n, i * s);
    }
    for i in 0..s {
        let row = &mut out[i * s..(i + 1) * s];
        let real = if i < n { n } else { 0 };
        row[real..].fill(0.0);
        if i >= n {
            row[i] = 1.0;
        }
    }
    Ok(())
}

/// Scratch values [`encode`] needs for a model with `header`: `S · 6d + S + 4d`, `S` its
/// `max_spec_tokens`.
pub fn scratch_len(header: &Header) -> usize {
    let (s, d) = (header.max_spec_tokens as usize, header.d_model as usize);
    s * 6 * d + s + 4 * d
}

/// Values [`Decoder::load_spec`](crate::Decoder::load_spec) needs to encode a spec inside a
/// [`KvCache`](crate::KvCache): the features (`S × spec_features`), the graph (`S × S`, graph
/// encoder only) and [`scratch_len`].
pub(crate) fn working_len(header: &Header) -> usize {
    let s = header.max_spec_tokens as usize;
    let graph = if header.encoder == SpecEncoder::Gcn {
        s * s
    } else {
        0
    };
    s * header.spec_features as usize + graph + scratch_len(header)
}

/// Per token `i` of the rows of `x` (`d` wide): `xn[i] = LN(x[i])`, then
/// `out[i] = xn[i] · W + b` (`out`'s rows as wide as `W` has columns).
fn norm_dense(
    x: &[f32],
    xn: &mut [f32],
    out: &mut [f32],
    d: usize,
    (g, beta): (&[f32], &[f32]),
    (w, b): (Values<'_>, &[f32]),
    eps: f32,
) {
    let width = b.len();
    for ((xi, xni), oi) in x
        .chunks_exact(d)
        .zip(xn.chunks_exact_mut(d))
        .zip(out.chunks_exact_mut(width))
    {
        layer_norm(xni, xi, g, beta, eps);
        dense(oi, xni, w, b);
    }
}

/// Encodes the `n` tokens whose features (`n × spec_features`, row-major) are `features` into
/// `out` (`d_model` values). `adjacency` (`n × n`, the normalised syntax graph) is for the
/// graph encoder only.
///
/// # Errors
/// [`SpecError`] for a PACT model, a token count or buffer length out of place, or non-finite
/// inputs; `out` is untouched then.
pub fn encode(
    weights: &Weights<'_>,
    features: &[f32],
    adjacency: Option<&[f32]>,
    scratch: &mut [f32],
    out: &mut [f32],
) -> Result<(), SpecError> {
    encode_into(weights, features, adjacency, scratch, out, None)
}

/// [`encode`], and the spec memory: `memory` (`n × d_model`) receives each token's output after
/// the encoder's final LayerNorm, what the decoder of a model with a spec memory attends to
/// ([`Decoder::set_spec_memory`](crate::Decoder::set_spec_memory)).
///
/// # Errors
/// As [`encode`], and [`SpecError::Length`] for a `memory` that is not `n × d_model` long.
pub fn encode_memory(
    weights: &Weights<'_>,
    features: &[f32],
    adjacency: Option<&[f32]>,
    scratch: &mut [f32],
    out: &mut [f32],
    memory: &mut [f32],
) -> Result<(), SpecError> {
    encode_into(weights, features, adjacency, scratch, out, Some(memory))
}

fn encode_into(
    weights: &Weights<'_>,
    features: &[f32],
    adjacency: Option<&[f32]>,
    scratch: &mut [f32],
    out: &mut [f32],
    memory: Option<&mut [f32]>,
) -> Result<(), SpecError> {
    let h = weights.header();
    if h.kind != ModelKind::Pastel {
        return Err(SpecError::NotPastel);
    }
    let (d, f, heads) = (
        h.d_model as usize,
        h.spec_features as usize,
        h.n_heads as usize,
    );
    let max = h.max_spec_tokens as usize;
    let n = features.len() / f.max(1);
    if n == 0 || n > max || n * f != features.len() {
        return Err(SpecError::TokenCount { got: n, max });
    }
    let check = |buffer, got: usize, expected: usize| {
        if got == expected {
            Ok(())
        } else {
            Err(SpecError::Length {
                buffer,
                got,
                expected,
            })
        }
    };
    check("scratch", scratch.len(), scratch_len(h))?;
    check("output", out.len(), d)?;
    if let Some(m) = &memory {
        check("memory", m.len(), n * d)?;
    }
    let gcn = h.encoder == SpecEncoder::Gcn;
    match (gcn, adjacency) {
        (true, Some(a)) => check("adjacency", a.len(), n * n)?,
        (false, None) => {}
        _ => return Err(SpecError::Adjacency),
    }
    let finite = |v: &[f32]| v.iter().all(|x| x.is_finite());
    if !finite(features) || !adjacency.is_none_or(finite) {
        return Err(SpecError::NonFinite);
    }
    let t = |i: usize| weights.vector(i);
    let m = |i: usize| weights.matrix(i);
    let eps = h.layer_norm_eps;
    let first = 6 + 12 * h.n_layers as usize + 2; // spec.embed.weight

    let (x, rest) = scratch.split_at_mut(max * d);
    let (xn, rest) = rest.split_at_mut(max * d);
    let (qkv, rest) = rest.split_at_mut(max * 3 * d);
    let (y, rest) = rest.split_at_mut(max * d);
    let (hidden, rest) = rest.split_at_mut(4 * d);
    let scores = &mut rest[..max];
    let (x, xn, y) = (&mut x[..n * d], &mut xn[..n * d], &mut y[..n * d]);

    // Token features and positions.
    let pos = t(first + 2);
    for i in 0..n {
        let row = &mut x[i * d..(i + 1) * d];
        dense(row, &features[i * f..(i + 1) * f], m(first), t(first + 1));
        add(row, &pos[i * d..(i + 1) * d]);
    }
    let layers = h.encoder_layers as usize;
    let mut w = first + 3;
    if let (true, Some(a)) = (gcn, adjacency) {
        // x + proj(GELU(Â · fc(LN(x)))), every token at once.
        for _ in 0..layers {
            let msg = &mut qkv[..n * d];
            norm_dense(x, xn, msg, d, (t(w), t(w + 1)), (m(w + 2), t(w + 3)), eps);
            for i in 0..n {
                let yi = &mut y[i * d..(i + 1) * d];
                yi.fill(0.0);
                for j in 0..n {
                    let aij = a[i * n + j];
                    for (o, m) in yi.iter_mut().zip(&msg[j * d..(j + 1) * d]) {
                        *o += aij * m;
                    }
                }
                gelu(yi);
                let z = &mut hidden[..d];
                dense(z, yi, m(w + 4), t(w + 5));
                add(&mut x[i * d..(i + 1) * d], z);
            }
            w += 6;
        }
    } else {
        // Bidirectional pre-LN blocks: every token attends to every real token.
        let hd = d / heads;
        let scale = 1.0 / sqrtf(hd as f32);
        let qkv = &mut qkv[..n * 3 * d];
        for _ in 0..layers {
            norm_dense(x, xn, qkv, d, (t(w), t(w + 1)), (m(w + 2), t(w + 3)), eps);
            for i in 0..n {
                for head in 0..heads {
                    let q = &qkv[i * 3 * d + head * hd..i * 3 * d + (head + 1) * hd];
                    let s = &mut scores[..n];
                    for (j, sj) in s.iter_mut().enumerate() {
                        let k = &qkv[j * 3 * d + d + head * hd..j * 3 * d + d + (head + 1) * hd];
                        *sj = q.iter().zip(k).map(|(a, b)| a * b).sum::<f32>() * scale;
                    }
                    softmax(s);
                    let o = &mut y[i * d + head * hd..i * d + (head + 1) * hd];
                    o.fill(0.0);
                    for (j, sj) in s.iter().enumerate() {
                        let v = &qkv
                            [j * 3 * d + 2 * d + head * hd..j * 3 * d + 2 * d + (head + 1) * hd];
                        for (oi, vi) in o.iter_mut().zip(v) {
                            *oi += sj * vi;
                        }
                    }
                }
            }
            for i in 0..n {
                let (xi, yi) = (&mut x[i * d..(i + 1) * d], &y[i * d..(i + 1) * d]);
                let z = &mut xn[i * d..(i + 1) * d];
                dense(z, yi, m(w + 4), t(w + 5));
                add(xi, z);
                layer_norm(z, xi, t(w + 6), t(w + 7), eps);
                dense(hidden, z, m(w + 8), t(w + 9));
                gelu(hidden);
                let back = &mut y[i * d..(i + 1) * d];
                dense(back, hidden, m(w + 10), t(w + 11));
                add(xi, back);
            }
            w += 12;
        }
    }
    // LayerNorm, mean over the tokens, the MLP.
    let pooled = &mut hidden[..d];
    pooled.fill(0.0);
    for i in 0..n {
        let z = &mut xn[i * d..(i + 1) * d];
        layer_norm(z, &x[i * d..(i + 1) * d], t(w), t(w + 1), eps);
        add(pooled, z);
    }
    for p in pooled.iter_mut() {
        *p /= n as f32;
    }
    let fc = &mut y[..d];
    dense(fc, pooled, m(w + 2), t(w + 3));
    gelu(fc);
    dense(out, fc, m(w + 4), t(w + 5));
    if let Some(m) = memory {
        m.copy_from_slice(&xn[..n * d]);
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::weights::tests::{file, header, words};
    use alloc::vec;
    use alloc::vec::Vec;

    #[test]
    fn bad_inputs_are_refused_and_leave_the_output_alone() {
        for encoder in [SpecEncoder::Transformer, SpecEncoder::Gcn] {
            let h = header(ModelKind::Pastel, encoder);
            let bytes = file(&h);
            let w = words(&bytes);
            let weights = Weights::parse(&bytemuck::cast_slice(&w)[..bytes.len()]).unwrap();
            let (f, d, max) = (
                h.spec_features as usize,
                h.d_model as usize,
                h.max_spec_tokens as usize,
            );
            let mut scratch = vec![0.0; scratch_len(&h)];
            let mut out = vec![7.0; d];
            let gcn = encoder == SpecEncoder::Gcn;
            let eye = |n: usize| {
                (0..n * n)
                    .map(|i| f32::from(i % (n + 1) == 0))
                    .collect::<Vec<_>>()
            };
            let adj = |n: usize| gcn.then(|| eye(n));
            let run =
                |features: &[f32], a: Option<&[f32]>, scratch: &mut [f32], out: &mut [f32]| {
                    encode(&weights, features, a, scratch, out)
                };
            let two = vec![0.1; 2 * f];
            assert!(matches!(
                run(&[], adj(0).as_deref(), &mut scratch, &mut out),
                Err(SpecError::TokenCount { got: 0, .. })
            ));
            let many = vec![0.1; (max + 1) * f];
            assert!(matches!(
                run(&many, adj(max + 1).as_deref(), &mut scratch, &mut out),
                Err(SpecError::TokenCount { .. })
            ));
            assert!(matches!(
                run(&two[1..], adj(2).as_deref(), &mut scratch, &mut out),
                Err(SpecError::TokenCount { .. })
            ));
            assert!(matches!(
                run(&two, adj(2).as_deref(), &mut scratch[1..], &mut out),
                Err(SpecError::Length {
                    buffer: "scratch",
                    ..
                })
            ));
            let wrong = if gcn { None } else { Some(&eye(2)[..]) };
            assert_eq!(
                run(&two, wrong, &mut scratch, &mut out),
                Err(SpecError::Adjacency)
            );
            let mut nan = two.clone();
            nan[3] = f32::NAN;
            assert_eq!(
                run(&nan, adj(2).as_deref(), &mut scratch, &mut out),
                Err(SpecError::NonFinite)
            );
            assert!(out.iter().all(|&v| v == 7.0), "refusals write nothing");
            run(&two, adj(2).as_deref(), &mut scratch, &mut out).unwrap();
            assert!(out.iter().all(|v| v.is_finite() && *v != 7.0));
        }
        let h = header(ModelKind::Pact, SpecEncoder::None);
        let bytes = file(&h);
        let w = words(&bytes);
        let weights = Weights::parse(&bytemuck::cast_slice(&w)[..bytes.len()]).unwrap();
        assert_eq!(
            encode(&weights, &[0.0; 7], None, &mut [], &mut []),
            Err(SpecError::NotPastel)
        );
    }

    #[test]
    fn the_graph_of_malformed_sequences_is_refused() {
        use pastel_stl::tokens::{Token, Tokens};
        let phi = pastel_stl::parse("F[0,5] (x > 1 & y < 2)", &["x", "y"]).unwrap();
        let tokens: Tokens<16, 2> = Tokens::encode(&phi).unwrap();
        let all: &[Token<2>] = tokens.as_slice();
        let n = all.len();
        let mut a = vec![0.0; n * n];
        adjacency(all, &mut a).unwrap();
        // Rows sum to more than zero, the matrix is symmetric, the self-loops are 1/degree.
        for i in 0..n {
            for j in 0..n {
                assert_eq!(a[i * n + j], a[j * n + i]);
            }
            assert!(a[i * n + i] > 0.0 && a[i * n + i] <= 1.0);
        }
        // An operand missing, an operand too many, a buffer of the wrong length.
        let mut short = vec![0.0; (n - 1) * (n - 1)];
        assert_eq!(
            adjacency(&all[..n - 1], &mut short),
            Err(SpecError::Malformed)
        );
        let mut twice: Vec<Token<2>> = all.to_vec();
        twice.extend_from_slice(all);
        let mut b = vec![0.0; 4 * n * n];
        assert_eq!(adjacency(&twice, &mut b), Err(SpecError::Malformed));
        assert!(matches!(
            adjacency(all, &mut b),
            Err(SpecError::Length { .. })
        ));
    }
}
