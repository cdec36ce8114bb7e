//! The picture of the sweep's search (`tandem render --cspace`): the free orientations F(s)
//! along a deviation as an s–θ image, the sweep's outer reachable set over it, and the plan —
//! the one figure that shows at a glance why a deviation has no backup path (the reachable
//! band runs into blocked orientations) or where the plan squeezes through.
//!
//! Colours per (level, orientation bin), from the prepared map's masks of the cell the human
//! stands in: dark = certainly blocked (the proof's ground), amber = the band (neither
//! certainly free nor certainly blocked at the cells' resolution), white = certainly free,
//! green tint = certainly clear by the safety margin. The reachable set is drawn as a blue
//! veil; the plan as a red line.

use crate::render::RenderError;
use std::fmt::Write;
use tandem_core::collision::{CheckerOptions, CollisionChecker};
use tandem_core::deviation::Deviation;
use tandem_core::map::Map;
use tandem_core::planner::{OuterLevel, Sweep, SweepOptions};
use tandem_core::prepared::{BIN_WIDTH, BINS, BinMask, PrepareOptions, PreparedMap, bin_of};
use tandem_core::record::PlanRecord;

const WIDTH: f64 = 900.0;
const BIN_PX: f64 = 2.0;
const LEFT: f64 = 60.0;
const TOP: f64 = 50.0;
const BOTTOM: f64 = 45.0;

/// The s–θ picture of `record`'s deviation on `map` (SVG).
///
/// # Errors
/// [`RenderError::Plan`] when the record holds no valid deviation or its footprint is invalid.
pub fn cspace_svg(record: &PlanRecord, map: &Map, margin: f64) -> Result<String, RenderError> {
    let deviation = Deviation::from_pairs(record.theta0, &record.human_path)
        .map_err(|e| RenderError::Plan(format!("the plan's deviation is invalid: {e}")))?;
    let checker = CollisionChecker::new(map, &record.system, &CheckerOptions { safety_margin: margin })
        .map_err(|e| RenderError::Plan(e.to_string()))?;
    let prepared = PreparedMap::new(&checker, PrepareOptions::default());
    let sweep =
        Sweep::new(&checker, &prepared, SweepOptions::default()).map_err(|e| RenderError::Plan(e.to_string()))?;
    let levels = sweep.outer_trace(&deviation);
    let length = deviation.path().length();
    Ok(draw(record, &levels, length))
}

fn draw(record: &PlanRecord, levels: &[OuterLevel], length: f64) -> String {
    let height = BINS as f64 * BIN_PX;
    let (w, h) = (LEFT + WIDTH + 20.0, TOP + height + BOTTOM);
    let x = |s: f64| LEFT + s / length.max(1e-9) * WIDTH;
    let y_bin = |b: usize| TOP + (BINS - 1 - b) as f64 * BIN_PX;
    let mut svg = String::new();
    let _ = writeln!(
        svg,
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h}" viewBox="0 0 {w} {h}" font-family="sans-serif" font-size="12">"#
    );
    let _ = writeln!(svg, r#"<rect width="100%" height="100%" fill="white"/>"#);
    let title = format!(
        "free orientations along the deviation: {}{}{}",
        record.status,
        record.reason.as_deref().map_or(String::new(), |r| format!(" ({r})")),
        record.reach_s.map_or(String::new(), |r| format!(", reach {r:.2} m"))
    );
    let _ = writeln!(svg, r#"<text x="{LEFT}" y="20" font-size="14">{}</text>"#, xml(&title));
    let _ = writeln!(
        svg,
        r##"<text x="{LEFT}" y="38" fill="#555">dark: blocked · amber: band · white: free · green: free by the margin · blue veil: reachable (outer) · red: the plan</text>"##
    );
    for (i, level) in levels.iter().enumerate() {
        let s1 = levels.get(i + 1).map_or(length, |n| n.s);
        let (x0, x1) = (x(level.s), x(s1).max(x(level.s) + 0.5));
        column(&mut svg, x0, x1 - x0, &y_bin, |b| class_colour(&level.cell, b));
        column(&mut svg, x0, x1 - x0, &y_bin, |b| has(level.reach, b).then_some("#1f77b4\" fill-opacity=\"0.35"));
    }
    plan_line(&mut svg, record, &x, &y_bin);
    axes(&mut svg, length, &x, height);
    svg.push_str("</svg>\n");
    svg
}

/// One level's column: vertical runs of equal colour as one rectangle each.
fn column(
    svg: &mut String,
    x: f64,
    width: f64,
    y_bin: &dyn Fn(usize) -> f64,
    colour: impl Fn(usize) -> Option<&'static str>,
) {
    let mut b = 0;
    while b < BINS {
        let c = colour(b);
        let mut end = b + 1;
        while end < BINS && colour(end) == c {
            end += 1;
        }
        if let Some(fill) = c {
            let top = y_bin(end - 1);
            let _ = writeln!(
                svg,
                r#"<rect x="{x:.1}" y="{top:.1}" width="{width:.2}" height="{:.1}" fill="{fill}"/>"#,
                (end - b) as f64 * BIN_PX
            );
        }
        b = end;
    }
}

fn class_colour(cell: &tandem_core::prepared::CellMasks, b: usize) -> Option<&'static str> {
    Some(if !has(cell.maybe_free, b) {
        "#3a3a3a"
    } else if !has(cell.free, b) {
        "#f3b94d"
    } else if has(cell.free_margin, b) {
        "#e3f4e6"
    } else {
        "#ffffff"
    })
}

