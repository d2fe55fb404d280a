//! The scenario file (`scenarios/paper.toml`): dynamics, bounds, regions, specs, expert settings.
//!
//! [`Scenario::from_toml`] checks every field when the file is read, and the error names the
//! field and the rule it breaks: unknown keys, non-finite numbers, bounds that are not
//! positive or not ordered, boxes outside the workspace, regions that leave no room for an
//! initial state, sizes past the limits below, specs that do not parse, do not fit the
//! horizon, cannot be compiled, or that no trajectory within the bounds can satisfy.

use std::collections::BTreeMap;
use std::path::Path;

use pastel_stl::Formula;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Deserialize;

use crate::Error;
pub use crate::data::dynamics::{
    CHANNELS, Dynamics, FORMULA_CAPACITY, MAX_HORIZON, MAX_MAGNITUDE, Region, SpecFormula,
};
use crate::data::families::{self, Family, Task};
use crate::data::file::read_text_limited;
use crate::data::layout::uniform;
pub use crate::data::layout::{LAYOUT_TRIES, Layout, LayoutConfig, draw_boxes, region_lets};

/// A spec as the runtime reads it (formula, split, tokens, episode length), at the scenario's
/// capacity.
pub type ScenarioSpec = pastel_rt::spec::Spec<FORMULA_CAPACITY>;

/// `text` (spec `name`, which may name `layout`'s regions) parsed with the regions defined
/// before it. A parse error in `text` is shown against `text` alone, at its own byte, line and
/// column.
///
/// # Errors
/// [`Error::Spec`] with the rendered, located error.
pub fn parse_in(name: &str, text: &str, layout: &Layout) -> Result<SpecFormula, Error> {
    let lets = region_lets(layout);
    let full = format!("{lets}{text}");
    Formula::parse(&full, &CHANNELS).map_err(|error| {
        let rendered = match error.offset.checked_sub(lets.len()) {
            Some(offset) => pastel_stl::ParseError { offset, ..error }
                .with_source(text)
                .to_string(),
            // In the definitions themselves (a region the scenario validated: not expected).
            None => error.with_source(&full).to_string(),
        };
        Error::Spec {
            name: name.to_owned(),
            rendered,
        }
    })
}

/// Most regions: each becomes a `let` of every spec, and the parser allows
/// [`pastel_stl::MAX_LETS`].
pub const MAX_REGIONS: usize = pastel_stl::MAX_LETS;

/// Most specs in one scenario.
pub const MAX_SPECS: usize = 64;

/// Largest `expert.time_limit_s`: one day per trajectory.
pub const MAX_TIME_LIMIT_S: f64 = 86_400.0;

/// Smallest `expert.time_limit_s`: a millisecond (below it every solve would hit the cap).
pub const MIN_TIME_LIMIT_S: f64 = 0.001;

/// Largest scenario file [`Scenario::read_text`] reads.
pub const MAX_SCENARIO_BYTES: usize = 1 << 20;

/// Uniform draws of an initial position before [`Scenario::sample_initial_in`] gives up.
pub const INITIAL_TRIES: usize = 100_000;

/// Least fraction of the workspace that must lie outside every region (so that initial
/// positions exist, and [`INITIAL_TRIES`] draws miss them with probability below e⁻¹⁰⁰).
pub const MIN_FREE_FRACTION: f64 = 1e-3;

/// How initial states are drawn.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Initial {
    /// Initial (vx, vy): finite, within ±`max_speed`.
    pub velocity: [f64; 2],
}

/// Settings of the expert (the MICP solver).
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Expert {
    /// Every expert trajectory has ρ(φ, 0) at least this (finite, in [0, [`MAX_MAGNITUDE`]]).
    pub min_robustness: f64,
    /// Relative MILP gap at which to stop (in [0, 1]).
    pub mip_gap: f64,
    /// Branch-and-bound node cap per solver stage (≥ 1): it decides when a solve stops short of
    /// the gap, the same on every machine.
    #[serde(default)]
    pub node_limit: Option<u64>,
    /// Wall-clock safety net per solver stage, in seconds (in [[`MIN_TIME_LIMIT_S`],
    /// [`MAX_TIME_LIMIT_S`]]): when it fires, generation stops with an error naming the
    /// trajectory. It never redraws a state nor keeps an early incumbent, so it cannot change
    /// what is written; set it far above the slowest solve.
    pub time_limit_s: f64,
    /// Smooth each MILP solution with the QP stage (binaries fixed, quadratic cost).
    #[serde(default = "yes")]
    pub smooth: bool,
}

