//! The fast free-configuration check.
//!
//! Two phases on the map's preprocessed form:
//! - **broad**: a distance field gives, for every cell, a lower bound on the distance from any
//!   point of the cell to the nearest blocking square. Covering circles of the footprint's
//!   parts turn it into a lower bound on the whole footprint's clearance; when that bound
//!   exceeds the safety margin the configuration is free, with no further work.
//! - **narrow** (exact): each part, inflated by the margin, is tested against the
//!   *boundary* blocking cells near it (blocking cells with a free 8-neighbour), found through
//!   a tile index — discs by distance, the table by the four separating axes of a rectangle
//!   and a square, in one pass that also yields the clearance the motion check steps by.
//!   Testing only boundary cells is exact once the part's centre lies in a free cell: a convex
//!   part that contains a free point and overlaps a blocking square must overlap one that
//!   touches a free cell.
//!
//! Conservatism: the footprint is inflated by `safety_margin` (default 2 cm) and the table's
//! inflation is a larger box rather than a rounded one, so the check may call blocked a
//! configuration whose clearance is below the margin; it never calls free one that overlaps a
//! blocking cell. Touching counts as blocked.

use super::distance::squared_distance_transform;
use crate::map::{Map, floor_to_i64};
use crate::system::{Configuration, SystemParams};
use nalgebra::{Point2, Vector2};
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
    /// The safety margin is not a positive finite number: without a margin > 0 the motion
    /// check could not sample (SPEC §6).
    #[error("safety_margin must be finite and > 0 (got {0})")]
    BadMargin(f64),
    /// A footprint parameter is bad.
    #[error(transparent)]
    System(#[from] crate::system::SystemError),
}

/// The largest clearance (m) the narrow phase certifies: it looks no farther (a motion
/// step of a few centimetres; farther clearances come from the distance field).
const NARROW_CAP: f64 = 0.04;

/// Cells per tile side of the boundary-cell index.
const TILE: usize = 8;

