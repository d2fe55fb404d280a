//! Training data for the model: dataset files → examples (f32 steps, a loss mask, spec tokens) →
//! batches of tensors.
//!
//! Every record's spec is its full text (its own boxes, [`Dataset::spec_text`]) parsed,
//! tokenized by [`pastel_stl::tokens`] and turned into [`SPEC_FEATURES`] numbers per token
//! ([`Scale::features`] over the workspace and horizon, then a one-hot of the token kind). Equal
//! texts share one token matrix.
//!
//! The loss mask: a dataset file may hold a `mask` tensor `[N, T]` (1 = learn this step, 0 =
//! skip it; recovery records mask the steps that lead into the perturbation). Without it every
//! step counts.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use burn::tensor::{Device, Tensor, TensorData};
use pastel_stl::tokens::{Scale, Tokens, feature_len};
use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;
use safetensors::{Dtype, SafeTensors};

use crate::Error;
use crate::data::dataset::{self, Dataset};
use crate::data::scenario::{CHANNELS, Scenario, SpecFormula};
use crate::learn::model::{ACTION_DIM, Input, SPEC_FEATURES, STATE_DIM, SpecBatch};

/// One spec's tokens, [`SPEC_FEATURES`] numbers each, and the edges of its syntax graph (what
/// a graph encoder passes messages along).
#[derive(Clone, Debug, PartialEq)]
pub struct SpecTokens {
    /// Per token, in the tokenizer's prefix order.
    pub features: Vec<[f32; SPEC_FEATURES]>,
    /// `(operator, operand)` for every operand of every operator, and `(reference, target)`
    /// for every reference to a shared subformula; token indices.
    pub edges: Vec<(usize, usize)>,
}

impl SpecTokens {
    /// Tokens.
    pub fn len(&self) -> usize {
        self.features.len()
    }

    /// Whether there is no token (never, for a parsed formula).
    pub fn is_empty(&self) -> bool {
        self.features.is_empty()
    }
}

/// The syntax graph of a token sequence in prefix order: each token is an operand of the
/// nearest operator before it that still misses operands; a reference also links to its target.
fn edges<const C: usize>(tokens: &[pastel_stl::tokens::Token<C>]) -> Vec<(usize, usize)> {
    let mut edges = Vec::with_capacity(tokens.len());
    let mut open: Vec<(usize, u16)> = Vec::new(); // (operator, operands still to come)
    for (i, token) in tokens.iter().enumerate() {
        if let Some((parent, missing)) = open.last_mut() {
            edges.push((*parent, i));
            *missing -= 1;
        }
        if token.kind == pastel_stl::tokens::Kind::Reference {
            edges.push((i, usize::from(token.target)));
        }
        if token.arity > 0 {
            open.push((i, token.arity));
        }
        while open.last().is_some_and(|&(_, missing)| missing == 0) {
            open.pop();
        }
    }
    edges
}

/// The tokenizer's capacity (`Tokens<64, 6>`).
const TOKEN_CAPACITY: usize = pastel_stl::tokens::DEFAULT_TOKENS;

/// One trajectory, ready to batch.
#[derive(Clone, Debug, PartialEq)]
pub struct Example {
    /// `T` states.
    pub states: Vec<[f32; STATE_DIM]>,
    /// `T` actions (the last one moves nothing).
    pub actions: Vec<[f32; ACTION_DIM]>,
    /// `T` loss weights in [0, 1].
    pub mask: Vec<f32>,
    /// Index into [`Data::specs`].
    pub spec: usize,
    /// Index into [`Data::spec_names`].
    pub spec_name: usize,
}

/// Everything training reads from the dataset files.
#[derive(Clone, Debug)]
pub struct Data {
    /// The trajectories, file after file.
    pub examples: Vec<Example>,
    /// Distinct spec token matrices.
    pub specs: Vec<SpecTokens>,
    /// Spec names: the first file's in its index order, then those a later file adds.
    pub spec_names: Vec<String>,
    /// The first file's scenario (TOML text): dynamics, bounds and specs for evaluation.
    pub scenario_text: String,
    /// Samples per trajectory.
    pub steps: usize,
}

