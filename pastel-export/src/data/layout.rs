//! Box layouts: the regions a spec names, fixed by the scenario or drawn per trajectory (the
//! scenario's random layouts and the task families draw them the same way).

use std::collections::BTreeMap;
use std::fmt::Write as _;

use rand::Rng;
use serde::Deserialize;

use crate::Error;
use crate::data::dynamics::Region;

/// Region boxes by name, in name order: the scenario's own, or one drawn per trajectory.
pub type Layout = BTreeMap<String, Region>;

/// Randomised layouts: every trajectory draws its own boxes.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LayoutConfig {
    /// Draw boxes per trajectory (else the `[regions]` boxes are used).
    pub random: bool,
    /// Range of each box side length, `[min, max]`: `0 < min <= max <` the workspace's
    /// smaller side.
    pub side: [f64; 2],
    /// Least distance between two boxes (finite, in [0, [`MAX_MAGNITUDE`](crate::data::dynamics::MAX_MAGNITUDE)]; the distance
    /// from a box to the workspace edge is not constrained).
    pub gap: f64,
}

impl Default for LayoutConfig {
    /// Random layouts with sides in [1.5, 2.5], at least 0.5 apart (the README's).
    fn default() -> Self {
        LayoutConfig {
            random: true,
            side: [1.5, 2.5],
            gap: 0.5,
        }
    }
}

/// A `let` per region of `layout`, one per line: what a spec's text is prefixed with.
pub fn region_lets(layout: &Layout) -> String {
    let mut text = String::new();
    for (region, r) in layout {
        // Infallible: writing to a String.
        let _ = writeln!(text, "let {region} = {};", r.formula());
    }
    text
}

/// Draws of a whole layout before [`Scenario::draw_layout`](crate::data::scenario::Scenario::draw_layout) gives up.
pub const LAYOUT_TRIES: usize = 1000;

/// A box per name, with sides in `config.side`, inside `workspace`, at least `config.gap`
/// apart: a random layout (what [`Scenario::draw_layout`](crate::data::scenario::Scenario::draw_layout) draws, and the task families).
///
/// # Errors
/// [`Error::Scenario`] if no layout fits in [`LAYOUT_TRIES`] tries (boxes too big for the
/// space), or a side range that is not a range.
pub fn draw_boxes(
    names: &[&str],
    config: &LayoutConfig,
    workspace: Region,
    rng: &mut impl Rng,
) -> Result<Layout, Error> {
    let w = workspace;
    let [lo, hi] = config.side;
    'layout: for _ in 0..LAYOUT_TRIES {
        let mut placed: Vec<Region> = Vec::with_capacity(names.len());
        for _ in names {
            let sx = uniform(rng, lo, hi, "layout.side")?;
            let sy = uniform(rng, lo, hi, "layout.side")?;
            let x0 = uniform(rng, w.x0, w.x1 - sx, "layout")?;
            let y0 = uniform(rng, w.y0, w.y1 - sy, "layout")?;
            let r = Region {
                x0,
                x1: x0 + sx,
                y0,
                y1: y0 + sy,
            };
            let g = config.gap;
            if placed
                .iter()
                .any(|p| r.x0 < p.x1 + g && p.x0 < r.x1 + g && r.y0 < p.y1 + g && p.y0 < r.y1 + g)
            {
                continue 'layout;
            }
            placed.push(r);
        }
        return Ok(names.iter().map(|n| (*n).to_owned()).zip(placed).collect());
    }
    Err(Error::scenario(
        "layout",
        format!(
            "no layout of {} boxes with sides in [{lo}, {hi}] and gap {} fits in the \
             workspace in {LAYOUT_TRIES} tries (make layout.side or layout.gap smaller)",
            names.len(),
            config.gap
        ),
    ))
}

/// A uniform draw from `[lo, hi]` for scenario field `field`, checked so that `rand` cannot
/// panic.
pub(crate) fn uniform(rng: &mut impl Rng, lo: f64, hi: f64, field: &str) -> Result<f64, Error> {
    if !(lo.is_finite() && hi.is_finite() && lo <= hi && (hi - lo).is_finite()) {
        return Err(Error::scenario(
            field,
            format!("cannot draw uniformly from [{lo:?}, {hi:?}]"),
        ));
    }
    Ok(rng.random_range(lo..=hi))
}
