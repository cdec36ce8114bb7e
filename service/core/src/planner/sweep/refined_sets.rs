//! The query-time refinement's forward sets: those of [`Sweep::forward`], each step
//! certified by the cell masks or, where they do not, by the query-time bound
//! ([`Sweep::bound`]), computed only for the bins a reachable state may sweep. They take
//! over a plane from the depth-first search after `REFINED_PROBE` expansions.
//!
//! Why both: the search certifies only the steps it tries, which is least where a plan lies
//! along its first tries, but a search stay-first into a long dead end certifies each of its
//! states before it backs out. The sets cost a bound per reachable bin the masks do not
//! certify, whatever the order. On the bench's 48 willow deviations that need the refinement,
//! sets alone took 0.27–0.58 ms each; the search alone took 0.05–0.24 ms on most, but
//! 0.6–1.3 ms on the 12 whose dead ends ran to 4 600–29 500 iterations.
//!
//! Both certify a step by the same rule (the masks, else `bound_certifies`) and prune by the
//! same goal-side sets, so they find a plan on exactly the same deviations, and where none
//! exists reach the same deepest level; and the walk through the sets takes the search's
//! steps in the search's order, so the plan is the same too (a unit test compares them). A
//! budget on the bounds bounds the sets' cost where many states stay reachable without the
//! masks; past it, the search goes on.

use super::bins::{and, and_not, bits, dilate_within, grow1, is_empty, or, set, signed, single};
use super::depth_first::Grid;
use super::inner::{greedy_step, nearest_first_step, start_range, start_set};
use super::{Levels, Sweep, Work};
use crate::deviation::Deviation;
use crate::planner::Search;
use crate::prepared::BinMask;
use std::time::Instant;

/// How the forward sets ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum SetsEnd {
    /// Level n reached: `bins` holds the plan (on the bin centres).
    Reached,
    /// No certified step leaves level `deepest`: no plan on this plane and threshold.
    Blocked { deepest: usize },
    /// More bounds than the budget, or the deadline: the search decides instead.
    Unfinished,
}

/// Bounds computed between two deadline checks.
const DEADLINE_EVERY: u64 = 64;

impl Sweep<'_> {
    /// The forward sets on inner plane `plane`, a step certified where every bin it sweeps
    /// is set in the plane or its bound exceeds `tau` (a step that keeps its bin: its centre's
    /// bound), at most `budget` bounds; then, where they reach S, the depth-first search's
    /// plan through them (`walk_sets`) in `bins`.
    pub(super) fn refined_sets(
        &mut self,
        deviation: &Deviation,
        lv: &Levels,
        (plane, tau): (usize, f64),
        budget: u64,
        search: &Search,
        work: &mut Work,
    ) -> SetsEnd {
        self.goal_side(lv);
        if self.spans.len() != lv.n {
            self.spans(deviation.path(), lv);
        }
        self.reach.clear();
        self.whole.clear();
        self.stay.clear();
        self.reach.push(single(lv.b0));
        let mut bounds = 0u64;
        let mut checked_at = 0u64;
        for i in 0..lv.n {
            let here = self.reach[i];
            let masks = self.seg[i][plane];
            let mut whole = masks;
            let mut certify = |sweep: &mut Self, bins: BinMask, whole: &mut BinMask| {
                for b in bits(and_not(bins, masks)) {
                    bounds += 1;
                    if sweep.bound_certifies(i, b, true, tau) {
                        *whole = set(*whole, b);
                    }
                }
            };
            let next = if i == 0 {
                // From θ0 itself: every bin from its own to the step's end.
                certify(self, or(start_range(lv), single(lv.b0)), &mut whole);
                start_set(lv, whole)
            } else {
                // A step sweeps a run of whole bins from a reachable one; a step that keeps
                // its bin needs only the bin's centre.
                certify(self, here, &mut whole);
                let mut front = and(here, whole);
                let mut seen = here;
                for k in 0..lv.m {
                    let mut ring = and_not(grow1(front), seen);
                    if k + 1 == lv.m {
                        // The last ring is where steps end: a bin off the goal side is none's.
                        ring = and(ring, self.goal_side[i + 1]);
                    }
                    certify(self, ring, &mut whole);
                    seen = or(seen, ring);
                    front = and(grow1(front), whole);
                }
                let mut stay = [0; 4];
                for a in bits(and_not(here, whole)) {
                    bounds += 1;
                    if self.bound_certifies(i, a, false, tau) {
                        stay = set(stay, a);
                    }
                }
                self.stay.push(stay);
                or(dilate_within(here, lv.m, whole), and(here, stay))
            };
            self.whole.push(whole);
            let next = and(next, self.goal_side[i + 1]);
            if bounds > budget {
                work.iterations += bounds;
                return SetsEnd::Unfinished;
            }
            if bounds >= checked_at + DEADLINE_EVERY {
                checked_at = bounds;
                if Instant::now() >= search.deadline {
                    work.iterations += bounds;
                    return SetsEnd::Unfinished;
                }
            }
            if is_empty(next) {
                work.iterations += bounds + i as u64;
                return SetsEnd::Blocked { deepest: i };
            }
            self.reach.push(next);
        }
        work.iterations += bounds + lv.n as u64;
        self.walk_sets(lv, deviation.theta0());
        SetsEnd::Reached
    }

    /// The controllable part of the forward sets, then a walk through it from θ0 that takes,
    /// at each level, the first certified step the depth-first search would try.
    /// `stay[i − 1]` is segment i's.
    fn walk_sets(&mut self, lv: &Levels, theta0: f64) {
        for i in (1..lv.n).rev() {
            let after = self.reach[i + 1];
            let back = or(dilate_within(after, lv.m, self.whole[i]), and(after, self.stay[i - 1]));
            self.reach[i] = and(self.reach[i], back);
        }
        self.bins.clear();
        self.bins.push(lv.b0);
        self.bins.push(nearest_first_step(lv, and(self.reach[1], start_set(lv, self.whole[0]))));
        for i in 1..lv.n {
            // The search's order (`next_turn`): keep the bin, then one bin the previous
            // step's way, one the other way, two, …; so the walk takes the search's plan,
            // the first in that order through the lattice. (A kept bin off `whole` is
            // certified at its centre, or the state would not be controllable.)
            let (here, before) = (self.bins[i], self.bins[i - 1]);
            let sign = if signed(here, before) < 0 { -1 } else { 1 };
            self.bins.push(greedy_step(here, lv.m, self.whole[i], self.reach[i + 1], sign));
        }
        self.grid = Grid::new(1, theta0);
    }
}

