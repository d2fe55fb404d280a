//! Task families: seeded `(layout, spec)` pairs of the mission shapes users write, for data
//! in which every record has its own boxes and its own spec text, so that a model has to read
//! both from the spec tokens.
//!
//! A [`Family`] is a mission shape (reach, reach-avoid, a sequence, either-or, ...); [`draw`]
//! places its boxes at random as the scenario's random layouts do (sides in `layout.side`, at
//! least `layout.gap` apart) and writes its spec over them, with deadlines scaled to the
//! horizon. The boxes are named in the spec (`G1`, `G2`, `G3` for goals, `O1`, `O2`, `O3` for
//! obstacles) and defined by the layout, as a scenario's regions are; coordinates are rounded
//! to hundredths so that the text is what a user would type.
//!
//! A drawn task can be unsatisfiable from some starts (a goal behind an obstacle, a fence the
//! start is outside of): the dataset's expert decides, from each start, as for any spec.
//!
//! ```
//! use pastel_export::data::families::Family;
//! use pastel_export::data::scenario::Scenario;
//! use rand::SeedableRng;
//!
//! # fn main() -> Result<(), pastel_export::Error> {
//! let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../scenarios/random-margin-0.5.toml");
//! let scenario = Scenario::load(path.as_ref())?;
//! let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
//! let task = scenario.draw_task(Family::ReachAvoid, &mut rng)?;
//! assert!(task.spec.starts_with("F[0,") && task.layout.contains_key("O1"));
//! // The spec parses over its own boxes, within the scenario's horizon.
//! let spec = scenario.spec_of("task", &task.spec, &task.layout)?;
//! assert!(spec.steps() == 30);
//! # Ok(())
//! # }
//! ```

use std::fmt;
use std::str::FromStr;

use rand::Rng;

use crate::Error;
use crate::data::dynamics::Dynamics;
use crate::data::dynamics::Region;
use crate::data::layout::{Layout, LayoutConfig, draw_boxes, region_lets};

/// Most boxes a task has (reach-avoid's goal and three obstacles).
pub const MAX_BOXES: usize = 4;

/// A mission shape. Deadlines are fractions of the horizon `H`, drawn per task. In a scenario
/// file a family is written by its [`name`](Family::name).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, serde::Deserialize)]
#[serde(try_from = "String")]
pub enum Family {
    /// `F[0,d] G1`: reach a box by a deadline.
    Reach,
    /// `F[0,d] G1 & G[0,H] (!O1 & ...)`: reach it around one to three obstacles.
    ReachAvoid,
    /// `F[0,a] (G1 & F[0,b] (G2 & ...))`: two or three boxes in order.
    Sequence,
    /// `(F[0,d] G1 | F[0,d] G2) & G[0,H] !O1`: either of two boxes, around an obstacle.
    EitherOr,
    /// `F[0,d] G[0,s] G1`: reach a box and stay there `s` steps.
    ReachAndStay,
    /// `F[0,H] G1 & F[0,H] G2`: two boxes, in either order.
    AnyOrder,
    /// `F[0,d] G1 & G[0,H] (a·x + b·y <= c)`: reach a box inside a half-plane fence that cuts
    /// off up to 40 % of the workspace.
    GeofenceReach,
    /// `F[0,H] G1 & G[0,H] (|vx| <= v & |vy| <= v)`: reach a box under a speed limit `v` in
    /// [0.70, 0.95] (the expert keeps its margin under it too).
    SpeedLimitedReach,
    /// `(!G2 U[0,d] G1) & F[0,H] G2`: keep out of one box until the other is reached, then
    /// visit it.
    Until,
}

impl Family {
    /// Every family, in a fixed order.
    pub const ALL: [Family; 9] = [
        Family::Reach,
        Family::ReachAvoid,
        Family::Sequence,
        Family::EitherOr,
        Family::ReachAndStay,
        Family::AnyOrder,
        Family::GeofenceReach,
        Family::SpeedLimitedReach,
        Family::Until,
    ];

