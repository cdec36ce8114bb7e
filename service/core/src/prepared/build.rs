//! The eager part of a preparation: the half-cell distance transform, the footprint's parts
//! as lattice shifts per bin, and the threshold bit grids the tiles are cut from.

use super::bounds::OuterDisc;
use super::{
    BIN_WIDTH, BINS, CORNER_RADIUS_FRACTION, FINE_SPLIT, MAX_CELL, MAX_SPLIT_CELLS, PrepareOptions, PreparedMap,
    SHARP_SPLIT, TABLE_COVER, TABLE_INSCRIBED, TILE,
};
use super::{bin_center, sub_bin_center};
use crate::collision::{CollisionChecker, squared_distance_transform};
use crate::system::SystemParams;
use nalgebra::Vector2;
use std::f64::consts::SQRT_2;
use std::sync::OnceLock;
use std::sync::atomic::AtomicU64;
use std::time::Instant;

/// Indices into `grids` (times 4, plus the parity).
pub(super) const G_IN_ROBOT: usize = 0; // 0, 1, 2: free, margin, wide
pub(super) const G_IN_TABLE: usize = 3; // 3, 4, 5
pub(super) const G_OUT_ROBOT: usize = 6;
pub(super) const G_OUT_TABLE: usize = 7;

impl PreparedMap {
    /// Prepares `checker`'s map and footprint (the eager part: the half-cell distance
    /// transform and the threshold bit grids; tiles follow lazily or by [`Self::prepare_all`]).
    pub fn new(checker: &CollisionChecker, options: PrepareOptions) -> Self {
        let started = Instant::now();
        let system = *checker.system();
        let margin = checker.safety_margin();
        let (map_width, map_height, map_blocked) = checker.padded_grid();
        let (origin, map_res) = checker.grid_placement();
        let split = cell_split(map_width, map_height, map_res);
        let blocked = split_cells(map_width, map_height, map_blocked, split);
        let (width, height, res) = (map_width * split, map_height * split, map_res / split as f64);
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
        // A sub-bin's centre lies within (1 − 1/SHARP_SPLIT)·δ of the bin's: a disc can block
        // a sub-bin where its slack at the bin is below (2 − 2/SHARP_SPLIT)·o·δ, the table
        // where a disc's is below the cover gap plus 2·o·δ.
        let outer_discs: Vec<OuterDisc> = disc_offsets
            .iter()
            .map(|&(along, left, radius)| {
                let lever = along.hypot(left);
                OuterDisc { along, left, radius, lever, tolerance: lever * delta + 1e-5 - radius }
            })
            .collect();
        let o_max = outer_discs.iter().fold(0.0f64, |m, d| m.max(d.lever));
        let sub_bins = 2.0 - 2.0 / SHARP_SPLIT as f64;
        let sharp_near = (table_gap + 2.0 * o_max * delta).max(sub_bins * o_max * delta) + 1e-3;
        let units = (0..BINS).map(|b| Vector2::new(bin_center(b).cos(), bin_center(b).sin())).collect();
        let sub_units = |split: usize| -> Vec<Vector2<f64>> {
            (0..BINS * split)
                .map(|f| {
                    let (sin, cos) = sub_bin_center(f / split, f % split, split).sin_cos();
                    Vector2::new(cos, sin)
                })
                .collect()
        };
        let (sharp_units, fine_units) = (sub_units(SHARP_SPLIT), sub_units(FINE_SPLIT));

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
            sharp_units,
            fine_units,
            delta,
            base_ms: started.elapsed().as_secs_f64() * 1e3,
            tiles_ns: AtomicU64::new(0),
            tiles_built: AtomicU64::new(0),
            tile_bytes: AtomicU64::new(0),
            band,
        }
    }
}

/// Cells per map cell side of a preparation of a `width` × `height` grid of `res` cells: the
/// most that keeps a cell at least [`MAX_CELL`] wide and the cells within [`MAX_SPLIT_CELLS`].
/// (Each map cell becomes split × split cells with its blocking: the same squares, so the
/// same obstacles and soundness, and cells whose masks are conservative by a smaller radius.)
pub(super) fn cell_split(width: usize, height: usize, res: f64) -> usize {
    let by_size = (res / MAX_CELL * (1.0 + 1e-9)).floor();
    let by_count = (MAX_SPLIT_CELLS as f64 / (width as f64 * height as f64).max(1.0)).sqrt().floor();
    let split = by_count.min(by_size);
    // (Written so that a NaN gives 1: `min` would drop it.)
    if by_size >= 1.0 && split >= 1.0 { split as usize } else { 1 }
}

/// `blocked` (`width` × `height`, row-major) with each cell split into `split` × `split`.
fn split_cells(width: usize, height: usize, blocked: &[bool], split: usize) -> std::borrow::Cow<'_, [bool]> {
    if split == 1 {
        return blocked.into();
    }
    let mut out = Vec::with_capacity(width * height * split * split);
    for row in blocked.chunks(width) {
        let wide: Vec<bool> = row.iter().flat_map(|&b| std::iter::repeat_n(b, split)).collect();
        for _ in 0..split {
            out.extend_from_slice(&wide);
        }
    }
    out.into()
}

/// A lattice shift: which parity grid, and the offset in its columns and rows.
#[derive(Debug, Clone, Copy)]
pub(super) struct Shift {
    pub(super) parity: usize,
    pub(super) dx: i64,
    pub(super) dy: i64,
}

/// Circles of one part group sharing thresholds: their shift per bin.
#[derive(Debug)]
pub(super) struct Group {
    /// `shifts[circle * BINS + bin]`.
    pub(super) shifts: Vec<Shift>,
    pub(super) circles: usize,
}

/// A bit grid over one parity class of the half-cell lattice, padded so that shifted reads
/// stay inside; reads outside give `fill`.
#[derive(Debug)]
pub(super) struct BitGrid {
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
    pub(super) fn row64(&self, x0: i64, y: i64) -> u64 {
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

    pub(super) fn bytes(&self) -> usize {
        self.data.len() * 8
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn coarse_cells_split_to_at_least_max_cell_within_the_cell_budget() {
        assert_eq!(cell_split(1000, 800, 0.05), 1);
        assert_eq!(cell_split(600, 500, 0.1), 2);
        assert_eq!(cell_split(600, 500, 0.099), 1);
        // 100 × 80 m at 5 cm would be 3.2 M cells.
        assert_eq!(cell_split(1000, 800, 0.1), 1);
        assert_eq!(cell_split(300, 200, 0.2), 4);
        // 2000 × 2000 cells of 20 cm split in 4 would be 64 M cells: no more than the budget.
        assert_eq!(cell_split(2000, 2000, 0.2), 1);
        assert_eq!(cell_split(1000, 1000, 0.2), 1);
        assert_eq!(cell_split(600, 600, 0.2), 2);
        assert_eq!(cell_split(0, 0, f64::NAN), 1);
    }

    #[test]
    fn split_cells_repeat_each_cell_in_a_square() {
        let blocked = [true, false, false, false, false, true];
        let split = split_cells(3, 2, &blocked, 2);
        let rows: Vec<&[bool]> = split.chunks(6).collect();
        let (t, f) = (true, false);
        assert_eq!(rows, [[t, t, f, f, f, f], [t, t, f, f, f, f], [f, f, f, f, t, t], [f, f, f, f, t, t]]);
        assert_eq!(&*split_cells(3, 2, &blocked, 1), &blocked);
    }
}
