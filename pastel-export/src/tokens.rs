//! A spec as PASTEL's spec encoder reads it, written to files for callers outside Rust: the
//! tokens in words, the 23 features of each, and the three inputs of `NAME-spec.onnx` as
//! NumPy arrays. `pastel-export tokens` writes them; `docs/export.md` drives the committed
//! graphs from them in Python.
//!
//! The numbers are the runtime's own ([`pastel_rt::spec_encoder::encoder_input`], what its
//! ONNX backends feed the graph), scaled by the scenario's dynamics and horizon as in
//! training: a caller who loads these files needs no tokenizer of its own.
//!
//! ```
//! use pastel_export::data::scenario::Scenario;
//! use pastel_export::tokens::SpecInput;
//!
//! # fn main() -> Result<(), pastel_export::Error> {
//! let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../scenarios/paper.toml");
//! let scenario = Scenario::load(path.as_ref())?;
//! let input = SpecInput::new(&scenario, "reach", "F[0,15] R1", 64)?;
//! assert_eq!(input.tokens.len(), 6); // F, And of 4, the 4 sides of R1
//! assert_eq!(input.features.len(), 64 * 23);
//! assert!(!input.padding[5] && input.padding[6]);
//! # Ok(())
//! # }
//! ```

use std::fs;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use npyz::WriterBuilder;
use pastel_rt::spec_encoder::{SpecError, encoder_input, features_per_token};
use pastel_stl::tokens::{Kind, Scale, Token, VERSION};
use serde::Serialize;

use crate::Error;
use crate::data::scenario::{CHANNELS, Scenario};

/// Largest spec file [`read_spec`] reads.
pub const MAX_SPEC_BYTES: usize = 1 << 20;

/// Reads a spec file's text: at most [`MAX_SPEC_BYTES`], UTF-8.
///
/// # Errors
/// [`Error::Io`] if unreadable or not UTF-8, [`Error::File`] if too large.
pub fn read_spec(path: &Path) -> Result<String, Error> {
    crate::data::file::read_text_limited(path, MAX_SPEC_BYTES, "a spec file")
}

/// Most rows a caller may ask for (the spec encoder's `S`): far past any committed model (64).
pub const MAX_ROWS: usize = 4096;

/// The names of a token's features, in order, as `docs/export.md` tables them.
pub const FEATURE_NAMES: [&str; 23] = [
    "interval_lo",
    "interval_hi",
    "unbounded",
    "operands_or_target",
    "strict",
    "constant",
    "coef_x",
    "coef_y",
    "coef_vx",
    "coef_vy",
    "coef_ux",
    "coef_uy",
    "kind_true",
    "kind_false",
    "kind_predicate",
    "kind_not",
    "kind_and",
    "kind_or",
    "kind_implies",
    "kind_always",
    "kind_eventually",
    "kind_until",
    "kind_reference",
];

/// A spec's tokens and the spec encoder's inputs, padded to `rows`.
#[derive(Clone, Debug)]
pub struct SpecInput {
    /// The spec's text as given (without the scenario's region definitions).
    pub text: String,
    /// The formula as the runtime prints it (regions expanded).
    pub canonical: String,
    /// Episode length the spec is planned over (`dynamics.horizon`).
    pub steps: usize,
    /// The tokens, in the tokenizer's canonical order.
    pub tokens: Vec<Token<6>>,
    /// `spec_tokens`: `rows × 23`, row-major, zero rows after the last token.
    pub features: Vec<f32>,
    /// `spec_padding`: true after the last token.
    pub padding: Vec<bool>,
    /// `spec_adjacency`: `rows × rows`, for the graph encoder.
    pub adjacency: Vec<f32>,
    /// The tokenizer's scale: `[lo, hi]` per channel (mapped onto `[-1, 1]`).
    pub channel_bounds: [(f64, f64); 6],
}

