//! The scenario file (`scenarios/paper.toml`): dynamics, bounds, regions, specs, expert settings.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::Path;

use pastel_stl::Formula;
use rand::Rng;
use serde::Deserialize;

use crate::Error;

/// The signal every spec is written over: state, then action, one sample per time step.
pub const CHANNELS: [&str; 6] = ["x", "y", "vx", "vy", "ux", "uy"];

/// Node capacity of the formulas a scenario compiles.
pub const FORMULA_CAPACITY: usize = 256;

/// A formula parsed against [`CHANNELS`].
pub type SpecFormula = Formula<FORMULA_CAPACITY>;

/// An axis-aligned box `[x0, x1] × [y0, y1]`.
#[derive(Clone, Copy, Debug, PartialEq, Deserialize)]
#[serde(from = "[f64; 4]")]
pub struct Region {
    /// Left edge.
    pub x0: f64,
    /// Right edge.
    pub x1: f64,
    /// Bottom edge.
    pub y0: f64,
    /// Top edge.
    pub y1: f64,
}

impl From<[f64; 4]> for Region {
    fn from([x0, x1, y0, y1]: [f64; 4]) -> Self {
        Region { x0, x1, y0, y1 }
    }
}

impl Region {
    /// Whether `(x, y)` lies in the closed box.
    pub fn contains(&self, x: f64, y: f64) -> bool {
        (self.x0..=self.x1).contains(&x) && (self.y0..=self.y1).contains(&y)
    }

    /// The box as an STL formula over `x` and `y`: four inequalities.
    pub fn formula(&self) -> String {
        format!(
            "x >= {} & x <= {} & y >= {} & y <= {}",
            self.x0, self.x1, self.y0, self.y1
        )
    }
}

/// The planar double integrator and its bounds.
#[derive(Clone, Debug, PartialEq, Deserialize)]
pub struct Dynamics {
    /// Last time step: trajectories have `horizon + 1` samples.
    pub horizon: u32,
    /// Bound on |vx| and |vy|.
    pub max_speed: f64,
    /// Bound on |ux| and |uy|.
    pub max_accel: f64,
    /// The workspace box.
    pub workspace: Region,
}

impl Dynamics {
    /// `[lo, hi]` of each channel of [`CHANNELS`].
    pub fn channel_bounds(&self) -> [(f64, f64); 6] {
        let w = self.workspace;
        let (v, u) = (self.max_speed, self.max_accel);
        [
            (w.x0, w.x1),
            (w.y0, w.y1),
            (-v, v),
            (-v, v),
            (-u, u),
            (-u, u),
        ]
    }

    /// One step: `p ← p + v`, `v ← v + u`.
    pub fn step(&self, state: [f64; 4], action: [f64; 2]) -> [f64; 4] {
        let [x, y, vx, vy] = state;
        [x + vx, y + vy, vx + action[0], vy + action[1]]
    }
}

/// How initial states are drawn.
#[derive(Clone, Debug, PartialEq, Deserialize)]
pub struct Initial {
    /// Initial (vx, vy).
    pub velocity: [f64; 2],
}

/// Settings of the expert (the MICP solver).
#[derive(Clone, Debug, PartialEq, Deserialize)]
pub struct Expert {
    /// Every expert trajectory has ρ(φ, 0) at least this.
    pub min_robustness: f64,
    /// Relative MILP gap at which to stop.
    pub mip_gap: f64,
    /// Branch-and-bound node cap per trajectory (deterministic, unlike the time cap).
    #[serde(default)]
    pub node_limit: Option<u64>,
    /// Time cap per trajectory, in seconds.
    pub time_limit_s: f64,
    /// Smooth each MILP solution with the QP stage (binaries fixed, quadratic cost).
    #[serde(default = "yes")]
    pub smooth: bool,
}

fn yes() -> bool {
    true
}

/// Region boxes by name, in name order: the scenario's own, or one drawn per trajectory.
pub type Layout = BTreeMap<String, Region>;

/// Randomised layouts: every trajectory draws its own boxes.
#[derive(Clone, Debug, PartialEq, Deserialize)]
pub struct LayoutConfig {
    /// Draw boxes per trajectory (else the `[regions]` boxes are used).
    pub random: bool,
    /// Range of each box side length, `[min, max]`.
    pub side: [f64; 2],
    /// Least distance between two boxes (and from a box to the workspace edge is not needed).
    pub gap: f64,
}

/// Draws of a whole layout before [`Scenario::draw_layout`] gives up.
const LAYOUT_TRIES: usize = 1000;

/// A scenario: read it with [`Scenario::load`] or [`Scenario::from_toml`].
#[derive(Clone, Debug, PartialEq, Deserialize)]
pub struct Scenario {
    /// Dynamics and bounds.
    pub dynamics: Dynamics,
    /// Named regions; each becomes a `let` of its box in every spec.
    pub regions: BTreeMap<String, Region>,
    /// Named spec formulas over the regions and [`CHANNELS`].
    pub specs: BTreeMap<String, String>,
    /// Initial-state distribution.
    pub initial: Initial,
    /// Expert settings.
    pub expert: Expert,
    /// Optional randomised layouts.
    #[serde(default)]
    pub layout: Option<LayoutConfig>,
}

impl Scenario {
    /// Reads and validates a scenario file.
    ///
    /// # Errors
    /// [`Error::Io`], or as [`Scenario::from_toml`].
    pub fn load(path: &Path) -> Result<Self, Error> {
        let text = std::fs::read_to_string(path).map_err(|source| Error::Io {
            path: path.to_owned(),
            source,
        })?;
        Self::from_toml(&text)
    }

