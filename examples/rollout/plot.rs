//! The pictures of `--plot DIR`, as plain SVG text: trajectories over the regions, and the
//! online monitor's bounds over time with the shield's interventions.
//!
//! Written by hand (rectangles, polylines, circles and text): `plotters` would need a font
//! library for its text layout, and these are a few dozen elements each.

use std::fmt::Write as _;
use std::path::Path;

use pastel_export::data::scenario::{Region, Scenario};

use crate::run::{Mode, Record};

/// Trajectories drawn per panel.
const SHOWN: usize = 6;
/// A panel's size, px.
const PANEL: f64 = 300.0;
const PAD: f64 = 28.0;

/// An SVG document being written.
struct Svg(String);

impl Svg {
    fn new(width: f64, height: f64) -> Self {
        let mut s = String::new();
        let _ = write!(
            s,
            r#"<svg xmlns="http://www.w3.org/2000/svg" width="{width}" height="{height}" viewBox="0 0 {width} {height}" font-family="sans-serif" font-size="12">"#
        );
        let _ = write!(
            s,
            r#"<rect width="{width}" height="{height}" fill="white"/>"#
        );
        Svg(s)
    }

    fn rect(&mut self, (x, y, w, h): (f64, f64, f64, f64), fill: &str, stroke: &str) {
        let _ = write!(
            self.0,
            r#"<rect x="{x:.1}" y="{y:.1}" width="{w:.1}" height="{h:.1}" fill="{fill}" stroke="{stroke}"/>"#
        );
    }

    fn line(&mut self, points: &[(f64, f64)], stroke: &str, dash: bool) {
        let pts: Vec<String> = points
            .iter()
            .map(|(x, y)| format!("{x:.1},{y:.1}"))
            .collect();
        let dash = if dash {
            r#" stroke-dasharray="5,3""#
        } else {
            ""
        };
        let _ = write!(
            self.0,
            r#"<polyline points="{}" fill="none" stroke="{stroke}" stroke-width="1.5"{dash}/>"#,
            pts.join(" ")
        );
    }

    fn circle(&mut self, (x, y): (f64, f64), r: f64, fill: &str) {
        let _ = write!(
            self.0,
            r#"<circle cx="{x:.1}" cy="{y:.1}" r="{r}" fill="{fill}"/>"#
        );
    }

    fn text(&mut self, (x, y): (f64, f64), text: &str, anchor: &str) {
        let escaped = text.replace('&', "&amp;").replace('<', "&lt;");
        let _ = write!(
            self.0,
            r#"<text x="{x:.1}" y="{y:.1}" text-anchor="{anchor}">{escaped}</text>"#
        );
    }

    fn save(mut self, path: &Path) -> std::io::Result<()> {
        self.0.push_str("</svg>\n");
        std::fs::write(path, self.0)
    }
}

fn title(r: &Record) -> String {
    let model = r.model.title();
    match r.shield_mode {
        None | Some(Mode::Off) => model.to_owned(),
        Some(Mode::Safety) => format!("{model} + shield"),
        Some(Mode::Guided) => format!("{model} + guided shield"),
        Some(Mode::Repair) => format!("{model} + repaired shield"),
        Some(Mode::RepairZero) => "zero actions + repaired shield".to_owned(),
        Some(Mode::Expert) => "MILP expert".to_owned(),
    }
}

/// Writes every picture; returns the files' names.
pub fn all(
    dir: &Path,
    scenario: &Scenario,
    specs: &[String],
    obstacles: &[Vec<Region>],
    records: &[Record],
) -> std::io::Result<Vec<String>> {
    let mut written = vec![];
    for (s, name) in specs.iter().enumerate() {
        let file = format!("trajectories-{name}.svg");
        trajectories(&dir.join(&file), scenario, name, &obstacles[s], records, s)?;
        written.push(file);
        // The shielded rollout of this spec at which the shield intervened most.
        let shown = records
            .iter()
            .filter(|r| r.spec == s && !r.ticks.is_empty())
            .max_by_key(|r| (r.shield_changed, std::cmp::Reverse(r.start_index)));
        if let Some(r) = shown {
            let file = format!("bounds-{name}.svg");
            bounds(&dir.join(&file), name, r)?;
            written.push(file);
        }
    }
    Ok(written)
}

