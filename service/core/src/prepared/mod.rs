//! A map prepared once for the sweep planner ([`crate::planner::sweep`]): for every cell c
//! (a map cell, or one of the [`MAX_CELL`] squares a coarser map's cells are split into; the
//! human's pivot anywhere in the closed cell) and every orientation bin b (N = 256 bins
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
//! The eager part is `build.rs`, the tiles and the lookups in them `tiles.rs`, the query-time
//! bounds read from the distance transform `bounds.rs`.
//!
//! The preparation is keyed ([`PreparedMap::key`]) by the checker's map fingerprint (grid,
//! placement, footprint), its safety margin, the wide threshold and the bin count, so a
//! sweep planner refuses a preparation of another map instead of planning on stale masks.

mod bounds;
mod build;
mod tiles;

use crate::collision::CollisionChecker;
use crate::map::floor_to_i64;
use crate::system::SystemParams;
use bounds::OuterDisc;
use build::{BitGrid, Group};
use nalgebra::{Point2, Vector2};
use serde::{Deserialize, Serialize};
use std::f64::consts::{PI, TAU};
use std::sync::OnceLock;
use std::sync::atomic::{AtomicU64, Ordering};
use tiles::Tile;

/// Orientation bins per turn.
pub const BINS: usize = 256;
/// Width of one bin (rad).
pub const BIN_WIDTH: f64 = TAU / BINS as f64;
/// Cells per tile side (one 64-bit word per tile row).
const TILE: usize = 64;
/// Smallest cell a coarser map's cells are split into. Masks are conservative by a cell's
/// radius, so a map of 10 cm cells prepared at 5 cm has more deviations decided by its
/// masks: on willow at 10 cm, of 200 deviations of 6 m, 111 certified and 14 proven instead
/// of 75 and 10, and the median solve 146 000 instructions instead of 376 000, for 61 MB
/// instead of 17 (docs/sweep-log.md, part 3f). Finer than 5 cm is not worth it: willow at
/// 5 cm prepared at 2.5 cm took 3.7 times the memory, and its 200 solves as many
/// instructions (part 3b).
pub const MAX_CELL: f64 = 0.05;
/// Most cells a split preparation may have: an 80 × 60 m floor at [`MAX_CELL`] (the issue's
/// bound on time and memory), so that no coarse map of a large area is split into more.
const MAX_SPLIT_CELLS: usize = 1600 * 1200;
/// Inner covering circles of the table.
const TABLE_COVER: usize = 8;
/// Outer inscribed discs of the table.
const TABLE_INSCRIBED: usize = 5;
/// Radius of the discs inscribed in the table's corners, relative to the inscribed discs'.
const CORNER_RADIUS_FRACTION: f64 = 0.3;
/// Sub-bins of the sharp query-time outer test ([`PreparedMap::sub_bin_slack`]), each tested
/// with its own δ: a bin is blocked only where all of them are. At 16 (0.09°, 3.4 mm of the
/// robot's travel at 2.2 m) the band's sharp proofs close passages that 4 left open: on 200
/// deviations of 6 m on each shared map, 3 of the 8 left undecided are proven (willow at
/// 5 cm's 1, gdc floor 4's 2 of 3); in instructions the bench's 200 take 44 % fewer, gdc
/// floor 4's 35 % fewer, intel's 7 % more (docs/sweep-log.md, part 3d).
pub const SHARP_SPLIT: usize = 16;
/// Elements per bin of the fine proof's lattice ([`PreparedMap::fine_element_slack`]).
pub const FINE_SPLIT: usize = 4;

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

/// The masks of every cell of a map for one footprint, margin and bin count.
#[derive(Debug)]
pub struct PreparedMap {
    key: u64,
    options: PrepareOptions,
    system: SystemParams,
    margin: f64,
    /// Padded grid placement: the checker's, its cells split on a map coarser than [`MAX_CELL`].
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
    sharp_units: Vec<Vector2<f64>>,
    /// Unit vectors of the fine proof's element centres (index b·`FINE_SPLIT` + q).
    fine_units: Vec<Vector2<f64>>,
    /// Half bin width, widened for floating point.
    delta: f64,
    base_ms: f64,
    tiles_ns: AtomicU64,
    tiles_built: AtomicU64,
    tile_bytes: AtomicU64,
    /// The checker the planner resolves the band with: the same map, a 1 mm margin.
    band: CollisionChecker,
}