    /// Parses and validates scenario TOML: boxes well-formed and inside the workspace, bounds
    /// positive, every spec parses and fits the horizon.
    ///
    /// # Errors
    /// [`Error::Scenario`] naming the problem, [`Error::Spec`] for a spec that does not parse.
    pub fn from_toml(text: &str) -> Result<Self, Error> {
        let scenario: Scenario =
            toml::from_str(text).map_err(|e| Error::Scenario(e.to_string()))?;
        scenario.validate()?;
        Ok(scenario)
    }

    fn validate(&self) -> Result<(), Error> {
        let d = &self.dynamics;
        let bad = |m: String| Err(Error::Scenario(m));
        if !(d.max_speed > 0.0 && d.max_accel > 0.0) {
            return bad("max_speed and max_accel must be positive".into());
        }
        let w = d.workspace;
        if !(w.x0 < w.x1 && w.y0 < w.y1) {
            return bad("workspace box is empty".into());
        }
        for (name, r) in &self.regions {
            if !(r.x0 < r.x1 && r.y0 < r.y1) {
                return bad(format!("region {name} is empty"));
            }
            if !(w.contains(r.x0, r.y0) && w.contains(r.x1, r.y1)) {
                return bad(format!("region {name} leaves the workspace"));
            }
        }
        if let Some(l) = &self.layout {
            let [lo, hi] = l.side;
            if !(lo > 0.0 && lo <= hi && hi < (w.x1 - w.x0).min(w.y1 - w.y0) && l.gap >= 0.0) {
                return bad(
                    "layout: need 0 < side[0] <= side[1] < workspace size and gap >= 0".into(),
                );
            }
        }
        if !(self.expert.min_robustness >= 0.0 && self.expert.time_limit_s > 0.0) {
            return bad("expert.min_robustness must be >= 0 and time_limit_s > 0".into());
        }
        for name in self.specs.keys() {
            let phi = self.formula(name)?;
            let h = phi.horizon(phi.root());
            if h > d.horizon {
                return bad(format!("spec {name} has horizon {h} > {}", d.horizon));
            }
        }
        Ok(())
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
        let formula = self
            .specs
            .get(name)
            .ok_or_else(|| Error::Scenario(format!("no spec named {name}")))?;
        let mut text = String::new();
        for (region, r) in layout {
            // Infallible: writing to a String.
            let _ = writeln!(text, "let {region} = {};", r.formula());
        }
        text.push_str(formula);
        Ok(text)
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
        let w = self.dynamics.workspace;
        let [lo, hi] = config.side;
        'layout: for _ in 0..LAYOUT_TRIES {
            let mut placed: Vec<Region> = Vec::with_capacity(self.regions.len());
            for _ in self.regions.keys() {
                let (sx, sy) = (rng.random_range(lo..=hi), rng.random_range(lo..=hi));
                let x0 = rng.random_range(w.x0..=w.x1 - sx);
                let y0 = rng.random_range(w.y0..=w.y1 - sy);
                let r = Region {
                    x0,
                    x1: x0 + sx,
                    y0,
                    y1: y0 + sy,
                };
                let g = config.gap;
                if placed.iter().any(|p| {
                    r.x0 < p.x1 + g && p.x0 < r.x1 + g && r.y0 < p.y1 + g && p.y0 < r.y1 + g
                }) {
                    continue 'layout;
                }
                placed.push(r);
            }
            return Ok(self.regions.keys().cloned().zip(placed).collect());
        }
        Err(Error::Scenario(format!(
            "no layout of {} boxes with sides in [{lo}, {hi}] and gap {} fits in {LAYOUT_TRIES} tries",
            self.regions.len(),
            config.gap
        )))
    }

    /// Draws an initial state: position uniform in the workspace outside every region,
    /// velocity from [`Initial::velocity`].
    pub fn sample_initial(&self, rng: &mut impl Rng) -> [f64; 4] {
        self.sample_initial_in(&self.regions, rng)
    }

    /// As [`Scenario::sample_initial`], outside the boxes of `layout`.
    pub fn sample_initial_in(&self, layout: &Layout, rng: &mut impl Rng) -> [f64; 4] {
        let w = self.dynamics.workspace;
        loop {
            let x = rng.random_range(w.x0..=w.x1);
            let y = rng.random_range(w.y0..=w.y1);
            if !layout.values().any(|r| r.contains(x, y)) {
                let [vx, vy] = self.initial.velocity;
                return [x, y, vx, vy];
            }
        }
    }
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
        let good = include_str!("../../scenarios/paper.toml");
        for (from, to, needle) in [
            (
                "R1 = [1.0, 3.0, 7.0, 9.0]",
                "R1 = [3.0, 1.0, 7.0, 9.0]",
                "region R1 is empty",
            ),
            (
                "R1 = [1.0, 3.0, 7.0, 9.0]",
                "R1 = [1.0, 3.0, 7.0, 19.0]",
                "leaves the workspace",
            ),
            ("max_accel = 0.5", "max_accel = -0.5", "positive"),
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
        let text = include_str!("../../scenarios/paper.toml").to_owned()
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
        let s = Scenario::from_toml(include_str!("../../scenarios/paper.toml")).unwrap();
        let draw = |seed| {
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
            (0..200)
                .map(|_| s.sample_initial(&mut rng))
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
