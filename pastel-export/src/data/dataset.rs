//! The expert dataset: generated in shards (resumable), on all cores, written as safetensors.
//!
//! **Bit for bit the same on any machine.** Trajectory `i` of spec `j` draws its initial state
//! from its own generator, seeded by `(seed, j, i, attempt)`, and its recoveries from
//! generators seeded by `(seed, j, i, recovery, try)`. Every solve stops on work limits only
//! (the node cap, `expert.node_limit`); the time cap (`expert.time_limit_s`) is a safety net
//! that stops the run with [`Error::TimeLimit`] (in an [`Error::In`] naming the trajectory),
//! never a redraw or an early incumbent. Each trajectory is computed on one thread, start to
//! end; shards are merged in order; the header (metadata included) is written in a fixed
//! order. So, for a given scenario text, seed, shard layout, recovery count and dtype, the
//! written file is the same byte for byte whatever the machine's speed or load and the number
//! of threads, or the run fails with an error. (The same build of the program: floating-point
//! results depend on the compiled code, not on the machine it runs on.)
//!
//! A state that the solver proves infeasible, or whose feasibility stage hits the node cap, is
//! redrawn and counted. Every trajectory is re-simulated and checked with `pastel-stl` before
//! it is kept.
//!
//! **Recoveries** (DART-style, [`Config::recoveries`] per expert trajectory): the expert's
//! action at step k − 1, k uniform in 1..=H−1, is replaced by `a + δ` clamped to the actuator
//! box and to the speed limit of the next state, δ uniform in ±`recovery.scale` × `max_accel` per axis, and the rest is re-solved from
//! the state that follows by [`expert::continue_from`] (ρ(φ, 0) ≥ `recovery.min_robustness`
//! for the whole trajectory). Steps t ≥ k carry the expert's labels; the `mask` says so.
//!
//! File format `pastel-dataset/2` (safetensors, little-endian), N records in the order
//! (spec, index, recovery):
//!
//! | tensor | dtype | shape |
//! |---|---|---|
//! | `states` | F64 or F32 | [N, H+1, 4] (x, y, vx, vy) |
//! | `actions` | F64 or F32 | [N, H+1, 2] (ux, uy) |
//! | `robustness` | F64 or F32 | [N] ρ(φ, 0) of the f64 trajectory, checked by `pastel-stl` |
//! | `mask` | U8 | [N, H+1] 1 where `actions[t]` is the expert's label for `states[t]` |
//! | `spec` | I32 | [N] index into the metadata's `spec_names` |
//! | `index` | I32 | [N] trajectory number within its spec |
//! | `recovery` | I32 | [N] 0 for the expert's record, r = 1..=R for its recoveries |
//! | `perturbed` | I32 | [N] the perturbed step k − 1 of a recovery, −1 for an expert record |
//! | `attempt` | I32 | [N] draws (expert) or perturbations (recovery) before this one was kept |
//! | `smoothed` | I32 | [N] 1 if the QP stage produced it, 0 for the MILP's own |
//! | `nodes`, `lp_iterations` | I64 | [N] solver work for the record, failed tries included |
//! | `node_capped` | I32 | [N] solves of the record that stopped at the node cap (incumbent kept) |
//! | `regions` | F64 | [N, R, 4] each record's boxes `[x0, x1, y0, y1]` (random layouts only) |
//! | `text` | U8 | [N, L] `pastel-dataset/3` (a scenario's `[families]`): each record's spec text, zero-padded |
//!
//! Metadata (strings): `format` (`pastel-dataset/2`), `scenario` (the TOML text),
//! `spec_names`, `spec_texts` and `spec_formulas` (JSON arrays, same order; a text is a `let`
//! per region then the formula), `region_names` and `region_boxes` (JSON: the scenario's own
//! boxes, every record's unless layouts are random), `seed`, `layout`, `dtype`, `recoveries`,
//! the redraw counts `infeasible`, `capped`, `rejected`, the recoveries' `recovery_infeasible`,
//! `recovery_capped`, `recovery_rejected`, and the totals `nodes`, `lp_iterations`,
//! `node_capped`.

use std::collections::BTreeMap;
use std::io::Read as _;
use std::ops::Range;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use safetensors::{Dtype, SafeTensors};

use crate::Error;
use crate::data::expert::{self, Cost, Failure, Microlp, Trajectory};
use crate::data::families::Family;
use crate::data::scenario::{Layout, Region, Scenario, SpecFormula, parse_in};

/// The format this module writes for a scenario's named specs.
pub const FORMAT: &str = "pastel-dataset/2";

/// The format of task-family data: [`FORMAT`] and each record's own spec text.
pub const FORMAT_FAMILIES: &str = "pastel-dataset/3";

/// Initial-state draws per trajectory before generation gives up with an error.
pub const MAX_ATTEMPTS: u64 = 50;

/// Largest [`Config::per_spec`].
pub const MAX_PER_SPEC: usize = 1_000_000;

/// Largest [`Config::shard_size`].
pub const MAX_SHARD_SIZE: usize = 1_000_000;

/// Largest [`Config::threads`].
pub const MAX_THREADS: usize = 1024;

/// Largest [`Config::recoveries`].
pub const MAX_RECOVERIES: usize = 64;

/// Largest dataset file [`generate`] writes: 1 GiB, or an eighth of the address space on a
/// 32-bit target (the merge holds the records, their bytes and the file at once).
pub const MAX_DATASET_BYTES: u64 = {
    let eighth = (usize::MAX / 8) as u64;
    if eighth < 1 << 30 { eighth } else { 1 << 30 }
};

/// The floating-point type of `states`, `actions` and `robustness` in the written file.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Precision {
    /// `f64`: exactly what was verified.
    #[default]
    F64,
    /// `f32`: half the size, enough for training (each value rounded to nearest).
    F32,
}

impl Precision {
    /// `f64` or `f32`.
    pub fn name(self) -> &'static str {
        match self {
            Precision::F64 => "f64",
            Precision::F32 => "f32",
        }
    }

    fn bytes(self) -> u64 {
        match self {
            Precision::F64 => 8,
            Precision::F32 => 4,
        }
    }
}

/// What to generate.
#[derive(Clone, Debug)]
pub struct Config {
    /// Expert trajectories per spec (1..=[`MAX_PER_SPEC`]).
    pub per_spec: usize,
    /// Seed of every draw.
    pub seed: u64,
    /// Expert trajectories per shard file (with their recoveries), the unit of resumption
    /// (1..=[`MAX_SHARD_SIZE`]; the last shard, or the only one, holds what is left).
    pub shard_size: usize,
    /// Worker threads (1..=[`MAX_THREADS`]); the file does not depend on it.
    pub threads: usize,
    /// Recovery records per expert trajectory (0..=[`MAX_RECOVERIES`]).
    pub recoveries: usize,
    /// The written file's floating-point type (shards are always `f64`).
    pub precision: Precision,
}

impl Config {
    /// `per_spec` trajectories per spec with `seed`, in shards of 50, on one thread, without
    /// recoveries, in `f64`.
    pub fn new(per_spec: usize, seed: u64) -> Self {
        Config {
            per_spec,
            seed,
            shard_size: 50,
            threads: 1,
            recoveries: 0,
            precision: Precision::F64,
        }
    }

