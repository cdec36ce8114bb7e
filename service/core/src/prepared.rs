//! A map prepared once for the sweep planner ([`crate::planner::sweep`]): for every map cell c
//! (the human's pivot anywhere in the closed cell) and every orientation bin b (N = 256 bins
//! of width w = 2π/N, centre θ_b, half width δ = w/2), four 256-bit masks over the bins:
//!
//! - `maybe_free` (OUTER approximation): bit b is cleared only if *every* configuration
//!   (p, θ), p in the cell, |θ − θ_b| ≤ δ, is blocked under SPEC §4's exact rule (no margin);
//! - `free`, `free_margin`, `free_wide` (INNER approximations): bit b is set only if every
//!   such configuration keeps the robot disc and the table at a distance ≥ 0, ≥ the checker's
//!   safety margin, ≥ [`PrepareOptions::wide_clearance`] from every blocking square. The human
//!   disc does not depend on θ: the planner checks it along the actual path, exactly.
//!
//! # Why the bits are sound
//!
//! Distances come from one exact Euclidean distance transform on the *half-cell lattice*
//! (points at multiples of res/2 in the padded grid). A lattice point is "blocked" when it
//! lies in a closed blocking square. For any lattice point y, the nearest point of the union
//! of closed squares is `clamp(y, square)` for the nearest square, whose coordinates are y's
//! own or a square's edge — both multiples of res/2 — so it is a blocked lattice point: the
//! transform gives the exact distance d(y) from y to the blocking set.
//!
//! A part of the footprint is a disc of radius r whose centre sits at distance o from the
//! human's pivot along θ: x = p + o·u(θ). For p in cell c (centre c̄, |p − c̄| ≤ R_pos =
//! res/√2) and θ in bin b (|u(θ) − u(θ_b)| ≤ δ), x is within R_pos + o·δ of c̄ + o·u(θ_b),
//! which is within e (≤ res/(2√2), the largest rounding error over the bins) of a lattice
//! point y. Distance to a set is 1-Lipschitz, so with s = R_pos + o·δ + e:
//! - d(y) − s > r + τ ⇒ the disc keeps clearance > τ for all of them (inner, τ ∈ {0, margin,
//!   wide});
//! - d(y) + s < r ⇒ the open disc reaches into the blocking set for all of them, and an open
//!   disc that meets a closed square shares interior points with it (outer).
//!
//! The table (a rectangle) is covered by 8 circles along its axis for the inner test (their
//! union contains the rectangle, so their clearance bounds the table's) and contains 5
//! inscribed discs of radius min(length, width)/2 for the outer test (if one of them overlaps
//! a square, the table does). The human disc is inscribed in the footprint too: where it is
//! certainly blocked for every p in the cell (d(c̄) + R_pos < r_h) the cell is "human blocked"
//! and its `maybe_free` is empty. δ is widened by 1e-6 relative so the floating-point θ of a
//! plan (θ0 plus whole bin steps) stays inside the certified bin.
//!
//! Conservatism at 5 cm cells and the default footprint: an inner bit needs about 8 cm of
//! clearance beyond its threshold (R_pos 3.5 cm, rounding ≤ 1.8 cm, o·δ ≤ 2.7 cm), an outer bit
//! is cleared only when a disc reaches about 8 cm into an obstacle. What lies between is the
//! *band*, which the planner resolves with exact checks.
//!
//! # How it is built
//!
//! Eagerly, once: the half-cell transform and, per (part group, threshold, lattice parity), a
//! bit grid "distance beyond the threshold" (8 thresholds × 4 parities, a few MB). Lazily, per
//! tile of 64 × 64 cells behind a [`OnceLock`] (thread-safe, `&self`): for each row of the
//! tile and each bin, the 64 cells' bits are shifted words of those grids (a circle's offset
//! o·u(θ_b) is a fixed lattice shift per bin), ANDed over the circles, then transposed from
//! (bin, cell) to (cell, bin). Equal cells share one entry (a palette per tile), so open space
//! costs two bytes a cell; a tile where the human is blocked everywhere stores nothing.
//! [`PreparedMap::prepare_all`] builds every tile (two threads).
//!
//! The preparation is keyed ([`PreparedMap::key`]) by the checker's map fingerprint (grid,
//! placement, footprint), its safety margin, the wide threshold and the bin count, so a
//! sweep planner refuses a preparation of another map instead of planning on stale masks.

use crate::collision::{CollisionChecker, squared_distance_transform};
use crate::map::floor_to_i64;
use crate::system::SystemParams;
use nalgebra::{Point2, Vector2};
use serde::{Deserialize, Serialize};
use std::collections::HashMap;
use std::f64::consts::{PI, SQRT_2, TAU};
use std::sync::OnceLock;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Instant;

/// Orientation bins per turn.
pub const BINS: usize = 256;
/// Width of one bin (rad).
pub const BIN_WIDTH: f64 = TAU / BINS as f64;
/// Cells per tile side (one 64-bit word per tile row).
const TILE: usize = 64;
/// Inner covering circles of the table.
const TABLE_COVER: usize = 8;
/// Outer inscribed discs of the table.
const TABLE_INSCRIBED: usize = 5;
/// Radius of the discs inscribed in the table's corners, relative to the inscribed discs'.
const CORNER_RADIUS_FRACTION: f64 = 0.3;
/// Sub-bins of the sharp query-time outer test (and elements of the fine proof's lattice per
/// bin: [`PreparedMap::sub_bin_slack`]).
pub const SHARP_SPLIT: usize = 4;

/// How far (m) the sharp test looks for the table's clearance: the slack it can report, so
/// that a bin near an obstacle is tested again after the human has moved that far rather
/// than at every level (~3 cm apart), at the cost of a wider search per test.
const RECT_SLACK: f64 = 0.05;

/// A set of orientation bins: bit b of word b / 64 is bin b.
pub type BinMask = [u64; 4];