impl SpecInput {
    /// `text` (which may name the scenario's regions) tokenized and scaled as the scenario's
    /// models read it, padded to `rows` rows (the model's `max_spec_tokens`, 64 for the
    /// committed ones).
    ///
    /// # Errors
    /// [`Error::Setting`] for `rows` outside `1..=MAX_ROWS`; [`Error::Spec`] for a spec that
    /// does not parse (located in `text`), looks past the episode, has more tokens than
    /// `rows`, or a number that is not finite once scaled to `f32`.
    pub fn new(scenario: &Scenario, name: &str, text: &str, rows: usize) -> Result<Self, Error> {
        if !(1..=MAX_ROWS).contains(&rows) {
            return Err(Error::setting_value(
                "rows",
                rows,
                format!("must be in 1..={MAX_ROWS}"),
            ));
        }
        let spec = scenario.spec_of(name, text, &scenario.regions)?;
        let bounds = scenario.dynamics.channel_bounds();
        let scale = Scale::new(
            scenario.dynamics.horizon,
            bounds.map(|b| b.0),
            bounds.map(|b| b.1),
        )
        .map_err(Error::Tokens)?;
        let tokens = spec.tokens().as_slice().to_vec();
        let per = features_per_token(CHANNELS.len());
        let mut features = vec![0.0_f32; rows * per];
        let mut padding = vec![false; rows];
        let mut adjacency = vec![0.0_f32; rows * rows];
        encoder_input(
            &tokens,
            &scale,
            &mut features,
            &mut padding,
            Some(&mut adjacency),
        )
        .map_err(|e| Error::Spec {
            name: name.to_owned(),
            rendered: match e {
                SpecError::NonFinite => format!(
                    "{e}: a constant or coefficient too large for the scenario's scale (in f32)"
                ),
                _ => format!("{e} (the encoder's rows: {rows})"),
            },
        })?;
        Ok(SpecInput {
            text: text.to_owned(),
            canonical: spec.formula().display(&CHANNELS).to_string(),
            steps: spec.steps(),
            tokens,
            features,
            padding,
            adjacency,
            channel_bounds: bounds,
        })
    }

    /// Rows the inputs are padded to.
    pub fn rows(&self) -> usize {
        self.padding.len()
    }

    /// Writes into `dir` (made if missing): `spec.json` (everything, in words and numbers),
    /// and the graph's inputs by their input names, `spec_tokens.npy` (`[1, S, 23]` float32),
    /// `spec_padding.npy` (`[1, S]` bool) and `spec_adjacency.npy` (`[1, S, S]` float32).
    /// Returns the files written.
    ///
    /// # Errors
    /// [`Error::Write`] naming the file that could not be written.
    pub fn write(&self, dir: &Path) -> Result<Vec<PathBuf>, Error> {
        fs::create_dir_all(dir).map_err(|source| Error::Write {
            path: dir.to_owned(),
            source,
        })?;
        let (s, f) = (self.rows() as u64, FEATURE_NAMES.len() as u64);
        let json = dir.join("spec.json");
        let text = serde_json::to_string_pretty(&self.described())
            .map_err(|source| Error::Json { path: None, source })?;
        fs::write(&json, text + "\n").map_err(|source| Error::Write {
            path: json.clone(),
            source,
        })?;
        let files = [
            json,
            npy(dir, "spec_tokens", &[1, s, f], &self.features)?,
            npy(dir, "spec_padding", &[1, s], &self.padding)?,
            npy(dir, "spec_adjacency", &[1, s, s], &self.adjacency)?,
        ];
        Ok(files.to_vec())
    }

    fn described(&self) -> Described<'_> {
        let per = FEATURE_NAMES.len();
        Described {
            tokenizer_version: VERSION,
            text: &self.text,
            canonical: &self.canonical,
            steps: self.steps,
            channels: CHANNELS,
            channel_bounds: self.channel_bounds,
            rows: self.rows(),
            n_tokens: self.tokens.len(),
            feature_names: FEATURE_NAMES,
            tokens: self
                .tokens
                .iter()
                .zip(self.features.chunks_exact(per))
                .map(|(t, row)| DescribedToken {
                    kind: kind_name(t.kind),
                    arity: t.arity,
                    interval: matches!(t.kind, Kind::Always | Kind::Eventually | Kind::Until)
                        .then_some((t.interval.lo, t.interval.hi)),
                    predicate: (t.kind == Kind::Predicate).then_some(Predicate {
                        coefficients: t.coefficients,
                        constant: t.constant,
                        strict: t.strict,
                    }),
                    target: (t.kind == Kind::Reference).then_some(t.target),
                    features: row,
                })
                .collect(),
        }
    }
}

/// `spec.json`: what the arrays hold, and the tokens in words beside their features.
#[derive(Serialize)]
struct Described<'a> {
    tokenizer_version: u16,
    text: &'a str,
    canonical: &'a str,
    steps: usize,
    channels: [&'static str; 6],
    channel_bounds: [(f64, f64); 6],
    rows: usize,
    n_tokens: usize,
    feature_names: [&'static str; 23],
    tokens: Vec<DescribedToken<'a>>,
}

#[derive(Serialize)]
struct DescribedToken<'a> {
    kind: &'static str,
    arity: u16,
    /// `[lo, hi]`, `hi` null for `inf` (G, F, U only).
    #[serde(skip_serializing_if = "Option::is_none")]
    interval: Option<(u32, Option<u32>)>,
    #[serde(skip_serializing_if = "Option::is_none")]
    predicate: Option<Predicate>,
    /// The index of the token a reference repeats.
    #[serde(skip_serializing_if = "Option::is_none")]
    target: Option<u16>,
    features: &'a [f32],
}

/// `Σ coefficients[i]·channel[i] − constant > 0` (`strict`) or `>= 0`.
#[derive(Serialize)]
struct Predicate {
    coefficients: [f64; 6],
    constant: f64,
    strict: bool,
}