    /// Checks each field's range, and that the dataset of `scenario` fits in
    /// [`MAX_DATASET_BYTES`].
    ///
    /// # Errors
    /// [`Error::Setting`] naming the field and its range.
    pub fn validate(&self, scenario: &Scenario) -> Result<(), Error> {
        let range = |name: &str, value: usize, min: usize, max: usize| {
            if (min..=max).contains(&value) {
                Ok(())
            } else {
                Err(Error::setting_value(
                    name,
                    value,
                    format!("must be in {min}..={max}"),
                ))
            }
        };
        range("per_spec", self.per_spec, 1, MAX_PER_SPEC)?;
        range("shard_size", self.shard_size, 1, MAX_SHARD_SIZE)?;
        range("threads", self.threads, 1, MAX_THREADS)?;
        range("recoveries", self.recoveries, 0, MAX_RECOVERIES)?;
        if self.recoveries > 0 && scenario.dynamics.horizon < 2 {
            return Err(Error::setting_value(
                "recoveries",
                self.recoveries,
                format!(
                    "a recovery perturbs a step k - 1 with k in 1..=H-1, so it needs \
                     dynamics.horizon >= 2 (it is {})",
                    scenario.dynamics.horizon
                ),
            ));
        }
        let bytes = file_bytes(scenario, self);
        if bytes > MAX_DATASET_BYTES {
            return Err(Error::setting_value(
                "per_spec",
                self.per_spec,
                format!(
                    "{} specs × {} trajectories ({} recoveries each) of {} samples make a file \
                     of about {bytes} bytes, more than {MAX_DATASET_BYTES}",
                    scenario.task_names().len(),
                    self.per_spec,
                    self.recoveries,
                    u64::from(scenario.dynamics.horizon) + 1
                ),
            ));
        }
        Ok(())
    }

    /// What a shard must agree on to be reused by a resumed run (and the `layout` metadata).
    fn layout(&self) -> String {
        format!(
            "per_spec={} shard_size={} recoveries={}",
            self.per_spec, self.shard_size, self.recoveries
        )
    }
}

/// The size of the tensors of the dataset of `config` (shards in `f64` or the file, whichever
/// is larger), computed in `u64` with saturation (so it cannot overflow on 32 bits either).
fn file_bytes(scenario: &Scenario, config: &Config) -> u64 {
    let per_expert = 1 + config.recoveries as u64;
    let n = (scenario.task_names().len() as u64)
        .saturating_mul(config.per_spec as u64)
        .saturating_mul(per_expert);
    let steps = u64::from(scenario.dynamics.horizon) + 1;
    let real = Precision::F64.bytes().max(config.precision.bytes());
    // states 4 + actions 2 per step, robustness; mask; seven I32 and two I64; boxes if random.
    let boxes = if scenario.random_layout() {
        scenario.regions.len() as u64 * 4 * 8
    } else {
        0
    };
    // A family's text: six boxes' `let`s and the formula fit in 512 bytes.
    let text = if scenario.families.is_some() { 512 } else { 0 };
    let per_record = steps * 6 * real + real + steps + 7 * 4 + 2 * 8 + boxes + text;
    n.saturating_mul(per_record)
}

/// One kept trajectory: an expert's, or a recovery from a perturbed step of one.
#[derive(Clone, Debug, PartialEq)]
pub struct Record {
    /// Index of its spec in the scenario's spec order.
    pub spec: usize,
    /// Its expert trajectory's number within the spec.
    pub index: usize,
    /// 0 for the expert's record, 1..=R for its recoveries.
    pub recovery: usize,
    /// The step k − 1 whose action was perturbed (recoveries only).
    pub perturbed: Option<usize>,
    /// Draws of an initial state (expert) or of a perturbation (recovery) before this one.
    pub attempt: u64,
    /// Its region boxes, in the order of [`Dataset::region_names`] (the scenario's own unless
    /// layouts are randomised; none for a family's record, whose boxes are in its text).
    pub regions: Vec<Region>,
    /// A task family's record: its own full spec text (a `let` per box, then the formula).
    pub text: Option<String>,
    /// The trajectory.
    pub trajectory: Trajectory,
    /// The solver's work for this record, failed tries included.
    pub cost: Cost,
}

impl Record {
    /// Whether `actions[t]` is the expert's label for `states[t]`: every step of an expert
    /// record; the steps after the perturbed one (t ≥ k) of a recovery. Steps before it repeat
    /// the expert record's, so they are not counted twice.
    pub fn mask(&self) -> Vec<bool> {
        let steps = self.trajectory.actions.len();
        (0..steps)
            .map(|t| self.perturbed.is_none_or(|p| t > p))
            .collect()
    }
}

/// What generation discarded, by reason.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Discards {
    /// Initial states (or perturbed prefixes) the solver proved infeasible.
    pub infeasible: u64,
    /// Solves whose feasibility stage hit the node cap.
    pub capped: u64,
    /// Solutions that failed verification (never written).
    pub rejected: u64,
}

impl Discards {
    fn add(&mut self, other: Discards) {
        self.infeasible += other.infeasible;
        self.capped += other.capped;
        self.rejected += other.rejected;
    }

    pub(crate) fn count(&mut self, failure: &Failure) {
        match failure {
            Failure::Infeasible => self.infeasible += 1,
            Failure::Capped => self.capped += 1,
            Failure::Rejected { .. } => self.rejected += 1,
        }
    }
}

/// What a run discarded and the solver's work, expert records and recoveries apart.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Summary {
    /// Redraws of expert records.
    pub expert: Discards,
    /// Failed perturbations of recovery records.
    pub recovery: Discards,
    /// Solver work of the expert records.
    pub expert_cost: Cost,
    /// Solver work of the recovery records.
    pub recovery_cost: Cost,
}

impl Summary {
    fn add(&mut self, other: Summary) {
        self.expert.add(other.expert);
        self.recovery.add(other.recovery);
        self.expert_cost += other.expert_cost;
        self.recovery_cost += other.recovery_cost;
    }
}

/// A dataset read back from a file.
#[derive(Clone, Debug)]
pub struct Dataset {
    /// The records, in the order (spec, index, recovery).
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
    /// The shard layout it was generated with (`per_spec=… shard_size=… recoveries=…`).
    pub layout: String,
    /// The file's floating-point type.
    pub precision: Precision,
    /// Recovery records per expert trajectory.
    pub recoveries: usize,
    /// Discard counts and solver work, as written.
    pub summary: Summary,
}

impl Dataset {
    /// The full spec text of `record`, with its own boxes: a `let` per region, then the formula
    /// (exactly what the generator checked it against).
    pub fn spec_text(&self, record: &Record) -> String {
        if let Some(text) = &record.text {
            return text.clone();
        }
        let mut text = String::new();
        for (name, r) in self.region_names.iter().zip(&record.regions) {
            text.push_str(&format!("let {name} = {};\n", r.formula()));
        }
        text.push_str(self.formulas.get(record.spec).map_or("", String::as_str));
        text
    }
}