    /// The family's name, as the command line and the data files write it.
    pub fn name(self) -> &'static str {
        match self {
            Family::Reach => "reach",
            Family::ReachAvoid => "reach-avoid",
            Family::Sequence => "sequence",
            Family::EitherOr => "either-or",
            Family::ReachAndStay => "reach-and-stay",
            Family::AnyOrder => "any-order",
            Family::GeofenceReach => "geofence-reach",
            Family::SpeedLimitedReach => "speed-limited-reach",
            Family::Until => "until",
        }
    }
}

impl Family {
    /// The spec's shape, with its drawn numbers as letters (`d` a deadline, `s` a stay, `v` a
    /// limit, `H` the horizon): what a family dataset's metadata says of its records.
    pub fn shape(self) -> &'static str {
        match self {
            Family::Reach => "F[0,d] G1",
            Family::ReachAvoid => "F[0,d] G1 & G[0,H] (!O1 & ...)",
            Family::Sequence => "F[0,a] (G1 & F[0,a] (G2 & ...))",
            Family::EitherOr => "(F[0,d] G1 | F[0,d] G2) & G[0,H] !O1",
            Family::ReachAndStay => "F[0,d] G[0,s] G1",
            Family::AnyOrder => "F[0,H] G1 & F[0,H] G2",
            Family::GeofenceReach => "F[0,d] G1 & G[0,H] (a*x + b*y <= c)",
            Family::SpeedLimitedReach => "F[0,H] G1 & G[0,H] (|vx| <= v & |vy| <= v)",
            Family::Until => "(!G2 U[0,d] G1) & F[0,H] G2",
        }
    }
}

impl fmt::Display for Family {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Family {
    type Err = Error;

    /// A family by its [`name`](Family::name).
    ///
    /// # Errors
    /// [`Error::Setting`] naming every family, for any other text.
    fn from_str(s: &str) -> Result<Self, Error> {
        Family::ALL
            .into_iter()
            .find(|f| f.name() == s)
            .ok_or_else(|| {
                let names: Vec<&str> = Family::ALL.iter().map(|f| f.name()).collect();
                Error::setting_value(
                    "family",
                    s,
                    format!("is not a task family (one of {})", names.join(", ")),
                )
            })
    }
}

impl TryFrom<String> for Family {
    type Error = Error;