fn yes() -> bool {
    true
}

/// Recovery records (DART-style; see `dataset`): how the expert's action at a random step is
/// perturbed, and what the re-solved trajectory must satisfy. Every field has a default, so
/// the table may be left out.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Recovery {
    /// Half-width of the uniform perturbation of each action component, as a fraction of
    /// `dynamics.max_accel` (finite, in (0, [`MAX_RECOVERY_SCALE`]]); the perturbed action is
    /// clamped to the actuator box.
    pub scale: f64,
    /// Every recovery trajectory satisfies its spec with ρ(φ, 0) at least this (finite, in
    /// [0, [`MAX_MAGNITUDE`]]).
    pub min_robustness: f64,
    /// Perturbations tried per recovery record before the run stops with an error that gives
    /// the counts (1..=[`MAX_RECOVERY_ATTEMPTS`]).
    pub attempts: u64,
}

/// Largest `recovery.scale`: twice the actuator bound, so the clamped action can land anywhere
/// in the box.
pub const MAX_RECOVERY_SCALE: f64 = 2.0;

/// Largest `recovery.attempts`.
pub const MAX_RECOVERY_ATTEMPTS: u64 = 1000;

impl Default for Recovery {
    fn default() -> Self {
        Recovery {
            scale: 0.5,
            min_robustness: 0.1,
            attempts: 20,
        }
    }
}

/// A scenario's `[families]`: the mission shapes its data is drawn from, and those kept out of
/// it so that evaluation can report a shape nobody trained on.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Families {
    /// The families records are drawn from, in this order (a record's spec index).
    pub train: Vec<Family>,
    /// Families no record is drawn from.
    #[serde(default)]
    pub held_out: Vec<Family>,
}

/// A scenario: read it with [`Scenario::load`] or [`Scenario::from_toml`].
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scenario {
    /// Dynamics and bounds.
    pub dynamics: Dynamics,
    /// Named regions; each becomes a `let` of its box in every spec.
    #[serde(default)]
    pub regions: BTreeMap<String, Region>,
    /// Named spec formulas over the regions and [`CHANNELS`] (none with `[families]`).
    #[serde(default)]
    pub specs: BTreeMap<String, String>,
    /// Task families instead of named specs: every trajectory draws its own boxes and spec.
    #[serde(default)]
    pub families: Option<Families>,
    /// Initial-state distribution.
    pub initial: Initial,
    /// Expert settings.
    pub expert: Expert,
    /// Optional randomised layouts.
    #[serde(default)]
    pub layout: Option<LayoutConfig>,
    /// Recovery records' settings (defaults when the table is absent).
    #[serde(default)]
    pub recovery: Recovery,
}

/// Reserved words of the STL dialect (`docs/stl.md`): no region may take one as its name.
const KEYWORDS: [&str; 16] = [
    "G",
    "F",
    "U",
    "let",
    "true",
    "false",
    "and",
    "or",
    "not",
    "until",
    "always",
    "eventually",
    "globally",
    "finally",
    "implies",
    "inf",
];

/// `field.name`: an identifier of the dialect that is not a keyword or a channel.
fn check_name(table: &str, name: &str) -> Result<(), Error> {
    let mut chars = name.chars();
    let identifier = chars
        .next()
        .is_some_and(|c| c.is_ascii_alphabetic() || c == '_')
        && chars.all(|c| c.is_ascii_alphanumeric() || c == '_');
    if !identifier || KEYWORDS.contains(&name) || CHANNELS.contains(&name) {
        return Err(Error::scenario(
            format!("{table}.{name:?}"),
            format!(
                "a name must be an identifier ([A-Za-z_][A-Za-z0-9_]*) that is not a keyword of \
                 the STL dialect nor a channel ({})",
                CHANNELS.join(", ")
            ),
        ));
    }
    Ok(())
}

/// [`Error::Scenario`] for a spec name the scenario does not have.
fn no_spec(name: &str) -> Error {
    Error::scenario(
        format!("specs.{name}"),
        "the scenario has no spec of this name",
    )
}

