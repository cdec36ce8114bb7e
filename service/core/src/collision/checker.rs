//! The fast free-configuration check.
//!
//! Two phases on the map's preprocessed form:
//! - **broad**: a distance field gives, for every cell, a lower bound on the distance from any
//!   point of the cell to the nearest blocking square. Covering circles of the footprint's
//!   parts turn it into a lower bound on the whole footprint's clearance; when that bound
//!   exceeds the safety margin the configuration is free, with no further work.
//! - **narrow** (exact, parry2d): each part, inflated by the margin, is tested against the
//!   *boundary* blocking cells near it (blocking cells with a free 8-neighbour), found through
//!   a tile index. Testing only boundary cells is exact once the part's centre lies in a free
//!   cell: a convex part that contains a free point and overlaps a blocking square must overlap
//!   one that touches a free cell.
//!
//! Conservatism: the footprint is inflated by `safety_margin` (default 2 cm) and the table's
//! inflation is a larger box rather than a rounded one, so the check may call blocked a
//! configuration whose clearance is below the margin; it never calls free one that overlaps a
//! blocking cell. Touching counts as blocked.

use super::distance::squared_distance_transform;
use crate::map::Map;
use crate::system::{Configuration, SystemParams};
use nalgebra::{Isometry2, Point2, Translation2, UnitComplex, Vector2};
use parry2d_f64::query::details::intersection_test_cuboid_cuboid;
use parry2d_f64::shape::Cuboid;
use serde::{Deserialize, Serialize};

/// Settings of the fast checker.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CheckerOptions {
    /// Every part of the footprint is inflated by this much (m). It is also what lets the
    /// motion check sample instead of sweeping (SPEC §6), so it must be > 0.
    pub safety_margin: f64,
}

impl Default for CheckerOptions {
    fn default() -> Self {
        Self { safety_margin: 0.02 }
    }
}

/// Bad checker settings.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CheckerError {
    /// The margin is not a finite number > 0 (the motion check steps by it).
    #[error("safety_margin must be finite and > 0 (got {0})")]
    BadMargin(f64),
    /// A footprint parameter is invalid.
    #[error(transparent)]
    System(#[from] crate::system::SystemError),
}

/// Cells per tile side of the boundary-cell index.
const TILE: usize = 8;

/// The map's blocking structure, preprocessed once, plus the footprint it checks.
#[derive(Debug, Clone)]
pub struct CollisionChecker {
    system: SystemParams,
    margin: f64,
    res: f64,
    /// World position of the lower-left corner of the padded grid.
    origin: Point2<f64>,
    /// Padded grid: the map plus one blocking ring, since outside the image blocks.
    width: usize,
    height: usize,
    blocked: Vec<bool>,
    /// Lower bound (m) on the distance from any point of a cell to any blocking square.
    clearance: Vec<f32>,
    tiles: TileIndex,
    /// Circles covering the table: (offset of the centre from the human along θ, radius).
    table_circles: Vec<(f64, f64)>,
    table_half: Vector2<f64>,
    table_cuboid: Cuboid,
    /// FNV-1a hash of the padded grid, its placement and the footprint: what a
    /// [`crate::prepared::PreparedMap`] is keyed by, so a preparation of another map or footprint
    /// is refused instead of silently used.
    fingerprint: u64,
}

/// Boundary cells grouped by tile (compressed rows: `cells[start[t]..start[t+1]]`).
#[derive(Debug, Clone)]
struct TileIndex {
    tiles_x: usize,
    tiles_y: usize,
    start: Vec<u32>,
    /// Centres of boundary cells, in world coordinates.
    cells: Vec<[f64; 2]>,
}