/// The masks of one cell. See the module docs for what each bit certifies.
///
/// Two cache lines: the sweep's certified pass reads the three inner planes of every cell it
/// passes (the first 96 bytes), the proofs the outer one.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
#[repr(C, align(64))]
pub struct CellMasks {
    /// Inner: certainly at least the wide clearance clear.
    pub free_wide: BinMask,
    /// Inner: certainly at least the safety margin clear.
    pub free_margin: BinMask,
    /// Inner: robot and table certainly clear (distance ≥ 0).
    pub free: BinMask,
    /// Outer: a cleared bit is certainly blocked (exact model).
    pub maybe_free: BinMask,
}

impl CellMasks {
    /// The masks of a cell outside the map or where the human is blocked: nothing is free.
    pub const EMPTY: &'static CellMasks =
        &CellMasks { maybe_free: [0; 4], free: [0; 4], free_margin: [0; 4], free_wide: [0; 4] };

    /// Inner plane `plane`: 0 free, 1 margin, 2 wide.
    pub fn inner(&self, plane: usize) -> &BinMask {
        match plane {
            2 => &self.free_wide,
            1 => &self.free_margin,
            _ => &self.free,
        }
    }
}

/// One disc of the query-time outer test, in the frame of the human's pivot and θ.
#[derive(Debug, Clone, Copy)]
struct OuterDisc {
    /// Its centre's offset along θ and to the left of it (m).
    along: f64,
    left: f64,
    radius: f64,
    /// |offset|: how far its centre moves per radian of θ.
    lever: f64,
    /// lever·δ + 10 µm − radius, with δ half a bin: the lattice test's tolerance over a bin.
    tolerance: f64,
}

/// Settings of a preparation (part of its key).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PrepareOptions {
    /// Clearance (m) of the "wide" plane the planner prefers when it can; a value that is not
    /// finite or is below the safety margin makes the wide plane the margin plane.
    pub wide_clearance: f64,
}

impl Default for PrepareOptions {
    fn default() -> Self {
        Self { wide_clearance: 0.10 }
    }
}

/// What a preparation cost so far.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct PrepareStats {
    /// Wall time of the eager part ([`PreparedMap::new`]), ms.
    pub base_ms: f64,
    /// Summed wall time of the tiles built so far, ms.
    pub tiles_ms: f64,
    /// Tiles built so far (of `tiles_total`).
    pub tiles_built: u64,
    /// Tiles in the map.
    pub tiles_total: u64,
    /// Bytes held: the bit grids plus every tile built so far.
    pub bytes: u64,
}

/// One built tile: a palette of distinct cell masks and each cell's index into it.
#[derive(Debug)]
struct Tile {
    index: Box<[u16]>,
    entries: Box<[CellMasks]>,
    /// Bit x of word y: cell (x, y) of the tile is human blocked.
    human_blocked: Box<[u64; TILE]>,
}

/// A cell's place among the tiles: its tile's slot and coordinates, and its own in the tile.
struct TileCell<'a> {
    slot: &'a OnceLock<Option<Tile>>,
    tile: (usize, usize),
    local: (usize, usize),
}

/// A bit grid over one parity class of the half-cell lattice, padded so that shifted reads
/// stay inside; reads outside give `fill`.
#[derive(Debug)]
struct BitGrid {
    /// Words per row.
    stride: usize,
    rows: usize,
    /// Columns and rows of padding before index 0.
    pad: i64,
    data: Vec<u64>,
    fill: bool,
}

impl BitGrid {
    fn new(cols: usize, rows: usize, pad: i64, fill: bool) -> Self {
        let total_cols = cols + 2 * pad as usize + TILE;
        let stride = total_cols.div_ceil(64) + 1;
        let rows = rows + 2 * pad as usize;
        let word = if fill { u64::MAX } else { 0 };
        Self { stride, rows, pad, data: vec![word; stride * rows], fill }
    }

    fn set(&mut self, x: usize, y: usize, v: bool) {
        let (x, y) = (x + self.pad as usize, y + self.pad as usize);
        let (w, b) = (y * self.stride + x / 64, x % 64);
        if v {
            self.data[w] |= 1 << b;
        } else {
            self.data[w] &= !(1 << b);
        }
    }

    /// Bits x0 .. x0 + 64 of row y (bit i = column x0 + i).
    fn row64(&self, x0: i64, y: i64) -> u64 {
        let (x, y) = (x0 + self.pad, y + self.pad);
        let fill = if self.fill { u64::MAX } else { 0 };
        if y < 0 || y as usize >= self.rows || x < 0 {
            return fill;
        }
        let (w, b) = (x as usize / 64, x as usize % 64);
        if w + 1 >= self.stride {
            return fill;
        }
        let row = &self.data[y as usize * self.stride..(y as usize + 1) * self.stride];
        if b == 0 { row[w] } else { (row[w] >> b) | (row[w + 1] << (64 - b)) }
    }

    fn bytes(&self) -> usize {
        self.data.len() * 8
    }
}

/// A lattice shift: which parity grid, and the offset in its columns and rows.
#[derive(Debug, Clone, Copy)]
struct Shift {
    parity: usize,
    dx: i64,
    dy: i64,
}

/// Circles of one part group sharing thresholds: their shift per bin.
#[derive(Debug)]
struct Group {
    /// `shifts[circle * BINS + bin]`.
    shifts: Vec<Shift>,
    circles: usize,
}

