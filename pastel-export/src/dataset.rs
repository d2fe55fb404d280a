//! The expert dataset: generated in shards (resumable), on all cores, written as safetensors.
//!
//! Trajectory `i` of spec `j` draws its initial state from its own generator, seeded by
//! `(seed, j, i, attempt)`, so the file depends only on the seed and the shard layout, never
//! on thread scheduling. (A time-cap hit depends on the machine; the node cap does not.) A
//! state that the solver proves infeasible, or whose solve hits a cap, is redrawn and counted.
//! Every trajectory is re-simulated and checked with `pastel-stl` before it is kept.
//!
//! File format (safetensors, little-endian):
//!
//! | tensor | dtype | shape |
//! |---|---|---|
//! | `states` | F64 | [N, H+1, 4] (x, y, vx, vy) |
//! | `actions` | F64 | [N, H+1, 2] (ux, uy) |
//! | `spec` | I64 | [N] index into the metadata's `spec_names` |
//! | `robustness` | F64 | [N] ρ(φ, 0) checked by `pastel-stl` |
//! | `index` | I64 | [N] trajectory number within its spec |
//! | `attempt` | I64 | [N] initial-state draws before this one was kept |
//! | `smoothed` | I64 | [N] 1 if the QP stage produced it, 0 for the MILP's own |
//! | `regions` | F64 | [N, R, 4] each trajectory's boxes `[x0, x1, y0, y1]` |
//!
//! Metadata (strings): `format` (`pastel-dataset/1`), `scenario` (the TOML text),
//! `spec_names`, `spec_texts` and `spec_formulas` (JSON arrays, same order; a text is a `let`
//! per region then the formula), `region_names` (JSON, the order of `regions`), `seed`, `layout`,
//! and the counts
//! `infeasible`, `timed_out`, `rejected`.

use std::collections::HashMap;
use std::io::Read as _;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use safetensors::{Dtype, SafeTensors, tensor::TensorView};

use crate::Error;
use crate::expert::{self, Failure, Microlp, Trajectory};
use crate::scenario::{Layout, Region, Scenario, SpecFormula};

/// Initial-state draws per trajectory before generation gives up with an error.
pub const MAX_ATTEMPTS: u64 = 50;

/// Largest [`Config::per_spec`].
pub const MAX_PER_SPEC: usize = 1_000_000;

/// Largest [`Config::shard_size`].
pub const MAX_SHARD_SIZE: usize = 1_000_000;

/// Largest [`Config::threads`].
pub const MAX_THREADS: usize = 1024;

/// Largest dataset file [`generate`] writes: 1 GiB, or an eighth of the address space on a
/// 32-bit target (the merge holds the records, their bytes and the file at once).
pub const MAX_DATASET_BYTES: u64 = {
    let eighth = (usize::MAX / 8) as u64;
    if eighth < 1 << 30 { eighth } else { 1 << 30 }
};

/// What to generate.
#[derive(Clone, Debug)]
pub struct Config {
    /// Trajectories per spec (1..=[`MAX_PER_SPEC`]).
    pub per_spec: usize,
    /// Seed of every draw.
    pub seed: u64,
    /// Trajectories per shard file, the unit of resumption (1..=[`MAX_SHARD_SIZE`]; the last
    /// shard, or the only one, holds what is left).
    pub shard_size: usize,
    /// Worker threads (1..=[`MAX_THREADS`]).
    pub threads: usize,
}

impl Config {
    /// Checks each field's range, and that the dataset of `scenario` fits in
    /// [`MAX_DATASET_BYTES`].
    ///
    /// # Errors
    /// [`Error::Config`] naming the field and its range.
    pub fn validate(&self, scenario: &Scenario) -> Result<(), Error> {
        let range = |name: &str, value: usize, max: usize| {
            if (1..=max).contains(&value) {
                Ok(())
            } else {
                Err(Error::Config(format!(
                    "{name} = {value}: must be in 1..={max}"
                )))
            }
        };
        range("per_spec", self.per_spec, MAX_PER_SPEC)?;
        range("shard_size", self.shard_size, MAX_SHARD_SIZE)?;
        range("threads", self.threads, MAX_THREADS)?;
        let bytes = file_bytes(scenario, self.per_spec);
        if bytes > MAX_DATASET_BYTES {
            return Err(Error::Config(format!(
                "per_spec = {}: {} specs × {} trajectories of {} samples make a file of about \
                 {bytes} bytes, more than {MAX_DATASET_BYTES}",
                self.per_spec,
                scenario.specs.len(),
                self.per_spec,
                u64::from(scenario.dynamics.horizon) + 1
            )));
        }
        Ok(())
    }
}

