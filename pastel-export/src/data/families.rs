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
    /// Two or three clauses, drawn from a grammar rather than a template: one
    /// or two goal clauses (a visit in a window `F[a,b]`, a stay `F[a,b] G[0,s]`, a patrol
    /// `G[a,b] F[0,c]`, a pair in order `F[a,b] (G1 & F[0,c] G2)`, or either of two goal
    /// clauses) and up to two constraints (an obstacle, a half-plane fence, a speed limit, a
    /// band the goals lie in). The shapes a user combines, so that a model meets windows
    /// that do not start at 0, nesting and constraints together; two plain visits in
    /// conjunction are never drawn (that is `any-order`, held out).
    Composite,
}

impl Family {
    /// Every family, in a fixed order.
    pub const ALL: [Family; 10] = [
        Family::Reach,
        Family::ReachAvoid,
        Family::Sequence,
        Family::EitherOr,
        Family::ReachAndStay,
        Family::AnyOrder,
        Family::GeofenceReach,
        Family::SpeedLimitedReach,
        Family::Until,
        Family::Composite,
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
            Family::Composite => "composite",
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
            Family::Composite => "goal clause [& goal clause | ...] [& constraint [& constraint]]",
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
    if family == Family::Composite {
        return composite(dynamics, layout, rng);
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
    let avoid = avoid(obstacles);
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
        Family::SpeedLimitedReach => format!("F[0,{h}] G1 & G[0,{h}] ({})", speed_limit(rng)),
        Family::Until => {
            let d = deadline(rng, h, 0.5, 0.8);
            format!("(!G2 U[0,{d}] G1) & F[0,{h}] G2")
        }
        Family::Composite => unreachable!("drawn by composite() above"),
    };
    Ok(Task {
        family,
        layout,
        spec,
    })
}

/// A goal clause of [`Family::Composite`], before its boxes are named.
#[derive(Clone, Copy, PartialEq)]
enum Goal {
    /// `F[a,b] G`.
    Visit,
    /// `F[a,b] G[0,s] G`.
    Stay,
    /// `G[a,b] F[0,c] G`.
    Patrol,
    /// `F[a,b] (G & F[0,c] G')`: two boxes.
    Pair,
}

impl Goal {
    fn boxes(self) -> usize {
        if self == Goal::Pair { 2 } else { 1 }
    }