/// The masks of every cell of a map for one footprint, margin and bin count.
#[derive(Debug)]
pub struct PreparedMap {
    key: u64,
    options: PrepareOptions,
    system: SystemParams,
    margin: f64,
    /// Padded grid placement (the checker's).
    origin: Point2<f64>,
    res: f64,
    /// 1 / `res`: lookups multiply (a division's latency is that of ~4 multiplications).
    inv_res: f64,
    width: usize,
    height: usize,
    tiles_x: usize,
    tiles: Vec<OnceLock<Option<Tile>>>,
    /// Inner robot (3 planes), inner table (3 planes), outer robot, outer table: × 4 parities.
    grids: Vec<BitGrid>,
    human: BitGrid,
    inner_robot: Group,
    inner_table: Group,
    outer_robot: Group,
    outer_table: Group,
    /// Exact distance (m) from each half-cell lattice point to the blocking set, for the
    /// planner's query-time refinements (row-major, `lattice_w` per row).
    dist: Vec<f32>,
    lattice_w: usize,
    lattice_h: usize,
    /// (offset along θ, radius) of the inner covering circles (robot, table cover) and the
    /// outer inscribed ones (robot, table inscribed).
    inner_circles: Vec<(f64, f64)>,
    /// The outer discs: the robot, the table's inscribed discs and its corner discs.
    outer_discs: Vec<OuterDisc>,
    /// The lever of the table's corners about the human's pivot (m per radian).
    table_lever: f64,
    /// How far a point of the table can lie outside its outer discs (m), sampled.
    table_gap: f64,
    /// Slack below which [`Self::sharp_outer_slack`] can block a bin (m).
    sharp_near: f64,
    /// Unit vectors of the bin centres.
    units: Vec<Vector2<f64>>,
    /// Unit vectors of the sharp test's sub-bin centres (index b·`SHARP_SPLIT` + q): a
    /// `sin_cos` per test was ~5 % of a sharp proof (callgrind).
    sub_units: Vec<Vector2<f64>>,
    /// Half bin width, widened for floating point.
    delta: f64,
    base_ms: f64,
    tiles_ns: AtomicU64,
    tiles_built: AtomicU64,
    tile_bytes: AtomicU64,
    /// The checker the planner resolves the band with: the same map, a 1 mm margin.
    band: CollisionChecker,
}

/// Indices into `grids` (times 4, plus the parity).
const G_IN_ROBOT: usize = 0; // 0, 1, 2: free, margin, wide
const G_IN_TABLE: usize = 3; // 3, 4, 5
const G_OUT_ROBOT: usize = 6;
const G_OUT_TABLE: usize = 7;