/// One panel per model and wrapping: the regions, and the first rollouts' paths (green:
/// satisfied, orange: not).
fn trajectories(
    path: &Path,
    scenario: &Scenario,
    name: &str,
    obstacles: &[Region],
    records: &[Record],
    spec: usize,
) -> std::io::Result<()> {
    let mut groups: Vec<(String, Vec<&Record>)> = vec![];
    for r in records.iter().filter(|r| r.spec == spec) {
        let t = title(r);
        match groups.iter_mut().find(|(g, _)| *g == t) {
            Some((_, list)) => list.push(r),
            None => groups.push((t, vec![r])),
        }
    }
    let Region { x0, x1, y0, y1 } = scenario.dynamics.workspace;
    let width = groups.len().max(1) as f64 * (PANEL + PAD) + PAD;
    // Room for the y axis's ticks on the left, the x axis's below and the legend under it.
    let width = width + AXIS;
    let mut svg = Svg::new(width, PANEL + 2.0 * PAD + AXIS + 40.0);
    svg.text(
        (PAD, 18.0),
        &format!("{name}: executed trajectories, the first {SHOWN} starts"),
        "start",
    );
    for (g, (group, list)) in groups.iter().enumerate() {
        let left = PAD + AXIS + g as f64 * (PANEL + PAD);
        let top = 2.0 * PAD;
        let at = |x: f64, y: f64| {
            (
                left + (x - x0) / (x1 - x0) * PANEL,
                top + (1.0 - (y - y0) / (y1 - y0)) * PANEL,
            )
        };
        svg.rect((left, top, PANEL, PANEL), "white", "#444");
        axes(&mut svg, (x0, x1), (y0, y1), &at, g == 0);
        for (region, r) in &scenario.regions {
            let forbidden = obstacles.contains(r);
            let (a, b) = (at(r.x0, r.y1), at(r.x1, r.y0));
            let fill = if forbidden { "#f4b6b6" } else { "#cfe3f7" };
            svg.rect((a.0, a.1, b.0 - a.0, b.1 - a.1), fill, "#888");
            svg.text(
                ((a.0 + b.0) / 2.0, (a.1 + b.1) / 2.0 + 4.0),
                region,
                "middle",
            );
        }
        for r in list.iter().take(SHOWN) {
            let color = if r.satisfied { "#2a9d3a" } else { "#e07b00" };
            let points: Vec<(f64, f64)> = r.states.iter().map(|s| at(s[0], s[1])).collect();
            svg.line(&points, color, false);
            if let Some(&p) = points.first() {
                svg.circle(p, 3.0, "#222");
            }
        }
        let satisfied = list.iter().filter(|r| r.satisfied).count();
        svg.text(
            (left + PANEL / 2.0, top - 8.0),
            &format!("{group} ({satisfied} of {} satisfied)", list.len()),
            "middle",
        );
    }
    legend(&mut svg, PAD + AXIS, 2.0 * PAD + PANEL + AXIS + 14.0);
    svg.save(path)
}

/// Room for an axis's tick labels and name, px.
const AXIS: f64 = 28.0;

/// Tick marks with their values under and left of a panel (whole units of the workspace,
/// every `step`), and the axes' names; the y axis's values on the first panel only.
fn axes(
    svg: &mut Svg,
    (x0, x1): (f64, f64),
    (y0, y1): (f64, f64),
    at: &dyn Fn(f64, f64) -> (f64, f64),
    first: bool,
) {
    for x in ticks(x0, x1) {
        let p = at(x, y0);
        svg.line(&[p, (p.0, p.1 + 4.0)], "#444", false);
        svg.text((p.0, p.1 + 16.0), &format!("{x}"), "middle");
    }
    let (a, b) = (at(x0, y0), at(x1, y0));
    svg.text(((a.0 + b.0) / 2.0, a.1 + 30.0), "x", "middle");
    for y in ticks(y0, y1) {
        let p = at(x0, y);
        svg.line(&[p, (p.0 - 4.0, p.1)], "#444", false);
        if first {
            svg.text((p.0 - 7.0, p.1 + 4.0), &format!("{y}"), "end");
        }
    }
    if first {
        let (a, b) = (at(x0, y0), at(x0, y1));
        svg.text((a.0 - 26.0, (a.1 + b.1) / 2.0 + 4.0), "y", "middle");
    }
}

