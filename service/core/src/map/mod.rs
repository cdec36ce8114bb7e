//! Occupancy maps: the grid every other part plans on.
//!
//! Cells are stored bottom-up (`iy = 0` is the lowest row, like the world's y axis), so the
//! image flip of ROS maps happens exactly once, when a file is read or written ([`ros`]).

pub mod generate;
pub mod ros;

use nalgebra::Point2;
use std::path::PathBuf;

/// What one cell of the grid holds (SPEC §3). Unknown and occupied both block.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum CellState {
    /// Known free: p < `free_thresh`.
    Free = 0,
    /// Known occupied: p > `occupied_thresh`.
    Occupied = 1,
    /// Neither; blocks like an obstacle, since nothing says it is free.
    Unknown = 2,
}

impl CellState {
    /// Whether a footprint may overlap this cell.
    pub fn blocks(self) -> bool {
        self != CellState::Free
    }
}

/// A rectangular occupancy grid placed in the world frame.
///
/// Cell `(ix, iy)` is the closed square
/// `[ox + ix·res, ox + (ix+1)·res] × [oy + iy·res, oy + (iy+1)·res]`;
/// everything outside the grid blocks.
#[derive(Debug, Clone, PartialEq)]
pub struct Map {
    resolution: f64,
    origin: Point2<f64>,
    width: usize,
    height: usize,
    cells: Vec<CellState>,
    /// The YAML file this map came from, if any (echoed in plan JSON).
    pub source: Option<PathBuf>,
}

/// A window's placement did not fit any cell of the map.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum GridError {
    /// The grid has no cell.
    #[error("a map must have at least one cell (got {width} x {height})")]
    Empty {
        /// Columns asked for.
        width: usize,
        /// Rows asked for.
        height: usize,
    },
    /// The cell side is not a positive finite number.
    #[error("resolution must be finite and > 0 (got {0})")]
    BadResolution(f64),
    /// The origin's x or y is NaN or infinite.
    #[error("origin must be finite (got {0}, {1})")]
    BadOrigin(f64, f64),
    /// The cell vector's length is not `width * height`.
    #[error("{cells} cells given for a {width} x {height} grid")]
    SizeMismatch {
        /// Cells given.
        cells: usize,
        /// Columns.
        width: usize,
        /// Rows.
        height: usize,
    },
    /// A window's side is not a positive finite number.
    #[error("window size must be finite and > 0 (got {0})")]
    BadWindow(f64),
}

/// `x.floor() as i64` without the `floor` call: the default x86-64 target has no SSE4.1
/// rounding instruction, so `floor` is a libm call, and this runs for every point sample
/// of GuidanceNet's image. Same result for every input: the cast saturates (absurd
/// coordinates stay outside the grid instead of wrapping) and NaN gives 0 either way.
pub(crate) fn floor_to_i64(x: f64) -> i64 {
    let t = x as i64;
    if (t as f64) > x { t.saturating_sub(1) } else { t }
}

impl Map {
    /// Builds a map from bottom-up cells (`cells[iy * width + ix]`).
    pub fn from_cells(
        width: usize,
        height: usize,
        resolution: f64,
        origin: Point2<f64>,
        cells: Vec<CellState>,
    ) -> Result<Self, GridError> {
        if width == 0 || height == 0 {
            return Err(GridError::Empty { width, height });
        }
        if !(resolution.is_finite() && resolution > 0.0) {
            return Err(GridError::BadResolution(resolution));
        }
        if !(origin.x.is_finite() && origin.y.is_finite()) {
            return Err(GridError::BadOrigin(origin.x, origin.y));
        }
        if cells.len() != width * height {
            return Err(GridError::SizeMismatch { cells: cells.len(), width, height });
        }
        Ok(Self { resolution, origin, width, height, cells, source: None })
    }

    /// A map of one state everywhere.
    pub fn filled(
        width: usize,
        height: usize,
        resolution: f64,
        origin: Point2<f64>,
        state: CellState,
    ) -> Result<Self, GridError> {
        Self::from_cells(width, height, resolution, origin, vec![state; width * height])
    }

    /// Side of a cell (m).
    pub fn resolution(&self) -> f64 {
        self.resolution
    }
    /// World position of the lower-left corner of the lower-left cell.
    pub fn origin(&self) -> Point2<f64> {
        self.origin
    }
    /// Columns (cells along x).
    pub fn width(&self) -> usize {
        self.width
    }
    /// Rows (cells along y).
    pub fn height(&self) -> usize {
        self.height
    }
    /// World extent `(width, height)` in metres.
    pub fn size_m(&self) -> (f64, f64) {
        (self.width as f64 * self.resolution, self.height as f64 * self.resolution)
    }

    /// The state of cell `(ix, iy)`; outside the grid is [`CellState::Unknown`].
    pub fn cell(&self, ix: i64, iy: i64) -> CellState {
        if ix < 0 || iy < 0 || ix >= self.width as i64 || iy >= self.height as i64 {
            return CellState::Unknown;
        }
        self.cells[iy as usize * self.width + ix as usize]
    }