impl PreparedMap {
    /// Prepares `checker`'s map and footprint (the eager part: the half-cell distance
    /// transform and the threshold bit grids; tiles follow lazily or by [`Self::prepare_all`]).
    pub fn new(checker: &CollisionChecker, options: PrepareOptions) -> Self {
        let started = Instant::now();
        let system = *checker.system();
        let margin = checker.safety_margin();
        let (width, height, blocked) = checker.padded_grid();
        let (origin, res) = checker.grid_placement();
        let wide = if options.wide_clearance.is_finite() { options.wide_clearance.max(margin) } else { margin };

        // The half-cell lattice: (2W + 1) × (2H + 1) points; point (i, j) lies in cell square
        // (cx, cy) when 2cx ≤ i ≤ 2cx + 2 and likewise in y.
        let (fw, fh) = (2 * width + 1, 2 * height + 1);
        let cell_blocked = |cx: i64, cy: i64| {
            cx < 0 || cy < 0 || cx >= width as i64 || cy >= height as i64 || blocked[cy as usize * width + cx as usize]
        };
        let mut fine = vec![false; fw * fh];
        // Cell columns (rows) a lattice index lies in: one inside a cell, two on an edge.
        let cells_at = |i: i64| if i % 2 == 1 { [(i - 1) / 2, (i - 1) / 2] } else { [i / 2 - 1, i / 2] };
        for j in 0..fh as i64 {
            let cys = cells_at(j);
            for i in 0..fw as i64 {
                let cxs = cells_at(i);
                let b = cxs.iter().any(|&cx| cys.iter().any(|&cy| cell_blocked(cx, cy)));
                fine[j as usize * fw + i as usize] = b;
            }
        }
        let d2 = squared_distance_transform(&fine, fw, fh);
        drop(fine);

        let half = 0.5 * res;
        let r_pos = res / SQRT_2;
        let delta = 0.5 * BIN_WIDTH * (1.0 + 1e-6) + 1e-12;
        let mid = 0.5 * system.pivot_distance;
        let seg = system.table_length / TABLE_COVER as f64;
        let cover_r = (0.5 * seg).hypot(0.5 * system.table_width);
        let cover: Vec<f64> =
            (0..TABLE_COVER).map(|k| mid - 0.5 * system.table_length + (k as f64 + 0.5) * seg).collect();
        let inscribed_r = 0.5 * system.table_length.min(system.table_width);
        let span = 0.5 * system.table_length - inscribed_r;
        let inscribed: Vec<f64> =
            (0..TABLE_INSCRIBED).map(|k| mid - span + 2.0 * span * k as f64 / (TABLE_INSCRIBED - 1) as f64).collect();
        let robot = [system.pivot_distance];

        // Shifts and the largest rounding error of a group.
        let group = |offsets: &[f64]| {
            let mut shifts = Vec::with_capacity(offsets.len() * BINS);
            let mut err: f64 = 0.0;
            for &o in offsets {
                for b in 0..BINS {
                    let t = bin_center(b);
                    let v = Vector2::new(o * t.cos(), o * t.sin()) / half;
                    let (kx, ky) = (v.x.round(), v.y.round());
                    err = err.max((v - Vector2::new(kx, ky)).norm() * half);
                    let (kx, ky) = (kx as i64, ky as i64);
                    let (px, py) = ((1 + kx).rem_euclid(2), (1 + ky).rem_euclid(2));
                    let (dx, dy) = ((1 + kx - px).div_euclid(2), (1 + ky - py).div_euclid(2));
                    shifts.push(Shift { parity: (py * 2 + px) as usize, dx, dy });
                }
            }
            let o_max = offsets.iter().fold(0.0f64, |a, &o| a.max(o.abs()));
            (Group { shifts, circles: offsets.len() }, r_pos + o_max * delta + err)
        };
        let (inner_robot, s_ir) = group(&robot);
        let (inner_table, s_it) = group(&cover);
        let (outer_robot, s_or) = group(&robot);
        let (outer_table, s_ot) = group(&inscribed);

        // Threshold grids in half-cell units: "free" grids hold d > T, "blocked" grids d < A.
        let pad = ((system.reach() + res) / res).ceil() as i64 + 2;
        let (cols, rows) = (width + 1, height + 1);
        let free_threshold = |r: f64, tau: f64, s: f64| ((r + tau + s) / half).powi(2);
        let blocked_threshold = |r: f64, s: f64| ((r - s).max(0.0) / half).powi(2);
        let specs: [(bool, f64); 8] = [
            (true, free_threshold(system.robot_radius, 0.0, s_ir)),
            (true, free_threshold(system.robot_radius, margin, s_ir)),
            (true, free_threshold(system.robot_radius, wide, s_ir)),
            (true, free_threshold(cover_r, 0.0, s_it)),
            (true, free_threshold(cover_r, margin, s_it)),
            (true, free_threshold(cover_r, wide, s_it)),
            (false, blocked_threshold(system.robot_radius, s_or)),
            (false, blocked_threshold(inscribed_r, s_ot)),
        ];
        let mut grids = Vec::with_capacity(32);
        for &(is_free, t) in &specs {
            for parity in 0..4 {
                let (px, py) = (parity % 2, parity / 2);
                // Outside the lattice everything blocks: free grids read 0, blocked grids 1.
                let mut g = BitGrid::new(cols, rows, pad, !is_free);
                for l in 0..rows {
                    let fy = 2 * l + py;
                    if fy >= fh {
                        continue;
                    }
                    for j in 0..cols {
                        let fx = 2 * j + px;
                        if fx >= fw {
                            continue;
                        }
                        let d = d2[fy * fw + fx];
                        g.set(j, l, if is_free { f64::from(d) > t } else { f64::from(d) < t });
                    }
                }
                grids.push(g);
            }
        }
        // Human blocked everywhere in the cell: d(c̄) + R_pos < r_h, at cell centres (parity 3).
        let mut human = BitGrid::new(cols, rows, pad, true);
        let h_t = ((system.human_radius - r_pos).max(0.0) / half).powi(2);
        for l in 0..height {
            for j in 0..width {
                human.set(j, l, f64::from(d2[(2 * l + 1) * fw + 2 * j + 1]) < h_t);
            }
        }
        let dist: Vec<f32> = d2.iter().map(|&d| (f64::from(d).sqrt() * half) as f32).collect();
        drop(d2);
        let inner_circles: Vec<(f64, f64)> = std::iter::once((system.pivot_distance, system.robot_radius))
            .chain(cover.iter().map(|&o| (o, cover_r)))
            .collect();
        let corner_r = CORNER_RADIUS_FRACTION * inscribed_r;
        let (corner_a, corner_l) = (0.5 * system.table_length - corner_r, 0.5 * system.table_width - corner_r);
        let corners = [(-1.0, -1.0), (-1.0, 1.0), (1.0, -1.0), (1.0, 1.0)]
            .map(|(sa, sl): (f64, f64)| (mid + sa * corner_a, sl * corner_l, corner_r));
        let disc_offsets: Vec<(f64, f64, f64)> = std::iter::once((system.pivot_distance, 0.0, system.robot_radius))
            .chain(inscribed.iter().map(|&o| (o, 0.0, inscribed_r)))
            .chain(corners)
            .collect();
        let table_lever = (0.5 * system.pivot_distance + 0.5 * system.table_length).hypot(0.5 * system.table_width);
        let table_gap = cover_gap(&system, &disc_offsets[1..]);
        // A sub-bin's centre lies within ¾ of a bin's δ of the bin's: a disc can block a
        // sub-bin where its slack at the bin is below 1.5·o·δ, the table where a disc's is
        // below the cover gap plus 2·o·δ.
        let outer_discs: Vec<OuterDisc> = disc_offsets
            .iter()
            .map(|&(along, left, radius)| {
                let lever = along.hypot(left);
                OuterDisc { along, left, radius, lever, tolerance: lever * delta + 1e-5 - radius }
            })
            .collect();
        let o_max = outer_discs.iter().fold(0.0f64, |m, d| m.max(d.lever));
        let sharp_near = (table_gap + 2.0 * o_max * delta).max(1.5 * o_max * delta) + 1e-3;
        let units = (0..BINS).map(|b| Vector2::new(bin_center(b).cos(), bin_center(b).sin())).collect();
        let sub_units = (0..BINS * SHARP_SPLIT)
            .map(|f| {
                let (sin, cos) = sub_bin_center(f / SHARP_SPLIT, f % SHARP_SPLIT).sin_cos();
                Vector2::new(cos, sin)
            })
            .collect();

        let (tiles_x, tiles_y) = (width.div_ceil(TILE), height.div_ceil(TILE));
        let key = Self::key_for(checker, &options);
        let band = checker.with_safety_margin(0.001).unwrap_or_else(|_| checker.clone());
        Self {
            key,
            options,
            system,
            margin,
            origin,
            res,
            inv_res: 1.0 / res,
            width,
            height,
            tiles_x,
            tiles: (0..tiles_x * tiles_y).map(|_| OnceLock::new()).collect(),
            grids,
            human,
            inner_robot,
            inner_table,
            outer_robot,
            outer_table,
            dist,
            lattice_w: fw,
            lattice_h: fh,
            inner_circles,
            outer_discs,
            table_lever,
            table_gap,
            sharp_near,
            units,
            sub_units,
            delta,
            base_ms: started.elapsed().as_secs_f64() * 1e3,
            tiles_ns: AtomicU64::new(0),
            tiles_built: AtomicU64::new(0),
            tile_bytes: AtomicU64::new(0),
            band,
        }
    }

    /// The key a preparation of `checker` with `options` has: map fingerprint, footprint,
    /// safety margin, wide threshold and bin count.
    pub fn key_for(checker: &CollisionChecker, options: &PrepareOptions) -> u64 {
        let mut h = crate::collision::Fnv::new();
        h.word(checker.map_fingerprint());
        h.word(checker.safety_margin().to_bits());
        h.word(options.wide_clearance.to_bits());
        h.word(BINS as u64);
        h.0
    }