/// The area of `w` covered by the union of `boxes` (exact, by coordinate compression).
fn covered_area(w: Region, boxes: &[Region]) -> f64 {
    let clip = |r: &Region| Region {
        x0: r.x0.clamp(w.x0, w.x1),
        x1: r.x1.clamp(w.x0, w.x1),
        y0: r.y0.clamp(w.y0, w.y1),
        y1: r.y1.clamp(w.y0, w.y1),
    };
    let boxes: Vec<Region> = boxes.iter().map(clip).collect();
    let cuts = |edges: &mut Vec<f64>| {
        edges.sort_by(f64::total_cmp);
        edges.dedup();
    };
    let mut xs: Vec<f64> = boxes.iter().flat_map(|b| [b.x0, b.x1]).collect();
    let mut ys: Vec<f64> = boxes.iter().flat_map(|b| [b.y0, b.y1]).collect();
    cuts(&mut xs);
    cuts(&mut ys);
    let mut area = 0.0;
    for x in xs.windows(2) {
        for y in ys.windows(2) {
            let (cx, cy) = ((x[0] + x[1]) / 2.0, (y[0] + y[1]) / 2.0);
            if boxes.iter().any(|b| b.contains(cx, cy)) {
                area += (x[1] - x[0]) * (y[1] - y[0]);
            }
        }
    }
    area
}

impl Scenario {
    /// Reads a scenario file's text: at most [`MAX_SCENARIO_BYTES`], UTF-8.
    ///
    /// # Errors
    /// [`Error::Io`] if unreadable or not UTF-8, [`Error::File`] if too large.
    pub fn read_text(path: &Path) -> Result<String, Error> {
        read_text_limited(path, MAX_SCENARIO_BYTES, "a scenario file")
    }

    /// Reads and validates a scenario file.
    ///
    /// # Errors
    /// As [`Scenario::read_text`] and [`Scenario::from_toml`].
    pub fn load(path: &Path) -> Result<Self, Error> {
        Self::from_toml(&Self::read_text(path)?)
    }

    /// Parses and validates scenario TOML (see the module docs for the rules).
    ///
    /// # Errors
    /// [`Error::Scenario`] naming the field and the rule, [`Error::Toml`] for text that is not
    /// TOML of the scenario's shape (unknown keys included), [`Error::Spec`] for a spec that
    /// does not parse, and the compiler's errors for one it refuses ([`Error::Unsupported`],
    /// [`Error::TooLarge`]) in an [`Error::In`] naming the spec (`specs.phi1`).
    pub fn from_toml(text: &str) -> Result<Self, Error> {
        if text.len() > MAX_SCENARIO_BYTES {
            return Err(Error::scenario(
                "",
                format!("the text is larger than {MAX_SCENARIO_BYTES} bytes"),
            ));
        }
        let scenario: Scenario = toml::from_str(text).map_err(Error::Toml)?;
        scenario.validate()?;
        Ok(scenario)
    }