/// SplitMix64 over the tuple: independent streams per trajectory and attempt.
fn mix(seed: u64, spec: usize, index: usize, attempt: u64) -> u64 {
    let mut z = seed ^ (spec as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15);
    for v in [index as u64, attempt] {
        z = (z ^ v).wrapping_add(0x9E37_79B9_7F4A_7C15);
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^= z >> 31;
    }
    z
}

/// The stream of recovery `recovery`, try `attempt`, of trajectory `index` of spec `spec`:
/// apart from every expert stream (whose attempts are below 2^32).
fn recovery_seed(seed: u64, spec: usize, index: usize, recovery: usize, attempt: u64) -> u64 {
    mix(
        seed,
        spec,
        index,
        (1 << 63) | ((recovery as u64) << 32) | attempt,
    )
}

/// What the records of one dataset spec index are drawn from.
enum Source {
    /// A named spec of the scenario (its fixed formula; redrawn per layout if layouts are
    /// random).
    Spec {
        name: String,
        fixed: Box<SpecFormula>,
    },
    /// A task family: every attempt draws its own boxes and spec.
    Family(Family),
}

impl Source {
    /// The sources of `scenario`'s spec indices, in order.
    fn all(scenario: &Scenario) -> Result<Vec<Source>, Error> {
        match &scenario.families {
            Some(f) => Ok(f.train.iter().map(|&f| Source::Family(f)).collect()),
            None => scenario
                .specs
                .keys()
                .map(|name| {
                    Ok(Source::Spec {
                        name: name.clone(),
                        fixed: Box::new(scenario.formula(name)?),
                    })
                })
                .collect(),
        }
    }

    fn name(&self) -> &str {
        match self {
            Source::Spec { name, .. } => name,
            Source::Family(f) => f.name(),
        }
    }

    /// One attempt's boxes and formula and, for a family, the full text (the formula is
    /// parsed from it).
    fn draw(
        &self,
        scenario: &Scenario,
        rng: &mut ChaCha8Rng,
    ) -> Result<(Layout, SpecFormula, Option<String>), Error> {
        match self {
            Source::Spec { name, fixed } => {
                let layout = scenario.draw_layout(rng)?;
                let formula = if scenario.random_layout() {
                    scenario.formula_in(name, &layout)?
                } else {
                    (**fixed).clone()
                };
                Ok((layout, formula, None))
            }
            Source::Family(family) => {
                let task = scenario.draw_task(*family, rng)?;
                let formula = parse_in(family.name(), &task.spec, &task.layout)?;
                let text = task.text();
                Ok((task.layout, formula, Some(text)))
            }
        }
    }
}

/// The records of expert trajectory `index` of spec index `spec` (drawn from `source`): the
/// expert's, redrawn until verified, then its recoveries, each retried until verified.
fn job(
    scenario: &Scenario,
    source: &Source,
    solver: &Microlp,
    config: &Config,
    (spec, index): (usize, usize),
    summary: &mut Summary,
) -> Result<Vec<Record>, Error> {
    let name = source.name();
    let mut records = Vec::with_capacity(1 + config.recoveries);
    let mut discards = Discards::default();
    let mut cost = Cost::default();
    let mut kept = None;
    for attempt in 0..MAX_ATTEMPTS {
        let mut rng = ChaCha8Rng::seed_from_u64(mix(config.seed, spec, index, attempt));
        let (layout, formula, text) = source.draw(scenario, &mut rng)?;
        let initial = scenario.sample_initial_in(&layout, &mut rng)?;
        let margin = scenario.expert.min_robustness;
        match expert::continue_from(
            scenario,
            &formula,
            &[initial],
            &[],
            margin,
            solver,
            &mut cost,
        )
        .map_err(|e| {
            e.within(format!(
                "spec {name}, trajectory {index}, attempt {attempt}"
            ))
        })? {
            Ok(trajectory) => {
                kept = Some((attempt, layout, formula, text, trajectory));
                break;
            }
            Err(failure) => discards.count(&failure),
        }
    }
    summary.expert.add(discards);
    summary.expert_cost += cost;
    let Some((attempt, layout, formula, text, trajectory)) = kept else {
        return Err(Error::NoExpert {
            spec: name.into(),
            trajectory: index,
            attempts: MAX_ATTEMPTS,
            discards,
        });
    };
    // A family's boxes are in its text; a scenario's are stored by region name.
    let regions: Vec<Region> = match text {
        Some(_) => Vec::new(),
        None => layout.into_values().collect(),
    };
    for r in 1..=config.recoveries {
        let place = format!("spec {name}, trajectory {index}, recovery {r}");
        let recovered = recover(
            scenario,
            &formula,
            solver,
            config,
            &trajectory,
            spec,
            index,
            r,
        )
        .map_err(|e| e.within(&place))?;
        let d = recovered.discards;
        summary.recovery.add(d);
        summary.recovery_cost += recovered.cost;
        let Some(mut record) = recovered.record else {
            return Err(Error::NoRecovery {
                spec: name.into(),
                trajectory: index,
                recovery: r,
                attempts: scenario.recovery.attempts,
                discards: d,
            });
        };
        record.regions.clone_from(&regions);
        record.text.clone_from(&text);
        records.push(record);
    }
    records.insert(
        0,
        Record {
            spec,
            index,
            recovery: 0,
            perturbed: None,
            attempt,
            regions,
            text,
            trajectory,
            cost,
        },
    );
    Ok(records)
}

/// A recovery's outcome: the record (if a try was verified), the work of all its tries, and
/// the failed ones.
struct Recovered {
    record: Option<Record>,
    cost: Cost,
    discards: Discards,
}

/// Recovery `r` of `expert`: perturb the action at a random step, re-solve the rest.
#[allow(clippy::too_many_arguments)]
fn recover(
    scenario: &Scenario,
    formula: &SpecFormula,
    solver: &Microlp,
    config: &Config,
    expert: &Trajectory,
    spec: usize,
    index: usize,
    r: usize,
) -> Result<Recovered, Error> {
    let mut discards = Discards::default();
    let mut cost = Cost::default();
    for attempt in 0..scenario.recovery.attempts {
        let (states, actions) =
            recovery_prefix(scenario, config.seed, spec, index, r, attempt, expert);
        let k = actions.len();
        let margin = scenario.recovery.min_robustness;
        let place = format!("try {attempt} (step {})", k - 1);
        match expert::continue_from(
            scenario, formula, &states, &actions, margin, solver, &mut cost,
        )
        .map_err(|e| e.within(&place))?
        {
            Ok(trajectory) => {
                let record = Record {
                    spec,
                    index,
                    recovery: r,
                    perturbed: Some(k - 1),
                    attempt,
                    regions: Vec::new(),
                    text: None,
                    trajectory,
                    cost,
                };
                return Ok(Recovered {
                    record: Some(record),
                    cost,
                    discards,
                });
            }
            Err(failure) => discards.count(&failure),
        }
    }
    Ok(Recovered {
        record: None,
        cost,
        discards,
    })
}