impl CollisionChecker {
    /// Preprocesses `map` for the footprint `system`.
    pub fn new(map: &Map, system: &SystemParams, options: &CheckerOptions) -> Result<Self, CheckerError> {
        system.validate()?;
        let margin = options.safety_margin;
        if !(margin.is_finite() && margin > 0.0) {
            return Err(CheckerError::BadMargin(margin));
        }
        let res = map.resolution();
        let (width, height) = (map.width() + 2, map.height() + 2);
        let origin = map.origin() - Vector2::new(res, res);
        let mut blocked = vec![true; width * height];
        for iy in 0..map.height() {
            for ix in 0..map.width() {
                blocked[(iy + 1) * width + ix + 1] = map.blocked(ix as i64, iy as i64);
            }
        }
        let sq = squared_distance_transform(&blocked, width, height);
        // Any point of cell c is within res/√2 of c's centre, and any point of a blocking
        // square within res/√2 of its centre: subtract both from the centre distance.
        let slack = std::f32::consts::SQRT_2;
        let clearance = sq.iter().map(|&d2| ((d2.sqrt() - slack) * res as f32).max(0.0)).collect();
        let tiles = TileIndex::build(&blocked, width, height, origin, res);

        // Cover the table (l × w) with k circles along its axis.
        let k = 4;
        let seg = system.table_length / k as f64;
        let radius = (0.5 * seg).hypot(0.5 * system.table_width);
        let mid = 0.5 * system.pivot_distance;
        let table_circles =
            (0..k).map(|i| (mid - 0.5 * system.table_length + (i as f64 + 0.5) * seg, radius)).collect();
        let table_half = Vector2::new(0.5 * system.table_length + margin, 0.5 * system.table_width + margin);
        let fingerprint = fingerprint(&blocked, width, height, res, origin, system);
        Ok(Self {
            system: *system,
            margin,
            res,
            origin,
            width,
            height,
            blocked,
            clearance,
            tiles,
            table_circles,
            table_half,
            table_cuboid: Cuboid::new(table_half),
            fingerprint,
        })
    }

    /// The same map and footprint with another safety margin: the sweep planner's band
    /// resolution checks motions with a 1 mm margin without preprocessing the map again.
    ///
    /// # Errors
    /// [`CheckerError::BadMargin`] unless `margin` is finite and > 0.
    pub fn with_safety_margin(&self, margin: f64) -> Result<Self, CheckerError> {
        if !(margin.is_finite() && margin > 0.0) {
            return Err(CheckerError::BadMargin(margin));
        }
        let mut c = self.clone();
        c.margin = margin;
        c.table_half = Vector2::new(0.5 * self.system.table_length + margin, 0.5 * self.system.table_width + margin);
        c.table_cuboid = Cuboid::new(c.table_half);
        Ok(c)
    }

    /// Hash of the blocking grid, its placement and the footprint (not the margin): equal for
    /// two checkers of the same map and footprint, different (but for hash collisions) otherwise.
    pub fn map_fingerprint(&self) -> u64 {
        self.fingerprint
    }

    /// The padded grid (the map plus one blocking ring) as `(width, height, blocked)`.
    pub(crate) fn padded_grid(&self) -> (usize, usize, &[bool]) {
        (self.width, self.height, &self.blocked)
    }

    /// World position of the padded grid's lower-left corner, and the cell size.
    pub(crate) fn grid_placement(&self) -> (Point2<f64>, f64) {
        (self.origin, self.res)
    }

    /// Whether `q` is free exactly as SPEC §4 defines it (no margin): no blocking square shares
    /// an interior point with the human disc, the robot disc or the table rectangle.
    pub fn exact_free(&self, q: &Configuration) -> bool {
        self.exact_disc_clearance(q.human, self.system.human_radius) >= 0.0 && self.exact_parts_free(q)
    }

    /// [`Self::exact_free`] for the robot disc and the table only (the θ-dependent parts).
    pub fn exact_parts_free(&self, q: &Configuration) -> bool {
        let s = &self.system;
        if self.exact_disc_clearance(q.robot(s), s.robot_radius) < 0.0 {
            return false;
        }
        let center = q.table_center(s);
        if self.center_blocked(center) {
            return false;
        }
        let (hl, hw) = (0.5 * s.table_length, 0.5 * s.table_width);
        if self.point_clearance(center) >= hl.hypot(hw) {
            return true;
        }
        let (u, h) = (q.heading(), 0.5 * self.res);
        let reach = hl.hypot(hw) + h * std::f64::consts::SQRT_2;
        self.tiles.for_each_near(self, center, reach, |c| !rect_meets_square(center, u, hl, hw, c, h))
    }