    /// Checks every rule of the module docs on an already built scenario (the fields are
    /// public, so a scenario changed after loading can be checked again).
    ///
    /// # Errors
    /// As [`Scenario::from_toml`].
    pub fn validate(&self) -> Result<(), Error> {
        let d = &self.dynamics;
        d.validate()?;
        let w = d.workspace;
        let bad = |field: &str, value: Option<String>, rule: String| {
            Err(Error::Scenario {
                field: field.into(),
                value,
                rule,
            })
        };
        if self.regions.len() > MAX_REGIONS {
            return bad(
                "regions",
                None,
                format!(
                    "{} regions, at most {MAX_REGIONS} (each becomes a `let` of every spec)",
                    self.regions.len()
                ),
            );
        }
        for (name, r) in &self.regions {
            check_name("regions", name)?;
            let field = format!("regions.{name}");
            r.validate(&field)?;
            if !(w.contains(r.x0, r.y0) && w.contains(r.x1, r.y1)) {
                return bad(
                    &field,
                    Some(r.to_string()),
                    format!("leaves the workspace {w} (dynamics.workspace)"),
                );
            }
        }
        let [vx, vy] = self.initial.velocity;
        if !(vx.is_finite() && vy.is_finite() && vx.abs() <= d.max_speed && vy.abs() <= d.max_speed)
        {
            return bad(
                "initial.velocity",
                Some(format!("[{vx:?}, {vy:?}]")),
                format!(
                    "each component must be finite and within ±dynamics.max_speed = {}",
                    d.max_speed
                ),
            );
        }
        // Task families draw boxes as `[layout]` says, or as its default does.
        let drawn = match (&self.families, &self.layout) {
            (Some(_), l) => Some(l.clone().unwrap_or_default()),
            (None, l) => l.clone(),
        };
        let default = if self.layout.is_none() {
            " (the default of a scenario with [families] and no [layout] table)"
        } else {
            ""
        };
        if let Some(l) = &drawn {
            let [lo, hi] = l.side;
            let room = (w.x1 - w.x0).min(w.y1 - w.y0);
            if !(lo.is_finite() && hi.is_finite() && lo > 0.0 && lo <= hi && hi < room) {
                return bad(
                    "layout.side",
                    Some(format!("[{lo:?}, {hi:?}]")),
                    format!(
                        "need 0 < side[0] <= side[1] < {room} (the workspace's smaller \
                         side){default}"
                    ),
                );
            }
            if !(l.gap.is_finite() && (0.0..=MAX_MAGNITUDE).contains(&l.gap)) {
                return bad(
                    "layout.gap",
                    Some(format!("{:?}", l.gap)),
                    format!("must be finite and in [0, {MAX_MAGNITUDE:e}]"),
                );
            }
        }
        let free_needed = (1.0 - MIN_FREE_FRACTION) * w.area();
        let boxes: Vec<Region> = self.regions.values().copied().collect();
        let covered = covered_area(w, &boxes);
        if covered > free_needed {
            return bad(
                "regions",
                None,
                format!(
                    "the regions cover {:.2}% of the workspace: initial states are drawn outside \
                     every region, and at least {}% of it must be free",
                    100.0 * covered / w.area(),
                    100.0 * MIN_FREE_FRACTION
                ),
            );
        }
        if let Some(l) = drawn
            .as_ref()
            .filter(|l| l.random || self.families.is_some())
        {
            let count = if self.families.is_some() {
                families::MAX_BOXES
            } else {
                self.regions.len()
            };
            if count as f64 * l.side[1] * l.side[1] > free_needed {
                return bad(
                    "layout.side",
                    Some(format!("[{:?}, {:?}]", l.side[0], l.side[1])),
                    format!(
                        "{count} boxes of side up to {:?} may cover more than {}% of the \
                         workspace, and initial states are drawn outside every box{default}",
                        l.side[1],
                        100.0 * (1.0 - MIN_FREE_FRACTION)
                    ),
                );
            }
        }
        let e = &self.expert;
        if !(e.min_robustness.is_finite() && (0.0..=MAX_MAGNITUDE).contains(&e.min_robustness)) {
            return bad(
                "expert.min_robustness",
                Some(format!("{:?}", e.min_robustness)),
                format!("must be finite and in [0, {MAX_MAGNITUDE:e}]"),
            );
        }
        if !(e.mip_gap.is_finite() && (0.0..=1.0).contains(&e.mip_gap)) {
            return bad(
                "expert.mip_gap",
                Some(format!("{:?}", e.mip_gap)),
                "must be a relative gap in [0, 1]".into(),
            );
        }
        if e.node_limit == Some(0) {
            return bad(
                "expert.node_limit",
                Some("0".into()),
                "must be at least 1 (or left out: no cap)".into(),
            );
        }
        if !(MIN_TIME_LIMIT_S..=MAX_TIME_LIMIT_S).contains(&e.time_limit_s) {
            return bad(
                "expert.time_limit_s",
                Some(format!("{:?}", e.time_limit_s)),
                format!(
                    "must be in [{MIN_TIME_LIMIT_S}, {MAX_TIME_LIMIT_S}] seconds (a millisecond \
                     to a day)"
                ),
            );
        }
        let r = &self.recovery;
        if !(r.scale.is_finite() && r.scale > 0.0 && r.scale <= MAX_RECOVERY_SCALE) {
            return bad(
                "recovery.scale",
                Some(format!("{:?}", r.scale)),
                format!(
                    "must be finite and in (0, {MAX_RECOVERY_SCALE}] (a fraction of \
                     dynamics.max_accel)"
                ),
            );
        }
        if !(r.min_robustness.is_finite() && (0.0..=MAX_MAGNITUDE).contains(&r.min_robustness)) {
            return bad(
                "recovery.min_robustness",
                Some(format!("{:?}", r.min_robustness)),
                format!("must be finite and in [0, {MAX_MAGNITUDE:e}]"),
            );
        }
        if !(1..=MAX_RECOVERY_ATTEMPTS).contains(&r.attempts) {
            return bad(
                "recovery.attempts",
                Some(r.attempts.to_string()),
                format!("must be in 1..={MAX_RECOVERY_ATTEMPTS}"),
            );
        }
        if let Some(f) = &self.families {
            return self.validate_families(f);
        }
        if self.specs.is_empty() {
            return bad(
                "specs",
                None,
                "the table is empty; give at least one spec (or a [families] table)".into(),
            );
        }
        if self.specs.len() > MAX_SPECS {
            return bad(
                "specs",
                None,
                format!("{} specs, at most {MAX_SPECS}", self.specs.len()),
            );
        }
        for name in self.specs.keys() {
            check_name("specs", name)?;
            let field = format!("specs.{name}");
            let phi = self.formula(name)?;
            let h = phi.horizon(phi.root());
            if h > d.horizon {
                return bad(
                    &field,
                    None,
                    format!("horizon {h} > {} (dynamics.horizon)", d.horizon),
                );
            }
            let text = self.spec_text(name)?;
            if self.ruled_out(&phi, &text).map_err(|e| e.within(&field))? {
                return bad(
                    &field,
                    None,
                    format!(
                        "no trajectory within the bounds can satisfy it with robustness >= \
                         expert.min_robustness = {} (its predicates are decided false by the \
                         workspace, speed and acceleration bounds)",
                        self.expert.min_robustness
                    ),
                );
            }
        }
        Ok(())
    }