/// The size of the tensors of a dataset of `per_spec` trajectories per spec, computed in
/// `u64` with saturation (so it cannot overflow, even on a 32-bit target).
fn file_bytes(scenario: &Scenario, per_spec: usize) -> u64 {
    let n = (scenario.specs.len() as u64).saturating_mul(per_spec as u64);
    let steps = u64::from(scenario.dynamics.horizon) + 1;
    // states 4 + actions 2 per step; 5 scalars; 4 per region; all 8 bytes.
    let per_record = steps * 6 * 8 + 5 * 8 + scenario.regions.len() as u64 * 4 * 8;
    n.saturating_mul(per_record)
}

/// One kept trajectory.
#[derive(Clone, Debug, PartialEq)]
pub struct Record {
    /// Index of its spec in the scenario's spec order.
    pub spec: usize,
    /// Its number within the spec.
    pub index: usize,
    /// Draws of an initial state before this one.
    pub attempt: u64,
    /// Its region boxes, in the order of [`Dataset::region_names`] (the scenario's own unless
    /// layouts are randomised).
    pub regions: Vec<Region>,
    /// The trajectory.
    pub trajectory: Trajectory,
}

/// What generation discarded, by reason.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Discards {
    /// Initial states the solver proved infeasible.
    pub infeasible: u64,
    /// Solves that hit the node or time cap.
    pub timed_out: u64,
    /// Solutions that failed verification (never written).
    pub rejected: u64,
}

impl Discards {
    fn add(&mut self, other: Discards) {
        self.infeasible += other.infeasible;
        self.timed_out += other.timed_out;
        self.rejected += other.rejected;
    }
}

/// A dataset read back from a file.
#[derive(Clone, Debug)]
pub struct Dataset {
    /// The trajectories, spec-major.
    pub records: Vec<Record>,
    /// Spec names and full texts (with the scenario's own boxes), in index order.
    pub specs: Vec<(String, String)>,
    /// The spec formulas without their `let`s, in index order.
    pub formulas: Vec<String>,
    /// Region names, in the order of [`Record::regions`].
    pub region_names: Vec<String>,
    /// The scenario TOML the data was generated from.
    pub scenario: String,
    /// The seed.
    pub seed: u64,
    /// The shard layout it was generated with (`per_spec=… shard_size=…`).
    pub layout: String,
    /// Discard counts.
    pub discards: Discards,
}

impl Dataset {
    /// The full spec text of `record`, with its own boxes: a `let` per region, then the formula
    /// (exactly what the generator checked it against).
    pub fn spec_text(&self, record: &Record) -> String {
        let mut text = String::new();
        for (name, r) in self.region_names.iter().zip(&record.regions) {
            text.push_str(&format!("let {name} = {};\n", r.formula()));
        }
        text.push_str(self.formulas.get(record.spec).map_or("", String::as_str));
        text
    }
}

fn mix(seed: u64, spec: usize, index: usize, attempt: u64) -> u64 {
    // SplitMix64 over the tuple: independent streams per trajectory and attempt.
    let mut z = seed ^ (spec as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15);
    for v in [index as u64, attempt] {
        z = (z ^ v).wrapping_add(0x9E37_79B9_7F4A_7C15);
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^= z >> 31;
    }
    z
}