    /// The exact distance between the closed disc of radius `r` at `p` and the nearest
    /// blocking square, minus nothing: ≥ 0 free (touching is free under SPEC §4's interior
    /// rule), < 0 blocked. Capped at a few cells beyond `r`.
    pub fn exact_disc_clearance(&self, p: Point2<f64>, r: f64) -> f64 {
        self.exact_segment_disc_clearance(p, p, r)
    }

    /// The exact clearance of a disc of radius `r` swept along the segment `a → b`: the
    /// distance from the segment to the nearest blocking square minus `r` (< 0: the open
    /// disc overlaps a blocking square somewhere on the way). Values above `r + 4·res` are
    /// capped there: the search looks no farther.
    pub fn exact_segment_disc_clearance(&self, a: Point2<f64>, b: Point2<f64>, r: f64) -> f64 {
        if self.center_blocked(a) || self.center_blocked(b) {
            return -r;
        }
        let cap = r + 4.0 * self.res;
        // The distance field bounds every point of the segment's cells from below.
        let lower = self.point_clearance(a).min(self.point_clearance(b)) - 0.5 * (b - a).norm();
        if lower >= cap {
            return lower - r;
        }
        let mid = Point2::from(0.5 * (a.coords + b.coords));
        let h = 0.5 * self.res;
        let reach = 0.5 * (b - a).norm() + cap + h * std::f64::consts::SQRT_2;
        let mut best = cap;
        // Boundary cells suffice: the segment lies in free cells at its ends, so the nearest
        // blocking square has a free 8-neighbour (the same argument as the narrow phase).
        self.tiles.for_each_near(self, mid, reach, |c| {
            best = best.min(segment_square_distance(a, b, c, h));
            true
        });
        best - r
    }

    /// The footprint it checks.
    pub fn system(&self) -> &SystemParams {
        &self.system
    }
    /// The margin every part is inflated by (m).
    pub fn safety_margin(&self) -> f64 {
        self.margin
    }

    /// Whether `q` is free (with the safety margin).
    pub fn is_free(&self, q: &Configuration) -> bool {
        self.free_clearance(q).is_some()
    }

    /// `None` when `q` is blocked; otherwise a lower bound on the true footprint's clearance,
    /// never below the safety margin. The motion check steps by it.
    pub fn free_clearance(&self, q: &Configuration) -> Option<f64> {
        let c = self.clearance_lower_bound(q);
        if c >= self.margin {
            return Some(c);
        }
        self.narrow_free(q).then_some(self.margin)
    }

    /// A lower bound on the distance between the (uninflated) footprint and any blocking
    /// square; ≤ 0 means "not known to be clear".
    pub fn clearance_lower_bound(&self, q: &Configuration) -> f64 {
        let s = &self.system;
        let dir = q.heading();
        let mut c = self.point_clearance(q.human) - s.human_radius;
        c = c.min(self.point_clearance(q.robot(s)) - s.robot_radius);
        for &(offset, r) in &self.table_circles {
            if c <= 0.0 {
                break;
            }
            c = c.min(self.point_clearance(q.human + offset * dir) - r);
        }
        c
    }

    /// `None` when a disc of radius `r` (inflated by the margin) at `p` is blocked; otherwise a
    /// lower bound on the uninflated disc's clearance, never below the margin.
    pub fn disc_clearance(&self, p: Point2<f64>, r: f64) -> Option<f64> {
        let c = self.point_clearance(p) - r;
        if c >= self.margin {
            return Some(c);
        }
        let free = !self.center_blocked(p) && self.disc_clear_of_boundary(p, r + self.margin);
        free.then_some(self.margin)
    }

    /// A lower bound on the distance from `p` to the nearest blocking square.
    pub fn point_clearance(&self, p: Point2<f64>) -> f64 {
        self.index(p).map_or(0.0, |i| f64::from(self.clearance[i]))
    }