    /// `[families]`: at least one to train on, each named once, none both trained on and held
    /// out; no `[specs]` or `[regions]` beside it (every record draws its own); each family
    /// can draw a task for this robot.
    fn validate_families(&self, f: &Families) -> Result<(), Error> {
        let bad = |field: &str, rule: String| Err(Error::scenario(field, rule));
        if f.train.is_empty() {
            return bad(
                "families.train",
                "is empty; name at least one family".into(),
            );
        }
        if !self.specs.is_empty() || !self.regions.is_empty() {
            return bad(
                "families",
                "every record draws its own boxes and spec: a scenario with [families] has no \
                 [specs] or [regions]"
                    .into(),
            );
        }
        let all: Vec<Family> = f.train.iter().chain(&f.held_out).copied().collect();
        for (i, family) in all.iter().enumerate() {
            if all[..i].contains(family) {
                return bad(
                    "families",
                    format!("{family} is named twice (each family once, in train or in held_out)"),
                );
            }
            // One task of the family must draw, and not be ruled out by the bounds and the
            // expert's margin alone (a speed limit below the margin, say).
            let field = format!("families.{family}");
            let mut rng = ChaCha8Rng::seed_from_u64(0);
            let task = self
                .draw_task(*family, &mut rng)
                .map_err(|e| e.within(&field))?;
            let phi = parse_in(family.name(), &task.spec, &task.layout)?;
            if self
                .ruled_out(&phi, &task.text())
                .map_err(|e| e.within(&field))?
            {
                return bad(
                    &field,
                    format!(
                        "its tasks cannot be satisfied with robustness >= expert.min_robustness \
                         = {} within the bounds (a drawn one: {})",
                        self.expert.min_robustness, task.spec
                    ),
                );
            }
        }
        Ok(())
    }

    /// Whether `phi` (whose full text is `text`) is decided false by the bounds and the
    /// expert's margin alone: no trajectory can satisfy it with robustness at least
    /// `expert.min_robustness`. The compiler's structure does not depend on the initial
    /// position, so the middle of the workspace stands for any.
    ///
    /// # Errors
    /// The compiler's ([`micp::encode_in`](crate::data::micp::encode_in)).
    fn ruled_out(&self, phi: &SpecFormula, text: &str) -> Result<bool, Error> {
        let d = &self.dynamics;
        let w = d.workspace;
        let [vx, vy] = self.initial.velocity;
        let centre = [(w.x0 + w.x1) / 2.0, (w.y0 + w.y1) / 2.0, vx, vy];
        let encoding = crate::data::micp::encode_in(
            phi,
            Some(text),
            d,
            &[centre],
            &[],
            self.expert.min_robustness,
            crate::data::micp::Presolve::Structural,
        )?;
        Ok(encoding.constant == Some(false))
    }

    /// The names of the dataset's specs, in index order: the `[specs]` names, or the
    /// `[families]` trained on.
    pub fn task_names(&self) -> Vec<String> {
        match &self.families {
            Some(f) => f.train.iter().map(|f| f.name().to_owned()).collect(),
            None => self.specs.keys().cloned().collect(),
        }
    }