/// The map's blocking structure, preprocessed once, plus the footprint it checks.
#[derive(Debug, Clone)]
pub struct CollisionChecker {
    system: SystemParams,
    margin: f64,
    res: f64,
    /// 1 / `res`: lookups multiply (a division's latency is that of ~4 multiplications).
    inv_res: f64,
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
        let fingerprint = fingerprint(&blocked, width, height, res, origin, system);
        Ok(Self {
            system: *system,
            margin,
            res,
            inv_res: 1.0 / res,
            origin,
            width,
            height,
            blocked,
            clearance,
            tiles,
            table_circles,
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
        let (ex, ey) = rect_extents(u, hl, hw);
        // Interiors overlap: a separation below zero (touching is free).
        // (A tile the table is separated from holds no cell it overlaps.)
        let near = |tile: [f64; 2], half: f64| rect_square_separation(center, u, hl, hw, &tile, half) < 0.0;
        self.tiles.for_each_near_pruned(self, center, ex + h, ey + h, near, |c| {
            rect_square_separation(center, u, hl, hw, c, h) >= 0.0
        })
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
        self.segment_distance_within(a, b, r + 4.0 * self.res) - r
    }

    /// The exact distance from the segment `a → b` to the nearest blocking square where it is
    /// below `limit`, else a value ≥ `limit` (the search looks no farther).
    fn segment_distance_within(&self, a: Point2<f64>, b: Point2<f64>, limit: f64) -> f64 {
        if self.center_blocked(a) || self.center_blocked(b) {
            return 0.0;
        }
        // The distance field bounds every point of the segment's cells from below.
        let lower = self.point_clearance(a).min(self.point_clearance(b)) - 0.5 * (b - a).norm();
        if lower >= limit {
            return lower;
        }
        let mid = Point2::from(0.5 * (a.coords + b.coords));
        let h = 0.5 * self.res;
        let reach = 0.5 * (b - a).norm() + limit + h * std::f64::consts::SQRT_2;
        let mut best = limit;
        // Boundary cells suffice: the segment lies in free cells at its ends, so the nearest
        // blocking square has a free 8-neighbour (the same argument as the narrow phase).
        self.tiles.for_each_near(self, mid, reach, reach, |c| {
            best = best.min(segment_square_distance(a, b, c, h));
            true
        });
        best
    }

    /// SPEC §4's exact rule for any rectangle (centre, unit axis `u`, half length `hl` along
    /// it, half width `hw`; the sweep's proofs test a shrunken table), with how far from
    /// blocked: negative when it shares an interior point with a blocking square, else a
    /// lower bound on its distance to the blocking set where that is below `limit`, else
    /// `limit`.
    pub fn exact_rect_clearance(&self, center: Point2<f64>, u: Vector2<f64>, hl: f64, hw: f64, limit: f64) -> f64 {
        if self.center_blocked(center) {
            return -1.0;
        }
        if self.point_clearance(center) >= hl.hypot(hw) + limit {
            return limit;
        }
        let h = 0.5 * self.res;
        let (ex, ey) = rect_extents(u, hl, hw);
        // Squares beyond the reach are `limit` away or more on the x or y axis, and so are
        // those of a tile whose square is (a square's gap on an axis is at least that of a
        // square holding it): a rotated table's box reaches into tiles it is far from.
        let mut best = limit;
        let near = |tile: [f64; 2], half: f64| rect_square_separation(center, u, hl, hw, &tile, half) < limit;
        self.tiles.for_each_near_pruned(self, center, ex + h + limit, ey + h + limit, near, |c| {
            // The largest separating-axis gap: at most the Euclidean distance.
            best = best.min(rect_square_separation(center, u, hl, hw, c, h));
            best >= 0.0
        });
        best
    }

    /// The exact distance from `p` to the nearest blocking square where it is below
    /// `limit`, else a value ≥ `limit` (the search looks no farther).
    pub fn exact_distance_within(&self, p: Point2<f64>, limit: f64) -> f64 {
        self.segment_distance_within(p, p, limit)
    }

    /// The footprint it checks.
    pub fn system(&self) -> &SystemParams {
        &self.system
    }
    /// The margin (m) every part of the footprint is inflated by.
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
        // One heading for both phases (it took three `sin_cos`, ~2.5 % of a band solve, callgrind).
        let dir = q.heading();
        let c = self.lower_bound_along(q.human, dir);
        if c >= self.margin {
            return Some(c);
        }
        // Near obstacles the distance field's bound is loose (the table's covering circles
        // overshoot its sides). The narrow phase certifies the clearance itself, so that with a
        // 1 mm margin a configuration 3 cm from a wall costs one step of ~3 cm instead of
        // thirty of 1 mm; one pass over the nearby cells (a ladder of trial inflations took up
        // to four).
        self.narrow_clearance(q.human, dir)
    }

    /// A lower bound on the distance between the (uninflated) footprint and any blocking
    /// square; ≤ 0 means "not known to be clear".
    pub fn clearance_lower_bound(&self, q: &Configuration) -> f64 {
        self.lower_bound_along(q.human, q.heading())
    }

