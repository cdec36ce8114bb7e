//! Seeded office floor plans: the built-in map, so that every command runs without a file.
//!
//! A building outline holds horizontal bands — rooms, a corridor, two rows of rooms back to
//! back, a corridor, … — crossed by a vertical corridor. Every room opens onto a corridor
//! through a door 0.8–1.2 m wide; rooms hold desks, tables and cabinets; optional noise makes
//! the grid look scanned (speckles, ragged wall faces).

use super::{CellState, GridError, Map};
use nalgebra::Point2;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// The shape of a generated floor plan. All lengths in metres.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FloorPlanOptions {
    /// Size of the whole image, building plus an unknown margin around it.
    pub width: f64,
    /// The same along y (`width` is along x).
    pub height: f64,
    /// Cell side of the grid.
    pub resolution: f64,
    /// Thickness of every wall, outer and inner.
    pub wall_thickness: f64,
    /// Corridor widths are drawn from this range.
    pub corridor_width: (f64, f64),
    /// Room depths (across the band, from the corridor) are drawn from this range.
    pub room_depth: (f64, f64),
    /// Room widths (along the corridor) are drawn from this range.
    pub room_width: (f64, f64),
    /// Door widths are drawn from this range.
    pub door_width: (f64, f64),
    /// Desks, tables and cabinets in rooms, bins in corridors.
    pub furniture: bool,
    /// Scan-like noise, 0 (clean) to 1 (rough).
    pub noise: f64,
}

impl Default for FloorPlanOptions {
    fn default() -> Self {
        Self {
            width: 48.0,
            height: 40.0,
            resolution: 0.05,
            wall_thickness: 0.15,
            corridor_width: (2.0, 3.2),
            room_depth: (4.5, 7.0),
            room_width: (3.5, 7.0),
            door_width: (0.8, 1.2),
            furniture: true,
            noise: 0.0,
        }
    }
}

/// An axis-aligned rectangle in metres.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Rect {
    x0: f64,
    y0: f64,
    x1: f64,
    y1: f64,
}

