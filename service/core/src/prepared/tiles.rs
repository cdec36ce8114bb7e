//! The lazy part: 64 × 64-cell tiles of masks, cut from the threshold grids on first use,
//! and the lookups the sweep makes in them.

use super::build::{G_IN_ROBOT, G_IN_TABLE, G_OUT_ROBOT, G_OUT_TABLE, Group};
use super::{BINS, CellMasks, PreparedMap, TILE, prefetch, round_hint};
use nalgebra::Point2;
use std::collections::HashMap;
use std::sync::OnceLock;
use std::sync::atomic::Ordering;
use std::time::Instant;

/// One built tile: a palette of distinct cell masks and each cell's index into it.
#[derive(Debug)]
pub(super) struct Tile {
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

impl PreparedMap {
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
}