    /// This preparation's key (see [`Self::key_for`]).
    pub fn key(&self) -> u64 {
        self.key
    }

    /// The options it was prepared with.
    pub fn options(&self) -> &PrepareOptions {
        &self.options
    }

    /// The footprint it was prepared for.
    pub fn system(&self) -> &SystemParams {
        &self.system
    }

    /// The safety margin of the `free_margin` plane.
    pub fn safety_margin(&self) -> f64 {
        self.margin
    }

    /// The 1 mm-margin checker the sweep resolves the band with (same map and footprint).
    pub fn band_checker(&self) -> &CollisionChecker {
        &self.band
    }

    /// Cell size (m).
    pub fn resolution(&self) -> f64 {
        self.res
    }

    /// The padded-grid cell containing `p` (as [`crate::map::Map::cell_of`] does, but in the
    /// padded grid, whose cell (1, 1) is the map's (0, 0)).
    pub fn cell_of(&self, p: Point2<f64>) -> (i64, i64) {
        // Saturating casts without a libm call; NaN becomes 0, which lies in the blocking ring.
        (floor_to_i64((p.x - self.origin.x) * self.inv_res), floor_to_i64((p.y - self.origin.y) * self.inv_res))
    }

    /// `p` in padded-grid units: cell (ix, iy) spans [ix, ix + 1) × [iy, iy + 1).
    pub fn grid_coords(&self, p: Point2<f64>) -> (f64, f64) {
        ((p.x - self.origin.x) * self.inv_res, (p.y - self.origin.y) * self.inv_res)
    }

    /// The masks of padded cell (ix, iy) and whether the human is blocked everywhere in it
    /// (builds its tile if needed). Outside the grid: empty masks, human blocked.
    pub fn masks(&self, ix: i64, iy: i64) -> (&CellMasks, bool) {
        let Some(TileCell { slot, tile: (tx, ty), local: (lx, ly) }) = self.tile_of(ix, iy) else {
            return (CellMasks::EMPTY, true);
        };
        match slot.get_or_init(|| self.build_tile(tx, ty)) {
            None => (CellMasks::EMPTY, true),
            Some(tile) => {
                let masks = tile.entries.get(usize::from(tile.index[ly * TILE + lx])).unwrap_or(CellMasks::EMPTY);
                (masks, tile.human_blocked[ly] >> lx & 1 == 1)
            }
        }
    }

    /// Starts loading what [`Self::masks`] (where its tile is built: this never builds one)
    /// and [`Self::point_clearance`] read at each of `points` into the cache, a cell's masks
    /// once for a run of points in it.
    pub fn prefetch_along(&self, points: &[Point2<f64>]) {
        let mut last_cell = None;
        for &p in points {
            let (gx, gy) = self.grid_coords(p);
            let cell = (round_hint(gx - 0.5), round_hint(gy - 0.5));
            if last_cell != Some(cell)
                && let Some(TileCell { slot, local: (lx, ly), .. }) = self.tile_of(cell.0, cell.1)
                && let Some(Some(tile)) = slot.get()
            {
                if let Some(masks) = tile.index.get(ly * TILE + lx).and_then(|&k| tile.entries.get(usize::from(k))) {
                    let line = std::ptr::from_ref(masks).cast::<i8>();
                    prefetch(line);
                    prefetch(line.wrapping_add(64));
                }
                prefetch(std::ptr::from_ref(&tile.human_blocked[ly]).cast());
            }
            last_cell = Some(cell);
            let (i, j) = (round_hint(2.0 * gx) as usize, round_hint(2.0 * gy) as usize);
            if i < self.lattice_w
                && let Some(d) = self.dist.get(j.saturating_mul(self.lattice_w).saturating_add(i))
            {
                prefetch(std::ptr::from_ref(d).cast());
            }
        }
    }