    /// [`Self::clearance_lower_bound`] with the human at `human` and heading `dir`.
    fn lower_bound_along(&self, human: Point2<f64>, dir: Vector2<f64>) -> f64 {
        let s = &self.system;
        let mut c = self.point_clearance(human) - s.human_radius;
        c = smaller(c, self.point_clearance(s.robot_at(human, dir)) - s.robot_radius);
        for &(offset, r) in &self.table_circles {
            if c <= 0.0 {
                break;
            }
            c = smaller(c, self.point_clearance(human + offset * dir) - r);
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
        let fx = (p.x - self.origin.x) * self.inv_res;
        let fy = (p.y - self.origin.y) * self.inv_res;
        // NaN fails both comparisons, so it never indexes. In range, truncation is the floor
        // (`f64::floor` is a libm call on the default target: 7 % of an RRT solve), through
        // `i64` because a cast to `usize` must also handle values past 2⁶³ (2.3 % of the
        // sweep's instructions on the bench's 200, callgrind).
        if fx >= 0.0 && fy >= 0.0 && fx < self.width as f64 && fy < self.height as f64 {
            Some(fy as i64 as usize * self.width + fx as i64 as usize)
        } else {
            None
        }
    }

    fn center_blocked(&self, p: Point2<f64>) -> bool {
        self.index(p).is_none_or(|i| self.blocked[i])
    }

    /// The narrow phase in one pass: `None` when the footprint inflated by the margin meets
    /// a nearby boundary cell (touching counts), otherwise the largest inflation up to
    /// [`NARROW_CAP`] that it certifies free — a lower bound on the footprint's clearance,
    /// above the margin. The motion check steps by it.
    fn narrow_clearance(&self, human: Point2<f64>, dir: Vector2<f64>) -> Option<f64> {
        let s = &self.system;
        let (robot, table) = (s.robot_at(human, dir), s.table_center_at(human, dir));
        if self.center_blocked(human) || self.center_blocked(robot) || self.center_blocked(table) {
            return None;
        }
        let mut c = NARROW_CAP.max(self.margin);
        for (p, r) in [(human, s.human_radius), (robot, s.robot_radius)] {
            if self.point_clearance(p) - r < c {
                c = self.disc_boundary_clearance(p, r, c)?;
            }
        }
        let known = self
            .table_circles
            .iter()
            .fold(f64::INFINITY, |k, &(offset, r)| smaller(k, self.point_clearance(human + offset * dir) - r));
        if known < c {
            c = self.table_boundary_clearance(table, dir, c)?;
        }
        Some(c)
    }

    /// The disc's clearance from the boundary cells, up to `limit`; `None` at or below the margin.
    fn disc_boundary_clearance(&self, p: Point2<f64>, r: f64, limit: f64) -> Option<f64> {
        let h = 0.5 * self.res;
        let reach = r + limit + h;
        let mut best = limit;
        let free = self.tiles.for_each_near(self, p, reach, reach, |cell| {
            let dx = larger((p.x - cell[0]).abs() - h, 0.0);
            let dy = larger((p.y - cell[1]).abs() - h, 0.0);
            // (`sqrt`, not libm's `hypot`, 3 % of a band solve: nothing overflows at map scales.)
            let clearance = (dx * dx + dy * dy).sqrt() - r;
            best = smaller(best, clearance);
            clearance > self.margin
        });
        free.then_some(best)
    }

    /// The largest box inflation of the table (heading `u`) that misses every boundary cell,
    /// up to `limit`; `None` at or below the margin. Per cell it is the largest gap of the
    /// four separating axes over the rate the inflation closes it (1 on the table's axes,
    /// |u_x| + |u_y| on the cell's).
    fn table_boundary_clearance(&self, center: Point2<f64>, u: Vector2<f64>, limit: f64) -> Option<f64> {
        let h = 0.5 * self.res;
        let (hl, hw) = (0.5 * self.system.table_length, 0.5 * self.system.table_width);
        let (ex, ey) = rect_extents(u, hl, hw);
        let rate = u.x.abs() + u.y.abs();
        let grow = limit * rate + h;
        let mut best = limit;
        // (A tile beyond `limit` holds no cell that could lower `best`.)
        let near = |tile: [f64; 2], half: f64| rect_square_inflation_gap(center, u, hl, hw, &tile, half) <= limit;
        let free = self.tiles.for_each_near_pruned(self, center, ex + grow, ey + grow, near, |c| {
            let gap = rect_square_inflation_gap(center, u, hl, hw, c, h);
            best = smaller(best, gap);
            gap > self.margin
        });
        free.then_some(best)
    }

    /// Whether the closed disc misses every boundary cell (touching counts as a hit).
    fn disc_clear_of_boundary(&self, c: Point2<f64>, r: f64) -> bool {
        let h = 0.5 * self.res;
        let reach = r + h;
        self.tiles.for_each_near(self, c, reach, reach, |cell| {
            let dx = larger((c.x - cell[0]).abs() - h, 0.0);
            let dy = larger((c.y - cell[1]).abs() - h, 0.0);
            dx * dx + dy * dy > r * r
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

    /// Calls `test` on every boundary cell whose centre lies within `reach_x` of `c` in x and
    /// `reach_y` in y (a box query); stops and returns false as soon as `test` does.
    fn for_each_near(
        &self,
        checker: &CollisionChecker,
        c: Point2<f64>,
        reach_x: f64,
        reach_y: f64,
        test: impl FnMut(&[f64; 2]) -> bool,
    ) -> bool {
        self.for_each_near_pruned(checker, c, reach_x, reach_y, |_, _| true, test)
    }

    /// [`Self::for_each_near`] over the tiles for which `keep(centre, half side)` holds. A
    /// tile's square holds its cells' squares, and a separating axis separates a subset at
    /// least as far, so a tile whose square passes a separation test with room to spare
    /// holds no cell that fails it: the rotated table's box query reaches into tiles it is
    /// far from (at 45° more than half the box lies outside the table).
    fn for_each_near_pruned(
        &self,
        checker: &CollisionChecker,
        c: Point2<f64>,
        reach_x: f64,
        reach_y: f64,
        keep: impl Fn([f64; 2], f64) -> bool,
        mut test: impl FnMut(&[f64; 2]) -> bool,
    ) -> bool {
        let tile_m = TILE as f64 * checker.res;
        let tiles_per_m = checker.inv_res / TILE as f64;
        let tile = |v: f64| floor_to_i64(v * tiles_per_m);
        let (lo_x, hi_x) = (tile(c.x - reach_x - checker.origin.x), tile(c.x + reach_x - checker.origin.x));
        let (lo_y, hi_y) = (tile(c.y - reach_y - checker.origin.y), tile(c.y + reach_y - checker.origin.y));
        if hi_x < 0 || hi_y < 0 {
            return true;
        }
        let (lo_x, lo_y) = (lo_x.max(0) as usize, lo_y.max(0) as usize);
        let hi_x = (hi_x as usize).min(self.tiles_x.saturating_sub(1));
        let hi_y = (hi_y as usize).min(self.tiles_y.saturating_sub(1));
        for ty in lo_y..=hi_y {
            for tx in lo_x..=hi_x {
                let t = ty * self.tiles_x + tx;
                let (a, b) = (self.start[t] as usize, self.start[t + 1] as usize);
                let centre =
                    [checker.origin.x + (tx as f64 + 0.5) * tile_m, checker.origin.y + (ty as f64 + 0.5) * tile_m];
                if a == b || !keep(centre, 0.5 * tile_m) {
                    continue;
                }
                for cell in &self.cells[a..b] {
                    if (cell[0] - c.x).abs() <= reach_x && (cell[1] - c.y).abs() <= reach_y && !test(cell) {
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
fn rect_square_separation(c: Point2<f64>, u: Vector2<f64>, hl: f64, hw: f64, sq: &[f64; 2], h: f64) -> f64 {
    let v = Vector2::new(-u.y, u.x);
    let d = Vector2::new(sq[0] - c.x, sq[1] - c.y);
    // Axes of the square (x, y): the rectangle's half extent is hl·|u_i| + hw·|v_i|.
    let (ex, ey) = rect_extents(u, hl, hw);
    let square_axes = (d.x.abs() - ex - h).max(d.y.abs() - ey - h);
    if square_axes > 0.0 {
        return square_axes;
    }
    // Axes of the rectangle (u, v): the square's half extent is h·(|a_x| + |a_y|).
    let su = h * (u.x.abs() + u.y.abs());
    let sv = h * (v.x.abs() + v.y.abs());
    square_axes.max(d.dot(&u).abs() - hl - su).max(d.dot(&v).abs() - hw - sv)
}

/// How far the rectangle (centre `c`, heading `u`, half sides `hl`, `hw`) can be inflated
/// as a box before it touches the closed square of half side `h` at `sq`: the largest gap of
/// the four separating axes over the rate inflating closes it (< 0: they overlap now).
fn rect_square_inflation_gap(c: Point2<f64>, u: Vector2<f64>, hl: f64, hw: f64, sq: &[f64; 2], h: f64) -> f64 {
    let v = Vector2::new(-u.y, u.x);
    let d = Vector2::new(sq[0] - c.x, sq[1] - c.y);
    let (ex, ey) = rect_extents(u, hl, hw);
    let rate = u.x.abs() + u.y.abs();
    let su = h * rate;
    let square_axes = larger(d.x.abs() - ex - h, d.y.abs() - ey - h) / rate;
    larger(larger(square_axes, d.dot(&u).abs() - hl - su), d.dot(&v).abs() - hw - su)
}

/// The larger of two numbers in one instruction, where `f64::max` takes several on the
/// default x86-64 target to prefer a number over a NaN (in the exact phase's per-cell gaps:
/// 3.4 % of the sweep's instructions on the bench's 200, callgrind). With a NaN it gives
/// `b`; a NaN gap fails every `>` test, so no cell passes on one.
fn larger(a: f64, b: f64) -> f64 {
    if a > b { a } else { b }
}

/// The smaller of two numbers, one instruction (as [`larger`]).
fn smaller(a: f64, b: f64) -> f64 {
    if a < b { a } else { b }
}

/// Half extents in x and y of the rectangle with heading `u` and half sides `hl` (along u)
/// and `hw`.
fn rect_extents(u: Vector2<f64>, hl: f64, hw: f64) -> (f64, f64) {
    (hl * u.x.abs() + hw * u.y.abs(), hl * u.y.abs() + hw * u.x.abs())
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
    let point_square = |p: Point2<f64>| {
        let (dx, dy) = (p.x.clamp(x0, x1) - p.x, p.y.clamp(y0, y1) - p.y);
        (dx * dx + dy * dy).sqrt()
    };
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

    /// The rectangle's clearance is negative exactly where it overlaps a blocking cell (by
    /// sampling its interior), and moving it by less than the clearance keeps it clear.
    #[test]
    fn rectangle_clearance_is_negative_on_overlap_and_a_safe_slack() {
        let map = crate::map::generate::default_map();
        let c = CollisionChecker::new(&map, &SystemParams::default(), &CheckerOptions::default()).unwrap();
        let (w, h) = map.size_m();
        let (hl, hw) = (0.7, 0.35);
        let (mut blocked, mut clear) = (0, 0);
        for k in 0..400u32 {
            let f = |m: u32| f64::from((k * m) % 997) / 997.0;
            let center = map.origin() + Vector2::new(f(389) * w, f(541) * h);
            let theta = f(613) * std::f64::consts::TAU;
            let u = Vector2::new(theta.cos(), theta.sin());
            let v = Vector2::new(-u.y, u.x);
            let gap = c.exact_rect_clearance(center, u, hl, hw, 0.05);
            let inside = |p: Point2<f64>| {
                let (ix, iy) = map.cell_of(p);
                map.blocked(ix, iy)
            };
            let overlaps = (0..=40).any(|i| {
                (0..=20).any(|j| {
                    let (a, b) = (f64::from(i) / 20.0 - 1.0, f64::from(j) / 10.0 - 1.0);
                    inside(center + 0.999 * (a * hl * u + b * hw * v))
                })
            });
            if overlaps {
                assert!(gap < 0.0, "rectangle {k} overlaps a blocking cell, clearance {gap}");
                blocked += 1;
            } else if gap > 0.0 {
                clear += 1;
                for d in 0..16 {
                    let phi = f64::from(d) * std::f64::consts::TAU / 16.0;
                    let moved = center + 0.99 * gap * Vector2::new(phi.cos(), phi.sin());
                    assert!(c.exact_rect_clearance(moved, u, hl, hw, 0.05) >= 0.0, "rectangle {k} moved by {gap}");
                }
            }
        }
        assert!(blocked > 20 && clear > 20, "blocked {blocked}, clear {clear}");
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