    fn try_from(name: String) -> Result<Self, Error> {
        name.parse()
    }
}

/// One drawn task: its family, its boxes and its spec over them.
#[derive(Clone, Debug, PartialEq)]
pub struct Task {
    /// The mission shape.
    pub family: Family,
    /// The boxes the spec names.
    pub layout: Layout,
    /// The spec, over the layout's names, within the horizon.
    pub spec: String,
}

impl Task {
    /// The task's full text: a `let` per box, then the spec (what a dataset record stores).
    pub fn text(&self) -> String {
        format!("{}{}", region_lets(&self.layout), self.spec)
    }
}

/// A task of `family` for a robot of `dynamics` (its workspace and horizon): boxes drawn with
/// `layout`'s side and gap ([`Scenario::draw_task`](crate::data::scenario::Scenario::draw_task)
/// passes the scenario's `[layout]`, or [`LayoutConfig::default`]), the spec's numbers drawn from
/// `rng`. The same `rng` state gives the same task on any machine.
///
/// # Errors
/// [`Error::Scenario`] if the boxes do not fit in the workspace, or the horizon is too short
/// for the family's deadlines (under 6 steps).
pub fn draw(
    family: Family,
    dynamics: &Dynamics,
    layout: &LayoutConfig,
    rng: &mut impl Rng,
) -> Result<Task, Error> {
    let h = dynamics.horizon;
    if h < 6 {
        return Err(Error::scenario_value(
            "dynamics.horizon",
            h,
            "task families need a horizon of at least 6 steps",
        ));
    }
    // Before a draw of a count: the number of obstacles or goals is part of the task.
    let obstacles = match family {
        Family::ReachAvoid => rng.random_range(1..=3),
        Family::EitherOr => 1,
        _ => 0,
    };
    let goals = match family {
        Family::Sequence => rng.random_range(2..=3),
        Family::EitherOr | Family::AnyOrder | Family::Until => 2,
        _ => 1,
    };
    let goal_names = ["G1", "G2", "G3"];
    let obstacle_names = ["O1", "O2", "O3"];
    let names: Vec<&str> = goal_names[..goals]
        .iter()
        .chain(&obstacle_names[..obstacles])
        .copied()
        .collect();
    let layout: Layout = draw_boxes(&names, layout, dynamics.workspace, rng)?
        .into_iter()
        .map(|(name, r)| (name, rounded(r)))
        .collect();
    let avoid = (1..=obstacles)
        .map(|i| format!("!O{i}"))
        .collect::<Vec<_>>()
        .join(" & ");
    let spec = match family {
        Family::Reach => format!("F[0,{}] G1", deadline(rng, h, 0.5, 1.0)),
        Family::ReachAvoid => {
            format!(
                "F[0,{}] G1 & G[0,{h}] ({avoid})",
                deadline(rng, h, 0.6, 1.0)
            )
        }
        Family::Sequence => {
            let stage = h / goals as u32;
            let mut text = format!("G{goals}");
            for g in (1..goals).rev() {
                text = format!("G{g} & F[0,{stage}] ({text})");
            }
            format!("F[0,{stage}] ({text})")
        }
        Family::EitherOr => {
            let d = deadline(rng, h, 0.5, 0.9);
            format!("(F[0,{d}] G1 | F[0,{d}] G2) & G[0,{h}] !O1")
        }
        Family::ReachAndStay => {
            let stay = deadline(rng, h, 0.1, 0.3);
            let by = rng.random_range(scaled(h, 0.4)..=h - stay);
            format!("F[0,{by}] G[0,{stay}] G1")
        }
        Family::AnyOrder => format!("F[0,{h}] G1 & F[0,{h}] G2"),
        Family::GeofenceReach => {
            let d = deadline(rng, h, 0.6, 1.0);
            let fence = geofence(&layout["G1"], &dynamics.workspace, rng);
            format!("F[0,{d}] G1 & G[0,{h}] ({fence})")
        }
        Family::SpeedLimitedReach => {
            // The expert keeps its margin on every predicate, the velocity ones too: a limit v
            // leaves it |v| <= v - margin, so limits start well above the margin.
            let v = f64::from(rng.random_range(14..=19_u32)) * 0.05;
            format!(
                "F[0,{h}] G1 & G[0,{h}] (vx <= {v:.2} & vx >= -{v:.2} & vy <= {v:.2} & vy >= -{v:.2})"
            )
        }
        Family::Until => {
            let d = deadline(rng, h, 0.5, 0.8);
            format!("(!G2 U[0,{d}] G1) & F[0,{h}] G2")
        }
    };
    Ok(Task {
        family,
        layout,
        spec,
    })
}

/// A deadline in `[lo·h, hi·h]`, rounded, at least 1.
fn deadline(rng: &mut impl Rng, h: u32, lo: f64, hi: f64) -> u32 {
    let (lo, hi) = (scaled(h, lo), scaled(h, hi));
    rng.random_range(lo..=hi.max(lo))
}

/// `fraction · h`, rounded, at least 1.
fn scaled(h: u32, fraction: f64) -> u32 {
    ((f64::from(h) * fraction).round() as u32).max(1)
}

/// The box with its edges rounded to hundredths (inward, so it stays inside the workspace
/// and apart from the others).
fn rounded(r: Region) -> Region {
    Region {
        x0: (r.x0 * 100.0).ceil() / 100.0,
        x1: (r.x1 * 100.0).floor() / 100.0,
        y0: (r.y0 * 100.0).ceil() / 100.0,
        y1: (r.y1 * 100.0).floor() / 100.0,
    }
}

/// A half-plane `a·x + b·y <= c` that holds on the whole goal with a margin of at least 0.5
/// and leaves most of `workspace` inside (it cuts off at most 40 % of it, where the goal
/// allows): one of eight directions, written as a user would (`x <= 7.5`, `x - y <= 2`).
fn geofence(goal: &Region, workspace: &Region, rng: &mut impl Rng) -> String {
    const DIRECTIONS: [(i32, i32); 8] = [
        (1, 0),
        (-1, 0),
        (0, 1),
        (0, -1),
        (1, 1),
        (1, -1),
        (-1, 1),
        (-1, -1),
    ];
    let (a, b) = DIRECTIONS[rng.random_range(0..DIRECTIONS.len())];
    let along = |x: f64, y: f64| f64::from(a) * x + f64::from(b) * y;
    let corners = [
        (goal.x0, goal.y0),
        (goal.x0, goal.y1),
        (goal.x1, goal.y0),
        (goal.x1, goal.y1),
    ];
    let highest = corners
        .iter()
        .map(|&(x, y)| along(x, y))
        .fold(f64::NEG_INFINITY, f64::max);
    // The 60th and 90th percentiles of a·x + b·y over a grid of the workspace: a fence
    // between them cuts off 10–40 % of it.
    let w = workspace;
    let mut values: Vec<f64> = (0..=20)
        .flat_map(|i| {
            (0..=20).map(move |j| {
                let x = w.x0 + (w.x1 - w.x0) * f64::from(i) / 20.0;
                let y = w.y0 + (w.y1 - w.y0) * f64::from(j) / 20.0;
                (x, y)
            })
        })
        .map(|(x, y)| along(x, y))
        .collect();
    values.sort_by(f64::total_cmp);
    let quantile = |q: f64| values[((values.len() - 1) as f64 * q).round() as usize];
    let lo = (highest + 0.5).max(quantile(0.6));
    let hi = lo.max(quantile(0.9));
    // On a grid of quarters, so that the text is short and exact.
    let (lo, hi) = ((lo * 4.0).ceil() as i64, (hi * 4.0).ceil() as i64);
    let c = rng.random_range(lo..=hi.max(lo)) as f64 / 4.0;
    let term = |k: i32, name: &str, first: bool| match (k.signum(), first) {
        (0, _) => String::new(),
        (1, true) => name.to_owned(),
        (_, true) => format!("-{name}"),
        (1, false) => format!(" + {name}"),
        (_, false) => format!(" - {name}"),
    };
    let left = format!("{}{}", term(a, "x", true), term(b, "y", a == 0));
    format!("{left} <= {c:.2}")
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::scenario::Scenario;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    fn scenario() -> Scenario {
        let path = concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../scenarios/random-margin-0.5.toml"
        );
        Scenario::load(path.as_ref()).unwrap()
    }