/// The tick values in `[lo, hi]`, rounded so that they print short (0.6, not 0.6000000000000001).
fn ticks(lo: f64, hi: f64) -> impl Iterator<Item = f64> {
    let step = tick_step(hi - lo);
    let (first, last) = ((lo / step).ceil() as i64, (hi / step + 1e-9).floor() as i64);
    (first..=last.min(first + 20)).map(move |k| (k as f64 * step * 1e6).round() / 1e6)
}

/// A tick spacing of 1, 2 or 5 times a power of ten that puts 4 to 10 ticks over `span`.
fn tick_step(span: f64) -> f64 {
    if !(span.is_finite() && span > 0.0) {
        return 1.0;
    }
    let base = 10f64.powf((span / 10.0).log10().ceil());
    [0.1, 0.2, 0.5, 1.0]
        .into_iter()
        .map(|m| m * base)
        .find(|&s| span / s <= 10.0)
        .unwrap_or(base)
}

/// What the colours of the trajectory panels mean.
fn legend(svg: &mut Svg, left: f64, y: f64) {
    let mut x = left;
    for (color, label) in [("#2a9d3a", "satisfied"), ("#e07b00", "not satisfied")] {
        svg.line(&[(x, y - 4.0), (x + 24.0, y - 4.0)], color, false);
        svg.text((x + 30.0, y), label, "start");
        x += 130.0;
    }
    svg.circle((x + 4.0, y - 4.0), 3.0, "#222");
    svg.text((x + 12.0, y), "start", "start");
    x += 70.0;
    for (fill, label) in [("#f4b6b6", "forbidden"), ("#cfe3f7", "region")] {
        svg.rect((x, y - 10.0, 14.0, 10.0), fill, "#888");
        svg.text((x + 20.0, y), label, "start");
        x += 100.0;
    }
}

/// The monitor's bounds on ρ at time 0 of the invariants and of the mission after each tick,
/// and the ticks at which the shield intervened.
fn bounds(path: &Path, name: &str, r: &Record) -> std::io::Result<()> {
    let (w, h) = (640.0, 350.0);
    let (left, top, pw, ph) = (60.0, 40.0, w - 90.0, h - 110.0);
    let finite = r
        .ticks
        .iter()
        .flat_map(|t| [t.safety, t.mission])
        .flatten()
        .flat_map(|b| [b.lo, b.hi])
        .filter(|v| v.is_finite())
        .fold(0.5_f64, |m, v| m.max(v.abs()));
    let lim = (finite * 1.1).min(20.0);
    let steps = r.ticks.len().max(1) as f64;
    // Finite values inside ±lim; an unknown bound (±∞) on its own line just outside.
    let span = 1.3 * lim;
    let at = |t: f64, v: f64| {
        let v = if v.is_finite() {
            v.clamp(-lim, lim)
        } else {
            1.2 * lim * v.signum()
        };
        (
            left + t / steps * pw,
            top + (1.0 - (v + span) / (2.0 * span)) * ph,
        )
    };
    let mut svg = Svg::new(w, h);
    svg.text(
        (left, 20.0),
        &format!(
            "{name}, {}, start {}: the online monitor's bounds on ρ(·, 0) after each tick",
            title(r),
            r.start_index
        ),
        "start",
    );
    svg.rect((left, top, pw, ph), "white", "#444");
    svg.line(&[at(0.0, 0.0), at(steps, 0.0)], "#999", true);
    for v in [-lim, 0.0, lim] {
        let p = at(0.0, v);
        svg.text((p.0 - 6.0, p.1 + 4.0), &format!("{v:.2}"), "end");
    }
    for (v, label) in [(f64::INFINITY, "+∞"), (f64::NEG_INFINITY, "−∞")] {
        let p = at(0.0, v);
        svg.text((p.0 - 6.0, p.1 + 4.0), label, "end");
    }
    let series = |pick: &dyn Fn(&pastel_rt::shield::Tick) -> Option<f64>| {
        r.ticks
            .iter()
            .enumerate()
            .filter_map(|(t, tick)| pick(tick).map(|v| at(t as f64, v)))
            .collect::<Vec<_>>()
    };
    type Pick = fn(&pastel_rt::shield::Tick) -> Option<f64>;
    let lines: [(&str, &str, bool, Pick); 4] = [
        ("mission, lower", "#1f5fbf", false, |t| {
            t.mission.map(|b| b.lo)
        }),
        ("mission, upper", "#1f5fbf", true, |t| {
            t.mission.map(|b| b.hi)
        }),
        ("invariants, lower", "#c0392b", false, |t| {
            t.safety.map(|b| b.lo)
        }),
        ("invariants, upper", "#c0392b", true, |t| {
            t.safety.map(|b| b.hi)
        }),
    ];
    for (i, (label, color, dash, pick)) in lines.iter().enumerate() {
        svg.line(&series(pick), color, *dash);
        let y = h - 28.0 + 14.0 * (i / 2) as f64;
        let x = left + 170.0 * (i % 2) as f64;
        svg.line(&[(x, y - 4.0), (x + 24.0, y - 4.0)], color, *dash);
        svg.text((x + 30.0, y), label, "start");
    }
    for (t, tick) in r.ticks.iter().enumerate() {
        if tick.intervention.is_some() {
            svg.circle(at(t as f64, 0.0), 3.5, "#e07b00");
        }
    }
    svg.circle((left + 366.0, h - 32.0), 3.5, "#e07b00");
    svg.text((left + 376.0, h - 28.0), "the shield intervened", "start");
    svg.text((left + 360.0, h - 14.0), "±∞: not yet determined", "start");
    for t in ticks(0.0, steps) {
        let p = at(t, -span);
        svg.line(&[p, (p.0, p.1 + 4.0)], "#444", false);
        svg.text((p.0, p.1 + 16.0), &format!("{t}"), "middle");
    }
    svg.text((left + pw + 6.0, top + ph + 16.0), "tick", "start");
    svg.text((left - 48.0, top + ph / 2.0 + 4.0), "ρ", "middle");
    svg.save(path)
}