#[cfg(test)]
mod tests {
    use super::super::depth_first::Tier;
    use super::super::{Levels, SweepOptions};
    use super::*;
    use crate::cases::{SamplingOptions, sample_cases};
    use crate::collision::{CheckerOptions, CollisionChecker};
    use crate::map::generate::{FloorPlanOptions, generate};
    use crate::prepared::{PrepareOptions, PreparedMap};
    use crate::system::SystemParams;

    /// What one certifier made of one plane: the plan's bins, or the deepest level reached.
    fn decided(
        sweep: &mut Sweep,
        dev: &Deviation,
        lv: &Levels,
        plane: (usize, f64),
        sets: bool,
    ) -> Result<Vec<usize>, usize> {
        let search = Search::iterations(u64::MAX);
        let mut work = Work::default();
        sweep.reset_bounds(lv);
        if sets {
            match sweep.refined_sets(dev, lv, plane, u64::MAX, &search, &mut work) {
                SetsEnd::Reached => Ok(sweep.bins.clone()),
                SetsEnd::Blocked { deepest } => Err(deepest),
                SetsEnd::Unfinished => panic!("no budget, no deadline"),
            }
        } else {
            let tier = Tier::Bound { plane: plane.0, tau: plane.1, pause: u64::MAX, resume: false };
            match sweep.depth_first(dev, lv, tier, &search, &mut work) {
                Ok(()) => Ok(sweep.bins.clone()),
                Err(end) => Err(end.deepest),
            }
        }
    }

    #[test]
    fn the_sets_take_the_depth_first_searchs_plan_and_reach_as_deep_where_none_exists() {
        let (mut found, mut blocked) = (0, 0);
        for seed in [1, 2] {
            let map = generate(seed, &FloorPlanOptions::default()).expect("a generated map");
            let checker = CollisionChecker::new(&map, &SystemParams::default(), &CheckerOptions::default())
                .expect("a valid checker");
            let prepared = PreparedMap::new(&checker, PrepareOptions::default());
            let mut sweep = Sweep::new(&checker, &prepared, SweepOptions::default()).expect("its own preparation");
            let cases = sample_cases(&map, &checker, 60, seed, &SamplingOptions::default()).expect("cases");
            let margin = prepared.safety_margin();
            for (k, dev) in cases.iter().filter_map(|c| c.deviation()).enumerate() {
                let Ok(lv) = sweep.prologue(&dev, &mut Work::default()) else { continue };
                for plane in [(2, prepared.options().wide_clearance), (1, margin), (0, 0.0)] {
                    let search = decided(&mut sweep, &dev, &lv, plane, false);
                    let sets = decided(&mut sweep, &dev, &lv, plane, true);
                    assert_eq!(sets, search, "seed {seed} case {k} plane {plane:?}");
                    if sets.is_ok() { found += 1 } else { blocked += 1 }
                }
            }
        }
        assert!(found > 50 && blocked > 10, "both kinds compared: {found} plans, {blocked} without");
    }
}