impl PreparedMap {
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

    /// The prepared cell containing `p` (as [`crate::map::Map::cell_of`] does, but in the
    /// padded grid: the map's cells within a blocking ring one map cell wide, split on a map
    /// coarser than [`MAX_CELL`]).
    pub fn cell_of(&self, p: Point2<f64>) -> (i64, i64) {
        // Saturating casts without a libm call; NaN becomes 0, which lies in the blocking ring.
        (floor_to_i64((p.x - self.origin.x) * self.inv_res), floor_to_i64((p.y - self.origin.y) * self.inv_res))
    }

    /// The padded-grid cells holding `p` − ε and `p` + ε (ε in cells, per axis, far above
    /// the rounding of `p`'s grid coordinates): a box of cells rounded outwards, as
    /// `floor(x ∓ ε)` give it, or a cell wider where x ∓ 2ε − ½ falls on a tie of the
    /// rounding. Each corner is an integer n with |n − (x ∓ 2ε − ½)| ≤ ½, so the lower one is
    /// below x − ε and the upper one above x + ε − 1. (Four `floor_to_i64` cost ~45
    /// instructions a level of the sweep's masks' pass, callgrind; these roundings ~16.)
    /// Meaningful for points in the padded grid (the map's cells lie inside its blocking ring);
    /// elsewhere a corner may be any value outside the grid.
    pub fn cell_span(&self, p: Point2<f64>, eps: f64) -> ((i64, i64), (i64, i64)) {
        let (x, y) = self.grid_coords(p);
        let ((x0, x1), (y0, y1)) = (outward_cells(x, eps), outward_cells(y, eps));
        ((x0, y0), (x1, y1))
    }

    /// `p` in padded-grid units: cell (ix, iy) spans [ix, ix + 1) × [iy, iy + 1).
    pub fn grid_coords(&self, p: Point2<f64>) -> (f64, f64) {
        ((p.x - self.origin.x) * self.inv_res, (p.y - self.origin.y) * self.inv_res)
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
}

/// Centre of bin b: bins tile [−π, π), bin b covers [−π + b·w, −π + (b + 1)·w].
pub fn bin_center(b: usize) -> f64 {
    -PI + (b as f64 + 0.5) * BIN_WIDTH
}

/// The centre of sub-bin q of bin b split into `split` sub-bins.
fn sub_bin_center(b: usize, q: usize, split: usize) -> f64 {
    let sub = BIN_WIDTH / split as f64;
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

/// [`PreparedMap::cell_span`] on one axis: floor(x − ε) and floor(x + ε), or one cell
/// further out where the rounding ties.
fn outward_cells(x: f64, eps: f64) -> (i64, i64) {
    // (The offsets apart from x, so that a loop computes them once.)
    let (lo, hi) = (-2.0 * eps - 0.5, 2.0 * eps - 0.5);
    (round_hint(x + lo), round_hint(x + hi))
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
#[cfg(test)]
mod tests {
    use super::*;

    /// The cells `cell_span` gives hold floor(x ∓ ε) at the most one cell further out, at
    /// cell boundaries, ε from them, ties of the rounding and in between.
    #[test]
    fn cell_spans_round_outwards_by_at_most_a_cell() {
        let eps = 2e-8;
        let mut xs = vec![0.5, 1.0, 7.25, 1_234.999_999, 1e5 + 0.3];
        for k in [1.0, 2.0, 17.0, 640.0, 99_999.0] {
            for d in [0.0, eps, -eps, 2.0 * eps, -2.0 * eps, 0.5, 0.5 + 2.0 * eps, 0.5 - 2.0 * eps, 1e-12, -1e-12] {
                xs.push(k + d);
            }
        }
        for x in xs {
            let (lo, hi) = outward_cells(x, eps);
            let (floor_lo, floor_hi) = ((x - eps).floor() as i64, (x + eps).floor() as i64);
            assert!(lo == floor_lo || lo == floor_lo - 1, "{x}: {lo} against {floor_lo}");
            assert!(hi == floor_hi || hi == floor_hi + 1, "{x}: {hi} against {floor_hi}");
        }
        // Away from boundaries and ties, exactly the floors.
        assert_eq!(outward_cells(7.25, eps), (7, 7));
        assert_eq!(outward_cells(3.0, eps), (2, 3));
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