    /// Where padded cell (ix, iy) lies among the tiles; `None` outside the grid.
    fn tile_of(&self, ix: i64, iy: i64) -> Option<TileCell<'_>> {
        if ix < 0 || iy < 0 || ix >= self.width as i64 || iy >= self.height as i64 {
            return None;
        }
        let (ix, iy) = (ix as usize, iy as usize);
        let slot = self.tiles.get((iy / TILE) * self.tiles_x + ix / TILE)?;
        Some(TileCell { slot, tile: (ix / TILE, iy / TILE), local: (ix % TILE, iy % TILE) })
    }

    /// Builds every tile now, on up to two threads (the service calls this at start so that
    /// no request pays for a tile).
    pub fn prepare_all(&self) {
        let n = self.tiles.len();
        std::thread::scope(|scope| {
            for part in 0..2 {
                scope.spawn(move || {
                    for t in (part..n).step_by(2) {
                        let _ = self.masks(((t % self.tiles_x) * TILE) as i64, ((t / self.tiles_x) * TILE) as i64);
                    }
                });
            }
        });
    }

    /// What the preparation cost so far.
    pub fn stats(&self) -> PrepareStats {
        let grids: usize =
            self.grids.iter().map(BitGrid::bytes).sum::<usize>() + self.human.bytes() + self.dist.len() * 4;
        PrepareStats {
            base_ms: self.base_ms,
            tiles_ms: self.tiles_ns.load(Ordering::Relaxed) as f64 / 1e6,
            tiles_built: self.tiles_built.load(Ordering::Relaxed),
            tiles_total: self.tiles.len() as u64,
            bytes: grids as u64 + self.tile_bytes.load(Ordering::Relaxed),
        }
    }

    /// The distance (m) from `x`'s nearest half-cell lattice point y to the blocking set, and
    /// |x − y| (m): d(y) − |x − y| ≤ dist(x) ≤ d(y) + |x − y|, up to 10 µm of f32 rounding
    /// (callers add it). Outside the lattice everything blocks: (0, 0).
    fn lattice_distance(&self, x: Point2<f64>) -> (f64, f64) {
        let (half, per_half) = (0.5 * self.res, 2.0 * self.inv_res);
        let (fx, fy) = ((x.x - self.origin.x) * per_half, (x.y - self.origin.y) * per_half);
        // Nearest lattice point (no libm rounding: the default target lacks SSE4.1), ties to
        // even; any lattice point gives a valid bound, and a value off the grid fails the
        // range test. Two `floor_to_i64` here cost 5.4 % of the sweep's instructions on the
        // bench's 200 (callgrind).
        let (i, j) = (round_hint(fx), round_hint(fy));
        // (A negative index is past any width as unsigned: one test a coordinate.)
        if !((i as u64) < self.lattice_w as u64 && (j as u64) < self.lattice_h as u64) {
            return (0.0, 0.0);
        }
        let d = self.dist.get(j as usize * self.lattice_w + i as usize).map_or(0.0, |&d| f64::from(d));
        let (ex, ey) = (fx - i as f64, fy - j as f64);
        (d, (ex * ex + ey * ey).sqrt() * half)
    }

    /// A lower bound (m) on the distance from `p` to the blocking set (the half-cell
    /// transform's: within about res/(2√2) of the truth, sharper than the cell clearance).
    pub fn point_clearance(&self, p: Point2<f64>) -> f64 {
        let (d, e) = self.lattice_distance(p);
        d - e - 1e-5
    }

    /// Query-time inner bound: a lower bound (m) on the clearance of the robot disc and the
    /// table over every configuration with the human within `rho` of `c` and θ in bin `b`
    /// (≤ 0: not certified). Sharper than the cell masks: no cell radius, exact rounding.
    /// With `whole_bin` false, θ is exactly the bin's centre (a step that keeps its bin).
    pub fn inner_clearance(&self, c: Point2<f64>, rho: f64, b: usize, whole_bin: bool) -> f64 {
        let delta = if whole_bin { self.delta } else { 1e-12 };
        let u = self.units[b % BINS];
        let mut best = f64::INFINITY;
        for &(o, r) in &self.inner_circles {
            let (d, e) = self.lattice_distance(c + o * u);
            best = best.min(d - e - rho - o * delta - r - 1e-5);
            if best <= 0.0 {
                break;
            }
        }
        best
    }

    /// Query-time outer test: true when every configuration with the human at `p` and θ in
    /// bin `b` is certainly blocked (an inscribed disc reaches into the blocking set).
    pub fn certainly_blocked_at(&self, p: Point2<f64>, b: usize) -> bool {
        (0..self.outer_discs.len()).any(|c| self.outer_disc_slack(p, b, c) < 0.0)
    }

    /// Discs of the query-time outer test ([`Self::outer_disc_slack`]).
    pub fn outer_discs(&self) -> usize {
        self.outer_discs.len()
    }

    /// The query-time outer test of one inscribed disc `c`: negative when it reaches into the
    /// blocking set for every configuration with the human at `p` and θ in bin `b` (then
    /// all of them are blocked); otherwise a lower bound L ≥ 0 such that the test also fails
    /// with the human anywhere within L of `p`, θ in the same bin. (The test reads d(y) +
    /// |x − y|, an upper bound on the true distance D(x) of the disc's centre x; D(x) ≥
    /// d(y) − |x − y|, D is 1-Lipschitz and x moves with the human.)
    pub fn outer_disc_slack(&self, p: Point2<f64>, b: usize, c: usize) -> f64 {
        let u = self.units[b % BINS];
        let Some(disc) = self.outer_discs.get(c) else { return f64::INFINITY };
        let (d, e) = self.lattice_distance(p + disc.along * u + disc.left * Vector2::new(-u.y, u.x));
        let tolerance = disc.tolerance;
        if d + e + tolerance < 0.0 { d + e + tolerance - 1e-12 } else { (d - e + tolerance).max(0.0) }
    }

    /// Slack (m) of [`Self::outer_disc_slack`] below which [`Self::sharp_outer_slack`] can
    /// block a bin.
    pub fn sharp_near(&self) -> f64 {
        self.sharp_near
    }

    /// The query-time outer test made sharp, for bins [`Self::outer_disc_slack`] leaves open
    /// near an obstacle: bin `b` split into `SHARP_SPLIT` sub-bins, each with its own δ
    /// (a quarter of the bin's o·δ), and each disc's distance exact (the checker's) instead
    /// of the lattice's. Negative when every sub-bin is certainly blocked with the human at
    /// `p`; otherwise a lower bound L ≥ 0 such that the test also fails with the human
    /// anywhere within L of `p` (the exact distances of a sub-bin that is not blocked, each
    /// 1-Lipschitz).
    pub fn sharp_outer_slack(&self, p: Point2<f64>, b: usize) -> f64 {
        for q in 0..SHARP_SPLIT {
            let slack = self.sub_bin_slack(p, (b % BINS) * SHARP_SPLIT + q);
            if slack >= 0.0 {
                return slack;
            }
        }
        -1.0
    }

    /// The sharp outer test for the orientations within `delta` of `theta`: negative when
    /// every configuration with the human at `p` and such an orientation is certainly
    /// blocked (a disc by the lattice distance, or the table's exact rectangle shrunk by how
    /// far its points move within `delta`); otherwise a slack L ≥ 0 as in
    /// [`Self::outer_disc_slack`].
    pub fn orientation_slack(&self, p: Point2<f64>, theta: f64, delta: f64) -> f64 {
        let (sin, cos) = theta.sin_cos();
        self.heading_slack(p, Vector2::new(cos, sin), delta)
    }

    /// [`Self::orientation_slack`] over sub-bin `f` (b·[`SHARP_SPLIT`] + q: also the fine
    /// proof's lattice element, the same angle up to a rounding that δ's 10⁻¹² padding
    /// covers): its centre ± half its width, widened for floating point. The centre's unit
    /// vector is computed at preparation: a `sin_cos` per test was 2 % of the fine proof's
    /// instructions on the bench's slowest deviation (callgrind).
    pub fn sub_bin_slack(&self, p: Point2<f64>, f: usize) -> f64 {
        let delta = 0.5 * (BIN_WIDTH / SHARP_SPLIT as f64) * (1.0 + 1e-6) + 1e-12;
        self.heading_slack(p, self.sub_units[f % (BINS * SHARP_SPLIT)], delta)
    }

    /// [`Self::orientation_slack`] for the orientation of unit vector `u`.
    fn heading_slack(&self, p: Point2<f64>, u: Vector2<f64>, delta: f64) -> f64 {
        let v = Vector2::new(-u.y, u.x);
        let mut slack = f64::INFINITY;
        // The least lower bound on D − r over the table's discs.
        let mut table_near = f64::INFINITY;
        for (c, disc) in self.outer_discs.iter().enumerate() {
            let (x, r) = (p + disc.along * u + disc.left * v, disc.radius);
            let (mut d, mut e) = self.lattice_distance(x);
            let tolerance = disc.lever * delta + 1e-5 - r;
            if d + e + tolerance >= 0.0 && d - e + tolerance < 0.0 {
                // Undecided at the lattice's rounding: the exact distance decides.
                (d, e) = (self.band.exact_distance_within(x, r), 0.0);
            }
            if d + e + tolerance < 0.0 {
                return d + e + tolerance - 1e-12;
            }
            slack = slack.min((d - e + tolerance).max(0.0));
            if c > 0 {
                table_near = table_near.min(d - e - r);
            }
        }
        // The table itself where a disc is close enough that the discs' cover gap may hide an
        // overlap (a square overlapping the table lies within the gap of some disc).
        if table_near < self.table_gap {
            let sys = &self.system;
            let (hl, hw) = (0.5 * sys.table_length, 0.5 * sys.table_width);
            let erosion = self.table_lever * delta + 1e-5;
            let center = sys.table_center_at(p, u);
            if hl <= erosion || hw <= erosion {
                return 0.0;
            }
            // The shrunk rectangle moves with the human (θ fixed): it stays clear while the
            // human moves less than its clearance, so that is the test's slack too (a
            // slack of 0 had it tested again at every level).
            let gap = self.band.exact_rect_clearance(center, u, hl - erosion, hw - erosion, RECT_SLACK);
            if gap < 0.0 {
                return -1.0;
            }
            return slack.min((gap - 1e-9).max(0.0));
        }
        slack.min(table_near - self.table_gap)
    }

    /// One plane's 64 cells of a tile row for bin `b`: the AND (free grids) or OR (blocked
    /// grids) over the group's circles of the shifted threshold grid.
    fn row_word(&self, group: &Group, grid: usize, b: usize, x0: i64, y: i64, is_free: bool) -> u64 {
        let mut acc = if is_free { u64::MAX } else { 0 };
        for c in 0..group.circles {
            let s = group.shifts[c * BINS + b];
            let w = self.grids[grid * 4 + s.parity].row64(x0 + s.dx, y + s.dy);
            if is_free { acc &= w } else { acc |= w }
        }
        acc
    }

    fn build_tile(&self, tx: usize, ty: usize) -> Option<Tile> {
        let started = Instant::now();
        let x0 = (tx * TILE) as i64;
        let mut human_blocked = Box::new([u64::MAX; TILE]);
        for (r, hb) in human_blocked.iter_mut().enumerate() {
            let y = (ty * TILE + r) as i64;
            let valid =
                if x0 + TILE as i64 <= self.width as i64 { u64::MAX } else { (1u64 << (self.width - tx * TILE)) - 1 };
            if (y as usize) < self.height {
                *hb = self.human.row64(x0, y) | !valid;
            }
        }
        if human_blocked.iter().all(|&w| w == u64::MAX) {
            self.account(started, 0);
            return None;
        }
        let mut index = vec![0u16; TILE * TILE].into_boxed_slice();
        let mut entries: Vec<CellMasks> = vec![CellMasks::default()];
        let mut seen: HashMap<CellMasks, u16> = HashMap::new();
        seen.insert(CellMasks::default(), 0);
        // words[plane][bin]: bit x = cell x of the row.
        let mut words = [[0u64; BINS]; 4];
        for r in 0..TILE {
            let hb = human_blocked[r];
            if hb == u64::MAX {
                continue;
            }
            let y = (ty * TILE + r) as i64;
            // b is a bin, not just an index: it picks each circle's shift too.
            #[allow(clippy::needless_range_loop)]
            for b in 0..BINS {
                let blocked = self.row_word(&self.outer_robot, G_OUT_ROBOT, b, x0, y, false)
                    | self.row_word(&self.outer_table, G_OUT_TABLE, b, x0, y, false);
                words[0][b] = !(blocked | hb);
                for plane in 0..3 {
                    words[plane + 1][b] = self.row_word(&self.inner_robot, G_IN_ROBOT + plane, b, x0, y, true)
                        & self.row_word(&self.inner_table, G_IN_TABLE + plane, b, x0, y, true);
                }
            }
            // Transpose (bin, cell) → (cell, bin), 64 × 64 blocks.
            let mut per_cell = [[[0u64; 4]; 4]; TILE];
            for (plane, plane_words) in words.iter().enumerate() {
                for q in 0..4 {
                    let mut block = [0u64; 64];
                    block.copy_from_slice(&plane_words[q * 64..(q + 1) * 64]);
                    transpose64(&mut block);
                    for x in 0..TILE {
                        per_cell[x][plane][q] = block[x];
                    }
                }
            }
            for (x, m) in per_cell.iter().enumerate() {
                if hb >> x & 1 == 1 {
                    continue; // human blocked: empty masks (entry 0)
                }
                let masks = CellMasks { maybe_free: m[0], free: m[1], free_margin: m[2], free_wide: m[3] };
                let next = entries.len() as u16;
                let id = *seen.entry(masks).or_insert_with(|| {
                    entries.push(masks);
                    next
                });
                index[r * TILE + x] = id;
            }
        }
        let bytes = index.len() * 2 + entries.len() * std::mem::size_of::<CellMasks>() + TILE * 8;
        self.account(started, bytes);
        Some(Tile { index, entries: entries.into_boxed_slice(), human_blocked })
    }

    fn account(&self, started: Instant, bytes: usize) {
        self.tiles_ns.fetch_add(started.elapsed().as_nanos() as u64, Ordering::Relaxed);
        self.tiles_built.fetch_add(1, Ordering::Relaxed);
        self.tile_bytes.fetch_add(bytes as u64, Ordering::Relaxed);
    }
}