/// The fixed prefix of try `attempt` of recovery `r` of `expert` (trajectory `index` of spec
/// `spec`, generated with `seed`): the states at t = 0..=k and the actions at t = 0..k, where
/// the action at k − 1 is the expert's plus a perturbation, clamped to the actuator box and to
/// the speed limit of the state it leads to. k is
/// uniform in 1..=H−1 and the perturbation uniform in ±`recovery.scale` × `max_accel` per
/// axis, from a generator seeded by `(seed, spec, index, r, attempt)`. What [`generate`] hands
/// to [`expert::continue_from`].
///
/// # Panics
/// If the horizon is below 2 or `expert` is shorter than it ([`Config::validate`] and the
/// expert guarantee both).
pub fn recovery_prefix(
    scenario: &Scenario,
    seed: u64,
    spec: usize,
    index: usize,
    r: usize,
    attempt: u64,
    expert: &Trajectory,
) -> (Vec<[f64; 4]>, Vec<[f64; 2]>) {
    let d = &scenario.dynamics;
    let h = d.horizon as usize;
    let bound = d.max_accel;
    let spread = scenario.recovery.scale * bound;
    let mut rng = ChaCha8Rng::seed_from_u64(recovery_seed(seed, spec, index, r, attempt));
    let k = rng.random_range(1..=h - 1);
    let [ux, uy] = expert.actions[k - 1];
    // Validated: spread finite and positive.
    let dx = rng.random_range(-spread..=spread);
    let dy = rng.random_range(-spread..=spread);
    // Clamped to the actuator box and to the speed limit at the next state (v + u within
    // ±max_speed), so that the state it leads to is one the expert may be asked from.
    let [_, _, vx, vy] = expert.states[k - 1];
    let admissible = |u: f64, v: f64| {
        let (lo, hi) = ((-d.max_speed - v).max(-bound), (d.max_speed - v).min(bound));
        u.clamp(lo.min(hi), hi)
    };
    let perturbed = [admissible(ux + dx, vx), admissible(uy + dy, vy)];
    let mut states = expert.states[..k].to_vec();
    states.push(d.step(expert.states[k - 1], perturbed));
    let mut actions = expert.actions[..k - 1].to_vec();
    actions.push(perturbed);
    (states, actions)
}

/// The records of expert trajectory `index` of spec `spec` (its expert record, then its
/// recoveries), exactly as [`generate`] writes them for `config`: each depends on the seed,
/// the spec, the index and the recovery count only, so any record of a file can be
/// regenerated alone (the cross-machine check of `tests/dataset.rs` does that).
///
/// # Errors
/// As [`generate`]; [`Error::Setting`] for a spec or index outside `config`.
pub fn regenerate(
    scenario: &Scenario,
    config: &Config,
    spec: usize,
    index: usize,
) -> Result<Vec<Record>, Error> {
    scenario.validate()?;
    config.validate(scenario)?;
    let mut sources = Source::all(scenario)?;
    if spec >= sources.len() {
        return Err(Error::setting_value(
            "spec",
            spec,
            format!("the scenario has {} specs", sources.len()),
        ));
    }
    if index >= config.per_spec {
        return Err(Error::setting_value(
            "index",
            index,
            format!("per_spec is {}", config.per_spec),
        ));
    }
    let source = sources.swap_remove(spec);
    let solver = Microlp::from_scenario(scenario)?;
    job(
        scenario,
        &source,
        &solver,
        config,
        (spec, index),
        &mut Summary::default(),
    )
}

/// Generates the dataset into `out`, keeping shards in `out.shards/` so that an interrupted
/// run resumes where it stopped: [`generate_shards`] of every shard, then [`merge`].
/// `progress(done, total)` is called after each expert trajectory (with its recoveries). An
/// existing `out` is replaced only if it is a dataset file itself.
///
/// # Errors
/// [`Error::Setting`] for settings out of range or an `out` that is not a dataset,
/// [`Error::Io`] and [`Error::Write`] for file trouble, [`Error::File`] for a shard left by a
/// run with other settings, [`Error::NoExpert`] or [`Error::NoRecovery`] if a trajectory
/// cannot be generated, the solver's errors ([`Error::TimeLimit`] if the safety net fires,
/// [`Error::Solver`]) in an [`Error::In`] naming the trajectory, and the errors of
/// [`Scenario::validate`] (checked again: the fields are public).
pub fn generate(
    scenario: &Scenario,
    scenario_text: &str,
    config: &Config,
    out: &Path,
    progress: impl Fn(usize, usize) + Sync,
) -> Result<Summary, Error> {
    let all = 0..shard_count(scenario, config)?;
    generate_shards(scenario, scenario_text, config, out, all, progress)?;
    merge(scenario, scenario_text, config, out)
}

/// How many shard files the dataset of `config` is cut into: the experts of every spec in
/// order, [`Config::shard_size`] per file (the last holds what is left).
///
/// # Errors
/// As [`Config::validate`].
pub fn shard_count(scenario: &Scenario, config: &Config) -> Result<usize, Error> {
    config.validate(scenario)?;
    // Both factors are bounded (MAX_SPECS, MAX_PER_SPEC): no overflow on 32 bits either.
    Ok((scenario.task_names().len() * config.per_spec).div_ceil(config.shard_size))
}

/// Makes shards `shards` (of [`shard_count`]) of the dataset into `out.shards/`, reusing those
/// already there, and nothing else: the pieces of a run split over machines (a batch
/// scheduler's array runs one range per task, anywhere), assembled by [`merge`] into the file a
/// one-machine run writes, byte for byte. `progress(done, total)` counts the range's experts.
///
/// # Errors
/// As [`generate`], and [`Error::Setting`] for a range that is empty or past the last shard.
pub fn generate_shards(
    scenario: &Scenario,
    scenario_text: &str,
    config: &Config,
    out: &Path,
    shards: Range<usize>,
    progress: impl Fn(usize, usize) + Sync,
) -> Result<(), Error> {
    scenario.validate()?;
    let count = shard_count(scenario, config)?;
    check_output(out)?;
    if shards.is_empty() || shards.end > count {
        return Err(Error::setting_value(
            "shards",
            format!("{}..{}", shards.start, shards.end),
            format!("must be a non-empty range within 0..{count} (the dataset's shards)"),
        ));
    }
    let sources = Source::all(scenario)?;
    let solver = Microlp::from_scenario(scenario)?;
    let total = sources.len() * config.per_spec;
    let shard_size = config.shard_size;
    let dir = shard_dir(out);
    std::fs::create_dir_all(&dir).map_err(|source| Error::Io {
        path: dir.clone(),
        source,
    })?;
    let per_expert = 1 + config.recoveries;
    let layout = config.layout();
    let provenance = Provenance {
        seed: config.seed,
        layout: &layout,
        recoveries: config.recoveries,
        precision: Precision::F64,
    };
    let experts = |shard: usize| shard * shard_size..((shard + 1) * shard_size).min(total);
    let in_range = experts(shards.end - 1).end - experts(shards.start).start;
    let done = AtomicUsize::new(0);
    // One shard: reused if a previous run finished it, else generated and written.
    let shard_job = |shard: usize| -> Result<(), Error> {
        let path = shard_path(&dir, shard);
        let range = experts(shard);
        let resume = "remove its folder to start afresh";
        if reusable(
            &path,
            scenario_text,
            config,
            (shard, range.len() * per_expert),
            resume,
        )?
        .is_some()
        {
            let now = done.fetch_add(range.len(), Ordering::Relaxed) + range.len();
            progress(now, in_range);
            return Ok(());
        }
        let mut records = Vec::with_capacity(range.len() * per_expert);
        let mut summary = Summary::default();
        for j in range {
            let (spec, index) = (j / config.per_spec, j % config.per_spec);
            records.extend(job(
                scenario,
                &sources[spec],
                &solver,
                config,
                (spec, index),
                &mut summary,
            )?);
            progress(done.fetch_add(1, Ordering::Relaxed) + 1, in_range);
        }
        write_file(
            &path,
            &records,
            scenario,
            scenario_text,
            &provenance,
            &summary,
        )
    };
    // Shards in any order on the pool; the first error stops the handing out of new ones.
    rayon::ThreadPoolBuilder::new()
        .num_threads(config.threads)
        .build()
        .map_err(|source| Error::ThreadPool {
            threads: config.threads,
            source,
        })?
        .install(|| shards.into_par_iter().try_for_each(shard_job))
}

