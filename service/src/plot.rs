//! The paper's Fig. 2 as SVG: deviation length against time to a valid plan (log scale,
//! median with interquartile bars) for plain and guided RRT, and a second panel with the
//! success rate; and a training run's learning curves. Drawn by hand as SVG; their PNGs take
//! their text from the compiled-in font ([`crate::render::rasterize`]).

use crate::eval::{Comparison, PlannerStats};
use std::fmt::Write;
use tandem_models::EpochReport;

const PANEL_W: f64 = 470.0;
const PANEL_H: f64 = 330.0;
const MARGIN_L: f64 = 70.0;
const MARGIN_T: f64 = 60.0;
const MARGIN_B: f64 = 55.0;
const GAP: f64 = 90.0;

/// Planner series: name in the legend, colour, how to read it, and a small x offset so
/// that the bars do not overlap.
type Series = (&'static str, &'static str, fn(&Comparison) -> &PlannerStats, f64);
const SERIES: [Series; 4] = [
    ("plain RRT", "#d62728", |c| &c.rrt, -0.08),
    ("guided RRT (GuidanceNet)", "#1f77b4", |c| &c.guided, 0.0),
    ("guided RRT (the paper's network)", "#9467bd", |c| &c.guided_paper, 0.04),
    ("sweep (prepared map)", "#2ca02c", |c| &c.sweep, 0.08),
];

/// The series that have runs in `rows` (the sweep only where it was evaluated).
fn present(rows: &[&Comparison]) -> impl Iterator<Item = &'static Series> {
    let rows: Vec<&Comparison> = rows.to_vec();
    SERIES.iter().filter(move |s| rows.iter().any(|c| (s.2)(c).runs > 0))
}

/// The figure for the per-length comparisons (the all-lengths entry is ignored).
pub fn fig2_svg(comparisons: &[Comparison], title: &str, subtitle: &str) -> String {
    let rows: Vec<&Comparison> = comparisons.iter().filter(|c| c.length.is_some()).collect();
    let mut svg = two_panel_header(title, subtitle);
    let lengths: Vec<f64> = rows.iter().filter_map(|c| c.length).map(f64::from).collect();
    let (x_min, x_max) = match (lengths.first(), lengths.last()) {
        (Some(&a), Some(&b)) => (a - 0.5, b + 0.5),
        _ => (1.5, 6.5),
    };
    time_panel(&mut svg, &rows, MARGIN_L, (x_min, x_max));
    success_panel(&mut svg, &rows, MARGIN_L + PANEL_W + GAP, (x_min, x_max));
    svg.push_str("</svg>\n");
    svg
}