/// Generates one trajectory: draws a layout (when randomised) and an initial state, and redraws
/// until a verified trajectory comes back.
fn one(
    scenario: &Scenario,
    name: &str,
    fixed: &SpecFormula,
    solver: &Microlp,
    seed: u64,
    spec: usize,
    index: usize,
) -> Result<(Record, Discards), Error> {
    let mut discards = Discards::default();
    for attempt in 0..MAX_ATTEMPTS {
        let mut rng = ChaCha8Rng::seed_from_u64(mix(seed, spec, index, attempt));
        let layout: Layout = scenario.draw_layout(&mut rng)?;
        let own;
        let formula = if scenario.random_layout() {
            own = scenario.formula_in(name, &layout)?;
            &own
        } else {
            fixed
        };
        let initial = scenario.sample_initial_in(&layout, &mut rng)?;
        match expert::trajectory(scenario, formula, initial, solver)? {
            Ok(trajectory) => {
                return Ok((
                    Record {
                        spec,
                        index,
                        attempt,
                        regions: layout.into_values().collect(),
                        trajectory,
                    },
                    discards,
                ));
            }
            Err(Failure::Infeasible) => discards.infeasible += 1,
            Err(Failure::TimedOut) => discards.timed_out += 1,
            Err(Failure::Rejected { .. }) => discards.rejected += 1,
        }
    }
    Err(Error::Solver(format!(
        "spec {name}, trajectory {index}: no verified trajectory from {MAX_ATTEMPTS} initial \
         states ({} proved infeasible, {} hit the node or time cap, {} failed verification): \
         the spec may be unsatisfiable from most states with expert.min_robustness, or need a \
         larger expert.node_limit or time_limit_s",
        discards.infeasible, discards.timed_out, discards.rejected
    )))
}

/// Generates the dataset into `out`, keeping shards in `out.shards/` so that an interrupted
/// run resumes where it stopped. `progress(done, total)` is called after each trajectory.
/// An existing `out` is replaced only if it is a dataset file itself.
///
/// # Errors
/// [`Error::Config`] for settings out of range or an `out` that is not a dataset,
/// [`Error::Io`] for file trouble, [`Error::Solver`] if a trajectory cannot be generated, and
/// the errors of [`Scenario::validate`] (checked again: the fields are public).
pub fn generate(
    scenario: &Scenario,
    scenario_text: &str,
    config: &Config,
    out: &Path,
    progress: impl Fn(usize, usize) + Sync,
) -> Result<Discards, Error> {
    scenario.validate()?;
    config.validate(scenario)?;
    check_output(out)?;
    let names: Vec<&String> = scenario.specs.keys().collect();
    let formulas = names
        .iter()
        .map(|n| scenario.formula(n))
        .collect::<Result<Vec<_>, _>>()?;
    let solver = Microlp::from_scenario(scenario)?;
    // Both factors are bounded (MAX_SPECS, MAX_PER_SPEC): no overflow on 32 bits either.
    let total = names.len() * config.per_spec;
    let shard_size = config.shard_size;
    let shards = total.div_ceil(shard_size);
    let dir = shard_dir(out);
    std::fs::create_dir_all(&dir).map_err(|source| Error::Io {
        path: dir.clone(),
        source,
    })?;

    let done = AtomicUsize::new(0);
    // One shard: reused if a previous run finished it, else generated and written.
    let shard_job = |shard: usize| -> Result<(), Error> {
        let path = dir.join(format!("shard-{shard:05}.safetensors"));
        let start = shard * shard_size;
        let range = start..(start + shard_size).min(total);
        if reusable(&path, scenario_text, config, range.len())? {
            let now = done.fetch_add(range.len(), Ordering::Relaxed) + range.len();
            progress(now, total);
            return Ok(());
        }
        let mut records = Vec::with_capacity(range.len());
        let mut discards = Discards::default();
        for job in range {
            let (spec, index) = (job / config.per_spec, job % config.per_spec);
            let (record, d) = one(
                scenario,
                names[spec],
                &formulas[spec],
                &solver,
                config.seed,
                spec,
                index,
            )?;
            records.push(record);
            discards.add(d);
            progress(done.fetch_add(1, Ordering::Relaxed) + 1, total);
        }
        write_file(
            &path,
            &records,
            scenario,
            scenario_text,
            config.seed,
            &layout(config),
            discards,
        )
    };
    // Shards in any order on the pool; the first error stops the handing out of new ones.
    rayon::ThreadPoolBuilder::new()
        .num_threads(config.threads)
        .build()
        .map_err(|e| Error::Config(format!("threads = {}: {e}", config.threads)))?
        .install(|| (0..shards).into_par_iter().try_for_each(shard_job))?;
    // Merge the shards, in order, into the output file.
    let mut records = Vec::with_capacity(total);
    let mut discards = Discards::default();
    let paths: Vec<PathBuf> = (0..shards)
        .map(|shard| dir.join(format!("shard-{shard:05}.safetensors")))
        .collect();
    for path in &paths {
        let part = read_file(path)?;
        records.extend(part.records);
        discards.add(part.discards);
    }
    write_file(
        out,
        &records,
        scenario,
        scenario_text,
        config.seed,
        &layout(config),
        discards,
    )?;
    // Remove our shards, then the folder unless something else was put in it.
    for path in &paths {
        std::fs::remove_file(path).map_err(|source| Error::Io {
            path: path.clone(),
            source,
        })?;
    }
    let _ = std::fs::remove_dir(&dir);
    Ok(discards)
}