    #[test]
    fn every_family_draws_specs_that_parse_over_their_own_disjoint_boxes() {
        let scenario = scenario();
        let w = scenario.dynamics.workspace;
        for family in Family::ALL {
            for seed in 0..200 {
                let mut rng = ChaCha8Rng::seed_from_u64(seed);
                let task = scenario.draw_task(family, &mut rng).unwrap();
                let spec = scenario
                    .spec_of("task", &task.spec, &task.layout)
                    .unwrap_or_else(|e| panic!("{family} seed {seed}: {}: {e}", task.spec));
                assert_eq!(spec.steps(), 30);
                let boxes: Vec<&Region> = task.layout.values().collect();
                for (i, r) in boxes.iter().enumerate() {
                    assert!(r.x0 >= w.x0 && r.x1 <= w.x1 && r.y0 >= w.y0 && r.y1 <= w.y1);
                    for q in &boxes[i + 1..] {
                        let apart = r.x1 < q.x0 || q.x1 < r.x0 || r.y1 < q.y0 || q.y1 < r.y0;
                        assert!(apart, "{family} seed {seed}: {r} and {q} overlap");
                    }
                }
                for name in task.layout.keys() {
                    assert!(task.spec.contains(name.as_str()), "{}: {name}", task.spec);
                }
            }
        }
    }