/// How far (m) a point of the table can lie outside the union of `discs` ((along, left,
/// radius) from the human's pivot): the largest min_c(|y − c| − r_c) over a grid of the
/// rectangle, plus the grid's half diagonal (the function is 1-Lipschitz in y).
fn cover_gap(system: &SystemParams, discs: &[(f64, f64, f64)]) -> f64 {
    const STEPS: usize = 64;
    let (mid, hl, hw) = (0.5 * system.pivot_distance, 0.5 * system.table_length, 0.5 * system.table_width);
    let (sx, sy) = (2.0 * hl / STEPS as f64, 2.0 * hw / STEPS as f64);
    let mut gap: f64 = 0.0;
    for i in 0..=STEPS {
        for j in 0..=STEPS {
            let (x, y) = (mid - hl + i as f64 * sx, -hw + j as f64 * sy);
            let outside = discs.iter().map(|&(a, l, r)| (x - a).hypot(y - l) - r).fold(f64::INFINITY, f64::min);
            gap = gap.max(outside);
        }
    }
    gap + 0.5 * sx.hypot(sy)
}

/// Centre of bin b: bins tile [−π, π), bin b covers [−π + b·w, −π + (b + 1)·w].
pub fn bin_center(b: usize) -> f64 {
    -PI + (b as f64 + 0.5) * BIN_WIDTH
}