/// The spec tokens of `formula` as the model reads them.
///
/// # Errors
/// [`Error::Tokens`] if the formula needs more than 64 tokens or its numbers overflow.
pub fn spec_tokens(scenario: &Scenario, formula: &SpecFormula) -> Result<SpecTokens, Error> {
    let bad = Error::Tokens;
    let tokens: Tokens<TOKEN_CAPACITY, { CHANNELS.len() }> =
        Tokens::encode(formula).map_err(bad)?;
    let bounds = scenario.dynamics.channel_bounds();
    let scale = Scale::new(
        scenario.dynamics.horizon,
        bounds.map(|b| b.0),
        bounds.map(|b| b.1),
    )
    .map_err(bad)?;
    let fixed = feature_len(CHANNELS.len());
    let features = tokens
        .iter()
        .map(|token| {
            let mut row = [0.0_f32; SPEC_FEATURES];
            scale.features(token, &mut row[..fixed]).map_err(bad)?;
            row[fixed + token.kind as usize] = 1.0;
            Ok(row)
        })
        .collect::<Result<_, Error>>()?;
    Ok(SpecTokens {
        features,
        edges: edges(tokens.as_slice()),
    })
}

/// Reads the optional `mask` tensor `[N, T]` of a dataset file: `None` if absent.
///
/// # Errors
/// [`Error::File`] for a mask of the wrong shape or type, or with a value outside [0, 1].
pub fn read_mask(path: &Path, n: usize, steps: usize) -> Result<Option<Vec<f32>>, Error> {
    let bytes = std::fs::read(path).map_err(|source| Error::Io {
        path: path.to_owned(),
        source,
    })?;
    let bad = |m: String| Error::file(path, format!("mask: {m}"));
    let st = SafeTensors::deserialize(&bytes).map_err(|e| bad(e.to_string()))?;
    let Ok(t) = st.tensor("mask") else {
        return Ok(None);
    };
    if t.shape() != [n, steps] {
        return Err(bad(format!("shape {:?}, need [{n}, {steps}]", t.shape())));
    }
    let d = t.data();
    let values: Vec<f32> = match t.dtype() {
        Dtype::F64 => d
            .chunks_exact(8)
            .map(|c| f64::from_le_bytes(c.try_into().unwrap_or([0; 8])) as f32)
            .collect(),
        Dtype::F32 => d
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes(c.try_into().unwrap_or([0; 4])))
            .collect(),
        Dtype::I64 => d
            .chunks_exact(8)
            .map(|c| i64::from_le_bytes(c.try_into().unwrap_or([0; 8])) as f32)
            .collect(),
        Dtype::U8 | Dtype::BOOL => d.iter().map(|&b| f32::from(b)).collect(),
        other => {
            return Err(bad(format!(
                "dtype {other:?}, need F64, F32, I64, U8 or BOOL"
            )));
        }
    };
    if values.len() != n * steps {
        return Err(bad("length disagrees with the shape".into()));
    }
    if let Some(v) = values.iter().find(|v| !(0.0..=1.0).contains(*v)) {
        return Err(bad(format!("value {v}: weights must be in [0, 1]")));
    }
    Ok(Some(values))
}

/// Reads dataset files (as [`dataset::read_file`]) into examples. The first file names the
/// specs (or families) and the scenario a run evaluates in; a later one may hold some of
/// them (more records of some shapes to weight a mix), filed under the earlier name, and
/// specs of its own, from another scenario of the same robot (the paper's specs beside task
/// families), named after the earlier files' in its order.
///
/// # Errors
/// [`Error::Setting`] for no files, [`Error::File`] for a file of other dynamics than the
/// first, or records that do not fit them, [`Error::Spec`] or [`Error::Tokens`]
/// for a spec that does not parse or tokenize; the errors of [`dataset::read_file`] and
/// [`read_mask`].
pub fn load(paths: &[PathBuf]) -> Result<Data, Error> {
    load_where(paths, |_, _| true)
}

/// [`load`], keeping only the records for which `keep(file number, record)` holds (a learning
/// curve on one file: the first N trajectories per spec).
///
/// # Errors
/// As [`load`].
pub fn load_where(
    paths: &[PathBuf],
    keep: impl Fn(usize, &dataset::Record) -> bool,
) -> Result<Data, Error> {
    let Some(first) = paths.first() else {
        return Err(Error::setting("data", "give at least one dataset file"));
    };
    let head = dataset::read_file(first)?;
    let scenario = Scenario::from_toml(&head.scenario)?;
    let mut data = Data {
        examples: Vec::new(),
        specs: Vec::new(),
        spec_names: head.specs.iter().map(|(n, _)| n.clone()).collect(),
        scenario_text: head.scenario.clone(),
        steps: scenario.dynamics.horizon as usize + 1,
    };
    let mut by_text: HashMap<String, usize> = HashMap::new();
    let mut file = Some(head);
    for (number, path) in paths.iter().enumerate() {
        let file = match file.take() {
            Some(head) => head,
            None => dataset::read_file(path)?,
        };
        let this = Scenario::from_toml(&file.scenario)?;
        if this.dynamics != scenario.dynamics {
            return Err(Error::file(
                path,
                format!(
                    "has dynamics {:?}; the first file of data has {:?} (every file of a run \
                     is data of the same robot)",
                    this.dynamics, scenario.dynamics
                ),
            ));
        }
        // Each of this file's spec indices as an index into the run's names: a spec the
        // earlier files have is filed under it, a new one is added after them.
        let filed: Vec<usize> = file
            .specs
            .iter()
            .map(|(name, _)| {
                data.spec_names
                    .iter()
                    .position(|m| m == name)
                    .unwrap_or_else(|| {
                        data.spec_names.push(name.clone());
                        data.spec_names.len() - 1
                    })
            })
            .collect();
        add_file(
            &mut data,
            &mut by_text,
            (&scenario, &filed),
            &file,
            path,
            |r| keep(number, r),
        )?;
    }
    Ok(data)
}