    /// The padded-grid index of the cell containing `p`, if inside the padded grid.
    fn index(&self, p: Point2<f64>) -> Option<usize> {
        let fx = ((p.x - self.origin.x) / self.res).floor();
        let fy = ((p.y - self.origin.y) / self.res).floor();
        // NaN fails both comparisons, so it never indexes.
        if fx >= 0.0 && fy >= 0.0 && fx < self.width as f64 && fy < self.height as f64 {
            Some(fy as usize * self.width + fx as usize)
        } else {
            None
        }
    }

    fn center_blocked(&self, p: Point2<f64>) -> bool {
        self.index(p).is_none_or(|i| self.blocked[i])
    }

    /// The exact test of the inflated footprint against nearby boundary cells.
    fn narrow_free(&self, q: &Configuration) -> bool {
        let s = &self.system;
        let (human, robot, table) = (q.human, q.robot(s), q.table_center(s));
        if self.center_blocked(human) || self.center_blocked(robot) || self.center_blocked(table) {
            return false;
        }
        let m = self.margin;
        let disc_free = |c: Point2<f64>, r: f64| self.point_clearance(c) >= r || self.disc_clear_of_boundary(c, r);
        if !disc_free(human, s.human_radius + m) || !disc_free(robot, s.robot_radius + m) {
            return false;
        }
        let dir = q.heading();
        let table_known_free =
            self.table_circles.iter().all(|&(offset, r)| self.point_clearance(q.human + offset * dir) >= r + m);
        table_known_free || self.table_clear_of_boundary(table, q.theta)
    }

    /// Whether the closed disc misses every boundary cell (touching counts as a hit).
    fn disc_clear_of_boundary(&self, c: Point2<f64>, r: f64) -> bool {
        let h = 0.5 * self.res;
        let reach = r + h;
        self.tiles.for_each_near(self, c, reach, |cell| {
            let dx = ((c.x - cell[0]).abs() - h).max(0.0);
            let dy = ((c.y - cell[1]).abs() - h).max(0.0);
            dx * dx + dy * dy > r * r
        })
    }

    /// Whether the inflated table box misses every boundary cell (parry's exact SAT).
    fn table_clear_of_boundary(&self, center: Point2<f64>, theta: f64) -> bool {
        let h = 0.5 * self.res;
        let cell = Cuboid::new(Vector2::new(h, h));
        let inv = UnitComplex::new(-theta);
        let reach = self.table_half.norm() + h * std::f64::consts::SQRT_2;
        self.tiles.for_each_near(self, center, reach, |c| {
            let local = inv * (Vector2::new(c[0], c[1]) - center.coords);
            // Cheap rejection before SAT: outside the box's axis-aligned bounds in its frame.
            if local.x.abs() > self.table_half.x + 2.0 * h || local.y.abs() > self.table_half.y + 2.0 * h {
                return true;
            }
            let pos12 = Isometry2::from_parts(Translation2::from(local), inv);
            !intersection_test_cuboid_cuboid(&pos12, &self.table_cuboid, &cell)
        })
    }
}

impl TileIndex {
    fn build(blocked: &[bool], width: usize, height: usize, origin: Point2<f64>, res: f64) -> Self {
        let (tiles_x, tiles_y) = (width.div_ceil(TILE), height.div_ceil(TILE));
        let is_blocked = |x: i64, y: i64| {
            x < 0 || y < 0 || x >= width as i64 || y >= height as i64 || blocked[y as usize * width + x as usize]
        };
        let mut per_tile: Vec<Vec<[f64; 2]>> = vec![Vec::new(); tiles_x * tiles_y];
        for y in 0..height as i64 {
            for x in 0..width as i64 {
                if !is_blocked(x, y) {
                    continue;
                }
                let touches_free = (-1..=1).any(|dy| (-1..=1).any(|dx| !is_blocked(x + dx, y + dy)));
                if touches_free {
                    let center = [origin.x + (x as f64 + 0.5) * res, origin.y + (y as f64 + 0.5) * res];
                    per_tile[(y as usize / TILE) * tiles_x + x as usize / TILE].push(center);
                }
            }
        }
        let mut start = Vec::with_capacity(per_tile.len() + 1);
        let mut cells = Vec::new();
        for tile in per_tile {
            start.push(cells.len() as u32);
            cells.extend(tile);
        }
        start.push(cells.len() as u32);
        Self { tiles_x, tiles_y, start, cells }
    }