/// An existing `out` is overwritten only if it is a dataset file (its safetensors header says
/// `pastel-dataset/1`), so that a slip of `--out` cannot destroy another file.
fn check_output(out: &Path) -> Result<(), Error> {
    if out.as_os_str().is_empty() {
        return Err(Error::Config("out: the path is empty".into()));
    }
    match std::fs::metadata(out) {
        Err(_) => Ok(()),
        Ok(m) if m.is_file() && is_dataset(out) => Ok(()),
        Ok(_) => Err(Error::Config(format!(
            "out = {}: exists and is not a pastel-dataset/1 file; refusing to overwrite it",
            out.display()
        ))),
    }
}

/// Whether `path` starts with a safetensors header whose metadata says `pastel-dataset/1`
/// (reads the header only).
fn is_dataset(path: &Path) -> bool {
    let Ok(mut file) = std::fs::File::open(path) else {
        return false;
    };
    let mut len = [0u8; 8];
    if file.read_exact(&mut len).is_err() {
        return false;
    }
    let len = u64::from_le_bytes(len);
    if len > 100 << 20 {
        return false;
    }
    let mut header = Vec::new();
    if file.take(len).read_to_end(&mut header).is_err() {
        return false;
    }
    serde_json::from_slice::<serde_json::Value>(&header).is_ok_and(|h| {
        h.get("__metadata__")
            .and_then(|m| m.get("format"))
            .and_then(|f| f.as_str())
            == Some("pastel-dataset/1")
    })
}

/// Whether a finished shard can be reused: absent or unreadable (a run killed mid-write
/// leaves only a `.partial`) means no; made with another scenario, seed or layout is an
/// error, so that stale shards never mix into a new dataset.
fn reusable(path: &Path, scenario_text: &str, config: &Config, len: usize) -> Result<bool, Error> {
    let Ok(shard) = read_file(path) else {
        return Ok(false);
    };
    if shard.scenario != scenario_text
        || shard.seed != config.seed
        || shard.layout != layout(config)
        || shard.records.len() != len
    {
        return Err(Error::Scenario(format!(
            "{} was made with another scenario, seed or shard layout; remove its folder to start afresh",
            path.display()
        )));
    }
    Ok(true)
}

fn shard_dir(out: &Path) -> PathBuf {
    let mut name = out.as_os_str().to_owned();
    name.push(".shards");
    PathBuf::from(name)
}

fn bytes_f64(values: impl Iterator<Item = f64>) -> Vec<u8> {
    values.flat_map(f64::to_le_bytes).collect()
}

fn bytes_i64(values: impl Iterator<Item = i64>) -> Vec<u8> {
    values.flat_map(i64::to_le_bytes).collect()
}

fn view(dtype: Dtype, shape: Vec<usize>, data: &[u8]) -> Result<TensorView<'_>, Error> {
    TensorView::new(dtype, shape, data).map_err(|e| Error::Solver(format!("safetensors: {e}")))
}

/// What a shard must agree on to be reused by a resumed run.
fn layout(config: &Config) -> String {
    format!(
        "per_spec={} shard_size={}",
        config.per_spec, config.shard_size
    )
}