impl Rect {
    fn new(x0: f64, y0: f64, x1: f64, y1: f64) -> Self {
        Self { x0, y0, x1, y1 }
    }
    fn inset(self, d: f64) -> Self {
        Self::new(self.x0 + d, self.y0 + d, self.x1 - d, self.y1 - d)
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum BandKind {
    Rooms { corridor_above: bool },
    Corridor,
}

/// Generates a floor plan; the same seed and options give the same map.
pub fn generate(seed: u64, opts: &FloorPlanOptions) -> Result<Map, GridError> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let res = opts.resolution;
    let (w, h) = ((opts.width / res).round() as usize, (opts.height / res).round() as usize);
    let mut canvas = Canvas { map: Map::filled(w, h, res, Point2::origin(), CellState::Unknown)? };
    let t = opts.wall_thickness;
    let margin = 1.0;
    let building = Rect::new(margin, margin, opts.width - margin, opts.height - margin);
    canvas.fill(building, CellState::Occupied);

    let bands = layout_bands(&mut rng, building, opts);
    let corridor_w = rng.random_range(opts.corridor_width.0..=opts.corridor_width.1);
    let vx0 = rng
        .random_range(building.x0 + 0.3 * (building.x1 - building.x0)..building.x0 + 0.6 * (building.x1 - building.x0));
    let vertical = (vx0, vx0 + corridor_w);
    let (y_lo, y_hi) = (bands.first().map_or(building.y0, |b| b.0.y0), bands.last().map_or(building.y1, |b| b.0.y1));
    // The vertical corridor spans between the outermost corridors so it links all of them.
    let corridor_span = bands
        .iter()
        .filter(|b| b.1 == BandKind::Corridor)
        .fold((y_hi, y_lo), |acc, b| (acc.0.min(b.0.y0), acc.1.max(b.0.y1)));
    let vertical_rect = Rect::new(vertical.0, corridor_span.0, vertical.1, corridor_span.1);

    let mut furniture_spots = Vec::new();
    for &(band, kind) in &bands {
        match kind {
            BandKind::Corridor => {
                canvas.fill(band.inset(t / 2.0), CellState::Free);
            }
            BandKind::Rooms { corridor_above } => {
                let crosses = vertical_rect.y0 < band.y1 && vertical_rect.y1 > band.y0;
                let spans: Vec<(f64, f64)> =
                    if crosses { vec![(band.x0, vertical.0), (vertical.1, band.x1)] } else { vec![(band.x0, band.x1)] };
                for (sx0, sx1) in spans {
                    for (rx0, rx1) in split_span(&mut rng, sx0, sx1, opts.room_width) {
                        let room = Rect::new(rx0, band.y0, rx1, band.y1);
                        let inner = room.inset(t / 2.0);
                        canvas.fill(inner, CellState::Free);
                        let mut doors = Vec::new();
                        let wall_y = if corridor_above { band.y1 } else { band.y0 };
                        if let Some(d) = door_along_x(&mut rng, inner, wall_y, t, opts) {
                            doors.push(d);
                        }
                        // Rooms beside the vertical corridor often open onto it too.
                        let touches_left = crosses && (rx1 - vertical.0).abs() < 1e-9;
                        let touches_right = crosses && (rx0 - vertical.1).abs() < 1e-9;
                        if (touches_left || touches_right) && rng.random_bool(0.5) {
                            let wall_x = if touches_left { rx1 } else { rx0 };
                            if let Some(d) = door_along_y(&mut rng, inner, wall_x, t, opts) {
                                doors.push(d);
                            }
                        }
                        for d in &doors {
                            canvas.fill(*d, CellState::Free);
                        }
                        furniture_spots.push((inner, doors));
                    }
                }
            }
        }
    }
    canvas.fill(vertical_rect.inset(t / 2.0), CellState::Free);
    // Rooms cut by the vertical corridor keep their walls facing it.
    for &(band, kind) in &bands {
        if matches!(kind, BandKind::Rooms { .. }) && vertical_rect.y0 < band.y1 && vertical_rect.y1 > band.y0 {
            let inner = band.inset(t / 2.0);
            for x in [vertical.0, vertical.1] {
                canvas.fill(Rect::new(x - t / 2.0, inner.y0, x + t / 2.0, inner.y1), CellState::Occupied);
            }
        }
    }
    // Re-open doors onto the vertical corridor that the walls above just closed.
    for (_, doors) in &furniture_spots {
        for d in doors {
            canvas.fill(*d, CellState::Free);
        }
    }

    if opts.furniture {
        for (inner, doors) in &furniture_spots {
            furnish_room(&mut canvas, &mut rng, *inner, doors);
        }
        for &(band, kind) in &bands {
            if kind == BandKind::Corridor {
                add_corridor_bins(&mut canvas, &mut rng, band.inset(t / 2.0));
            }
        }
    }
    if opts.noise > 0.0 {
        add_scan_noise(&mut canvas.map, &mut rng, opts.noise.min(1.0));
    }
    Ok(canvas.map)
}

/// Bottom-up bands: rooms, corridor, rooms, rooms, corridor, rooms, … filling the building.
fn layout_bands(rng: &mut ChaCha8Rng, b: Rect, opts: &FloorPlanOptions) -> Vec<(Rect, BandKind)> {
    let mut kinds = Vec::new();
    let mut depths = Vec::new();
    let mut y = b.y0;
    let pattern = [
        BandKind::Rooms { corridor_above: true },
        BandKind::Corridor,
        BandKind::Rooms { corridor_above: false },
        BandKind::Rooms { corridor_above: true },
    ];
    let mut i = 0;
    loop {
        let kind = pattern[i % pattern.len()];
        let depth = match kind {
            BandKind::Corridor => rng.random_range(opts.corridor_width.0..=opts.corridor_width.1),
            BandKind::Rooms { .. } => rng.random_range(opts.room_depth.0..=opts.room_depth.1),
        };
        if y + depth > b.y1 {
            break;
        }
        kinds.push(kind);
        depths.push(depth);
        y += depth;
        i += 1;
    }
    // A plan must end with rooms that face the last corridor; drop a trailing band that would
    // face nothing, then stretch the bands to fill the building.
    while let Some(BandKind::Rooms { corridor_above: true }) = kinds.last() {
        kinds.pop();
        depths.pop();
    }
    if kinds.last() == Some(&BandKind::Corridor) {
        kinds.push(BandKind::Rooms { corridor_above: false });
        depths.push(opts.room_depth.0);
    }
    let total: f64 = depths.iter().sum();
    let scale = if total > 0.0 { (b.y1 - b.y0) / total } else { 1.0 };
    let mut out = Vec::new();
    let mut y = b.y0;
    for (kind, depth) in kinds.into_iter().zip(depths) {
        // Corridors keep their width; only rooms stretch.
        let d = if kind == BandKind::Corridor { depth } else { depth * scale };
        out.push((Rect::new(b.x0, y, b.x1, y + d), kind));
        y += d;
    }
    // Any rounding remainder goes to the last band.
    if let Some(last) = out.last_mut() {
        last.0.y1 = b.y1;
    }
    out
}

/// Splits `[x0, x1]` into room widths drawn from `range`.
fn split_span(rng: &mut ChaCha8Rng, x0: f64, x1: f64, range: (f64, f64)) -> Vec<(f64, f64)> {
    let mut cuts = vec![x0];
    let mut x = x0;
    while x1 - x > range.1 {
        x += rng.random_range(range.0..=range.1);
        if x1 - x < range.0 {
            break;
        }
        cuts.push(x);
    }
    cuts.push(x1);
    cuts.windows(2).map(|c| (c[0], c[1])).collect()
}

fn door_along_x(rng: &mut ChaCha8Rng, inner: Rect, wall_y: f64, t: f64, o: &FloorPlanOptions) -> Option<Rect> {
    let width = rng.random_range(o.door_width.0..=o.door_width.1);
    let (lo, hi) = (inner.x0 + 0.3, inner.x1 - 0.3 - width);
    (hi > lo).then(|| {
        let x = rng.random_range(lo..=hi);
        Rect::new(x, wall_y - t, x + width, wall_y + t)
    })
}

fn door_along_y(rng: &mut ChaCha8Rng, inner: Rect, wall_x: f64, t: f64, o: &FloorPlanOptions) -> Option<Rect> {
    let width = rng.random_range(o.door_width.0..=o.door_width.1);
    let (lo, hi) = (inner.y0 + 0.3, inner.y1 - 0.3 - width);
    (hi > lo).then(|| {
        let y = rng.random_range(lo..=hi);
        Rect::new(wall_x - t, y, wall_x + t, y + width)
    })
}

/// Desks against the walls, sometimes a meeting table, a cabinet; never in front of a door.
fn furnish_room(canvas: &mut Canvas, rng: &mut ChaCha8Rng, inner: Rect, doors: &[Rect]) {
    let keep_clear = |r: Rect| {
        doors.iter().all(|d| {
            let (cx, cy) = ((d.x0 + d.x1) / 2.0, (d.y0 + d.y1) / 2.0);
            let dx = (cx - r.x0.max(cx.min(r.x1))).abs();
            let dy = (cy - r.y0.max(cy.min(r.y1))).abs();
            dx.hypot(dy) > 1.4
        })
    };
    let n = rng.random_range(0..=3);
    for _ in 0..n {
        let (long, short) = (rng.random_range(1.2..=1.8), rng.random_range(0.6..=0.8));
        let piece = match rng.random_range(0..4) {
            0 => {
                let x = rng.random_range(inner.x0..=(inner.x1 - long).max(inner.x0));
                Rect::new(x, inner.y0, x + long, inner.y0 + short)
            }
            1 => {
                let x = rng.random_range(inner.x0..=(inner.x1 - long).max(inner.x0));
                Rect::new(x, inner.y1 - short, x + long, inner.y1)
            }
            2 => {
                let y = rng.random_range(inner.y0..=(inner.y1 - long).max(inner.y0));
                Rect::new(inner.x0, y, inner.x0 + short, y + long)
            }
            _ => {
                let y = rng.random_range(inner.y0..=(inner.y1 - long).max(inner.y0));
                Rect::new(inner.x1 - short, y, inner.x1, y + long)
            }
        };
        if keep_clear(piece) {
            canvas.fill(piece, CellState::Occupied);
        }
    }
    let (cw, ch) = (inner.x1 - inner.x0, inner.y1 - inner.y0);
    if cw > 4.0 && ch > 4.0 && rng.random_bool(0.4) {
        let (cx, cy) = ((inner.x0 + inner.x1) / 2.0, (inner.y0 + inner.y1) / 2.0);
        let r = rng.random_range(0.4..=0.6);
        if keep_clear(Rect::new(cx - r, cy - r, cx + r, cy + r)) {
            canvas.disc(Point2::new(cx, cy), r, CellState::Occupied);
        }
    }
}

fn add_corridor_bins(canvas: &mut Canvas, rng: &mut ChaCha8Rng, corridor: Rect) {
    let n = rng.random_range(0..=2);
    for _ in 0..n {
        let x = rng.random_range(corridor.x0..corridor.x1);
        let y = if rng.random_bool(0.5) { corridor.y0 + 0.2 } else { corridor.y1 - 0.2 };
        canvas.disc(Point2::new(x, y), 0.2, CellState::Occupied);
    }
}

/// Speckles in free space and ragged free/wall borders, like a SLAM grid.
fn add_scan_noise(map: &mut Map, rng: &mut ChaCha8Rng, level: f64) {
    let (w, h) = (map.width() as i64, map.height() as i64);
    let before = map.clone();
    for iy in 0..h {
        for ix in 0..w {
            if before.cell(ix, iy) != CellState::Free {
                continue;
            }
            let near_wall = [(-1, 0), (1, 0), (0, -1), (0, 1)]
                .iter()
                .any(|(dx, dy)| before.cell(ix + dx, iy + dy) == CellState::Occupied);
            let p = if near_wall { 0.25 * level } else { 0.0015 * level };
            if rng.random_bool(p) {
                map.set_cell(ix, iy, CellState::Occupied);
            }
        }
    }
}

/// Rasterises shapes in metres onto the grid (a cell takes a shape's state when its centre
/// lies inside the shape).
struct Canvas {
    map: Map,
}

impl Canvas {
    fn fill(&mut self, r: Rect, state: CellState) {
        let res = self.map.resolution();
        let (x0, x1) = ((r.x0 / res - 0.5).ceil() as i64, (r.x1 / res - 0.5).floor() as i64);
        let (y0, y1) = ((r.y0 / res - 0.5).ceil() as i64, (r.y1 / res - 0.5).floor() as i64);
        for iy in y0..=y1 {
            for ix in x0..=x1 {
                self.map.set_cell(ix, iy, state);
            }
        }
    }