/// The centre of sub-bin q of bin b in the sharp test (`SHARP_SPLIT` sub-bins a bin).
fn sub_bin_center(b: usize, q: usize) -> f64 {
    let sub = BIN_WIDTH / SHARP_SPLIT as f64;
    bin_center(b) - 0.5 * BIN_WIDTH + (q as f64 + 0.5) * sub
}

/// The bin containing θ (any unwrapped angle) and θ's offset from that bin's centre, in
/// [−w/2, w/2].
pub fn bin_of(theta: f64) -> (usize, f64) {
    let local = (theta + PI).rem_euclid(TAU) / BIN_WIDTH;
    let b = (local.floor().max(0.0) as usize).min(BINS - 1);
    (b, (local - b as f64 - 0.5) * BIN_WIDTH)
}

/// x rounded to an integer (ties to even) where −0.5 ≤ x < 2⁵¹, in two instructions (adding
/// 2⁵² leaves the integer in the mantissa), and elsewhere a value outside 0..2⁵¹: enough for
/// an index that is range-checked anyway. Rust's saturating `as` casts cost ~6 instructions
/// each, about 30 % of [`PreparedMap::prefetch_along`]'s (callgrind).
fn round_hint(x: f64) -> i64 {
    const TWO_52: f64 = 4_503_599_627_370_496.0;
    (x + TWO_52).to_bits().wrapping_sub(TWO_52.to_bits()) as i64
}

/// A hint to load the cache line holding `p`; never reads `p` (a no-op off x86-64).
#[inline(always)]
pub(crate) fn prefetch(p: *const i8) {
    #[cfg(target_arch = "x86_64")]
    // SAFETY: SSE is part of the x86-64 baseline, and a prefetch never faults or reads into
    // the program: it only hints the cache, whatever the address.
    #[allow(unsafe_code)]
    unsafe {
        std::arch::x86_64::_mm_prefetch::<{ std::arch::x86_64::_MM_HINT_T0 }>(p);
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = p;
}

/// In-place transpose of a 64 × 64 bit matrix (row i = word i, column j = bit j).
fn transpose64(a: &mut [u64; 64]) {
    let mut j = 32usize;
    let mut m: u64 = 0x0000_0000_FFFF_FFFF;
    while j != 0 {
        let mut k = 0usize;
        while k < 64 {
            // Swap the upper-right and lower-left j × j blocks.
            let t = ((a[k] >> j) ^ a[k + j]) & m;
            a[k] ^= t << j;
            a[k + j] ^= t;
            k = (k + j + 1) & !j;
        }
        j >>= 1;
        m ^= m << j;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    #[allow(clippy::needless_range_loop)] // i, j are the matrix's row and column
    fn transpose_is_a_transpose() {
        let mut a = [0u64; 64];
        for (i, w) in a.iter_mut().enumerate() {
            *w = (i as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ (1 << i);
        }
        let orig = a;
        transpose64(&mut a);
        for i in 0..64 {
            for j in 0..64 {
                assert_eq!(a[j] >> i & 1, orig[i] >> j & 1, "{i} {j}");
            }
        }
    }

    #[test]
    fn round_hint_rounds_in_range_and_leaves_the_grid_elsewhere() {
        for (x, r) in [(0.0, 0), (0.49, 0), (0.51, 1), (3.4, 3), (1234.6, 1235), (2e15, 2_000_000_000_000_000)] {
            assert_eq!(round_hint(x), r, "{x}");
        }
        // Below −0.5, NaN and beyond 2⁵¹: negative or beyond any grid, never a valid index.
        for x in [-0.6, -1.0, -1e9, -1e300, f64::NAN, f64::NEG_INFINITY, f64::INFINITY, 1e300] {
            assert!(!(0..1 << 51).contains(&round_hint(x)), "{x}: {}", round_hint(x));
        }
    }

    #[test]
    fn bins_cover_the_circle() {
        for t in [-PI, -1.0, 0.0, 0.5 * BIN_WIDTH, 3.0, PI - 1e-12, 7.0, -20.0] {
            let (b, f) = bin_of(t);
            assert!(f.abs() <= 0.5 * BIN_WIDTH + 1e-12, "{t}: {f}");
            let back = bin_center(b) + f;
            assert!(((back - t) / TAU - ((back - t) / TAU).round()).abs() < 1e-12, "{t}");
        }
    }
}
