//! The learning curves of a run: closed-loop satisfaction of each spec (or task family) per
//! evaluated epoch, read from the run's `log.csv` and drawn as `curves.svg` beside it.
//!
//! Plain SVG text, written by hand (axes, polylines, a legend): a few dozen elements, no font
//! library. Families held out of the data are drawn dashed.

use std::fmt::Write as _;
use std::path::Path;

use crate::Error;

const WIDTH: f64 = 640.0;
const HEIGHT: f64 = 360.0;
const LEFT: f64 = 56.0;
const RIGHT: f64 = 190.0;
const TOP: f64 = 28.0;
const BOTTOM: f64 = 44.0;

/// Ten colours that stay apart (Tableau's).
const COLOURS: [&str; 10] = [
    "#4e79a7", "#f28e2b", "#e15759", "#76b7b2", "#59a14f", "#edc948", "#b07aa1", "#ff9da7",
    "#9c755f", "#bab0ac",
];

/// One curve: a name and its (epoch, satisfaction) points.
#[derive(Clone, Debug, PartialEq)]
pub struct Curve {
    /// The spec or family (`sat_NAME` in the log).
    pub name: String,
    /// Evaluated epochs and their satisfaction in [0, 1].
    pub points: Vec<(f64, f64)>,
}

/// The satisfaction curves in a `log.csv` text, one per `sat_NAME` column (not `sat_mean`), in
/// column order; rows without an evaluation are skipped.
pub fn parse(log: &str) -> Vec<Curve> {
    let mut lines = log.lines();
    let Some(header) = lines.next() else {
        return Vec::new();
    };
    let columns: Vec<&str> = header.split(',').collect();
    let epoch = columns.iter().position(|c| *c == "epoch");
    let wanted: Vec<(usize, &str)> = columns
        .iter()
        .enumerate()
        .filter_map(|(i, c)| c.strip_prefix("sat_").map(|n| (i, n)))
        .filter(|(_, n)| *n != "mean")
        .collect();
    let mut curves: Vec<Curve> = wanted
        .iter()
        .map(|(_, n)| Curve {
            name: (*n).to_owned(),
            points: Vec::new(),
        })
        .collect();
    for line in lines {
        let cells: Vec<&str> = line.split(',').collect();
        let Some(x) = epoch
            .and_then(|e| cells.get(e))
            .and_then(|c| c.parse::<f64>().ok())
        else {
            continue;
        };
        for (curve, (i, _)) in curves.iter_mut().zip(&wanted) {
            if let Some(y) = cells.get(*i).and_then(|c| c.parse::<f64>().ok())
                && y.is_finite()
            {
                curve.points.push((x, y.clamp(0.0, 1.0)));
            }
        }
    }
    curves
}

