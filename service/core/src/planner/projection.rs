//! A predicted orientation sequence projected onto the prepared map's free orientations:
//! one pass over the path's vertices, each θ̂ moved as little as the cell masks require,
//! with one vertex of look-ahead and no backtracking — a decode, not a search.
//!
//! Why: GuidanceNet regresses θ̂, and a few degrees into a wall anywhere makes the whole
//! sequence invalid, although the free orientations along the path are already known from
//! the preparation. On the leave-one-building-out folds the projection raises the share of
//! sequences that are valid as they stand from 41–80 % to 76–92 % (`tandem eval`, `sequence
//! alone`, raw and projected); it costs 30–40 µs on a 6 m deviation (`cargo bench --bench
//! guidance`, `projection_l6`), which is why the guided planner runs it only where the raw
//! sequence is blocked.
//!
//! Per edge (vertex k−1 → k, θ linear in s), θ_k is the orientation nearest θ̂_k, one bin
//! apart and within turning reach, that an inner plane certifies: in every cell the human
//! crosses, every bin the orientation passes while the human is in that cell is set. The
//! margin plane is tried first, then the free one; among the first fits, one that leaves a
//! free orientation in reach at the next vertex is preferred (a dead end is what a greedy
//! pass would otherwise walk into). Where nothing fits, the nearest free orientation at the
//! vertex, else θ̂_k turn-clamped. A heuristic all the same (the masks are read at cell
//! and bin resolution): its edges are checked exactly by whoever uses it, as the raw
//! prediction's are.

use super::Predictor;
use super::sweep::bins::has;
use crate::deviation::Deviation;
use crate::map::floor_to_i64;
use crate::prepared::{BIN_WIDTH, BINS, BinMask, CellMasks, PreparedMap};
use nalgebra::Point2;
use std::f64::consts::PI;

/// The inner planes in the order a projection prefers them: margin, then free (the wide
/// plane moved predictions further for about as many valid sequences, at twice the time).
const PLANES: [usize; 2] = [1, 0];
/// Fitting orientations per plane tried for look-ahead before the nearest is taken anyway.
const LOOKAHEAD_TRIES: usize = 8;

/// θ̂ at each vertex of `deviation`'s path (world frame, unwrapped, `theta[0]` = θ0),
/// projected onto `prepared`'s free orientations; `theta` unchanged where it does not fit
/// the path (the guided planner's [`super::guided::Guidance`] refuses it then).
pub fn project(prepared: &PreparedMap, deviation: &Deviation, theta: &[f64]) -> Vec<f64> {
    let points = deviation.path().points();
    let vertex_s = deviation.path().vertex_s();
    if theta.len() != points.len() || theta.len() != vertex_s.len() || theta.iter().any(|t| !t.is_finite()) {
        return theta.to_vec();
    }
    let max_turn = prepared.system().max_turn_rate;
    let edges: Vec<Vec<EdgeCell>> = points.windows(2).map(|w| edge_cells(prepared, w[0], w[1])).collect();
    let reach = |k: usize| max_turn * (vertex_s[k] - vertex_s[k - 1]) * (1.0 - 1e-6);
    let mut out = Vec::with_capacity(theta.len());
    out.push(theta[0]);
    for k in 1..theta.len() {
        let (prev, r) = (out[k - 1], reach(k));
        // Room at the next vertex from θ_k = t: a free orientation (on the free plane, the
        // weakest) within turning reach where the next edge ends — cheap, and what a dead
        // end lacks.
        let next_has_room = |t: f64| {
            let Some(end) = edges.get(k).and_then(|cells| cells.last()) else { return true };
            let r = reach(k + 1);
            any_set(end.masks.inner(0), t - r, t + r)
        };
        let mut first_fit = None;
        let chosen = PLANES.iter().find_map(|&plane| {
            // Nothing fits where the edge's last cell has no such orientation in reach.
            let end = edges[k - 1].last()?;
            if !any_set(end.masks.inner(plane), prev - r, prev + r) {
                return None;
            }
            let mut fits = candidates(prev, theta[k], r).filter(|&t| edge_free(&edges[k - 1], prev, t, plane));
            let best = fits.next()?;
            first_fit.get_or_insert(best);
            std::iter::once(best).chain(fits.take(LOOKAHEAD_TRIES)).find(|&t| next_has_room(t))
        });
        let here = points[k];
        let (ix, iy) = prepared.cell_of(here);
        let vertex = prepared.masks(ix, iy).0;
        let snapped =
            || PLANES.iter().find_map(|&p| candidates(prev, theta[k], r).find(|&t| bit_at(vertex.inner(p), t)));
        out.push(chosen.or(first_fit).or_else(snapped).unwrap_or_else(|| theta[k].clamp(prev - r, prev + r)));
    }
    out
}