/// The opening of a two-panel figure: the SVG element, a white page, title and subtitle.
fn two_panel_header(title: &str, subtitle: &str) -> String {
    let width = MARGIN_L + PANEL_W + GAP + PANEL_W + 30.0;
    let height = MARGIN_T + PANEL_H + MARGIN_B + 20.0;
    let mut svg = String::new();
    let _ = writeln!(
        svg,
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{width}" height="{height}" viewBox="0 0 {width} {height}" font-family="sans-serif" font-size="13">"#
    );
    let _ = writeln!(svg, r#"<rect width="100%" height="100%" fill="white"/>"#);
    let _ =
        writeln!(svg, r#"<text x="{}" y="22" font-size="16" text-anchor="middle">{}</text>"#, width / 2.0, xml(title));
    let _ = writeln!(
        svg,
        r##"<text x="{}" y="42" fill="#555" text-anchor="middle">{}</text>"##,
        width / 2.0,
        xml(subtitle)
    );
    svg
}

fn time_panel(svg: &mut String, rows: &[&Comparison], left: f64, (x_min, x_max): (f64, f64)) {
    let values: Vec<f64> = rows
        .iter()
        .flat_map(|c| present(rows).filter_map(move |s| (s.2)(c).time_ms))
        .flat_map(|q| [q.q1, q.q3, q.median])
        .filter(|v| *v > 0.0)
        .collect();
    let lo = values.iter().copied().fold(f64::INFINITY, f64::min);
    let hi = values.iter().copied().fold(0.0, f64::max);
    let (d_lo, d_hi) = if values.is_empty() {
        (-1.0, 2.0)
    } else {
        (lo.log10().floor(), hi.log10().ceil().max(lo.log10().floor() + 1.0))
    };
    let x = |v: f64| left + (v - x_min) / (x_max - x_min) * PANEL_W;
    let y = |v: f64| MARGIN_T + PANEL_H - (v.max(1e-9).log10() - d_lo) / (d_hi - d_lo) * PANEL_H;
    frame(svg, left, "deviation length (m)", "time to a valid plan (ms, log scale)");
    for d in (d_lo as i32)..=(d_hi as i32) {
        let v = 10f64.powi(d);
        let yy = y(v);
        let _ = writeln!(
            svg,
            r##"<line x1="{left}" y1="{yy:.1}" x2="{:.1}" y2="{yy:.1}" stroke="#ddd"/>"##,
            left + PANEL_W
        );
        let _ = writeln!(
            svg,
            r#"<text x="{:.1}" y="{:.1}" text-anchor="end">{}</text>"#,
            left - 6.0,
            yy + 4.0,
            tick_label(v)
        );
    }
    x_ticks(svg, rows, &x);
    for &(_, color, get, dx) in present(rows) {
        let pts: Vec<(f64, f64)> = rows
            .iter()
            .filter_map(|c| {
                let q = get(c).time_ms?;
                let xx = x(f64::from(c.length?) + dx);
                let _ = writeln!(
                    svg,
                    r#"<line x1="{xx:.1}" y1="{:.1}" x2="{xx:.1}" y2="{:.1}" stroke="{color}" stroke-width="2"/>"#,
                    y(q.q1),
                    y(q.q3)
                );
                Some((xx, y(q.median)))
            })
            .collect();
        series(svg, &pts, color);
    }
    legend(svg, rows, left + 12.0, MARGIN_T + 14.0);
    let _ = writeln!(
        svg,
        r##"<text x="{:.1}" y="{:.1}" fill="#555" font-size="11">bars: interquartile range; no plan within the budget counts as the budget</text>"##,
        left + 12.0,
        MARGIN_T + PANEL_H - 8.0
    );
}

fn success_panel(svg: &mut String, rows: &[&Comparison], left: f64, (x_min, x_max): (f64, f64)) {
    let x = |v: f64| left + (v - x_min) / (x_max - x_min) * PANEL_W;
    // 0..105 %, so that a 100 % line stays off the frame.
    let y = |v: f64| MARGIN_T + PANEL_H - v / 1.05 * PANEL_H;
    frame(svg, left, "deviation length (m)", "success rate within the budget");
    for k in 0..=5 {
        let v = f64::from(k) * 0.2;
        let yy = y(v);
        let _ = writeln!(
            svg,
            r##"<line x1="{left}" y1="{yy:.1}" x2="{:.1}" y2="{yy:.1}" stroke="#ddd"/>"##,
            left + PANEL_W
        );
        let _ = writeln!(
            svg,
            r#"<text x="{:.1}" y="{:.1}" text-anchor="end">{:.0} %</text>"#,
            left - 6.0,
            yy + 4.0,
            v * 100.0
        );
    }
    x_ticks(svg, rows, &x);
    for &(_, color, get, dx) in present(rows) {
        let pts: Vec<(f64, f64)> =
            rows.iter().filter_map(|c| Some((x(f64::from(c.length?) + dx), y(get(c).success_rate)))).collect();
        series(svg, &pts, color);
    }
}

fn frame(svg: &mut String, left: f64, x_label: &str, y_label: &str) {
    let _ = writeln!(
        svg,
        r#"<rect x="{left}" y="{MARGIN_T}" width="{PANEL_W}" height="{PANEL_H}" fill="none" stroke="black"/>"#
    );
    let _ = writeln!(
        svg,
        r#"<text x="{:.1}" y="{:.1}" text-anchor="middle">{}</text>"#,
        left + PANEL_W / 2.0,
        MARGIN_T + PANEL_H + 40.0,
        xml(x_label)
    );
    let (yx, yy) = (left - 48.0, MARGIN_T + PANEL_H / 2.0);
    let _ = writeln!(
        svg,
        r#"<text x="{yx:.1}" y="{yy:.1}" text-anchor="middle" transform="rotate(-90 {yx:.1} {yy:.1})">{}</text>"#,
        xml(y_label)
    );
}

fn x_ticks(svg: &mut String, rows: &[&Comparison], x: &dyn Fn(f64) -> f64) {
    for c in rows {
        let Some(l) = c.length else { continue };
        let xx = x(f64::from(l));
        let _ =
            writeln!(svg, r#"<text x="{xx:.1}" y="{:.1}" text-anchor="middle">{l}</text>"#, MARGIN_T + PANEL_H + 18.0);
    }
}

fn series(svg: &mut String, pts: &[(f64, f64)], color: &str) {
    if pts.len() >= 2 {
        let line: Vec<String> = pts.iter().map(|(a, b)| format!("{a:.1},{b:.1}")).collect();
        let _ =
            writeln!(svg, r#"<polyline points="{}" fill="none" stroke="{color}" stroke-width="2"/>"#, line.join(" "));
    }
    for (a, b) in pts {
        let _ = writeln!(svg, r#"<circle cx="{a:.1}" cy="{b:.1}" r="4" fill="{color}"/>"#);
    }
}

fn legend(svg: &mut String, rows: &[&Comparison], x: f64, y: f64) {
    let entries: Vec<(&str, &str)> = present(rows).map(|(name, color, _, _)| (*name, *color)).collect();
    legend_entries(svg, &entries, x, y);
}

fn legend_entries(svg: &mut String, entries: &[(&str, &str)], x: f64, y: f64) {
    for (k, (name, color)) in entries.iter().enumerate() {
        let yy = y + k as f64 * 18.0;
        let _ = writeln!(
            svg,
            r#"<line x1="{x:.1}" y1="{yy:.1}" x2="{:.1}" y2="{yy:.1}" stroke="{color}" stroke-width="3"/>"#,
            x + 22.0
        );
        let _ = writeln!(svg, r#"<text x="{:.1}" y="{:.1}">{}</text>"#, x + 28.0, yy + 4.0, xml(name));
    }
}

/// (epoch, first curve's value, second curve's value) of one learning-curve panel.
type EpochPoint = (f64, Option<f64>, Option<f64>);
/// A learning-curve panel: left edge, y label, points, and the two curves' (name, colour).
type Panel<'a> = (f64, &'a str, &'a [EpochPoint], [(&'a str, &'a str); 2]);

/// A training run's learning curves: training and validation loss (left) and the validation
/// angular error (right) against the epoch, the kept epoch marked.
pub fn learning_curves_svg(history: &[EpochReport], title: &str, subtitle: &str) -> String {
    let mut svg = two_panel_header(title, subtitle);
    let epochs = history.len().max(1) as f64;
    let best = history.iter().filter(|r| r.is_best).map(|r| r.epoch).next_back();
    let loss: Vec<EpochPoint> = history.iter().map(|r| (r.epoch as f64, Some(r.train_loss), r.val_loss)).collect();
    let error: Vec<EpochPoint> = history.iter().map(|r| (r.epoch as f64, r.val_error_deg, None)).collect();
    let panels: [Panel<'_>; 2] = [
        (MARGIN_L, "loss (MSE of cos, sin)", &loss, [("training", "#d62728"), ("validation", "#1f77b4")]),
        (MARGIN_L + PANEL_W + GAP, "validation angular error (°)", &error, [("validation", "#1f77b4"), ("", "")]),
    ];
    for (left, y_label, rows, names) in panels {
        let values: Vec<f64> = rows.iter().flat_map(|(_, a, b)| [*a, *b]).flatten().filter(|v| v.is_finite()).collect();
        let hi = values.iter().copied().fold(0.0, f64::max).max(1e-9) * 1.05;
        let x = |e: f64| left + (e - 0.5) / epochs * PANEL_W;
        let y = |v: f64| MARGIN_T + PANEL_H - (v / hi) * PANEL_H;
        frame(&mut svg, left, "epoch", y_label);
        for k in 0..=4 {
            let v = hi * f64::from(k) / 4.0;
            let yy = y(v);
            let _ = writeln!(
                svg,
                r##"<line x1="{left}" y1="{yy:.1}" x2="{:.1}" y2="{yy:.1}" stroke="#ddd"/>"##,
                left + PANEL_W
            );
            let _ = writeln!(
                svg,
                r#"<text x="{:.1}" y="{:.1}" text-anchor="end">{}</text>"#,
                left - 6.0,
                yy + 4.0,
                if hi >= 1.0 { format!("{v:.1}") } else { format!("{v:.3}") }
            );
        }
        let step = (history.len() / 10).max(1);
        for r in history.iter().filter(|r| r.epoch % step == 0 || r.epoch == 1) {
            let _ = writeln!(
                svg,
                r#"<text x="{:.1}" y="{:.1}" text-anchor="middle">{}</text>"#,
                x(r.epoch as f64),
                MARGIN_T + PANEL_H + 18.0,
                r.epoch
            );
        }
        if let Some(b) = best {
            let xx = x(b as f64);
            let _ = writeln!(
                svg,
                r##"<line x1="{xx:.1}" y1="{MARGIN_T}" x2="{xx:.1}" y2="{:.1}" stroke="#999" stroke-dasharray="4 3"/>"##,
                MARGIN_T + PANEL_H
            );
            let _ = writeln!(
                svg,
                r##"<text x="{:.1}" y="{:.1}" fill="#555" font-size="11" text-anchor="end">kept: epoch {b}</text>"##,
                xx - 4.0,
                MARGIN_T + PANEL_H - 8.0
            );
        }
        let first: Vec<(f64, f64)> = rows.iter().filter_map(|(e, a, _)| Some((x(*e), y((*a)?)))).collect();
        let second: Vec<(f64, f64)> = rows.iter().filter_map(|(e, _, b)| Some((x(*e), y((*b)?)))).collect();
        series(&mut svg, &first, names[0].1);
        series(&mut svg, &second, names[1].1);
        let shown: Vec<(&str, &str)> = names.into_iter().filter(|(n, _)| !n.is_empty()).collect();
        legend_entries(&mut svg, &shown, left + PANEL_W - 130.0, MARGIN_T + 14.0);
    }
    svg.push_str("</svg>\n");
    svg
}

fn tick_label(v: f64) -> String {
    if v >= 1.0 { format!("{v:.0}") } else { format!("{v}") }
}

fn xml(s: &str) -> String {
    s.replace('&', "&amp;").replace('<', "&lt;").replace('>', "&gt;")
}
