//! The masks' pass of a solve: the human's disc along the path (exact), each inner segment's
//! certified planes from the cells its box touches, the sets of a plane, the plan's
//! extraction from them (a lazy walk), its certified clearance and its waypoints.

use super::{
    Levels, Objective, Sweep, Work, and, bits, dilate_within, has, is_empty, set, single, sweep_range, wrap_bin,
};
use crate::collision::State;
use crate::deviation::Deviation;
use crate::plan::Plan;
use crate::prepared::{BIN_WIDTH, BINS, BinMask, CellMasks, PreparedMap};
use nalgebra::Point2;

impl Sweep<'_> {
    /// Checks the human's disc along every piece of the path exactly and ANDs each inner
    /// segment's cells' three inner planes into `seg`.
    /// Err: the arc length where the human's disc is blocked.
    ///
    /// One pass a level, one lookup a cell: each level's point gets its cell once (a box's
    /// corner cells are the min and max of its points' cells, `cell_of` being monotone), the
    /// three planes are read in one lookup, and a cell the box before has just read is not
    /// looked up again ([`RecentCells`]). Reading all three at once costs less than listing
    /// the cells and reading the narrower planes later where the wide one fails (−12.5 % of
    /// a certified solve's instructions, callgrind). One distance lookup clears the human for
    /// as far along the path as it proves the wide clearance.
    pub(super) fn segments(&mut self, deviation: &Deviation, lv: &Levels, work: &mut Work) -> Result<(), f64> {
        let prepared = self.prepared.get();
        let path = deviation.path();
        // What this pass writes and reads, asked of the memory up front: the buffers (a band
        // solve before may have evicted them), then every level's cell masks and distance
        // (random reads in a preparation of tens of MB). The loads overlap instead of
        // stalling one level at a time.
        self.points.clear();
        self.seg.clear();
        self.reach.clear();
        prefetch_spare(&mut self.seg, lv.n);
        prefetch_spare(&mut self.points, lv.n + 1);
        prefetch_spare(&mut self.reach, lv.n + 1);
        path.points_at_into((0..lv.n + 1).map(|i| lv.s(i)), &mut self.points);
        prepared.prefetch_along(&self.points);
        human_along_path(prepared, path, lv, &self.points, self.checker.system().human_radius, work)?;

        let res = prepared.resolution();
        let eps = 1e-9 * res.max(1.0) / res; // in cells
        // The cells holding p − ε and p + ε: a box's cells are rounded outwards.
        let corners = |p: Point2<f64>| prepared.cell_span(p, eps);
        self.spans.clear();
        let mut between = InnerVertices::new(path);
        let mut here = corners(self.points[0]);
        let mut recent = RecentCells::default();
        let mut last_cells = None;
        for i in 0..lv.n {
            let next = corners(self.points[i + 1]);
            let (mut c0, mut c1) = (min_cell(here.0, next.0), max_cell(here.1, next.1));
            for k in between.of(lv, i) {
                let (p0, p1) = corners(path.points()[k]);
                (c0, c1) = (min_cell(c0, p0), max_cell(c1, p1));
            }
            here = next;
            let cells = (c0, c1);
            if last_cells == Some(cells)
                && let Some(&last) = self.seg.last()
            {
                self.seg.push(last);
                continue;
            }
            last_cells = Some(cells);
            // At 5 cm cells a segment's box spans at most 2 × 2 cells; on a finer map more;
            // a box wider than MAX_BOX_CELLS certifies nothing.
            let mut planes = [[0; 4]; 3];
            if c1.0 - c0.0 < MAX_BOX_CELLS && c1.1 - c0.1 < MAX_BOX_CELLS {
                let (mut acc, mut any) = ([[u64::MAX; 4]; 3], false);
                // (Exclusive ranges: an inclusive one's iterator costs more per step.)
                for iy in c0.1..c1.1 + 1 {
                    for ix in c0.0..c1.0 + 1 {
                        let (masks, human_blocked) = recent.get(prepared, ix, iy);
                        if !human_blocked {
                            any = true;
                            acc =
                                [and(acc[0], masks.free), and(acc[1], masks.free_margin), and(acc[2], masks.free_wide)];
                        }
                    }
                }
                if any {
                    planes = acc;
                }
            }
            self.seg.push(planes);
        }
        self.goal_side.clear();
        self.outer_sets.clear();
        Ok(())
    }

    /// Per inner segment, the box of the human's positions (its end points and the path's
    /// vertices between): what the query-time bounds need, filled when a search first does.
    pub(super) fn spans(&mut self, path: &crate::deviation::HumanPath, lv: &Levels) {
        self.spans.clear();
        let mut between = InnerVertices::new(path);
        for i in 0..lv.n {
            let (a, b) = (self.points[i], self.points[i + 1]);
            let (mut lo, mut hi) = (Point2::new(a.x.min(b.x), a.y.min(b.y)), Point2::new(a.x.max(b.x), a.y.max(b.y)));
            for p in &path.points()[between.of(lv, i)] {
                lo = Point2::new(lo.x.min(p.x), lo.y.min(p.y));
                hi = Point2::new(hi.x.max(p.x), hi.y.max(p.y));
            }
            self.spans.push((lo, hi));
        }
    }

    /// The forward inner sets of `plane` into `reach` (index = level); returns the last level
    /// reached (n: the goal). What a solve no plane certifies reports as `reach_s`.
    pub(super) fn forward(&mut self, plane: usize, lv: &Levels) -> usize {
        self.reach.clear();
        let mut here = single(lv.b0);
        self.reach.push(here);
        for (i, seg) in self.seg[..lv.n].iter().enumerate() {
            let next = if i == 0 { start_set(lv, seg[plane]) } else { dilate_within(here, lv.m, seg[plane]) };
            if is_empty(next) {
                return i;
            }
            self.reach.push(next);
            here = next;
        }
        lv.n
    }

    /// The backward-controllable inner sets of `plane` into `reach`: `reach[i]` the level-i
    /// bins from which certified steps reach S (`reach[n]` every bin). Returns whether a
    /// certified first step from θ0 enters them (a plan exists on the plane), and the levels
    /// propagated. A plan needs no forward pass: every state a certified step from the
    /// walk's state reaches is forward-reachable, so the walk inside these sets is the one
    /// inside their intersection with the forward sets.
    pub(super) fn controllable(&mut self, plane: usize, lv: &Levels) -> (bool, usize) {
        let first = start_set(lv, self.seg[0][plane]);
        if is_empty(first) {
            return (false, 0);
        }
        self.reach.clear();
        self.reach.resize(lv.n + 1, [u64::MAX; 4]);
        let mut here = [u64::MAX; 4];
        for i in (1..lv.n).rev() {
            here = dilate_within(here, lv.m, self.seg[i][plane]);
            if is_empty(here) {
                return (false, lv.n - i);
            }
            self.reach[i] = here;
        }
        (!is_empty(and(first, self.reach[1])), lv.n)
    }

    /// The plan the objective asks for, from the controllable sets of `plane`, which hold one
    /// ([`Self::controllable`]). Fills `bins`.
    pub(super) fn extract(&mut self, lv: &Levels, plane: usize) {
        match self.options.objective {
            Objective::Clearance => self.lazy_walk(lv, plane),
            Objective::Rotation => self.least_cost_walk(lv, plane, false),
            Objective::Centre => self.least_cost_walk(lv, plane, true),
        }
    }

    /// A greedy walk from the start through the controllable states that keeps its bin
    /// whenever that still reaches S, and otherwise turns the least.
    fn lazy_walk(&mut self, lv: &Levels, plane: usize) {
        self.bins.clear();
        self.bins.push(lv.b0);
        self.bins.push(nearest_first_step(lv, and(self.reach[1], start_set(lv, self.seg[0][plane]))));
        for i in 1..lv.n {
            // The nearest bin that a certified step reaches (every bin swept from `here` set in
            // the segment's mask) and from which S is still reachable.
            let step = greedy_step(self.bins[i], lv.m, self.seg[i][plane], self.reach[i + 1], 1);
            self.bins.push(step);
        }
    }

    /// The certified clearance of the robot and table along the chosen bins: per segment the
    /// highest plane that holds every swept bin.
    /// `refined`: this solve's query-time bounds are valid (else they are stale).
    pub(super) fn certified_clearance(&self, lv: &Levels, found: f64, margin: f64, wide: f64, refined: bool) -> f64 {
        let mut c = f64::INFINITY;
        for i in 0..lv.n {
            let swept = sweep_range(self.bins[i], self.bins[i + 1]);
            let covered = |plane: usize| and(swept, self.seg[i][plane]) == swept;
            let cache = if self.bins[i] == self.bins[i + 1] && i > 0 { &self.clb_stay } else { &self.clb };
            // Per bin: its query-time bound where computed, else (certified by the cell
            // masks) the pass's threshold; every bin of the pass's mask holds at least that.
            let refined = || {
                if !refined {
                    return found;
                }
                bits(swept).map(|b| cache.get(i, b).map_or(found, |c| c.max(found))).fold(f64::INFINITY, f64::min)
            };
            let here = if covered(2) {
                wide
            } else if covered(1) {
                margin
            } else {
                refined()
            };
            c = c.min(here.max(found));
            if c <= found {
                break; // (no segment counts less than `found`)
            }
        }
        c
    }

    /// The plan through `bins` (states of `grid`): unwrapped θ from θ0, equal steps merged.
    pub(super) fn plan(&self, deviation: &Deviation, lv: &Levels) -> Plan {
        let theta0 = deviation.theta0();
        let grid = self.grid;
        let step = |i: usize| grid.signed(self.bins[i + 1], self.bins[i]);
        let corner = |i: usize| i + 1 == lv.n || step(i) != step(i + 1);
        // (Sized once: grown push by push, a plan of ~60 corners reallocated five times.)
        let mut waypoints = Vec::with_capacity(2 + (1..lv.n).filter(|&i| corner(i)).count());
        waypoints.push(State::new(0.0, theta0));
        if lv.n == 0 {
            waypoints.push(State::new(lv.length, theta0));
            return Plan { waypoints };
        }
        let mut theta = theta0 - grid.offset + grid.signed(self.bins[1], grid.f0) as f64 * grid.step();
        if lv.n == 1 {
            waypoints.push(State::new(lv.length, theta));
            return Plan { waypoints };
        }
        // Level 1 is a corner unless the first step (from θ0) equals the next one.
        let first_equal = grid.offset == 0.0 && grid.signed(self.bins[1], grid.f0) == step(1);
        if !first_equal {
            waypoints.push(State::new(lv.s(1), theta));
        }
        for i in 1..lv.n {
            theta += step(i) as f64 * grid.step();
            if corner(i) {
                waypoints.push(State::new(lv.s(i + 1), theta));
            }
        }
        Plan { waypoints }
    }
}