/// A predictor whose predictions are projected onto a prepared map: what a guided planner
/// with that map uses, as one [`Predictor`] (e.g. to check the projected sequence alone).
#[derive(Debug, Clone, Copy)]
pub struct Projected<'a> {
    /// The predictor projected.
    pub predictor: &'a dyn Predictor,
    /// The map projected on.
    pub prepared: &'a PreparedMap,
}

impl Predictor for Projected<'_> {
    fn predict(&self, deviation: &Deviation) -> Result<Vec<f64>, String> {
        Ok(project(self.prepared, deviation, &self.predictor.predict(deviation)?))
    }

    fn vertex_spacing(&self) -> Option<f64> {
        self.predictor.vertex_spacing()
    }
}

/// A cell the human crosses on an edge, and the fractions of the edge at which the human
/// enters and leaves it.
#[derive(Debug, Clone, Copy)]
struct EdgeCell<'a> {
    masks: &'a CellMasks,
    enter: f64,
    leave: f64,
}

/// The cells the human crosses from `a` to `b`, in order, each with the exact fractions of
/// the edge at which the human enters and leaves it (a grid traversal, Amanatides & Woo).
fn edge_cells(prepared: &PreparedMap, a: Point2<f64>, b: Point2<f64>) -> Vec<EdgeCell<'_>> {
    let ((ax, ay), (bx, by)) = (prepared.grid_coords(a), prepared.grid_coords(b));
    let (mut ix, mut iy) = (floor_to_i64(ax), floor_to_i64(ay));
    let (end_x, end_y) = (floor_to_i64(bx), floor_to_i64(by));
    // Per axis: the step, the fraction at which the next grid line is crossed, and the
    // fraction between two lines (∞ along an axis the edge does not move on).
    let axis = |from: f64, to: f64, cell: i64| {
        let d = to - from;
        if d > 0.0 {
            (1, ((cell + 1) as f64 - from) / d, 1.0 / d)
        } else if d < 0.0 {
            (-1, (cell as f64 - from) / d, -1.0 / d)
        } else {
            (0, f64::INFINITY, f64::INFINITY)
        }
    };
    let (step_x, mut next_x, delta_x) = axis(ax, bx, ix);
    let (step_y, mut next_y, delta_y) = axis(ay, by, iy);
    let limit = ((end_x - ix).abs() + (end_y - iy).abs() + 1).clamp(1, 100_000) as usize;
    let mut cells = Vec::with_capacity(limit);
    let mut enter = 0.0;
    for _ in 0..limit {
        let leave = next_x.min(next_y).min(1.0);
        cells.push(EdgeCell { masks: prepared.masks(ix, iy).0, enter, leave });
        if leave >= 1.0 || (ix, iy) == (end_x, end_y) {
            break;
        }
        enter = leave;
        if next_x <= next_y {
            ix += step_x;
            next_x += delta_x;
        } else {
            iy += step_y;
            next_y += delta_y;
        }
    }
    if let Some(last) = cells.last_mut() {
        last.leave = 1.0;
    }
    cells
}

/// Orientations at the edge's end within `reach` of `from`, nearest `target` first, one bin
/// apart.
fn candidates(from: f64, target: f64, reach: f64) -> impl Iterator<Item = f64> {
    let nearest = target.clamp(from - reach, from + reach);
    let steps = (2.0 * reach / BIN_WIDTH).ceil() as usize;
    (0..=steps)
        .flat_map(move |d| {
            [nearest + d as f64 * BIN_WIDTH, nearest - d as f64 * BIN_WIDTH].into_iter().take(1 + usize::from(d > 0))
        })
        .filter(move |t| (t - from).abs() <= reach)
}

/// Whether `plane` certifies the edge from θ = `from` to `to`, θ linear along it: in every
/// cell, every bin the orientation passes while the human is there is set. Checked from the
/// end, where the orientation has moved furthest and a wrong one fails first.
fn edge_free(cells: &[EdgeCell], from: f64, to: f64, plane: usize) -> bool {
    // In bin units from −π, so that a bin index is a floor.
    let (start, d) = ((from + PI) / BIN_WIDTH, (to - from) / BIN_WIDTH);
    cells.iter().rev().all(|c| {
        let (a, b) = (floor_to_i64(start + d * c.enter), floor_to_i64(start + d * c.leave));
        let mask = c.masks.inner(plane);
        (a.min(b)..=a.max(b)).all(|b| has(*mask, b.rem_euclid(BINS as i64) as usize))
    })
}

/// Whether any bin that θ ∈ [lo, hi] passes is set.
fn any_set(mask: &BinMask, lo: f64, hi: f64) -> bool {
    let (a, b) = (floor_to_i64((lo + PI) / BIN_WIDTH), floor_to_i64((hi + PI) / BIN_WIDTH));
    (a..=b.min(a + BINS as i64 - 1)).any(|b| has(*mask, b.rem_euclid(BINS as i64) as usize))
}