    /// Calls `test` on every boundary cell whose centre may lie within `reach` of `c`
    /// (a square query); stops and returns false as soon as `test` does.
    fn for_each_near(
        &self,
        checker: &CollisionChecker,
        c: Point2<f64>,
        reach: f64,
        mut test: impl FnMut(&[f64; 2]) -> bool,
    ) -> bool {
        let tile_m = TILE as f64 * checker.res;
        let lo_x = ((c.x - reach - checker.origin.x) / tile_m).floor().max(0.0) as usize;
        let lo_y = ((c.y - reach - checker.origin.y) / tile_m).floor().max(0.0) as usize;
        let hi_x = ((c.x + reach - checker.origin.x) / tile_m).floor();
        let hi_y = ((c.y + reach - checker.origin.y) / tile_m).floor();
        if hi_x < 0.0 || hi_y < 0.0 {
            return true;
        }
        let hi_x = (hi_x as usize).min(self.tiles_x.saturating_sub(1));
        let hi_y = (hi_y as usize).min(self.tiles_y.saturating_sub(1));
        for ty in lo_y..=hi_y {
            for tx in lo_x..=hi_x {
                let t = ty * self.tiles_x + tx;
                let (a, b) = (self.start[t] as usize, self.start[t + 1] as usize);
                for cell in &self.cells[a..b] {
                    if (cell[0] - c.x).abs() <= reach && (cell[1] - c.y).abs() <= reach && !test(cell) {
                        return false;
                    }
                }
            }
        }
        true
    }
}

/// FNV-1a over the padded grid, its placement and the footprint.
fn fingerprint(blocked: &[bool], width: usize, height: usize, res: f64, origin: Point2<f64>, s: &SystemParams) -> u64 {
    let mut h = Fnv::new();
    for v in [width as u64, height as u64, res.to_bits(), origin.x.to_bits(), origin.y.to_bits()] {
        h.word(v);
    }
    for v in [s.pivot_distance, s.table_length, s.table_width, s.human_radius, s.robot_radius, s.max_turn_rate] {
        h.word(v.to_bits());
    }
    for chunk in blocked.chunks(64) {
        h.word(chunk.iter().enumerate().fold(0u64, |acc, (i, &b)| acc | (u64::from(b) << i)));
    }
    h.0
}

/// The 64-bit FNV-1a hash, fed word by word.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Fnv(pub(crate) u64);

impl Fnv {
    pub(crate) fn new() -> Self {
        Self(0xcbf2_9ce4_8422_2325)
    }
    pub(crate) fn word(&mut self, v: u64) {
        for byte in v.to_le_bytes() {
            self.0 ^= u64::from(byte);
            self.0 = self.0.wrapping_mul(0x0000_0100_0000_01b3);
        }
    }
}

/// Whether the open rectangle (centre `c`, unit axis `u`, half sides `hl` along `u`, `hw`
/// across) shares an interior point with the closed axis-aligned square of half side `h`
/// centred at `sq`: positive overlap on all four separating axes.
fn rect_meets_square(c: Point2<f64>, u: Vector2<f64>, hl: f64, hw: f64, sq: &[f64; 2], h: f64) -> bool {
    let v = Vector2::new(-u.y, u.x);
    let d = Vector2::new(sq[0] - c.x, sq[1] - c.y);
    // Axes of the square (x, y): the rectangle's half extent is hl·|u_i| + hw·|v_i|.
    let ex = hl * u.x.abs() + hw * v.x.abs();
    let ey = hl * u.y.abs() + hw * v.y.abs();
    if d.x.abs() >= ex + h || d.y.abs() >= ey + h {
        return false;
    }
    // Axes of the rectangle (u, v): the square's half extent is h·(|a_x| + |a_y|).
    let su = h * (u.x.abs() + u.y.abs());
    let sv = h * (v.x.abs() + v.y.abs());
    d.dot(&u).abs() < hl + su && d.dot(&v).abs() < hw + sv
}