/// Assembles the shards in `out.shards/` (every one of [`shard_count`], made by
/// [`generate_shards`] here or on other machines and copied in) into `out`, in order, then
/// removes them: the same bytes as [`generate`] on one machine.
///
/// # Errors
/// [`Error::File`] naming the missing shards, or a shard made with other settings; the errors
/// of [`read_file`] and [`Error::Io`] or [`Error::Write`] for file trouble.
pub fn merge(
    scenario: &Scenario,
    scenario_text: &str,
    config: &Config,
    out: &Path,
) -> Result<Summary, Error> {
    scenario.validate()?;
    let count = shard_count(scenario, config)?;
    check_output(out)?;
    let dir = shard_dir(out);
    let total = scenario.task_names().len() * config.per_spec;
    let per_expert = 1 + config.recoveries;
    let paths: Vec<PathBuf> = (0..count).map(|shard| shard_path(&dir, shard)).collect();
    let missing: Vec<usize> = (0..count).filter(|&i| !paths[i].is_file()).collect();
    if !missing.is_empty() {
        return Err(Error::file(
            &dir,
            format!(
                "{} of its {count} shards are missing ({}); make them with `--shards`",
                missing.len(),
                ranges(&missing)
            ),
        ));
    }
    let mut records = Vec::with_capacity(total * per_expert);
    let mut summary = Summary::default();
    let settings = "give merge the settings the shards were made with";
    for (shard, path) in paths.iter().enumerate() {
        let len = (total - shard * config.shard_size).min(config.shard_size) * per_expert;
        let Some(part) = reusable(path, scenario_text, config, (shard, len), settings)? else {
            // Unreadable: say why, and how to make it again.
            let why = read_file(path)
                .err()
                .map_or(String::new(), |e| e.to_string());
            return Err(Error::file(
                path,
                format!(
                    "is not a readable dataset shard ({why}); remake it with --shards \
                     {shard}..{}",
                    shard + 1
                ),
            ));
        };
        records.extend(part.records);
        summary.add(part.summary);
    }
    let layout = config.layout();
    let provenance = Provenance {
        seed: config.seed,
        layout: &layout,
        recoveries: config.recoveries,
        precision: config.precision,
    };
    write_file(
        out,
        &records,
        scenario,
        scenario_text,
        &provenance,
        &summary,
    )?;
    // Remove our shards, then the folder unless something else was put in it.
    for path in &paths {
        std::fs::remove_file(path).map_err(|source| Error::Io {
            path: path.clone(),
            source,
        })?;
    }
    let _ = std::fs::remove_dir(&dir);
    Ok(summary)
}

/// `[0, 1, 2, 5, 7, 8]` as `0..3, 5, 7..9`.
fn ranges(sorted: &[usize]) -> String {
    let mut parts = Vec::new();
    let mut i = 0;
    while i < sorted.len() {
        let mut j = i;
        while j + 1 < sorted.len() && sorted[j + 1] == sorted[j] + 1 {
            j += 1;
        }
        parts.push(if i == j {
            sorted[i].to_string()
        } else {
            format!("{}..{}", sorted[i], sorted[j] + 1)
        });
        i = j + 1;
    }
    parts.join(", ")
}

fn shard_path(dir: &Path, shard: usize) -> PathBuf {
    dir.join(format!("shard-{shard:05}.safetensors"))
}

/// An existing `out` is overwritten only if it is a dataset file (its safetensors header says
/// `pastel-dataset/1`, `/2` or `/3`), so that a slip of `--out` cannot destroy another file.
fn check_output(out: &Path) -> Result<(), Error> {
    if out.as_os_str().is_empty() {
        return Err(Error::setting("out", "the path is empty"));
    }
    match std::fs::metadata(out) {
        Err(_) => Ok(()),
        Ok(m) if m.is_file() && is_dataset(out) => Ok(()),
        Ok(_) => Err(Error::setting_value(
            "out",
            out.display(),
            "exists and is not a pastel-dataset file; refusing to overwrite it",
        )),
    }
}

/// Whether `path` starts with a safetensors header whose metadata says `pastel-dataset/1`, `/2`
/// or `/3` (reads the header only).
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
        matches!(
            h.get("__metadata__")
                .and_then(|m| m.get("format"))
                .and_then(|f| f.as_str()),
            Some("pastel-dataset/1" | FORMAT | FORMAT_FAMILIES)
        )
    })
}

/// A finished shard to reuse: absent or unreadable (a run killed mid-write leaves only a
/// `.partial`) means none; made with another scenario, seed or layout, or holding other
/// experts than shard `shard`'s, is an error, so that stale or misplaced shards never mix
/// into a dataset. `settings` says what to do then (resuming a run and merging differ).
fn reusable(
    path: &Path,
    scenario_text: &str,
    config: &Config,
    (shard, len): (usize, usize),
    settings: &str,
) -> Result<Option<Dataset>, Error> {
    let Ok(part) = read_file(path) else {
        return Ok(None);
    };
    if part.scenario != scenario_text
        || part.seed != config.seed
        || part.layout != config.layout()
        || part.records.len() != len
    {
        return Err(Error::file(
            path,
            format!(
                "made with another scenario, seed or shard layout (it says seed={} {}); \
                 {settings}",
                part.seed, part.layout
            ),
        ));
    }
    // Its experts are shard `shard`'s, in order, each with its recoveries.
    let first = shard * config.shard_size;
    let per_expert = 1 + config.recoveries;
    let misplaced = part.records.iter().enumerate().find(|(k, r)| {
        let j = first + k / per_expert;
        (r.spec, r.index, r.recovery) != (j / config.per_spec, j % config.per_spec, k % per_expert)
    });
    if let Some((k, r)) = misplaced {
        return Err(Error::file(
            path,
            format!(
                "holds spec {} trajectory {} as its record {k}, which is not shard {shard}'s \
                 (a shard copied under another number?); remake it with --shards \
                 {shard}..{}",
                r.spec,
                r.index,
                shard + 1
            ),
        ));
    }
    Ok(Some(part))
}