    #[test]
    fn the_expert_plans_every_family_from_most_starts() {
        use crate::data::expert::{self, Microlp};
        use crate::data::scenario::parse_in;
        let scenario = scenario();
        let solver = Microlp::from_scenario(&scenario).unwrap();
        for family in Family::ALL {
            let (mut planned, mut tried) = (0, 0);
            for seed in 0..2 {
                let mut rng = ChaCha8Rng::seed_from_u64(seed);
                let task = scenario.draw_task(family, &mut rng).unwrap();
                let phi = parse_in("task", &task.spec, &task.layout).unwrap();
                for _ in 0..2 {
                    let x0 = scenario.sample_initial_in(&task.layout, &mut rng).unwrap();
                    let plan = expert::trajectory(&scenario, &phi, x0, &solver).unwrap();
                    tried += 1;
                    planned += usize::from(plan.is_ok());
                }
            }
            eprintln!("{family}: {planned} of {tried}");
            assert!(
                planned * 2 >= tried,
                "{family}: the expert planned {planned} of {tried}"
            );
        }
    }

    #[test]
    fn a_seed_is_a_task_and_seeds_differ() {
        let scenario = scenario();
        for family in Family::ALL {
            let at = |seed| {
                scenario
                    .draw_task(family, &mut ChaCha8Rng::seed_from_u64(seed))
                    .unwrap()
            };
            assert_eq!(at(3), at(3));
            assert_ne!(at(3).layout, at(4).layout, "{family}");
        }
    }

    #[test]
    fn the_fence_holds_on_the_whole_goal() {
        let scenario = scenario();
        for seed in 0..200 {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            let task = scenario.draw_task(Family::GeofenceReach, &mut rng).unwrap();
            let g = task.layout["G1"];
            let fence = task
                .spec
                .split("G[0,30] (")
                .nth(1)
                .unwrap()
                .trim_end_matches(')');
            let text = format!("G[0,0] ({fence})");
            let phi = pastel_stl::parse(&text, &["x", "y"]).unwrap();
            for (x, y) in [(g.x0, g.y0), (g.x0, g.y1), (g.x1, g.y0), (g.x1, g.y1)] {
                let samples = [x, y];
                let trace = pastel_stl::Trace::new(&samples, 2).unwrap();
                let mut scratch = [0.0; 64];
                let rho = pastel_stl::robustness::evaluate(&phi, &trace, &mut scratch).unwrap();
                assert!(rho[0] >= 0.5 - 1e-9, "{fence} at ({x}, {y}): {rho:?}");
            }
        }
    }

    #[test]
    fn names_round_trip_and_a_misspelt_one_lists_them_all() {
        for family in Family::ALL {
            assert_eq!(family.name().parse::<Family>().unwrap(), family);
        }
        let e = "reach-avoidd".parse::<Family>().unwrap_err().to_string();
        assert!(
            e.contains("reach-avoidd") && e.contains("speed-limited-reach"),
            "{e}"
        );
    }

    #[test]
    fn a_horizon_too_short_is_refused() {
        let mut scenario = scenario();
        scenario.dynamics.horizon = 5;
        let e = scenario
            .draw_task(Family::Reach, &mut ChaCha8Rng::seed_from_u64(0))
            .unwrap_err();
        assert!(e.to_string().contains("at least 6"), "{e}");
    }
}