    /// The names of `trained` that this scenario rolls out (its [`task_names`](Self::task_names)),
    /// in their order. A model may also have trained on a later data file's specs from another
    /// scenario of the same robot (the paper's specs beside task families): those are trained
    /// on but not rolled out here; the runtime's `rollout` measures them in their own scenario.
    pub fn own_names(&self, trained: &[String]) -> Vec<String> {
        let own = self.task_names();
        trained
            .iter()
            .filter(|name| own.contains(name))
            .cloned()
            .collect()
    }

    /// The [`own_names`](Self::own_names) of `trained` (the names a model was trained on), then
    /// the `[families]` held out of its data that it did not train on: what evaluation reports,
    /// the held-out ones last.
    pub fn with_held_out(&self, trained: &[String]) -> Vec<String> {
        let held_out = self.families.iter().flat_map(|f| &f.held_out);
        self.own_names(trained)
            .into_iter()
            .chain(
                held_out
                    .map(|h| h.name().to_owned())
                    .filter(|name| !trained.contains(name)),
            )
            .collect()
    }

    /// A task of `family` for this robot, with boxes drawn as `[layout]` says (or
    /// [`LayoutConfig::default`]).
    ///
    /// # Errors
    /// As [`families::draw`].
    pub fn draw_task(&self, family: Family, rng: &mut impl Rng) -> Result<Task, Error> {
        let layout = self.layout.clone().unwrap_or_default();
        families::draw(family, &self.dynamics, &layout, rng)
    }

    /// The full text of spec `name`: a `let` per region of the scenario, then the formula.
    ///
    /// # Errors
    /// [`Error::Scenario`] for an unknown name.
    pub fn spec_text(&self, name: &str) -> Result<String, Error> {
        self.spec_text_in(name, &self.regions)
    }

    /// The text of spec `name` with the boxes of `layout`.
    ///
    /// # Errors
    /// [`Error::Scenario`] for an unknown name.
    pub fn spec_text_in(&self, name: &str, layout: &Layout) -> Result<String, Error> {
        let formula = self.specs.get(name).ok_or_else(|| no_spec(name))?;
        let mut text = region_lets(layout);
        text.push_str(formula);
        Ok(text)
    }

    /// Spec `name` as the runtime reads it, for episodes of `dynamics.horizon` steps.
    ///
    /// # Errors
    /// As [`Scenario::spec_of`].
    pub fn spec(&self, name: &str) -> Result<ScenarioSpec, Error> {
        let text = self.specs.get(name).ok_or_else(|| no_spec(name))?;
        self.spec_of(name, text, &self.regions)
    }

    /// `text`, a spec that may name `layout`'s regions, as the runtime reads it for episodes
    /// of `dynamics.horizon` steps. The regions are defined before it; every error is located
    /// in `text` itself (its own bytes, lines and columns), not in the definitions.
    ///
    /// # Errors
    /// [`Error::Spec`] (named `name`): a parse error with a caret in `text`, a spec that looks
    /// past the episode (both numbers named), or one the runtime cannot split or tokenize.
    pub fn spec_of(&self, name: &str, text: &str, layout: &Layout) -> Result<ScenarioSpec, Error> {
        let formula = parse_in(name, text, layout)?;
        ScenarioSpec::from_formula(formula, self.dynamics.horizon as usize).map_err(|e| {
            Error::Spec {
                name: name.to_owned(),
                rendered: e.to_string(),
            }
        })
    }

    /// Spec `name`, parsed against [`CHANNELS`].
    ///
    /// # Errors
    /// As [`Scenario::spec_text`], and [`Error::Spec`] if it does not parse.
    pub fn formula(&self, name: &str) -> Result<SpecFormula, Error> {
        self.formula_in(name, &self.regions)
    }

    /// Spec `name` with the boxes of `layout`, parsed against [`CHANNELS`].
    ///
    /// # Errors
    /// As [`Scenario::formula`].
    pub fn formula_in(&self, name: &str, layout: &Layout) -> Result<SpecFormula, Error> {
        let text = self.spec_text_in(name, layout)?;
        Formula::parse(&text, &CHANNELS).map_err(|error| Error::Spec {
            name: name.to_owned(),
            rendered: error.with_source(&text).to_string(),
        })
    }

    /// Whether layouts are drawn per trajectory.
    pub fn random_layout(&self) -> bool {
        self.layout.as_ref().is_some_and(|l| l.random)
    }