/// What a token is, for the attention picture.
#[derive(Clone, Copy, PartialEq, Eq)]
pub enum Kind {
    Spec,
    State,
    Action,
}

/// A heatmap of one rollout's last-block self-attention (row: the token that looks, column:
/// the token it looks at, causal), spec-token columns marked; returns the mean weight the
/// state tokens put on spec tokens, and the share spec tokens have of their visible past.
pub fn attention(
    path: &Path,
    title: &str,
    kinds: &[Kind],
    rows: &[Vec<f32>],
) -> std::io::Result<(f64, f64)> {
    let n = kinds.len();
    let cell = 5.0;
    let (left, top) = (50.0, 50.0);
    let side = cell * n as f64;
    let mut svg = Svg::new((left + side + 30.0).max(640.0), top + side + 60.0);
    svg.text((left, 20.0), title, "start");
    svg.text(
        (left, 36.0),
        "last block's self-attention, heads averaged (√weight); red ticks: spec tokens",
        "start",
    );
    for (k, kind) in kinds.iter().enumerate() {
        if *kind == Kind::Spec {
            let x = left + k as f64 * cell;
            svg.rect((x, top - 6.0, cell, 4.0), "#c0392b", "none");
            svg.rect(
                (left - 6.0, top + k as f64 * cell, 4.0, cell),
                "#c0392b",
                "none",
            );
        }
    }
    svg.rect((left, top, side, side), "#f8f8f8", "#444");
    let (mut on_spec, mut share, mut states) = (0.0, 0.0, 0);
    for (q, row) in rows.iter().enumerate() {
        for (k, &w) in row.iter().enumerate() {
            let v = f64::from(w).clamp(0.0, 1.0).sqrt();
            if v < 0.02 {
                continue;
            }
            let shade = (255.0 * (1.0 - v)).round() as u8;
            let fill = format!("rgb({shade},{shade},255)");
            svg.rect(
                (left + k as f64 * cell, top + q as f64 * cell, cell, cell),
                &fill,
                "none",
            );
        }
        if kinds[q] == Kind::State {
            let spec: f64 = row
                .iter()
                .zip(kinds)
                .filter(|(_, k)| **k == Kind::Spec)
                .map(|(w, _)| f64::from(*w))
                .sum();
            let visible = kinds[..=q].iter().filter(|k| **k == Kind::Spec).count();
            on_spec += spec;
            share += visible as f64 / (q + 1) as f64;
            states += 1;
        }
    }
    let (on_spec, share) = (on_spec / states.max(1) as f64, share / states.max(1) as f64);
    svg.text(
        (left, top + side + 20.0),
        &format!(
            "state tokens put {:.0} % of their attention on spec tokens (spec tokens are {:.0} % \
             of what they see)",
            100.0 * on_spec,
            100.0 * share
        ),
        "start",
    );
    svg.text((left + side, top + side + 36.0), "key position →", "end");
    svg.save(path)?;
    Ok((on_spec, share))
}
