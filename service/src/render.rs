//! Pictures of plans: the local map, the human path, the footprint along the plan and the
//! robot path, drawn once as SVG and rasterised to PNG with resvg when asked for one.

use base64::Engine;
use nalgebra::{Point2, Vector2};
use std::fmt::Write;
use std::path::Path;
use tandem_core::deviation::Deviation;
use tandem_core::map::{CellState, Map};
use tandem_core::record::PlanRecord;
use tandem_core::system::Configuration;

/// Layout of a picture.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RenderOptions {
    /// Map shown around the paths (m).
    pub margin: f64,
    /// Smallest side of a panel's map window (m).
    pub min_extent: f64,
    /// Side of one panel (px).
    pub panel_px: f64,
    /// Panels per row when a file holds several plans.
    pub columns: usize,
}

impl Default for RenderOptions {
    fn default() -> Self {
        Self { margin: 2.5, min_extent: 8.0, panel_px: 520.0, columns: 3 }
    }
}

/// Why a picture could not be made.
#[derive(Debug, thiserror::Error)]
pub enum RenderError {
    /// No plans were given.
    #[error("nothing to draw: no plans given")]
    Empty,
    /// The picture file could not be written.
    #[error("{path}: cannot write picture: {source}")]
    Io {
        /// The picture file.
        path: String,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The SVG could not be turned into a PNG.
    #[error("cannot rasterise picture: {0}")]
    Raster(String),
    /// The plan cannot be drawn (its deviation or footprint is invalid).
    #[error("cannot draw the plan: {0}")]
    Plan(String),
    /// The output file's extension is neither `.png` nor `.svg`.
    #[error("unsupported picture format `{0}` (use .png or .svg)")]
    Format(String),
}

/// Draws `plans` (each with the map it was planned on) into an SVG document.
pub fn render_svg(plans: &[(&PlanRecord, &Map)], options: &RenderOptions) -> Result<String, RenderError> {
    if plans.is_empty() {
        return Err(RenderError::Empty);
    }
    let cols = options.columns.clamp(1, plans.len());
    let rows = plans.len().div_ceil(cols);
    let title_px = 28.0;
    let (pw, ph) = (options.panel_px, options.panel_px + title_px);
    let (w, h) = (pw * cols as f64, ph * rows as f64);
    let mut svg = String::new();
    let _ = writeln!(
        svg,
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h}" viewBox="0 0 {w} {h}" font-family="DejaVu Sans, sans-serif">"#
    );
    let _ = writeln!(svg, r##"<rect width="{w}" height="{h}" fill="#ffffff"/>"##);
    for (i, (record, map)) in plans.iter().enumerate() {
        let (x, y) = ((i % cols) as f64 * pw, (i / cols) as f64 * ph);
        let _ = writeln!(svg, r#"<g transform="translate({x},{y})">"#);
        draw_panel(&mut svg, record, map, options, title_px);
        svg.push_str("</g>\n");
    }
    svg.push_str("</svg>\n");
    Ok(svg)
}

/// Writes the picture to `out`: `.svg` as is, `.png` rasterised.
pub fn write_picture(plans: &[(&PlanRecord, &Map)], options: &RenderOptions, out: &Path) -> Result<(), RenderError> {
    write_svg(&render_svg(plans, options)?, out)
}

/// Writes an SVG picture to `out`: `.svg` as is, `.png` rasterised.
pub fn write_svg(svg: &str, out: &Path) -> Result<(), RenderError> {
    let io = |source| RenderError::Io { path: out.display().to_string(), source };
    match out.extension().and_then(|e| e.to_str()).map(str::to_ascii_lowercase).as_deref() {
        Some("svg") => std::fs::write(out, svg).map_err(io),
        Some("png") => {
            let png = rasterize(svg)?;
            std::fs::write(out, png).map_err(io)
        }
        other => Err(RenderError::Format(other.unwrap_or("").to_string())),
    }
}

/// SVG → PNG bytes, with text in the compiled-in DejaVu Sans whatever fonts the machine has
/// (every family the pictures name resolves to it).
pub fn rasterize(svg: &str) -> Result<Vec<u8>, RenderError> {
    use resvg::{tiny_skia, usvg};
    let mut opt = usvg::Options::default();
    let fonts = opt.fontdb_mut();
    fonts.load_font_data(dejavu::sans::regular().to_vec());
    fonts.set_sans_serif_family("DejaVu Sans");
    fonts.set_serif_family("DejaVu Sans");
    fonts.set_monospace_family("DejaVu Sans");
    let tree = usvg::Tree::from_str(svg, &opt).map_err(|e| RenderError::Raster(e.to_string()))?;
    let size = tree.size().to_int_size();
    let mut pixmap = tiny_skia::Pixmap::new(size.width(), size.height())
        .ok_or_else(|| RenderError::Raster(format!("bad size {size:?}")))?;
    resvg::render(&tree, tiny_skia::Transform::default(), &mut pixmap.as_mut());
    pixmap.encode_png().map_err(|e| RenderError::Raster(e.to_string()))
}

/// The world rectangle a panel shows: the paths plus a margin, square.
fn panel_window(record: &PlanRecord, options: &RenderOptions) -> (Point2<f64>, f64) {
    let mut pts: Vec<[f64; 2]> = record.human_path.iter().chain(&record.robot_path).copied().collect();
    if let (Some(p0), true) = (record.human_path.first(), record.theta0.is_finite()) {
        let r = record.system.pivot_distance;
        pts.push([p0[0] + r * record.theta0.cos(), p0[1] + r * record.theta0.sin()]);
    }
    let finite: Vec<[f64; 2]> = pts.into_iter().filter(|p| p[0].is_finite() && p[1].is_finite()).collect();
    if finite.is_empty() {
        return (Point2::origin(), options.min_extent);
    }
    let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
    for p in &finite {
        for k in 0..2 {
            lo[k] = lo[k].min(p[k]);
            hi[k] = hi[k].max(p[k]);
        }
    }
    let side = ((hi[0] - lo[0]).max(hi[1] - lo[1]) + 2.0 * options.margin).max(options.min_extent);
    (Point2::new(0.5 * (lo[0] + hi[0]), 0.5 * (lo[1] + hi[1])), side)
}

fn draw_panel(svg: &mut String, record: &PlanRecord, map: &Map, options: &RenderOptions, title_px: f64) {
    let (center, side) = panel_window(record, options);
    let scale = options.panel_px / side;
    let (x0, y1) = (center.x - 0.5 * side, center.y + 0.5 * side);
    let to_px = |p: [f64; 2]| ((p[0] - x0) * scale, title_px + (y1 - p[1]) * scale);

    let time = record.stats.time_ms;
    let case = record.case.map(|c| format!("case {c} · ")).unwrap_or_default();
    let reason = record.reason.as_deref().map(|r| format!(" — {r}")).unwrap_or_default();
    let _ = writeln!(
        svg,
        r##"<text x="8" y="19" font-size="14" fill="#222">{case}{} · {} · {time:.2} ms{}</text>"##,
        record.status.name(),
        xml(record.planner.map_or("none", |p| p.name())),
        xml(&reason)
    );

    if let Some((href, window)) = map_image(map, center, side) {
        // Place the image where its cells really are (the crop snaps to the map's cells).
        let (wx, wy) = window.size_m();
        let o = window.origin();
        let (ix, iy) = to_px([o.x, o.y + wy]);
        let _ = writeln!(
            svg,
            r#"<svg x="0" y="{title_px}" width="{p}" height="{p}" viewBox="0 {title_px} {p} {p}"><image x="{ix:.2}" y="{iy:.2}" width="{iw:.2}" height="{ih:.2}" preserveAspectRatio="none" style="image-rendering:pixelated" href="data:image/png;base64,{href}"/></svg>"#,
            p = options.panel_px,
            iw = wx * scale,
            ih = wy * scale
        );
    }
    let _ = writeln!(
        svg,
        r##"<rect x="0" y="{title_px}" width="{0}" height="{0}" fill="none" stroke="#888"/>"##,
        options.panel_px
    );

    // Footprints along the plan: faint every 0.25 m of s, solid at waypoints.
    if let (true, Ok(dev)) = (record.status.is_usable(), Deviation::from_pairs(record.theta0, &record.human_path)) {
        let length = dev.path().length();
        let steps = (length / 0.25).ceil().max(1.0) as usize;
        let theta_at = |s: f64| interpolate(&record.waypoints, s);
        for i in 0..=steps {
            let s = length * i as f64 / steps as f64;
            footprint(
                svg,
                record,
                &Configuration::new(dev.path().point_at(s), theta_at(s)),
                &to_px,
                scale,
                0.18,
                "#f39c12",
            );
        }
        for w in &record.waypoints {
            footprint(svg, record, &Configuration::new(dev.path().point_at(w[0]), w[1]), &to_px, scale, 0.0, "#e67e22");
        }
    } else if let Some(p0) = record.human_path.first().filter(|_| record.theta0.is_finite()) {
        footprint(
            svg,
            record,
            &Configuration::new(Point2::new(p0[0], p0[1]), record.theta0),
            &to_px,
            scale,
            0.25,
            "#c0392b",
        );
    }
    polyline(svg, &record.robot_path, &to_px, "#d62728", 2.5);
    polyline(svg, &record.human_path, &to_px, "#1f77b4", 3.0);
    for (i, p) in record.human_path.iter().enumerate() {
        let (x, y) = to_px(*p);
        let fill = if i == 0 { "#ffffff" } else { "#1f77b4" };
        let _ = writeln!(
            svg,
            r##"<circle cx="{x:.1}" cy="{y:.1}" r="4" fill="{fill}" stroke="#1f77b4" stroke-width="2"/>"##
        );
    }
    let legend = [("#1f77b4", "human path"), ("#d62728", "robot path"), ("#e67e22", "footprint at waypoints")];
    for (i, (color, label)) in legend.iter().enumerate() {
        let y = title_px + options.panel_px - 12.0 - 16.0 * (legend.len() - 1 - i) as f64;
        let _ = writeln!(
            svg,
            r##"<rect x="8" y="{:.1}" width="12" height="4" fill="{color}"/><text x="26" y="{:.1}" font-size="11" fill="#222" stroke="#fff" stroke-width="3" paint-order="stroke">{label}</text>"##,
            y - 4.0,
            y
        );
    }
}

fn interpolate(waypoints: &[[f64; 2]], s: f64) -> f64 {
    let i = waypoints.partition_point(|w| w[0] < s);
    match (i.checked_sub(1).and_then(|j| waypoints.get(j)), waypoints.get(i)) {
        (Some(a), Some(b)) if b[0] > a[0] => a[1] + (s - a[0]) / (b[0] - a[0]) * (b[1] - a[1]),
        (_, Some(b)) => b[1],
        (Some(a), None) => a[1],
        (None, None) => 0.0,
    }
}

fn footprint(
    svg: &mut String,
    record: &PlanRecord,
    q: &Configuration,
    to_px: &dyn Fn([f64; 2]) -> (f64, f64),
    scale: f64,
    fill_opacity: f64,
    color: &str,
) {
    let sys = &record.system;
    let dir = q.heading();
    let normal = Vector2::new(-dir.y, dir.x);
    let c = q.table_center(sys);
    let (hl, hw) = (0.5 * sys.table_length, 0.5 * sys.table_width);
    let corners = [(hl, hw), (-hl, hw), (-hl, -hw), (hl, -hw)].map(|(a, b)| {
        let p = c + a * dir + b * normal;
        let (x, y) = to_px([p.x, p.y]);
        format!("{x:.1},{y:.1}")
    });
    let stroke_opacity = if fill_opacity > 0.0 { 0.35 } else { 1.0 };
    let style = format!(
        r#"fill="{color}" fill-opacity="{fill_opacity}" stroke="{color}" stroke-opacity="{stroke_opacity}" stroke-width="1.2""#
    );
    let _ = writeln!(svg, r#"<polygon points="{}" {style}/>"#, corners.join(" "));
    for (p, r) in [(q.human, sys.human_radius), (q.robot(sys), sys.robot_radius)] {
        let (x, y) = to_px([p.x, p.y]);
        let _ = writeln!(svg, r#"<circle cx="{x:.1}" cy="{y:.1}" r="{:.1}" {style}/>"#, r * scale);
    }
}

fn polyline(svg: &mut String, pts: &[[f64; 2]], to_px: &dyn Fn([f64; 2]) -> (f64, f64), color: &str, width: f64) {
    if pts.len() < 2 {
        return;
    }
    let points: Vec<String> = pts
        .iter()
        .map(|p| {
            let (x, y) = to_px(*p);
            format!("{x:.1},{y:.1}")
        })
        .collect();
    let _ = writeln!(
        svg,
        r#"<polyline points="{}" fill="none" stroke="{color}" stroke-width="{width}" stroke-linejoin="round"/>"#,
        points.join(" ")
    );
}

/// The map window as a base64 PNG (one pixel per cell; free white, occupied black, unknown
/// grey).
fn map_image(map: &Map, center: Point2<f64>, side: f64) -> Option<(String, Map)> {
    let window = map.crop(center, side + 2.0 * map.resolution()).ok()?;
    let (w, h) = (window.width() as u32, window.height() as u32);
    let img = image::GrayImage::from_fn(w, h, |x, y| {
        let state = window.cell(i64::from(x), i64::from(h - 1 - y));
        image::Luma([match state {
            CellState::Free => 255,
            CellState::Occupied => 30,
            CellState::Unknown => 190,
        }])
    });
    let mut png = Vec::new();
    img.write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png).ok()?;
    Some((base64::engine::general_purpose::STANDARD.encode(png), window))
}

fn xml(s: &str) -> String {
    s.replace('&', "&amp;").replace('<', "&lt;").replace('>', "&gt;")
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Dark pixels of a PNG with `text` drawn in `family`.
    fn ink(family: &str, text: &str) -> usize {
        let svg = format!(
            r#"<svg xmlns="http://www.w3.org/2000/svg" width="200" height="40"><text x="4" y="28" font-family="{family}" font-size="20">{text}</text></svg>"#
        );
        let png = rasterize(&svg).unwrap();
        let image = image::load_from_memory(&png).unwrap().to_rgba8();
        image.pixels().filter(|p| p.0[3] > 128).count()
    }

    #[test]
    fn text_is_drawn_with_the_compiled_in_font_whatever_the_family() {
        // The generic families the pictures name resolve to DejaVu Sans, with or without system fonts.
        for family in ["sans-serif", "serif", "monospace", "DejaVu Sans"] {
            assert!(ink(family, "s (m)") > 50, "{family}: no text drawn");
        }
        assert_eq!(ink("sans-serif", ""), 0);
    }
}