fn kind_name(kind: Kind) -> &'static str {
    match kind {
        Kind::True => "true",
        Kind::False => "false",
        Kind::Predicate => "predicate",
        Kind::Not => "not",
        Kind::And => "and",
        Kind::Or => "or",
        Kind::Implies => "implies",
        Kind::Always => "always",
        Kind::Eventually => "eventually",
        Kind::Until => "until",
        Kind::Reference => "reference",
    }
}

/// `dir/name.npy`, C order, little-endian.
fn npy<T: npyz::AutoSerialize + Copy>(
    dir: &Path,
    name: &str,
    shape: &[u64],
    data: &[T],
) -> Result<PathBuf, Error> {
    let path = dir.join(format!("{name}.npy"));
    let failed = |source| Error::Write {
        path: path.clone(),
        source,
    };
    let file = fs::File::create(&path).map_err(failed)?;
    let mut writer = npyz::WriteOptions::new()
        .default_dtype()
        .shape(shape)
        .writer(BufWriter::new(file))
        .begin_nd()
        .map_err(failed)?;
    writer.extend(data.iter().copied()).map_err(failed)?;
    writer.finish().map_err(failed)?;
    Ok(path)
}

/// Writes `input` and says where, for the command line.
pub fn report(input: &SpecInput, files: &[PathBuf], out: &mut impl Write) -> std::io::Result<()> {
    writeln!(
        out,
        "{}: {} tokens, padded to {} rows, scaled for episodes of {} steps",
        input.canonical,
        input.tokens.len(),
        input.rows(),
        input.steps
    )?;
    for f in files {
        writeln!(out, "  wrote {}", f.display())?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn paper() -> Scenario {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../scenarios/paper.toml");
        Scenario::load(path.as_ref()).unwrap()
    }

    #[test]
    fn the_features_are_the_runtimes_and_the_json_names_them() {
        let scenario = paper();
        let input = SpecInput::new(&scenario, "s", "G[0,30] !O1 & F[0,20] R1", 64).unwrap();
        let n = input.tokens.len();
        // Every real row has exactly one kind bit; padding rows are zero.
        for (i, row) in input.features.chunks_exact(23).enumerate() {
            let kinds: f32 = row[12..].iter().sum();
            assert_eq!(kinds, if i < n { 1.0 } else { 0.0 }, "row {i}");
            assert_eq!(input.padding[i], i >= n);
        }
        // Padding rows of the graph hold only their self-loop.
        for i in n..64 {
            let row = &input.adjacency[i * 64..(i + 1) * 64];
            assert!(row.iter().enumerate().all(|(j, &v)| v == f32::from(i == j)));
        }
        let json = serde_json::to_value(input.described()).unwrap();
        assert_eq!(json["n_tokens"], n);
        assert_eq!(json["tokens"][0]["kind"], "and");
        assert_eq!(json["feature_names"].as_array().unwrap().len(), 23);
    }

    #[test]
    fn a_spec_longer_than_the_rows_or_rows_out_of_range_is_refused() {
        let scenario = paper();
        let e = SpecInput::new(&scenario, "s", "G[0,30] !O1 & F[0,20] R1", 4).unwrap_err();
        assert!(e.to_string().contains("rows: 4"), "{e}");
        for rows in [0, MAX_ROWS + 1] {
            let e = SpecInput::new(&scenario, "s", "F[0,20] R1", rows).unwrap_err();
            assert!(e.to_string().contains("rows"), "{e}");
        }
        let e = SpecInput::new(&scenario, "s", "F[0,20] R9", 64).unwrap_err();
        assert!(e.to_string().contains("R9"), "{e}");
        // Finite as written, infinite as the f32 the graph reads: refused, not written.
        let e = SpecInput::new(&scenario, "s", "F[0,20] x > 1e308", 64).unwrap_err();
        assert!(e.to_string().contains("not finite"), "{e}");
    }

    #[test]
    fn the_arrays_are_numpy_files_of_the_graphs_shapes() {
        let dir = tempfile::tempdir().unwrap();
        let input = SpecInput::new(&paper(), "s", "F[0,20] R1", 64).unwrap();
        let files = input.write(dir.path()).unwrap();
        assert_eq!(files.len(), 4);
        let bytes = fs::read(dir.path().join("spec_tokens.npy")).unwrap();
        let array = npyz::NpyFile::new(&bytes[..]).unwrap();
        assert_eq!(array.shape(), &[1, 64, 23]);
        let values: Vec<f32> = array.into_vec().unwrap();
        assert_eq!(values, input.features);
        let bytes = fs::read(dir.path().join("spec_padding.npy")).unwrap();
        let padding: Vec<bool> = npyz::NpyFile::new(&bytes[..]).unwrap().into_vec().unwrap();
        assert_eq!(padding, input.padding);
    }
}