/// Distance between the segment `a → b` and the closed square of half side `h` at `sq`.
fn segment_square_distance(a: Point2<f64>, b: Point2<f64>, sq: &[f64; 2], h: f64) -> f64 {
    let (x0, x1, y0, y1) = (sq[0] - h, sq[0] + h, sq[1] - h, sq[1] + h);
    // Slab test: does the segment meet the square?
    let (mut t0, mut t1) = (0.0f64, 1.0f64);
    let d = b - a;
    let mut meets = true;
    for (p, dp, lo, hi) in [(a.x, d.x, x0, x1), (a.y, d.y, y0, y1)] {
        if dp.abs() < 1e-300 {
            if p < lo || p > hi {
                meets = false;
            }
        } else {
            let (ta, tb) = ((lo - p) / dp, (hi - p) / dp);
            t0 = t0.max(ta.min(tb));
            t1 = t1.min(ta.max(tb));
        }
    }
    if meets && t0 <= t1 {
        return 0.0;
    }
    // Disjoint convex sets: the distance is attained at a vertex of one of them.
    let point_square = |p: Point2<f64>| (p.x.clamp(x0, x1) - p.x).hypot(p.y.clamp(y0, y1) - p.y);
    let point_segment = |p: Point2<f64>| {
        let l2 = d.norm_squared();
        let t = if l2 > 0.0 { ((p - a).dot(&d) / l2).clamp(0.0, 1.0) } else { 0.0 };
        (a + t * d - p).norm()
    };
    let mut best = point_square(a).min(point_square(b));
    for (x, y) in [(x0, y0), (x1, y0), (x0, y1), (x1, y1)] {
        best = best.min(point_segment(Point2::new(x, y)));
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::map::CellState;

    fn open_room() -> Map {
        let mut m = Map::filled(200, 200, 0.05, Point2::origin(), CellState::Free).unwrap();
        for i in 0..200 {
            m.set_cell(i, 0, CellState::Occupied);
            m.set_cell(i, 199, CellState::Occupied);
            m.set_cell(0, i, CellState::Occupied);
            m.set_cell(199, i, CellState::Occupied);
        }
        m
    }

    #[test]
    fn open_space_is_free_and_walls_block() {
        let c = CollisionChecker::new(&open_room(), &SystemParams::default(), &CheckerOptions::default()).unwrap();
        assert!(c.is_free(&Configuration::new(Point2::new(3.0, 5.0), 0.0)));
        // Robot disc reaches past the right wall at x = 9.95.
        assert!(!c.is_free(&Configuration::new(Point2::new(7.5, 5.0), 0.0)));
        // Human disc touches the bottom wall (top face at y = 0.05); the table (half width 0.4) clears it from y = 0.47.
        assert!(!c.is_free(&Configuration::new(Point2::new(3.0, 0.3), 0.0)));
        assert!(c.is_free(&Configuration::new(Point2::new(3.0, 0.5), 0.0)));
        // Outside the map entirely.
        assert!(!c.is_free(&Configuration::new(Point2::new(-5.0, 5.0), 0.0)));
        assert!(!c.is_free(&Configuration::new(Point2::new(f64::NAN, 5.0), 0.0)));
    }

    #[test]
    fn a_pillar_under_the_table_blocks() {
        let mut m = open_room();
        m.set_cell(80, 100, CellState::Occupied); // centre (4.025, 5.025)
        let c = CollisionChecker::new(&m, &SystemParams::default(), &CheckerOptions::default()).unwrap();
        assert!(!c.is_free(&Configuration::new(Point2::new(3.0, 5.0), 0.0)));
        assert!(c.is_free(&Configuration::new(Point2::new(3.0, 5.0), std::f64::consts::FRAC_PI_2)));
    }

    #[test]
    fn bad_margin_is_an_error() {
        let e = CollisionChecker::new(&open_room(), &SystemParams::default(), &CheckerOptions { safety_margin: 0.0 });
        assert!(matches!(e, Err(CheckerError::BadMargin(_))));
    }
}