/// Reserves room for `count` more elements in `v` and hints the cache to load the lines they
/// will be written to.
fn prefetch_spare<T>(v: &mut Vec<T>, count: usize) {
    v.reserve(count);
    let spare = &v.spare_capacity_mut()[..count];
    let (start, bytes) = (spare.as_ptr().cast::<i8>(), std::mem::size_of_val(spare));
    for offset in (0..bytes).step_by(64) {
        crate::prepared::prefetch(start.wrapping_add(offset));
    }
}

/// The bin a greedy step from bin `here` takes: `here` itself, else the nearest of the bins
/// up to `m` away (`sign`'s side first at equal distance) that is in `next` and whose sweep
/// from `here` lies in `mask`; `here` when there is none. (Off `mask`, only a step that
/// keeps its bin can be certified, so it stays.)
pub(super) fn greedy_step(here: usize, m: usize, mask: BinMask, next: BinMask, sign: i64) -> usize {
    if !has(mask, here) || has(next, here) {
        return here;
    }
    let (mut first, mut second) = (true, true);
    // (The wrap-around as a mask: BINS is a power of two and m ≤ BINS / 4.)
    let bin = |d: i64| (here as i64 + BINS as i64 + d) as usize & (BINS - 1);
    for d in 1..=m as i64 {
        let b = bin(sign * d);
        first &= has(mask, b);
        if first && has(next, b) {
            return b;
        }
        let b = bin(-sign * d);
        second &= has(mask, b);
        if second && has(next, b) {
            return b;
        }
        if !(first || second) {
            break;
        }
    }
    here
}