/// Whether the bin holding θ is set.
fn bit_at(mask: &BinMask, theta: f64) -> bool {
    has(*mask, floor_to_i64((theta + PI) / BIN_WIDTH).rem_euclid(BINS as i64) as usize)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::collision::{CheckerOptions, CollisionChecker, MotionChecker, State};
    use crate::map::{CellState, Map};
    use crate::prepared::PrepareOptions;
    use crate::system::SystemParams;

    fn corridor() -> (CollisionChecker, Deviation) {
        // A 1.2 m wide corridor along x: the 0.8 m wide table fits only near θ = 0.
        let (w, h, res) = (220usize, 60usize, 0.05);
        let cells = (0..w * h)
            .map(|i| if (18..42).contains(&(i / w)) { CellState::Free } else { CellState::Occupied })
            .collect();
        let map = Map::from_cells(w, h, res, Point2::new(0.0, 0.0), cells).unwrap();
        let checker = CollisionChecker::new(&map, &SystemParams::default(), &CheckerOptions::default()).unwrap();
        let deviation = Deviation::from_pairs(0.0, &[[3.0, 1.5], [4.0, 1.5], [5.0, 1.5], [6.0, 1.5]]).unwrap();
        (checker, deviation)
    }

    /// Whether every edge of the sequence is legal and free (the planner's motion check).
    fn sequence_free(checker: &CollisionChecker, deviation: &Deviation, theta: &[f64]) -> bool {
        let mut motion = MotionChecker::new(checker, deviation.path());
        let states: Vec<State> =
            deviation.path().vertex_s().iter().zip(theta).map(|(&s, &t)| State::new(s, t)).collect();
        let Some(mut clearance) = motion.state_clearance(states[0]) else { return false };
        let max_turn = checker.system().max_turn_rate;
        states.windows(2).all(|w| {
            let legal = (w[1].theta - w[0].theta).abs() <= max_turn * (w[1].s - w[0].s);
            legal && motion.motion_free(w[0], clearance, w[1]).inspect(|&c| clearance = c).is_some()
        })
    }

    #[test]
    fn a_prediction_into_the_wall_is_turned_back_into_the_corridor() {
        let (checker, deviation) = corridor();
        let prepared = PreparedMap::new(&checker, PrepareOptions::default());
        let wrong = [0.0, 0.6, 1.2, 1.5];
        let projected = project(&prepared, &deviation, &wrong);
        assert_eq!(projected[0], 0.0);
        assert!(!sequence_free(&checker, &deviation, &wrong));
        assert!(sequence_free(&checker, &deviation, &projected), "{projected:?}");
    }

    #[test]
    fn an_edge_crosses_each_cell_once_in_order_with_its_exact_fractions() {
        let (checker, _) = corridor();
        let prepared = PreparedMap::new(&checker, PrepareOptions::default());
        let (a, b) = (Point2::new(3.01, 1.22), Point2::new(3.93, 1.61));
        let cells = edge_cells(&prepared, a, b);
        let (ga, gb) = (prepared.grid_coords(a), prepared.grid_coords(b));
        let crossings = (gb.0.floor() - ga.0.floor()).abs() + (gb.1.floor() - ga.1.floor()).abs();
        assert_eq!(cells.len(), crossings as usize + 1);
        assert_eq!((cells[0].enter, cells[cells.len() - 1].leave), (0.0, 1.0));
        for w in cells.windows(2) {
            assert!(w[0].enter < w[0].leave && w[0].leave == w[1].enter, "{:?}", (w[0].enter, w[0].leave));
        }
        // The midpoint of each cell's stretch lies in that cell.
        for c in &cells {
            let q = a + (b - a) * (0.5 * (c.enter + c.leave));
            let (ix, iy) = prepared.cell_of(q);
            assert!(std::ptr::eq(c.masks, prepared.masks(ix, iy).0));
        }
    }

    #[test]
    fn a_free_prediction_is_left_as_it_is() {
        let (checker, deviation) = corridor();
        let prepared = PreparedMap::new(&checker, PrepareOptions::default());
        let straight = [0.0, 0.0, 0.02, 0.0];
        assert_eq!(project(&prepared, &deviation, &straight), straight);
    }

    #[test]
    fn a_prediction_that_does_not_fit_the_path_is_returned_unchanged() {
        let (checker, deviation) = corridor();
        let prepared = PreparedMap::new(&checker, PrepareOptions::default());
        assert_eq!(project(&prepared, &deviation, &[0.0, 0.1]), vec![0.0, 0.1]);
        let nan = [0.0, f64::NAN, 0.0, 0.0];
        assert!(project(&prepared, &deviation, &nan)[1].is_nan());
    }
}