/// The plan's θ(s), wrapped into the picture's [−π, π) and broken where it wraps.
fn plan_line(svg: &mut String, record: &PlanRecord, x: &dyn Fn(f64) -> f64, y_bin: &dyn Fn(usize) -> f64) {
    if record.waypoints.len() < 2 {
        return;
    }
    let y = |theta: f64| {
        let (b, offset) = bin_of(theta);
        y_bin(b) + BIN_PX * 0.5 - offset / BIN_WIDTH * BIN_PX
    };
    let mut pts: Vec<(f64, f64)> = Vec::new();
    for w in record.waypoints.windows(2) {
        let n = ((w[1][0] - w[0][0]) / 0.02).ceil().max(1.0) as usize;
        for k in 0..=n {
            let t = k as f64 / n as f64;
            pts.push((w[0][0] + t * (w[1][0] - w[0][0]), w[0][1] + t * (w[1][1] - w[0][1])));
        }
    }
    let mut run = String::new();
    let mut last: Option<f64> = None;
    for (s, theta) in pts {
        let yy = y(theta);
        if last.is_some_and(|l| (l - yy).abs() > 0.5 * BINS as f64 * BIN_PX) {
            polyline(svg, &run);
            run.clear();
        }
        let _ = write!(run, "{:.1},{:.1} ", x(s), yy);
        last = Some(yy);
    }
    polyline(svg, &run);
}

fn polyline(svg: &mut String, points: &str) {
    if !points.is_empty() {
        let _ = writeln!(svg, r##"<polyline points="{points}" fill="none" stroke="#d62728" stroke-width="2"/>"##);
    }
}

fn axes(svg: &mut String, length: f64, x: &dyn Fn(f64) -> f64, height: f64) {
    let bottom = TOP + height;
    let _ =
        writeln!(svg, r##"<rect x="{LEFT}" y="{TOP}" width="{WIDTH}" height="{height}" fill="none" stroke="#222"/>"##);
    let step = if length > 4.0 { 1.0 } else { 0.5 };
    let mut s = 0.0;
    while s <= length + 1e-9 {
        let xx = x(s);
        let _ = writeln!(
            svg,
            r##"<line x1="{xx:.1}" y1="{bottom}" x2="{xx:.1}" y2="{:.1}" stroke="#222"/>"##,
            bottom + 5.0
        );
        let _ = writeln!(svg, r#"<text x="{xx:.1}" y="{:.1}" text-anchor="middle">{s}</text>"#, bottom + 18.0);
        s += step;
    }
    let _ = writeln!(
        svg,
        r#"<text x="{:.1}" y="{:.1}" text-anchor="middle">s (m)</text>"#,
        LEFT + WIDTH / 2.0,
        bottom + 36.0
    );
    for (label, frac) in [("−π", 0.0), ("−π/2", 0.25), ("0", 0.5), ("π/2", 0.75), ("π", 1.0)] {
        let yy = bottom - frac * height;
        let _ = writeln!(svg, r#"<text x="{:.1}" y="{:.1}" text-anchor="end">{label}</text>"#, LEFT - 6.0, yy + 4.0);
    }
    let _ = writeln!(
        svg,
        r#"<text x="14" y="{:.1}" transform="rotate(-90 14 {:.1})" text-anchor="middle">θ (rad)</text>"#,
        TOP + height / 2.0,
        TOP + height / 2.0
    );
}

fn has(m: BinMask, b: usize) -> bool {
    m[b / 64] >> (b % 64) & 1 == 1
}

fn xml(s: &str) -> String {
    s.replace('&', "&amp;").replace('<', "&lt;").replace('>', "&gt;")
}