/// Appends one file's records to `data`, its spec `i` filed as the first file's `filed[i]`.
fn add_file(
    data: &mut Data,
    by_text: &mut HashMap<String, usize>,
    (scenario, filed): (&Scenario, &[usize]),
    file: &Dataset,
    path: &Path,
    keep: impl Fn(&dataset::Record) -> bool,
) -> Result<(), Error> {
    let steps = data.steps;
    let mask = read_mask(path, file.records.len(), steps)?;
    for (r, record) in file.records.iter().enumerate() {
        if !keep(record) {
            continue;
        }
        let t = &record.trajectory;
        let at = |m: String| Error::file(path, format!("record {r}: {m}"));
        if t.states.len() != steps || t.actions.len() != steps {
            return Err(at(format!(
                "{} samples, the horizon needs {steps}",
                t.states.len()
            )));
        }
        let Some(&spec_name) = filed.get(record.spec) else {
            return Err(at(format!("spec index {} past the names", record.spec)));
        };
        let name = &data.spec_names[spec_name];
        let text = file.spec_text(record);
        let spec = match by_text.get(&text) {
            Some(&i) => i,
            None => {
                let formula = SpecFormula::parse(&text, &CHANNELS).map_err(|e| Error::Spec {
                    name: name.clone(),
                    rendered: e.with_source(&text).to_string(),
                })?;
                data.specs.push(spec_tokens(scenario, &formula)?);
                by_text.insert(text, data.specs.len() - 1);
                data.specs.len() - 1
            }
        };
        let example = Example {
            states: t
                .states
                .iter()
                .map(|s| [s[0] as f32, s[1] as f32, s[2] as f32, s[3] as f32])
                .collect(),
            actions: t
                .actions
                .iter()
                .map(|a| [a[0] as f32, a[1] as f32])
                .collect(),
            mask: match &mask {
                Some(m) => m[r * steps..(r + 1) * steps].to_vec(),
                None => vec![1.0; steps],
            },
            spec,
            spec_name,
        };
        let finite = example.states.iter().flatten().all(|x| x.is_finite())
            && example.actions.iter().flatten().all(|x| x.is_finite());
        if !finite {
            return Err(at("a state or action is not finite in f32".into()));
        }
        data.examples.push(example);
    }
    Ok(())
}

/// Splits `0..n` by trajectory into (train, held-out), fixed by `seed`: `ceil(fraction · n)`
/// held out (at least one and at most `n − 1` when `n >= 2`; none when `n < 2`).
pub fn split(n: usize, fraction: f64, seed: u64) -> (Vec<usize>, Vec<usize>) {
    let mut order: Vec<usize> = (0..n).collect();
    // The salt keeps the split's stream apart from the other uses of the seed.
    order.shuffle(&mut ChaCha8Rng::seed_from_u64(seed ^ 0x5EED_5011_7000_0001));
    let held = if n < 2 {
        0
    } else {
        ((fraction.clamp(0.0, 1.0) * n as f64).ceil() as usize).clamp(1, n - 1)
    };
    let mut heldout = order.split_off(n - held);
    order.sort_unstable();
    heldout.sort_unstable();
    (order, heldout)
}

/// The syntax graph of `tokens` padded to `s` tokens, with self-loops, undirected, normalised
/// as a GCN's `D^-1/2 (A + I) D^-1/2`, into `a` (`s × s`, row-major, zero on entry): a
/// padding token has only its self-loop.
pub fn normalized_adjacency(tokens: &SpecTokens, s: usize, a: &mut [f32]) {
    for j in 0..s {
        a[j * s + j] = 1.0;
    }
    for &(u, v) in tokens
        .edges
        .iter()
        .filter(|&&(u, v)| u < s && v < s && u != v)
    {
        a[u * s + v] = 1.0;
        a[v * s + u] = 1.0;
    }
    let degree: Vec<f32> = (0..s).map(|j| a[j * s..(j + 1) * s].iter().sum()).collect();
    for u in 0..s {
        for v in 0..s {
            a[u * s + v] /= (degree[u] * degree[v]).sqrt();
        }
    }
}