    /// The layout of one trajectory: the scenario's boxes, or (with `[layout] random = true`)
    /// boxes with sides in `side`, inside the workspace, at least `gap` apart. The fixed
    /// layout draws nothing from `rng`.
    ///
    /// # Errors
    /// [`Error::Scenario`] if no layout fits after many tries (boxes too big for the space).
    pub fn draw_layout(&self, rng: &mut impl Rng) -> Result<Layout, Error> {
        let Some(config) = self.layout.as_ref().filter(|l| l.random) else {
            return Ok(self.regions.clone());
        };
        let names: Vec<&str> = self.regions.keys().map(String::as_str).collect();
        draw_boxes(&names, config, self.dynamics.workspace, rng)
    }

    /// Draws an initial state: position uniform in the workspace outside every region,
    /// velocity from [`Initial::velocity`].
    ///
    /// # Errors
    /// As [`Scenario::sample_initial_in`].
    pub fn sample_initial(&self, rng: &mut impl Rng) -> Result<[f64; 4], Error> {
        self.sample_initial_in(&self.regions, rng)
    }

    /// As [`Scenario::sample_initial`], outside the boxes of `layout`.
    ///
    /// # Errors
    /// [`Error::Scenario`] if [`INITIAL_TRIES`] draws all land in a box (validation makes that
    /// practically impossible for a scenario that loaded).
    pub fn sample_initial_in(
        &self,
        layout: &Layout,
        rng: &mut impl Rng,
    ) -> Result<[f64; 4], Error> {
        let w = self.dynamics.workspace;
        for _ in 0..INITIAL_TRIES {
            let x = uniform(rng, w.x0, w.x1, "dynamics.workspace")?;
            let y = uniform(rng, w.y0, w.y1, "dynamics.workspace")?;
            if !layout.values().any(|r| r.contains(x, y)) {
                let [vx, vy] = self.initial.velocity;
                return Ok([x, y, vx, vy]);
            }
        }
        let boxes: Vec<Region> = layout.values().copied().collect();
        Err(Error::scenario(
            "initial",
            format!(
                "no position outside every region in {INITIAL_TRIES} uniform draws over the \
                 workspace (the regions cover {:.3}% of it)",
                100.0 * covered_area(w, &boxes) / w.area()
            ),
        ))
    }
}