    /// Sets cell `(ix, iy)`; ignores cells outside the grid.
    pub fn set_cell(&mut self, ix: i64, iy: i64, state: CellState) {
        if ix >= 0 && iy >= 0 && (ix as usize) < self.width && (iy as usize) < self.height {
            self.cells[iy as usize * self.width + ix as usize] = state;
        }
    }

    /// Whether cell `(ix, iy)` blocks (outside the grid always does).
    pub fn blocked(&self, ix: i64, iy: i64) -> bool {
        self.cell(ix, iy).blocks()
    }

    /// The cell containing world point `p` (cells are closed squares, so a point on a shared
    /// edge lies in both; this returns the one to its upper right).
    pub fn cell_of(&self, p: Point2<f64>) -> (i64, i64) {
        (floor_to_i64((p.x - self.origin.x) / self.resolution), floor_to_i64((p.y - self.origin.y) / self.resolution))
    }

    /// World position of the centre of cell `(ix, iy)`.
    pub fn cell_center(&self, ix: i64, iy: i64) -> Point2<f64> {
        Point2::new(
            self.origin.x + (ix as f64 + 0.5) * self.resolution,
            self.origin.y + (iy as f64 + 0.5) * self.resolution,
        )
    }

    /// Whether the point lies in a free cell (a point on a cell edge counts as blocked if any
    /// cell it touches blocks).
    pub fn point_free(&self, p: Point2<f64>) -> bool {
        let (ix, iy) = self.cell_of(p);
        if self.blocked(ix, iy) {
            return false;
        }
        let c = self.cell_center(ix, iy);
        let half = 0.5 * self.resolution;
        // Exactly on an edge or corner: the neighbouring closed squares contain p too.
        let on_left = (p.x - (c.x - half)).abs() < 1e-12;
        let on_bottom = (p.y - (c.y - half)).abs() < 1e-12;
        !(on_left && self.blocked(ix - 1, iy)
            || on_bottom && self.blocked(ix, iy - 1)
            || on_left && on_bottom && self.blocked(ix - 1, iy - 1))
    }

    /// Share of free cells, in [0, 1].
    pub fn free_fraction(&self) -> f64 {
        let free = self.cells.iter().filter(|c| !c.blocks()).count();
        free as f64 / self.cells.len() as f64
    }

    /// Cells in bottom-up order.
    pub fn cells(&self) -> &[CellState] {
        &self.cells
    }

    /// A square window of side `size` metres centred (to the nearest cell) on `center`,
    /// aligned with this map's cells so that every cell is copied exactly; parts outside the
    /// map are [`CellState::Unknown`].
    pub fn crop(&self, center: Point2<f64>, size: f64) -> Result<Map, GridError> {
        if !(size.is_finite() && size > 0.0) {
            return Err(GridError::BadWindow(size));
        }
        let n = ((size / self.resolution).round() as i64).max(1);
        let (cx, cy) = self.cell_of(center);
        let (x0, y0) = (cx - n / 2, cy - n / 2);
        let mut cells = Vec::with_capacity((n * n) as usize);
        for iy in y0..y0 + n {
            for ix in x0..x0 + n {
                cells.push(self.cell(ix, iy));
            }
        }
        let origin =
            Point2::new(self.origin.x + x0 as f64 * self.resolution, self.origin.y + y0 as f64 * self.resolution);
        let mut window = Map::from_cells(n as usize, n as usize, self.resolution, origin, cells)?;
        window.source = self.source.clone();
        Ok(window)
    }
}

/// Default side of the local windows that deviations, datasets and pictures use (SPEC §9).
pub const DEFAULT_WINDOW_M: f64 = 30.0;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crop_copies_cells_exactly_and_pads_with_unknown() {
        let mut map = Map::filled(10, 10, 0.5, Point2::new(-1.0, 2.0), CellState::Free).unwrap();
        map.set_cell(3, 4, CellState::Occupied);
        let w = map.crop(map.cell_center(3, 4), 2.0).unwrap();
        assert_eq!(w.width(), 4);
        let (ix, iy) = w.cell_of(map.cell_center(3, 4));
        assert_eq!(w.cell(ix, iy), CellState::Occupied);
        let corner = map.crop(map.cell_center(0, 0), 2.0).unwrap();
        assert_eq!(corner.cell(0, 0), CellState::Unknown);
    }

    #[test]
    fn points_on_an_edge_of_a_blocked_cell_are_blocked() {
        let mut map = Map::filled(4, 4, 1.0, Point2::origin(), CellState::Free).unwrap();
        map.set_cell(1, 1, CellState::Occupied);
        assert!(!map.point_free(Point2::new(2.0, 1.5)));
        assert!(map.point_free(Point2::new(2.01, 1.5)));
    }
}