/// `specs` padded to the longest, with their graphs.
pub fn spec_tensors(specs: &[&SpecTokens], device: &Device) -> SpecBatch {
    let b = specs.len();
    let s = specs.iter().map(|t| t.len()).max().unwrap_or(0).max(1);
    let mut values = vec![0.0_f32; b * s * SPEC_FEATURES];
    let mut pad = vec![true; b * s];
    let mut adjacency = vec![0.0_f32; b * s * s];
    for (i, tokens) in specs.iter().enumerate() {
        for (j, row) in tokens.features.iter().enumerate() {
            let at = (i * s + j) * SPEC_FEATURES;
            values[at..at + SPEC_FEATURES].copy_from_slice(row);
            pad[i * s + j] = false;
        }
        normalized_adjacency(tokens, s, &mut adjacency[i * s * s..(i + 1) * s * s]);
    }
    SpecBatch {
        tokens: Tensor::from_data(TensorData::new(values, [b, s, SPEC_FEATURES]), device),
        pad: Tensor::from_data(TensorData::new(pad, [b, s]), device),
        adjacency: Tensor::from_data(TensorData::new(adjacency, [b, s, s]), device),
    }
}

/// The examples at `indices` as one batch: the model's input and the loss mask `(b, T)`.
///
/// # Errors
/// [`Error::Input`] for an empty batch or an index out of range.
pub fn batch(data: &Data, indices: &[usize], device: &Device) -> Result<(Input, Tensor<2>), Error> {
    let examples = indices
        .iter()
        .map(|&i| data.examples.get(i))
        .collect::<Option<Vec<_>>>()
        .filter(|e| !e.is_empty())
        .ok_or_else(|| {
            Error::input(
                "batch",
                format!("indices {indices:?} empty or out of range"),
            )
        })?;
    let specs = examples
        .iter()
        .map(|e| data.specs.get(e.spec))
        .collect::<Option<Vec<_>>>()
        .ok_or_else(|| Error::input("batch", "spec index out of range"))?;
    let (b, t) = (examples.len(), data.steps);
    let mut states: Vec<f32> = Vec::with_capacity(b * t * STATE_DIM);
    let mut actions: Vec<f32> = Vec::with_capacity(b * t * ACTION_DIM);
    let mut mask: Vec<f32> = Vec::with_capacity(b * t);
    for e in &examples {
        states.extend(e.states.iter().flatten());
        actions.extend(e.actions.iter().flatten());
        mask.extend(&e.mask);
    }
    Ok((
        Input {
            states: Tensor::from_data(TensorData::new(states, [b, t, STATE_DIM]), device),
            actions: Tensor::from_data(TensorData::new(actions, [b, t, ACTION_DIM]), device),
            spec: spec_tensors(&specs, device),
        },
        Tensor::from_data(TensorData::new(mask, [b, t]), device),
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_syntax_graph_links_operators_operands_and_references() {
        // `a` is large enough for the tokenizer to write it once and refer to it after.
        let text = "let a = G[0,2] (x >= 1 & y <= 3 & vx >= 0 & vy <= 1 & ux >= 0 & uy <= 0);\n\
                    F[0,15] (a & F[0,15] (y >= 2 | a))";
        let formula = SpecFormula::parse(text, &CHANNELS).unwrap();
        let tokens: Tokens<TOKEN_CAPACITY, { CHANNELS.len() }> = Tokens::encode(&formula).unwrap();
        use pastel_stl::tokens::Kind;
        let kinds: Vec<Kind> = tokens.iter().map(|t| t.kind).collect();
        let n = kinds.len();
        let references = kinds.iter().filter(|&&k| k == Kind::Reference).count();
        assert_eq!(references, 1, "{kinds:?}");
        let e = edges(tokens.as_slice());
        // An operand edge into every token but the root, and one edge per reference.
        assert_eq!(e.len(), n - 1 + references, "{e:?}");
        let mut parent = vec![None; n];
        for &(u, v) in &e {
            if kinds[u] == Kind::Reference {
                assert_eq!(kinds[v], Kind::Always, "a reference links to its target");
            } else {
                assert!(u < v && parent[v].is_none(), "{e:?}");
                parent[v] = Some(u);
            }
        }
        assert!(parent[0].is_none() && parent[1..].iter().all(Option::is_some));
        // Every operator has exactly its arity of operands.
        for (i, t) in tokens.iter().enumerate() {
            let operands = parent.iter().filter(|&&p| p == Some(i)).count();
            assert_eq!(operands, usize::from(t.arity), "token {i} {:?}", t.kind);
        }
    }
}