/// `curves` as an SVG document; names in `dashed` (held-out families) are drawn dashed.
pub fn svg(curves: &[Curve], dashed: &[String], title: &str) -> String {
    let last = curves
        .iter()
        .flat_map(|c| c.points.iter().map(|p| p.0))
        .fold(1.0_f64, f64::max);
    let (w, h) = (WIDTH - LEFT - RIGHT, HEIGHT - TOP - BOTTOM);
    let x = |e: f64| LEFT + w * e / last;
    let y = |s: f64| TOP + h * (1.0 - s);
    let mut s = String::new();
    let _ = write!(
        s,
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{WIDTH}" height="{HEIGHT}" viewBox="0 0 {WIDTH} {HEIGHT}" font-family="sans-serif" font-size="12"><rect width="{WIDTH}" height="{HEIGHT}" fill="white"/>"#
    );
    let _ = write!(
        s,
        r#"<text x="{LEFT}" y="18" font-size="13">{}</text>"#,
        escape(title)
    );
    // Axes, grid and ticks.
    for k in 0..=4 {
        let v = f64::from(k) / 4.0;
        let _ = write!(
            s,
            r##"<line x1="{LEFT}" y1="{0:.1}" x2="{1:.1}" y2="{0:.1}" stroke="#ddd"/><text x="{2:.1}" y="{3:.1}" text-anchor="end">{4}%</text>"##,
            y(v),
            LEFT + w,
            LEFT - 6.0,
            y(v) + 4.0,
            k * 25
        );
    }
    let ticks = (last as usize).clamp(1, 10);
    for k in 0..=ticks {
        let e = last * k as f64 / ticks as f64;
        let _ = write!(
            s,
            r#"<text x="{:.1}" y="{:.1}" text-anchor="middle">{e:.0}</text>"#,
            x(e),
            TOP + h + 16.0
        );
    }
    let _ = write!(
        s,
        r##"<rect x="{LEFT}" y="{TOP}" width="{w}" height="{h}" fill="none" stroke="#444"/><text x="{:.1}" y="{:.1}" text-anchor="middle">epoch</text><text x="14" y="{:.1}" transform="rotate(-90 14 {:.1})" text-anchor="middle">closed-loop satisfaction</text>"##,
        LEFT + w / 2.0,
        HEIGHT - 8.0,
        TOP + h / 2.0,
        TOP + h / 2.0
    );
    // The curves and the legend.
    for (i, c) in curves.iter().enumerate() {
        let colour = COLOURS[i % COLOURS.len()];
        let dash = if dashed.contains(&c.name) {
            r#" stroke-dasharray="6,3""#
        } else {
            ""
        };
        let points: Vec<String> = c
            .points
            .iter()
            .map(|&(e, v)| format!("{:.1},{:.1}", x(e), y(v)))
            .collect();
        let _ = write!(
            s,
            r#"<polyline points="{}" fill="none" stroke="{colour}" stroke-width="1.8"{dash}/>"#,
            points.join(" ")
        );
        // A dot per evaluation, so that a single one shows too.
        for &(e, v) in &c.points {
            let _ = write!(
                s,
                r#"<circle cx="{:.1}" cy="{:.1}" r="2.5" fill="{colour}"/>"#,
                x(e),
                y(v)
            );
        }
        let ly = TOP + 8.0 + 18.0 * i as f64;
        let lx = LEFT + w + 14.0;
        let held = if dash.is_empty() { "" } else { " (held out)" };
        let _ = write!(
            s,
            r#"<line x1="{lx:.1}" y1="{ly:.1}" x2="{:.1}" y2="{ly:.1}" stroke="{colour}" stroke-width="2"{dash}/><text x="{:.1}" y="{:.1}">{}{held}</text>"#,
            lx + 22.0,
            lx + 28.0,
            ly + 4.0,
            escape(&c.name)
        );
    }
    s.push_str("</svg>\n");
    s
}

fn escape(text: &str) -> String {
    text.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
}

/// Draws the curves of `run/log.csv` into `run/curves.svg`.
///
/// # Errors
/// [`Error::Io`] if the log cannot be read or the picture written.
pub fn write(run: &Path, dashed: &[String], title: &str) -> Result<(), Error> {
    let log = run.join("log.csv");
    let text = std::fs::read_to_string(&log).map_err(|source| Error::Io {
        path: log.clone(),
        source,
    })?;
    let path = run.join("curves.svg");
    std::fs::write(&path, svg(&parse(&text), dashed, title))
        .map_err(|source| Error::Io { path, source })
}

#[cfg(test)]
mod tests {
    use super::*;

    const LOG: &str = "epoch,step,lr,sat_reach,rho_reach,obstacle_reach,sat_any-order,rho_any-order,obstacle_any-order,sat_mean\n\
                       1,10,1e-4,0.1000,0.2,0,0.0000,0.1,0,0.1000\n\
                       2,20,1e-4,,,,,,,\n\
                       3,30,1e-4,0.6000,0.4,0,NaN,0.1,0,0.6000\n";

    #[test]
    fn curves_are_the_sat_columns_without_the_mean_and_skip_empty_cells() {
        let curves = parse(LOG);
        let names: Vec<&str> = curves.iter().map(|c| c.name.as_str()).collect();
        assert_eq!(names, ["reach", "any-order"]);
        assert_eq!(curves[0].points, [(1.0, 0.1), (3.0, 0.6)]);
        assert_eq!(
            curves[1].points,
            [(1.0, 0.0)],
            "NaN and empty cells are skipped"
        );
        assert!(parse("").is_empty() && parse("epoch\n1\n").is_empty());
    }

    #[test]
    fn the_picture_names_every_curve_and_dashes_the_held_out_ones() {
        let svg = svg(&parse(LOG), &["any-order".into()], "run <a>");
        assert!(svg.starts_with("<svg") && svg.ends_with("</svg>\n"));
        assert!(svg.contains(">reach<") && svg.contains(">any-order (held out)<"));
        assert_eq!(
            svg.matches("stroke-dasharray").count(),
            2,
            "curve and legend"
        );
        assert!(svg.contains("run &lt;a&gt;"));
        assert_eq!(svg.matches("<circle").count(), 3, "a dot per evaluation");
        // No curves, one point: still a picture.
        assert!(svg_of_nothing().contains("</svg>"));
    }

    fn svg_of_nothing() -> String {
        svg(&[], &[], "")
    }
}