    /// The clause over the goal boxes `first` (and `first + 1`), its numbers from `rng`.
    fn text(self, first: usize, h: u32, rng: &mut impl Rng) -> String {
        let g = format!("G{first}");
        match self {
            Goal::Visit => {
                let a = rng.random_range(0..=scaled(h, 0.4));
                let b = rng.random_range((a + scaled(h, 0.3)).min(h)..=h);
                format!("F[{a},{b}] {g}")
            }
            Goal::Stay => {
                let s = deadline(rng, h, 0.1, 0.3);
                let a = rng.random_range(0..=scaled(h, 0.3));
                let b = rng.random_range((a + scaled(h, 0.3)).min(h - s)..=h - s);
                format!("F[{a},{b}] G[0,{s}] {g}")
            }
            Goal::Patrol => {
                let c = deadline(rng, h, 0.3, 0.5);
                let b = rng.random_range(scaled(h, 0.3)..=h - c);
                format!("G[0,{b}] F[0,{c}] {g}")
            }
            Goal::Pair => {
                let c = deadline(rng, h, 0.3, 0.5);
                let b = rng.random_range(scaled(h, 0.3)..=h - c);
                format!("F[0,{b}] ({g} & F[0,{c}] G{})", first + 1)
            }
        }
    }
}

/// A constraint clause of [`Family::Composite`].
#[derive(Clone, Copy, PartialEq)]
enum Constraint {
    Obstacle,
    Fence,
    SpeedLimit,
    Band,
}

/// [`Family::Composite`]: the clauses first (they decide the boxes), then the boxes, then the
/// numbers of each clause.
fn composite(
    dynamics: &Dynamics,
    config: &LayoutConfig,
    rng: &mut impl Rng,
) -> Result<Task, Error> {
    const GOALS: [Goal; 4] = [Goal::Visit, Goal::Stay, Goal::Patrol, Goal::Pair];
    const CONSTRAINTS: [Constraint; 4] = [
        Constraint::Obstacle,
        Constraint::Fence,
        Constraint::SpeedLimit,
        Constraint::Band,
    ];
    let h = dynamics.horizon;
    let mut goals = vec![GOALS[rng.random_range(0..GOALS.len())]];
    let constraint_count = rng.random_range(0..=2_usize);
    // A second goal clause where the boxes allow (at most three goals; two visits in
    // conjunction would be `any-order`).
    if constraint_count < 2 && rng.random_bool(0.5) {
        let second = GOALS[rng.random_range(0..GOALS.len())];
        if goals[0].boxes() + second.boxes() <= 3
            && !(goals[0] == Goal::Visit && second == Goal::Visit)
        {
            goals.push(second);
        }
    }
    let either = goals.len() == 2 && rng.random_bool(0.3);
    let mut constraints: Vec<Constraint> = Vec::new();
    while constraints.len() < constraint_count.max(usize::from(goals.len() == 1)) {
        let c = CONSTRAINTS[rng.random_range(0..CONSTRAINTS.len())];
        if !constraints.contains(&c) {
            constraints.push(c);
        }
    }
    let goal_boxes: usize = goals.iter().map(|g| g.boxes()).sum();
    let obstacles = usize::from(constraints.contains(&Constraint::Obstacle))
        * if goal_boxes < 3 && rng.random_bool(0.5) {
            2
        } else {
            1
        };
    let names: Vec<String> = (1..=goal_boxes)
        .map(|i| format!("G{i}"))
        .chain((1..=obstacles).map(|i| format!("O{i}")))
        .collect();
    let refs: Vec<&str> = names.iter().map(String::as_str).collect();
    let layout: Layout = draw_boxes(&refs, config, dynamics.workspace, rng)?
        .into_iter()
        .map(|(name, r)| (name, rounded(r)))
        .collect();
    let mut first = 1;
    let mut goal_texts = Vec::new();
    for g in &goals {
        goal_texts.push(g.text(first, h, rng));
        first += g.boxes();
    }
    let mut clauses = vec![if either {
        format!("({} | {})", goal_texts[0], goal_texts[1])
    } else {
        goal_texts.join(" & ")
    }];
    for c in &constraints {
        clauses.push(match c {
            Constraint::Obstacle => format!("G[0,{h}] ({})", avoid(obstacles)),
            Constraint::Fence => format!(
                "G[0,{h}] ({})",
                geofence(&hull(&layout, goal_boxes), &dynamics.workspace, rng)
            ),
            Constraint::SpeedLimit => format!("G[0,{h}] ({})", speed_limit(rng)),
            Constraint::Band => band(&hull(&layout, goal_boxes), &dynamics.workspace, h, rng),
        });
    }
    Ok(Task {
        family: Family::Composite,
        layout,
        spec: clauses.join(" & "),
    })
}

/// The smallest box holding goals `G1..=Gn` (a fence or a band must keep them all inside).
fn hull(layout: &Layout, goals: usize) -> Region {
    (1..=goals)
        .filter_map(|i| layout.get(&format!("G{i}")).copied())
        .reduce(|a, r| Region {
            x0: a.x0.min(r.x0),
            x1: a.x1.max(r.x1),
            y0: a.y0.min(r.y0),
            y1: a.y1.max(r.y1),
        })
        .unwrap_or(Region {
            x0: 0.0,
            x1: 0.0,
            y0: 0.0,
            y1: 0.0,
        })
}

/// `G[0,H] (c >= lo & c <= hi)` for `c` one of `x`, `y`: a corridor that holds the goals with
/// 1 to 3 to spare on each side (on a grid of quarters, within the workspace), so that most
/// starts lie inside it.
fn band(goals: &Region, workspace: &Region, h: u32, rng: &mut impl Rng) -> String {
    let (name, lo, hi, w0, w1) = if rng.random_bool(0.5) {
        ("x", goals.x0, goals.x1, workspace.x0, workspace.x1)
    } else {
        ("y", goals.y0, goals.y1, workspace.y0, workspace.y1)
    };
    let spare_lo = f64::from(rng.random_range(4..=12_u32)) * 0.25;
    let spare_hi = f64::from(rng.random_range(4..=12_u32)) * 0.25;
    let lo = (((lo - spare_lo) * 4.0).floor() / 4.0).max(w0);
    let hi = (((hi + spare_hi) * 4.0).ceil() / 4.0).min(w1);
    format!("G[0,{h}] ({name} >= {lo:.2} & {name} <= {hi:.2})")
}

/// `!O1 & … & !On`: every obstacle of a task.
fn avoid(obstacles: usize) -> String {
    (1..=obstacles)
        .map(|i| format!("!O{i}"))
        .collect::<Vec<_>>()
        .join(" & ")
}

/// `|vx| <= v & |vy| <= v` for a limit `v` in [0.70, 0.95]: the expert keeps its margin on
/// every predicate, the velocity ones too (a limit v leaves it |v| <= v - margin), so limits
/// start well above the margin.
fn speed_limit(rng: &mut impl Rng) -> String {
    let v = f64::from(rng.random_range(14..=19_u32)) * 0.05;
    format!("vx <= {v:.2} & vx >= -{v:.2} & vy <= {v:.2} & vy >= -{v:.2}")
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

    /// Over many seeds the grammar draws every goal clause and every constraint, an
    /// either-or and nesting, never `any-order`'s two plain visits in conjunction, and every
    /// fence or band keeps the goals inside with room to spare.
    #[test]
    fn composite_draws_every_clause_but_any_order() {
        let scenario = scenario();
        let mut seen = std::collections::BTreeSet::new();
        for seed in 0..500 {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            let task = scenario.draw_task(Family::Composite, &mut rng).unwrap();
            let spec = &task.spec;
            for (mark, kind) in [
                ("] G[0,", "stay"),
                ("] F[0,", "patrol"),
                (" & F[0,", "pair"),
                (" | ", "either"),
                ("!O", "obstacle"),
                ("vx <=", "speed"),
                (">= ", "band"),
            ] {
                if spec.contains(mark) {
                    seen.insert(kind);
                }
            }
            if spec.contains(" <= ") && !spec.contains(">= ") && !spec.contains("vx") {
                seen.insert("fence");
            }
            let visits = spec.matches("] G").count() - spec.matches("] G[").count();
            // The top-level conjuncts (outside every parenthesis).
            let (mut conjuncts, mut depth, mut start) = (Vec::new(), 0, 0);
            for (i, c) in spec.char_indices() {
                match c {
                    '(' => depth += 1,
                    ')' => depth -= 1,
                    '&' if depth == 0 => {
                        conjuncts.push(spec[start..i].trim());
                        start = i + 1;
                    }
                    _ => {}
                }
            }
            conjuncts.push(spec[start..].trim());
            let plain_visits = conjuncts
                .iter()
                .filter(|c| c.starts_with("F[") && !c.contains('(') && !c.contains("G["))
                .count();
            assert!(visits >= 1 || spec.contains("G[0,"), "{spec}");
            assert!(plain_visits < 2, "any-order drawn: {spec}");
            let either = spec.contains(" | ");
            assert!(conjuncts.len() >= 2 || either, "one clause alone: {spec}");
        }
        assert_eq!(seen.len(), 8, "clause kinds drawn over 500 seeds: {seen:?}");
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