fn write_file(
    path: &Path,
    records: &[Record],
    scenario: &Scenario,
    scenario_text: &str,
    seed: u64,
    layout: &str,
    discards: Discards,
) -> Result<(), Error> {
    let n = records.len();
    let steps = scenario.dynamics.horizon as usize + 1;
    let states = bytes_f64(
        records
            .iter()
            .flat_map(|r| r.trajectory.states.iter().flatten().copied()),
    );
    let actions = bytes_f64(
        records
            .iter()
            .flat_map(|r| r.trajectory.actions.iter().flatten().copied()),
    );
    let spec = bytes_i64(records.iter().map(|r| r.spec as i64));
    let rho = bytes_f64(records.iter().map(|r| r.trajectory.robustness));
    let index = bytes_i64(records.iter().map(|r| r.index as i64));
    let attempt = bytes_i64(records.iter().map(|r| r.attempt as i64));
    let smoothed = bytes_i64(records.iter().map(|r| i64::from(r.trajectory.smoothed)));
    let region_count = scenario.regions.len();
    let regions = bytes_f64(
        records
            .iter()
            .flat_map(|r| r.regions.iter().flat_map(|b| [b.x0, b.x1, b.y0, b.y1])),
    );
    let tensors = vec![
        ("states", view(Dtype::F64, vec![n, steps, 4], &states)?),
        ("actions", view(Dtype::F64, vec![n, steps, 2], &actions)?),
        ("spec", view(Dtype::I64, vec![n], &spec)?),
        ("robustness", view(Dtype::F64, vec![n], &rho)?),
        ("index", view(Dtype::I64, vec![n], &index)?),
        ("attempt", view(Dtype::I64, vec![n], &attempt)?),
        ("smoothed", view(Dtype::I64, vec![n], &smoothed)?),
        (
            "regions",
            view(Dtype::F64, vec![n, region_count, 4], &regions)?,
        ),
    ];
    let names: Vec<&String> = scenario.specs.keys().collect();
    let texts = names
        .iter()
        .map(|n| scenario.spec_text(n))
        .collect::<Result<Vec<_>, _>>()?;
    let metadata = HashMap::from([
        ("format".to_owned(), "pastel-dataset/1".to_owned()),
        ("scenario".to_owned(), scenario_text.to_owned()),
        (
            "spec_names".to_owned(),
            serde_json::to_string(&names).unwrap_or_default(),
        ),
        (
            "spec_texts".to_owned(),
            serde_json::to_string(&texts).unwrap_or_default(),
        ),
        (
            "spec_formulas".to_owned(),
            serde_json::to_string(&scenario.specs.values().collect::<Vec<_>>()).unwrap_or_default(),
        ),
        (
            "region_names".to_owned(),
            serde_json::to_string(&scenario.regions.keys().collect::<Vec<_>>()).unwrap_or_default(),
        ),
        ("seed".to_owned(), seed.to_string()),
        ("layout".to_owned(), layout.to_owned()),
        ("infeasible".to_owned(), discards.infeasible.to_string()),
        ("timed_out".to_owned(), discards.timed_out.to_string()),
        ("rejected".to_owned(), discards.rejected.to_string()),
    ]);
    let bytes = safetensors::serialize(tensors, Some(metadata))
        .map_err(|e| Error::Solver(format!("safetensors: {e}")))?;
    // Write then rename, so that a killed run never leaves a half-written shard behind.
    let partial = path.with_extension("partial");
    std::fs::write(&partial, bytes).map_err(|source| Error::Io {
        path: partial.clone(),
        source,
    })?;
    std::fs::rename(&partial, path).map_err(|source| Error::Io {
        path: path.to_owned(),
        source,
    })
}