/// Of the level-1 bins in `first`, the one nearest θ0 (the start's least rotation).
pub(super) fn nearest_first_step(lv: &Levels, first: BinMask) -> usize {
    let mut best = (lv.b0, f64::INFINITY);
    for j in -(lv.m as i64 + 1)..=(lv.m as i64 + 1) {
        let b = wrap_bin(lv.b0 as i64 + j);
        let cost = (j as f64 * BIN_WIDTH - lv.f).abs();
        if has(first, b) && cost < best.1 {
            best = (b, cost);
        }
    }
    best.0
}

/// Most cells per side of one segment's box that the sweep reads.
const MAX_BOX_CELLS: i64 = 8;

/// The last cells a solve looked up, direct mapped by their coordinates: consecutive
/// segments' boxes share cells (on the bench's willow deviations a certified solve visits
/// ~350 cells and looks up ~160 of them), and a probe here is a few instructions where a
/// lookup in the tiles is ~70 (callgrind).
struct RecentCells<'a> {
    slots: [((i64, i64), &'a CellMasks, bool); RECENT_CELLS],
}

const RECENT_CELLS: usize = 8;

impl Default for RecentCells<'_> {
    fn default() -> Self {
        // (i64::MIN, i64::MIN) is no cell's coordinates.
        Self { slots: [((i64::MIN, i64::MIN), CellMasks::EMPTY, true); RECENT_CELLS] }
    }
}