fn shard_dir(out: &Path) -> PathBuf {
    let mut name = out.as_os_str().to_owned();
    name.push(".shards");
    PathBuf::from(name)
}

/// One tensor to write: name, dtype, shape, little-endian bytes.
struct Tensor {
    name: &'static str,
    dtype: Dtype,
    shape: Vec<usize>,
    data: Vec<u8>,
}

fn reals(precision: Precision, values: impl Iterator<Item = f64>) -> (Dtype, Vec<u8>) {
    match precision {
        Precision::F64 => (Dtype::F64, values.flat_map(f64::to_le_bytes).collect()),
        // Round to nearest: what `as` does for f64 → f32.
        Precision::F32 => (
            Dtype::F32,
            values.flat_map(|v| (v as f32).to_le_bytes()).collect(),
        ),
    }
}

fn i32s(values: impl Iterator<Item = usize>) -> Result<Vec<u8>, Error> {
    let mut out = Vec::new();
    for v in values {
        let v = i32::try_from(v).map_err(|_| {
            Error::input("records", format!("{v} does not fit the file's I32 fields"))
        })?;
        out.extend(v.to_le_bytes());
    }
    Ok(out)
}

/// A safetensors file with its header in one fixed order: `__metadata__` first, keys sorted;
/// tensors by falling alignment, then name (what `safetensors::serialize` does for the tensors;
/// it writes its metadata map in hash order, which changes from run to run).
fn serialize(mut tensors: Vec<Tensor>, metadata: &BTreeMap<&str, String>) -> Vec<u8> {
    tensors.sort_by(|a, b| {
        b.dtype
            .bitsize()
            .cmp(&a.dtype.bitsize())
            .then(a.name.cmp(b.name))
    });
    let mut header = BTreeMap::new();
    header.insert("__metadata__".to_owned(), serde_json::json!(metadata));
    let mut offset = 0;
    for t in &tensors {
        let end = offset + t.data.len();
        header.insert(
            t.name.to_owned(),
            serde_json::json!({
                "dtype": format!("{:?}", t.dtype),
                "shape": t.shape,
                "data_offsets": [offset, end],
            }),
        );
        offset = end;
    }
    // A BTreeMap of strings and numbers: serialising it cannot fail.
    let mut json = serde_json::to_vec(&header).unwrap_or_default();
    json.resize(json.len().next_multiple_of(8), b' ');
    let mut bytes = Vec::with_capacity(8 + json.len() + offset);
    bytes.extend((json.len() as u64).to_le_bytes());
    bytes.extend(json);
    for t in tensors {
        bytes.extend(t.data);
    }
    bytes
}

/// Header facts of a written file beside its records and scenario.
#[derive(Clone, Copy)]
struct Provenance<'a> {
    seed: u64,
    layout: &'a str,
    recoveries: usize,
    precision: Precision,
}