    fn disc(&mut self, c: Point2<f64>, r: f64, state: CellState) {
        let res = self.map.resolution();
        let (x0, x1) = (((c.x - r) / res).floor() as i64, ((c.x + r) / res).ceil() as i64);
        let (y0, y1) = (((c.y - r) / res).floor() as i64, ((c.y + r) / res).ceil() as i64);
        for iy in y0..=y1 {
            for ix in x0..=x1 {
                if (self.map.cell_center(ix, iy) - c).norm() <= r {
                    self.map.set_cell(ix, iy, state);
                }
            }
        }
    }
}

/// The built-in map every command uses when given no `--map`.
pub fn default_map() -> Map {
    // The default options are valid by construction, so this cannot fail; fall back to an
    // empty-looking map rather than panicking if someone breaks them.
    generate(DEFAULT_SEED, &FloorPlanOptions::default()).unwrap_or_else(|_| Map {
        resolution: 0.05,
        origin: Point2::origin(),
        width: 1,
        height: 1,
        cells: vec![CellState::Unknown],
        source: None,
    })
}

/// Seed of the built-in floor plan.
pub const DEFAULT_SEED: u64 = 1;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn same_seed_same_plan_other_seed_other_plan() {
        let o = FloorPlanOptions::default();
        assert_eq!(generate(7, &o).unwrap(), generate(7, &o).unwrap());
        assert_ne!(generate(7, &o).unwrap(), generate(8, &o).unwrap());
    }

    #[test]
    fn plans_have_free_corridors_and_walls() {
        let map = generate(3, &FloorPlanOptions::default()).unwrap();
        let f = map.free_fraction();
        assert!(f > 0.3 && f < 0.9, "free fraction {f}");
        assert!(map.cells().contains(&CellState::Occupied));
    }
}