/// Reads a dataset (or shard) file written by [`generate`].
///
/// # Errors
/// [`Error::Io`] if unreadable, [`Error::Scenario`] if it is not a `pastel-dataset/1` file.
pub fn read_file(path: &Path) -> Result<Dataset, Error> {
    let bytes = std::fs::read(path).map_err(|source| Error::Io {
        path: path.to_owned(),
        source,
    })?;
    let bad = |m: &str| Error::Scenario(format!("{}: {m}", path.display()));
    let (_, meta) = SafeTensors::read_metadata(&bytes).map_err(|e| bad(&e.to_string()))?;
    let meta = meta.metadata().clone().unwrap_or_default();
    if meta.get("format").map(String::as_str) != Some("pastel-dataset/1") {
        return Err(bad("not a pastel-dataset/1 file"));
    }
    let st = SafeTensors::deserialize(&bytes).map_err(|e| bad(&e.to_string()))?;
    let tensor = |name: &str, dtype: Dtype| {
        let t = st.tensor(name).map_err(|e| bad(&e.to_string()))?;
        if t.dtype() != dtype {
            return Err(bad(&format!("{name} is {:?}", t.dtype())));
        }
        Ok((t.shape().to_vec(), t.data().to_vec()))
    };
    let f64s = |d: &[u8]| {
        d.chunks_exact(8)
            .map(|c| f64::from_le_bytes([c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7]]))
            .collect::<Vec<_>>()
    };
    let i64s = |d: &[u8]| {
        d.chunks_exact(8)
            .map(|c| i64::from_le_bytes([c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7]]))
            .collect::<Vec<_>>()
    };
    let (shape, states) = tensor("states", Dtype::F64)?;
    let (_, actions) = tensor("actions", Dtype::F64)?;
    let (n, steps) = match shape.as_slice() {
        [n, steps, 4] => (*n, *steps),
        _ => return Err(bad("states is not [N, T, 4]")),
    };
    let (states, actions) = (f64s(&states), f64s(&actions));
    let spec = i64s(&tensor("spec", Dtype::I64)?.1);
    let rho = f64s(&tensor("robustness", Dtype::F64)?.1);
    let index = i64s(&tensor("index", Dtype::I64)?.1);
    let attempt = i64s(&tensor("attempt", Dtype::I64)?.1);
    let smoothed = i64s(&tensor("smoothed", Dtype::I64)?.1);
    let (region_shape, regions) = tensor("regions", Dtype::F64)?;
    let regions = f64s(&regions);
    let region_count = match region_shape.as_slice() {
        [rows, count, 4] if *rows == n => *count,
        _ => return Err(bad("regions is not [N, R, 4]")),
    };
    // The shapes come from the file: products are checked, never wrapped.
    let product = |dims: &[usize]| dims.iter().try_fold(1usize, |a, &d| a.checked_mul(d));
    let expected = [
        product(&[n, steps, 4]),
        product(&[n, steps, 2]),
        Some(n),
        Some(n),
        Some(n),
        Some(n),
        Some(n),
        product(&[n, region_count, 4]),
    ];
    let lengths = [
        states.len(),
        actions.len(),
        spec.len(),
        rho.len(),
        index.len(),
        attempt.len(),
        smoothed.len(),
        regions.len(),
    ];
    if expected.iter().zip(&lengths).any(|(e, l)| *e != Some(*l)) {
        return Err(bad("tensor lengths disagree"));
    }
    let unsigned = |name: &str, values: &[i64]| -> Result<Vec<usize>, Error> {
        values
            .iter()
            .map(|&v| usize::try_from(v).map_err(|_| bad(&format!("{name} holds {v}"))))
            .collect()
    };
    let (spec, index) = (unsigned("spec", &spec)?, unsigned("index", &index)?);
    let attempt = unsigned("attempt", &attempt)?;
    let records = (0..n)
        .map(|r| Record {
            spec: spec[r],
            index: index[r],
            attempt: attempt[r] as u64,
            regions: regions[r * region_count * 4..(r + 1) * region_count * 4]
                .chunks_exact(4)
                .map(|b| Region::from([b[0], b[1], b[2], b[3]]))
                .collect(),
            trajectory: Trajectory {
                states: states[r * steps * 4..(r + 1) * steps * 4]
                    .chunks_exact(4)
                    .map(|s| [s[0], s[1], s[2], s[3]])
                    .collect(),
                actions: actions[r * steps * 2..(r + 1) * steps * 2]
                    .chunks_exact(2)
                    .map(|a| [a[0], a[1]])
                    .collect(),
                robustness: rho[r],
                smoothed: smoothed[r] != 0,
            },
        })
        .collect();
    let json = |key: &str| -> Result<Vec<String>, Error> {
        serde_json::from_str(meta.get(key).map_or("[]", String::as_str))
            .map_err(|e| bad(&e.to_string()))
    };
    let count = |key: &str| -> Result<u64, Error> {
        let value = meta.get(key).map_or("", String::as_str);
        value
            .parse()
            .map_err(|_| bad(&format!("metadata {key} = {value:?} is not a count")))
    };
    Ok(Dataset {
        records,
        specs: json("spec_names")?
            .into_iter()
            .zip(json("spec_texts")?)
            .collect(),
        formulas: json("spec_formulas")?,
        region_names: json("region_names")?,
        scenario: meta.get("scenario").cloned().unwrap_or_default(),
        seed: count("seed")?,
        layout: meta.get("layout").cloned().unwrap_or_default(),
        discards: Discards {
            infeasible: count("infeasible")?,
            timed_out: count("timed_out")?,
            rejected: count("rejected")?,
        },
    })
}