impl<'a> RecentCells<'a> {
    /// Cell (ix, iy)'s masks, and whether the human is blocked everywhere in it.
    fn get(&mut self, prepared: &'a PreparedMap, ix: i64, iy: i64) -> (&'a CellMasks, bool) {
        let slot = &mut self.slots[(ix as usize).wrapping_add((iy as usize).wrapping_mul(3)) % RECENT_CELLS];
        if slot.0 != (ix, iy) {
            let (masks, human_blocked) = prepared.masks(ix, iy);
            *slot = ((ix, iy), masks, human_blocked);
        }
        (slot.1, slot.2)
    }
}

fn min_cell(a: (i64, i64), b: (i64, i64)) -> (i64, i64) {
    (a.0.min(b.0), a.1.min(b.1))
}

fn max_cell(a: (i64, i64), b: (i64, i64)) -> (i64, i64) {
    (a.0.max(b.0), a.1.max(b.1))
}

/// The human's disc along every piece of the path, exactly under SPEC §4 where the distance
/// field cannot clear it. One lookup at q with clearance c > wide clears the path for arc
/// length c − wide on from q (distance is 1-Lipschitz and arc length bounds distance), and
/// the plan's reported clearance never exceeds the wide clearance, so nothing is lost by not
/// looking closer there; the levels such a lookup clears are passed in one step.
/// Err: the start of the level segment where the disc is blocked.
fn human_along_path(
    prepared: &PreparedMap,
    path: &crate::deviation::HumanPath,
    lv: &Levels,
    points: &[Point2<f64>],
    r_h: f64,
    work: &mut Work,
) -> Result<(), f64> {
    let band = prepared.band_checker();
    let margin = prepared.safety_margin();
    let wide = prepared.options().wide_clearance.max(margin);
    let (vertex_s, vertices) = (path.vertex_s(), path.points());
    work.human_clearance = f64::INFINITY;
    let mut cleared_to = f64::NEG_INFINITY; // arc length up to which the human is ≥ wide clear
    let mut between = InnerVertices::new(path);
    let mut i = 0;
    while i < lv.n {
        let (s0, s1) = (lv.s(i), lv.s(i + 1));
        if s1 <= cleared_to {
            // Every piece up to the last level that the distance field has cleared holds the
            // wide clearance: on to the first level it has not, past its vertices. (Found
            // by division: a loop over those levels cost 1 % more of a certified solve.)
            let next = ((cleared_to / lv.ds).floor() as usize).clamp(i + 1, lv.n);
            let next = if lv.s(next) <= cleared_to { next } else { next - 1 }.max(i + 1);
            between.pass(lv.s(next));
            work.human_clearance = work.human_clearance.min(wide);
            i = next;
            continue;
        }
        // The pieces of the path between the two levels: (start, its s), …, (end, s1).
        let mut from = (points[i], s0);
        let inner = between.of(lv, i);
        for k in inner.start..=inner.end {
            let to = if k < inner.end { (vertices[k], vertex_s[k]) } else { (points[i + 1], s1) };
            if to.1 > cleared_to {
                let mid = Point2::from(0.5 * (from.0.coords + to.0.coords));
                let s_mid = 0.5 * (from.1 + to.1);
                let c_mid = prepared.point_clearance(mid) - r_h;
                let lower = c_mid - 0.5 * (to.0 - from.0).norm();
                if c_mid > wide {
                    cleared_to = cleared_to.max(s_mid + (c_mid - wide));
                }
                if to.1 <= cleared_to {
                    work.human_clearance = work.human_clearance.min(wide);
                } else if lower >= margin {
                    work.human_clearance = work.human_clearance.min(lower);
                } else {
                    work.checks += 1;
                    let c = band.exact_segment_disc_clearance(from.0, to.0, r_h);
                    if c < 0.0 {
                        return Err(s0);
                    }
                    work.human_clearance = work.human_clearance.min(c);
                }
            } else {
                work.human_clearance = work.human_clearance.min(wide);
            }
            from = to;
        }
        i += 1;
    }
    Ok(())
}