fn write_file(
    path: &Path,
    records: &[Record],
    scenario: &Scenario,
    scenario_text: &str,
    provenance: &Provenance<'_>,
    summary: &Summary,
) -> Result<(), Error> {
    let precision = provenance.precision;
    let n = records.len();
    let steps = scenario.dynamics.horizon as usize + 1;
    let real = |name, shape, values: Vec<f64>| {
        let (dtype, data) = reals(precision, values.into_iter());
        Tensor {
            name,
            dtype,
            shape,
            data,
        }
    };
    let int = |name, values: Vec<usize>| -> Result<Tensor, Error> {
        Ok(Tensor {
            name,
            dtype: Dtype::I32,
            shape: vec![n],
            data: i32s(values.into_iter())?,
        })
    };
    let cost = |name, values: Vec<u64>| Tensor {
        name,
        dtype: Dtype::I64,
        shape: vec![n],
        data: values
            .into_iter()
            .flat_map(|v| (v.min(i64::MAX as u64) as i64).to_le_bytes())
            .collect(),
    };
    fn t(r: &Record) -> &Trajectory {
        &r.trajectory
    }
    let mut tensors = vec![
        real(
            "states",
            vec![n, steps, 4],
            records
                .iter()
                .flat_map(|r| t(r).states.iter().flatten().copied())
                .collect(),
        ),
        real(
            "actions",
            vec![n, steps, 2],
            records
                .iter()
                .flat_map(|r| t(r).actions.iter().flatten().copied())
                .collect(),
        ),
        real(
            "robustness",
            vec![n],
            records.iter().map(|r| t(r).robustness).collect(),
        ),
        Tensor {
            name: "mask",
            dtype: Dtype::U8,
            shape: vec![n, steps],
            data: records
                .iter()
                .flat_map(|r| r.mask().into_iter().map(u8::from))
                .collect(),
        },
        int("spec", records.iter().map(|r| r.spec).collect())?,
        int("index", records.iter().map(|r| r.index).collect())?,
        int("recovery", records.iter().map(|r| r.recovery).collect())?,
        // −1 for an expert record: stored as the I32 bit pattern of −1.
        Tensor {
            name: "perturbed",
            dtype: Dtype::I32,
            shape: vec![n],
            data: records
                .iter()
                .map(|r| r.perturbed.map_or(Ok(-1), i32::try_from))
                .collect::<Result<Vec<i32>, _>>()
                .map_err(|_| Error::input("records", "a perturbed step past I32"))?
                .into_iter()
                .flat_map(i32::to_le_bytes)
                .collect(),
        },
        int(
            "attempt",
            records
                .iter()
                .map(|r| usize::try_from(r.attempt).unwrap_or(usize::MAX))
                .collect(),
        )?,
        int(
            "smoothed",
            records.iter().map(|r| usize::from(t(r).smoothed)).collect(),
        )?,
        cost("nodes", records.iter().map(|r| r.cost.nodes).collect()),
        cost(
            "lp_iterations",
            records.iter().map(|r| r.cost.lp_iterations).collect(),
        ),
        int(
            "node_capped",
            records
                .iter()
                .map(|r| usize::try_from(r.cost.node_capped).unwrap_or(usize::MAX))
                .collect(),
        )?,
    ];
    let region_count = scenario.regions.len();
    if scenario.families.is_some() {
        // Each record's text, UTF-8, NUL-padded to the longest.
        let width = records
            .iter()
            .map(|r| r.text.as_ref().map_or(0, String::len))
            .max()
            .unwrap_or(0)
            .max(1);
        let mut data = Vec::with_capacity(n * width);
        for r in records {
            let text = r.text.as_deref().unwrap_or("").as_bytes();
            data.extend(text);
            data.resize(data.len() + width - text.len(), 0);
        }
        tensors.push(Tensor {
            name: "text",
            dtype: Dtype::U8,
            shape: vec![n, width],
            data,
        });
    } else if scenario.random_layout() {
        tensors.push(Tensor {
            name: "regions",
            dtype: Dtype::F64,
            shape: vec![n, region_count, 4],
            data: records
                .iter()
                .flat_map(|r| r.regions.iter().flat_map(|b| [b.x0, b.x1, b.y0, b.y1]))
                .flat_map(f64::to_le_bytes)
                .collect(),
        });
    }
    let names = scenario.task_names();
    // A family's records carry their own texts; its entry is the shape they are drawn from.
    let (format, texts, formulas) = match &scenario.families {
        Some(f) => {
            let shapes: Vec<String> = f.train.iter().map(|f| f.shape().to_owned()).collect();
            (FORMAT_FAMILIES, shapes.clone(), shapes)
        }
        None => (
            FORMAT,
            names
                .iter()
                .map(|n| scenario.spec_text(n))
                .collect::<Result<Vec<_>, _>>()?,
            scenario.specs.values().cloned().collect(),
        ),
    };
    let boxes: Vec<[f64; 4]> = scenario
        .regions
        .values()
        .map(|b| [b.x0, b.x1, b.y0, b.y1])
        .collect();
    let json = |v: serde_json::Value| v.to_string();
    let (e, r) = (summary.expert, summary.recovery);
    let total = {
        let mut c = summary.expert_cost;
        c += summary.recovery_cost;
        c
    };
    let metadata = BTreeMap::from([
        ("format", format.to_owned()),
        ("scenario", scenario_text.to_owned()),
        ("spec_names", json(serde_json::json!(names))),
        ("spec_texts", json(serde_json::json!(texts))),
        ("spec_formulas", json(serde_json::json!(formulas))),
        (
            "region_names",
            json(serde_json::json!(
                scenario.regions.keys().collect::<Vec<_>>()
            )),
        ),
        ("region_boxes", json(serde_json::json!(boxes))),
        ("seed", provenance.seed.to_string()),
        ("layout", provenance.layout.to_owned()),
        ("dtype", precision.name().to_owned()),
        ("recoveries", provenance.recoveries.to_string()),
        ("infeasible", e.infeasible.to_string()),
        ("capped", e.capped.to_string()),
        ("rejected", e.rejected.to_string()),
        ("recovery_infeasible", r.infeasible.to_string()),
        ("recovery_capped", r.capped.to_string()),
        ("recovery_rejected", r.rejected.to_string()),
        ("nodes", total.nodes.to_string()),
        ("lp_iterations", total.lp_iterations.to_string()),
        ("expert_nodes", summary.expert_cost.nodes.to_string()),
        (
            "expert_lp_iterations",
            summary.expert_cost.lp_iterations.to_string(),
        ),
        (
            "expert_node_capped",
            summary.expert_cost.node_capped.to_string(),
        ),
        ("recovery_nodes", summary.recovery_cost.nodes.to_string()),
        (
            "recovery_lp_iterations",
            summary.recovery_cost.lp_iterations.to_string(),
        ),
        (
            "recovery_node_capped",
            summary.recovery_cost.node_capped.to_string(),
        ),
    ]);
    let bytes = serialize(tensors, &metadata);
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

/// Writes `data` as a `pastel-dataset/2` file (`/3` for a scenario with `[families]`) at `path` (through a temporary file and a
/// rename): what [`generate`] writes, for records made elsewhere (the DAgger labels of
/// [`train`](crate::learn::train)). [`read_file`] gives back the same records, rounded to
/// `data.precision`.
///
/// # Errors
/// The errors of [`Scenario::from_toml`] if `data.scenario` does not load, [`Error::Input`] if
/// a record's trajectory has the wrong length or a field past I32, [`Error::Write`] for file
/// trouble.
pub fn write(path: &Path, data: &Dataset) -> Result<(), Error> {
    let scenario = Scenario::from_toml(&data.scenario)?;
    let steps = scenario.dynamics.horizon as usize + 1;
    let regions = scenario.regions.len();
    let specs = scenario.task_names().len();
    let families = scenario.families.is_some();
    if let Some(r) = data.records.iter().position(|r| {
        r.trajectory.states.len() != steps
            || r.trajectory.actions.len() != steps
            || r.spec >= specs
            || (scenario.random_layout() && !families && r.regions.len() != regions)
            || r.text.is_some() != families
            || r.text.as_deref().is_some_and(|t| t.contains('\0'))
    }) {
        return Err(Error::input(
            format!("record {r}"),
            format!(
                "needs {steps} states and actions, a spec index below {specs}, with random \
                 layouts {regions} regions, and its own text (no NUL) if and only if the \
                 scenario has [families]"
            ),
        ));
    }
    let provenance = Provenance {
        seed: data.seed,
        layout: &data.layout,
        recoveries: data.recoveries,
        precision: data.precision,
    };
    write_file(
        path,
        &data.records,
        &scenario,
        &data.scenario,
        &provenance,
        &data.summary,
    )
}

/// Reads a dataset (or shard) file written by [`generate`] (format `pastel-dataset/2`, or `/3`
/// with each record's text; an older file is refused with the reason: regenerate it).
///
/// # Errors
/// [`Error::Io`] if unreadable, [`Error::File`] if it is not a `pastel-dataset/2` or `/3` file or
/// its tensors disagree with each other.
pub fn read_file(path: &Path) -> Result<Dataset, Error> {
    let bytes = std::fs::read(path).map_err(|source| Error::Io {
        path: path.to_owned(),
        source,
    })?;
    let bad = |m: &str| Error::file(path, m);
    let (_, meta) = SafeTensors::read_metadata(&bytes).map_err(|e| bad(&e.to_string()))?;
    let meta = meta.metadata().clone().unwrap_or_default();
    let families = match meta.get("format").map(String::as_str) {
        Some(FORMAT) => false,
        Some(FORMAT_FAMILIES) => true,
        Some("pastel-dataset/1") => {
            return Err(bad(
                "a pastel-dataset/1 file (no masks, I64 fields): regenerate it with this version",
            ));
        }
        Some(other) => {
            return Err(bad(&format!(
                "format {other:?}: this version reads {FORMAT} and {FORMAT_FAMILIES}"
            )));
        }
        None => return Err(bad("not a pastel-dataset file (no format in its metadata)")),
    };
    let st = SafeTensors::deserialize(&bytes).map_err(|e| bad(&e.to_string()))?;
    let tensor = |name: &str| {
        let t = st.tensor(name).map_err(|e| bad(&format!("{name}: {e}")))?;
        Ok::<_, Error>((t.dtype(), t.shape().to_vec(), t.data().to_vec()))
    };
    let real = |name: &str| -> Result<(Vec<usize>, Vec<f64>), Error> {
        let (dtype, shape, data) = tensor(name)?;
        let values = match dtype {
            Dtype::F64 => data
                .chunks_exact(8)
                .map(|c| f64::from_le_bytes([c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7]]))
                .collect(),
            Dtype::F32 => data
                .chunks_exact(4)
                .map(|c| f64::from(f32::from_le_bytes([c[0], c[1], c[2], c[3]])))
                .collect(),
            other => return Err(bad(&format!("{name} is {other:?}"))),
        };
        Ok((shape, values))
    };
    let int = |name: &str, dtype: Dtype| -> Result<Vec<i64>, Error> {
        let (found, _, data) = tensor(name)?;
        if found != dtype {
            return Err(bad(&format!("{name} is {found:?}, not {dtype:?}")));
        }
        Ok(match dtype {
            Dtype::I32 => data
                .chunks_exact(4)
                .map(|c| i64::from(i32::from_le_bytes([c[0], c[1], c[2], c[3]])))
                .collect(),
            Dtype::U8 => data.iter().map(|&b| i64::from(b)).collect(),
            _ => data
                .chunks_exact(8)
                .map(|c| i64::from_le_bytes([c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7]]))
                .collect(),
        })
    };
    let (shape, states) = real("states")?;
    let (_, actions) = real("actions")?;
    let (_, rho) = real("robustness")?;
    let (n, steps) = match shape.as_slice() {
        [n, steps, 4] => (*n, *steps),
        _ => return Err(bad("states is not [N, T, 4]")),
    };
    let mask = int("mask", Dtype::U8)?;
    let spec = int("spec", Dtype::I32)?;
    let index = int("index", Dtype::I32)?;
    let recovery = int("recovery", Dtype::I32)?;
    let perturbed = int("perturbed", Dtype::I32)?;
    let attempt = int("attempt", Dtype::I32)?;
    let smoothed = int("smoothed", Dtype::I32)?;
    let nodes = int("nodes", Dtype::I64)?;
    let lp_iterations = int("lp_iterations", Dtype::I64)?;
    let node_capped = int("node_capped", Dtype::I32)?;
    let json = |key: &str| -> Result<Vec<String>, Error> {
        serde_json::from_str(meta.get(key).map_or("[]", String::as_str))
            .map_err(|e| bad(&format!("{key}: {e}")))
    };
    let region_names = json("region_names")?;
    let region_count = region_names.len();
    let regions = match st.tensor("regions") {
        Ok(_) => {
            let (region_shape, regions) = real("regions")?;
            if region_shape != [n, region_count, 4] {
                return Err(bad("regions is not [N, R, 4] with R = the region names"));
            }
            regions
        }
        Err(_) => {
            let boxes: Vec<[f64; 4]> =
                serde_json::from_str(meta.get("region_boxes").map_or("[]", String::as_str))
                    .map_err(|e| bad(&format!("region_boxes: {e}")))?;
            if boxes.len() != region_count {
                return Err(bad("region_boxes and region_names disagree"));
            }
            let one: Vec<f64> = boxes.into_iter().flatten().collect();
            one.iter().copied().cycle().take(n * one.len()).collect()
        }
    };
    let texts = if families {
        let (dtype, shape, data) = tensor("text")?;
        let width = match (dtype, shape.as_slice()) {
            (Dtype::U8, [rows, width])
                if *rows == n && Some(data.len()) == n.checked_mul(*width) =>
            {
                *width
            }
            _ => return Err(bad("text is not U8 [N, L]")),
        };
        let mut texts = Vec::with_capacity(n);
        for (r, row) in data.chunks_exact(width.max(1)).take(n).enumerate() {
            let end = row.iter().position(|&b| b == 0).unwrap_or(row.len());
            let text = std::str::from_utf8(&row[..end])
                .map_err(|_| bad(&format!("record {r}: its text is not UTF-8")))?;
            texts.push(Some(text.to_owned()));
        }
        if texts.len() != n {
            return Err(bad("text is not U8 [N, L]"));
        }
        texts
    } else {
        vec![None; n]
    };
    // The shapes come from the file: products are checked, never wrapped.
    let product = |dims: &[usize]| dims.iter().try_fold(1usize, |a, &d| a.checked_mul(d));
    let expected = [
        product(&[n, steps, 4]),
        product(&[n, steps, 2]),
        product(&[n, steps]),
        product(&[n, region_count, 4]),
    ];
    let lengths = [states.len(), actions.len(), mask.len(), regions.len()];
    let scalars = [
        rho.len(),
        spec.len(),
        index.len(),
        recovery.len(),
        perturbed.len(),
        attempt.len(),
        smoothed.len(),
        nodes.len(),
        lp_iterations.len(),
        node_capped.len(),
    ];
    if expected.iter().zip(&lengths).any(|(e, l)| *e != Some(*l)) || scalars.iter().any(|&l| l != n)
    {
        return Err(bad("tensor lengths disagree"));
    }
    let unsigned = |name: &str, v: i64| -> Result<usize, Error> {
        usize::try_from(v).map_err(|_| bad(&format!("{name} holds {v}")))
    };
    let mut records = Vec::with_capacity(n);
    for r in 0..n {
        let record = Record {
            spec: unsigned("spec", spec[r])?,
            index: unsigned("index", index[r])?,
            recovery: unsigned("recovery", recovery[r])?,
            perturbed: match perturbed[r] {
                -1 => None,
                p => Some(unsigned("perturbed", p)?),
            },
            attempt: unsigned("attempt", attempt[r])? as u64,
            regions: regions[r * region_count * 4..(r + 1) * region_count * 4]
                .chunks_exact(4)
                .map(|b| Region::from([b[0], b[1], b[2], b[3]]))
                .collect(),
            text: texts[r].clone(),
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
            cost: Cost {
                nodes: unsigned("nodes", nodes[r])? as u64,
                lp_iterations: unsigned("lp_iterations", lp_iterations[r])? as u64,
                node_capped: unsigned("node_capped", node_capped[r])? as u64,
            },
        };
        let stored: Vec<bool> = mask[r * steps..(r + 1) * steps]
            .iter()
            .map(|&m| m != 0)
            .collect();
        if (record.recovery == 0) != record.perturbed.is_none() || stored != record.mask() {
            return Err(bad(&format!(
                "record {r}: its mask, recovery and perturbed fields disagree"
            )));
        }
        records.push(record);
    }
    let count = |key: &str| -> Result<u64, Error> {
        let value = meta.get(key).map_or("", String::as_str);
        value
            .parse()
            .map_err(|_| bad(&format!("metadata {key} = {value:?} is not a count")))
    };
    let precision = match meta.get("dtype").map(String::as_str) {
        Some("f64") => Precision::F64,
        Some("f32") => Precision::F32,
        other => return Err(bad(&format!("metadata dtype = {other:?}"))),
    };
    let discards = |prefix: &str| -> Result<Discards, Error> {
        Ok(Discards {
            infeasible: count(&format!("{prefix}infeasible"))?,
            capped: count(&format!("{prefix}capped"))?,
            rejected: count(&format!("{prefix}rejected"))?,
        })
    };
    let cost = |prefix: &str| -> Result<Cost, Error> {
        Ok(Cost {
            nodes: count(&format!("{prefix}_nodes"))?,
            lp_iterations: count(&format!("{prefix}_lp_iterations"))?,
            node_capped: count(&format!("{prefix}_node_capped"))?,
        })
    };
    Ok(Dataset {
        records,
        specs: json("spec_names")?
            .into_iter()
            .zip(json("spec_texts")?)
            .collect(),
        formulas: json("spec_formulas")?,
        region_names,
        scenario: meta.get("scenario").cloned().unwrap_or_default(),
        seed: count("seed")?,
        layout: meta.get("layout").cloned().unwrap_or_default(),
        precision,
        recoveries: usize::try_from(count("recoveries")?).unwrap_or(usize::MAX),
        summary: Summary {
            expert: discards("")?,
            recovery: discards("recovery_")?,
            expert_cost: cost("expert")?,
            recovery_cost: cost("recovery")?,
        },
    })
}