/// SplitMix64's finaliser: a bijection of `u64` that scatters every bit.
pub(crate) fn splitmix(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Rollout `i`'s own stream: the seed is scattered before `i` enters, so that no two
/// `(seed, i)` pairs of nearby seeds share a stream (`seed ^ i` would pair seed 1's rollouts
/// with seed 0's).
fn rollout_seed(seed: u64, i: usize) -> u64 {
    splitmix(splitmix(seed ^ 0xE7A1_0000_0000_0000) ^ i as u64)
}

/// Rollout `i`'s layout and initial state for `seed`: the same draws for every spec, every
/// model and every tool that evaluates (`evaluate`, the runtime's `rollout` example).
///
/// # Errors
/// As [`Scenario::draw_layout`] and [`Scenario::sample_initial_in`].
pub fn draw_start(scenario: &Scenario, seed: u64, i: usize) -> Result<(Layout, [f64; 4]), Error> {
    let mut rng = ChaCha8Rng::seed_from_u64(rollout_seed(seed, i));
    let layout = scenario.draw_layout(&mut rng)?;
    let initial = scenario.sample_initial_in(&layout, &mut rng)?;
    Ok((layout, initial))
}

/// Rollout `i`'s task of `family` and initial state for `seed`: the same draws for every model
/// and tool that evaluates on task families, apart from every training record's (those come
/// from the dataset's own streams) and from the other families' (each has its own stream).
///
/// # Errors
/// As [`Scenario::draw_task`] and [`Scenario::sample_initial_in`].
pub fn draw_family_start(
    scenario: &Scenario,
    seed: u64,
    i: usize,
    family: Family,
) -> Result<(Task, [f64; 4]), Error> {
    let stream = Family::ALL.iter().position(|f| *f == family).unwrap_or(0) as u64;
    let mut rng = ChaCha8Rng::seed_from_u64(splitmix(rollout_seed(seed, i) ^ (stream << 56)));
    let task = scenario.draw_task(family, &mut rng)?;
    let initial = scenario.sample_initial_in(&task.layout, &mut rng)?;
    Ok((task, initial))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paper_scenario_loads_and_its_specs_have_horizon_30() {
        let s = Scenario::load(Path::new(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../scenarios/paper.toml"
        )))
        .unwrap();
        assert_eq!(s.dynamics.horizon, 30);
        for name in ["phi1", "phi2", "phi3"] {
            let phi = s.formula(name).unwrap();
            assert_eq!(phi.horizon(phi.root()), 30, "{name}");
        }
        assert!(
            s.spec_text("phi2")
                .unwrap()
                .starts_with("let O1 = x >= 4 & x <= 6 & y >= 4 & y <= 6;")
        );
    }

    #[test]
    fn bad_scenarios_are_rejected_with_a_reason() {
        let good = include_str!("../../../scenarios/paper.toml");
        for (from, to, needle) in [
            (
                "R1 = [1.0, 3.0, 7.0, 9.0]",
                "R1 = [3.0, 1.0, 7.0, 9.0]",
                "regions.R1 = [3.0, 1.0, 7.0, 9.0]: the box is empty",
            ),
            (
                "R1 = [1.0, 3.0, 7.0, 9.0]",
                "R1 = [1.0, 3.0, 7.0, 19.0]",
                "leaves the workspace",
            ),
            (
                "max_accel = 0.5",
                "max_accel = -0.5",
                "dynamics.max_accel = -0.5",
            ),
            ("horizon = 30", "horizon = 20", "horizon 30 > 20"),
            (
                "phi3 = \"F[0,15] (R1 & F[0,15] R2)\"",
                "phi3 = \"F[0,15] (R1 & R9)\"",
                "unknown name",
            ),
            ("horizon = 30", "horizon = \"thirty\"", "invalid type"),
        ] {
            let text = good.replace(from, to);
            assert_ne!(text, good, "{from}");
            let err = Scenario::from_toml(&text).unwrap_err().to_string();
            assert!(err.contains(needle), "{to}: {err}");
        }
    }

    #[test]
    fn random_layouts_are_seeded_disjoint_and_inside_the_workspace() {
        use rand::SeedableRng;
        let text = include_str!("../../../scenarios/paper.toml").to_owned()
            + "\n[layout]\nrandom = true\nside = [1.5, 2.5]\ngap = 0.5\n";
        let s = Scenario::from_toml(&text).unwrap();
        let draw = |seed| {
            s.draw_layout(&mut rand_chacha::ChaCha8Rng::seed_from_u64(seed))
                .unwrap()
        };
        assert_eq!(draw(1), draw(1));
        assert_ne!(draw(1), draw(2));
        for seed in 0..200 {
            let l = draw(seed);
            assert_eq!(
                l.keys().collect::<Vec<_>>(),
                s.regions.keys().collect::<Vec<_>>()
            );
            let boxes: Vec<&Region> = l.values().collect();
            for (i, a) in boxes.iter().enumerate() {
                assert!(
                    s.dynamics.workspace.contains(a.x0, a.y0)
                        && s.dynamics.workspace.contains(a.x1, a.y1)
                );
                assert!(
                    (1.5..=2.5).contains(&(a.x1 - a.x0)) && (1.5..=2.5).contains(&(a.y1 - a.y0))
                );
                for b in &boxes[i + 1..] {
                    let apart = a.x1 + 0.5 <= b.x0
                        || b.x1 + 0.5 <= a.x0
                        || a.y1 + 0.5 <= b.y0
                        || b.y1 + 0.5 <= a.y0;
                    assert!(apart, "seed {seed}: {a:?} and {b:?} overlap");
                }
            }
            // The spec text carries this layout's numbers.
            let phi2 = s.spec_text_in("phi2", &l).unwrap();
            assert!(phi2.contains(&format!("x >= {}", l["R1"].x0)));
        }
        let too_big = text.replace("side = [1.5, 2.5]", "side = [4.9, 4.9]");
        let s = Scenario::from_toml(&too_big).unwrap();
        assert!(
            s.draw_layout(&mut rand_chacha::ChaCha8Rng::seed_from_u64(0))
                .is_err()
        );
    }

    #[test]
    fn initial_states_avoid_every_region_and_are_seeded() {
        use rand::SeedableRng;
        let s = Scenario::from_toml(include_str!("../../../scenarios/paper.toml")).unwrap();
        let draw = |seed| {
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
            (0..200)
                .map(|_| s.sample_initial(&mut rng).unwrap())
                .collect::<Vec<_>>()
        };
        let a = draw(7);
        assert_eq!(a, draw(7));
        assert_ne!(a, draw(8));
        for [x, y, vx, vy] in a {
            assert!(!s.regions.values().any(|r| r.contains(x, y)));
            assert!(s.dynamics.workspace.contains(x, y));
            assert_eq!((vx, vy), (0.0, 0.0));
        }
    }
}