/// Walks the path's vertices that lie strictly inside the inner segments, one segment after
/// another in order (each vertex is passed once): a segment's box, the box of its human
/// positions and its human check all need the corners of the path between its two levels.
struct InnerVertices<'p> {
    vertex_s: &'p [f64],
    /// The first vertex not yet passed (vertex 0 is the start, level 0's point).
    next: usize,
}

impl<'p> InnerVertices<'p> {
    fn new(path: &'p crate::deviation::HumanPath) -> Self {
        Self { vertex_s: path.vertex_s(), next: 1 }
    }

    /// The indices of the vertices with s_i < s < s_{i+1}; segments must come in increasing i.
    fn of(&mut self, lv: &Levels, i: usize) -> std::ops::Range<usize> {
        let (s0, s1) = (lv.s(i), lv.s(i + 1));
        let s = self.vertex_s;
        // One pass, as arc lengths do not decrease: those at or before s_i come first.
        let mut first = self.next;
        while self.next < s.len() && s[self.next] < s1 {
            if s[self.next] <= s0 {
                first = self.next + 1;
            }
            self.next += 1;
        }
        first..self.next
    }

    /// Passes every vertex before arc length `s` (the segments up to a level at `s` skipped).
    fn pass(&mut self, s: f64) {
        while self.next < self.vertex_s.len() && self.vertex_s[self.next] < s {
            self.next += 1;
        }
    }
}

/// The level-1 bins a step from θ0 may reach within the turn-rate bound.
pub(super) fn start_range(lv: &Levels) -> BinMask {
    let mut m = [0; 4];
    for j in -(lv.m as i64 + 1)..=(lv.m as i64 + 1) {
        if (j as f64 * BIN_WIDTH - lv.f).abs() <= lv.turn {
            m = set(m, wrap_bin(lv.b0 as i64 + j));
        }
    }
    m
}

/// The level-1 bins certified reachable from θ0: within the bound, every swept bin in `mask`.
pub(super) fn start_set(lv: &Levels, mask: BinMask) -> BinMask {
    let mut m = [0; 4];
    for b in bits(start_range(lv)) {
        let swept = sweep_range(lv.b0, b);
        if and(swept, mask) == swept {
            m = set(m, b);
        }
    }
    m
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn passing_vertices_leaves_the_next_segments_inner_ones() {
        // Vertices at s = 0, 0.5, 1.0, 1.02, 2.0 (the end); levels every 0.1 m.
        let path = crate::deviation::HumanPath::new(
            [[0.0, 0.0], [0.5, 0.0], [1.0, 0.0], [1.0, 0.02], [1.98, 0.02]].map(|[x, y]| Point2::new(x, y)).to_vec(),
        )
        .unwrap();
        let lv = Levels { n: 20, ds: 0.1, length: path.length(), m: 1, turn: 0.1, b0: 0, f: 0.0 };
        let walked: Vec<_> = {
            let mut between = InnerVertices::new(&path);
            (0..lv.n).map(|i| between.of(&lv, i)).collect()
        };
        assert_eq!(walked[4], 1..1, "s = 0.5 is level 5: inside no segment");
        assert_eq!(walked[10], 3..4, "s = 1.02 lies inside segment 10");
        // Skipping to any level gives the same ranges from there as walking every segment.
        for skip_to in 1..lv.n {
            let mut between = InnerVertices::new(&path);
            between.pass(lv.s(skip_to));
            for (i, expected) in walked.iter().enumerate().skip(skip_to) {
                assert_eq!(&between.of(&lv, i), expected, "skipped to {skip_to}, segment {i}");
            }
        }
    }
}
