//! Depth-first search over the inner lattice, for the stages whose steps cost real work to
//! certify: the query-time refinement (a bound of up to nine distance lookups per bin) and
//! the band (exact motion checks).
//!
//! Why depth first: the forward sets of [`Sweep::forward`] hold every reachable state of
//! every level, which is free where the cell masks decide (a few word operations a level)
//! but costs a bound or a motion check per reachable bin where they do not. A plan needs one
//! path: depth first, stay-first, certifies only the steps along it and the dead ends it
//! backs out of, and each state is entered at most once, so it never does more work than
//! the forward sets would. Where no plan exists it visits every reachable state once, as
//! they would. What it does not bound is the work it throws away: a search stay-first into a
//! long dead end certifies each state of it before it backs out, and on the bench's willow
//! deviations some took 4 600–29 500 iterations. Past `REFINED_PROBE` expansions the
//! query-time refinement therefore hands a plane to the forward sets (`refined_sets`), which
//! take the same plan in this search's order.
//!
//! **Order.** The query-time refinement takes the least rotation first (stay, then the
//! smallest turn); the band steers to the middle of the corridor the masks leave
//! ([`Sweep::keep_to_corridor`]), and a guided search to GuidanceNet's prediction.
//!
//! **Resolution.** States are orientations θ_f = −π + (f + ½)·w/r on a lattice `r` times
//! finer than the bins (r = 1: the bin centres), at the inner levels; a step turns by at
//! most r·m lattice steps, i.e. m bins, and the start is θ0 itself. The band searches at
//! r = 1 first and, where that lattice has no plan, at [`FINE_RESOLUTION`]: a narrow passage
//! may leave no bin centre free at some level (at 2.2 m a bin is 5.4 cm of the robot's
//! travel) while an orientation between them is.

use super::bins::{and, grow1, has, run_middle, sweep_range};
use super::{Levels, Sweep, Work};
use crate::collision::{MotionChecker, State};
use crate::deviation::Deviation;
use crate::planner::{NoPlanReason, Search};
use crate::prepared::{BIN_WIDTH, BINS, bin_center};
use crate::system::wrap_angle;
use nalgebra::Point2;
use std::f64::consts::{PI, TAU};
use std::sync::atomic::Ordering;
use std::time::Instant;

/// Lattice steps per bin of the band's second, finer search.
pub(super) const FINE_RESOLUTION: usize = 4;

/// What certifies a step of the inner lattice.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) enum Tier {
    /// Every swept bin set in inner plane `plane` of the segment's cells, or its query-time
    /// bound at the segment's exact human positions above `tau` (bin centres, r = 1). The
    /// search pauses (`IterationBudget`) after `pause` expansions; with `resume`, it goes
    /// on where the last one paused (same plane).
    Bound { plane: usize, tau: f64, pause: u64, resume: bool },
    /// As `Bound { plane: 0, tau: 0.0 }`, else an exact motion check with the preparation's
    /// 1 mm checker (the band), on the lattice of `resolution` steps per bin, at most
    /// `checks` of them; with `resume`, it goes on where the last search of this solve
    /// stopped on that budget (same resolution).
    Exact { checks: u64, resolution: usize, resume: bool },
}

/// Why a depth-first search ended without a plan, and how far it got.
#[derive(Debug, Clone, Copy)]
pub(super) struct DeadEnd {
    /// The deepest level reached by certified (or, in the band, checked) steps.
    pub deepest: usize,
    pub reason: NoPlanReason,
}

/// Search effort: expansions between two deadline checks.
const DEADLINE_EVERY: u64 = 16;

/// A lattice of orientations `r` times finer than the bins, and where θ0 lies on it. `r` is a
/// power of two, so that the search's wrap-arounds and bin lookups are masks and shifts (the
/// integer divisions per candidate step were a fifth of the search's own time, `perf`).
#[derive(Debug, Clone, Copy)]
pub(super) struct Grid {
    /// Lattice steps per bin.
    pub r: usize,
    /// log2(r).
    shift: u32,
    /// The lattice cell holding θ0, and θ0's offset from its centre (rad).
    pub f0: usize,
    pub offset: f64,
}

impl Grid {
    /// The lattice of `r` steps per bin (rounded down to a power of two, at least 1).
    pub(super) fn new(r: usize, theta0: f64) -> Self {
        let shift = r.max(1).ilog2();
        let r = 1 << shift;
        let step = BIN_WIDTH / r as f64;
        let local = (theta0 + PI).rem_euclid(TAU) / step;
        let f0 = (local.floor().max(0.0) as usize).min(BINS * r - 1);
        Self { r, shift, f0, offset: (local - f0 as f64 - 0.5) * step }
    }
    fn states(&self) -> usize {
        BINS * self.r
    }
    /// Width of one lattice step (rad).
    pub(super) fn step(&self) -> f64 {
        BIN_WIDTH / self.r as f64
    }
    fn theta(&self, f: usize) -> f64 {
        -PI + (f as f64 + 0.5) * self.step()
    }
    /// The bin of lattice state f.
    fn bin(&self, f: usize) -> usize {
        f >> self.shift
    }
    /// The lattice state whose orientation is nearest θ (any unwrapped angle).
    fn nearest(&self, theta: f64) -> usize {
        let local = (theta + PI).rem_euclid(TAU) / self.step();
        (local.floor().max(0.0) as usize).min(self.states() - 1)
    }
    fn wrap(&self, f: i64) -> usize {
        // Two's complement: the low bits are the Euclidean remainder of a power of two.
        (f as usize) & (self.states() - 1)
    }
    /// The signed circular difference b − a in lattice steps.
    pub(super) fn signed(&self, b: usize, a: usize) -> i64 {
        let n = self.states() as i64;
        self.wrap(b as i64 - a as i64 + n / 2) as i64 - n / 2
    }
}

impl Sweep<'_> {
    /// Searches the inner levels depth first from (0, θ0) with steps certified by `tier`.
    /// Ok fills `bins` with the plan's lattice state per level (and `grid` with its lattice).
    pub(super) fn depth_first(
        &mut self,
        deviation: &Deviation,
        lv: &Levels,
        tier: Tier,
        search: &Search,
        work: &mut Work,
    ) -> Result<(), DeadEnd> {
        // Not borrowed from `self`: the search mutates its buffers while it reads the map.
        let owned = self.prepared.clone();
        let prepared = owned.get();
        let (plane, tau, exact, budget, r, resume, pause) = match tier {
            Tier::Bound { plane, tau, pause, resume } => (plane, tau, false, 0, 1, resume, pause),
            Tier::Exact { checks, resolution, resume } => {
                let checks = checks.min(search.max_iterations);
                (0, 0.0, true, checks, resolution.clamp(1, FINE_RESOLUTION), resume, u64::MAX)
            }
        };
        let grid = Grid::new(r, deviation.theta0());
        self.grid = grid;
        // (Per level once, not per expansion: `nearest` is a float remainder, a libm call that
        // took a quarter of an exhaustive band search's instructions.)
        self.preferred_states.clear();
        self.preferred_states.extend(self.preferred.iter().map(|&theta| grid.nearest(theta)));
        let mut motion = MotionChecker::new(prepared.band_checker(), deviation.path());
        let n = lv.n;
        let states = grid.states();
        let words = states / 64;
        self.goal_side(lv);
        if self.spans.len() != n {
            self.spans(deviation.path(), lv);
        }
        if !resume {
            self.visited.clear();
            self.visited.resize((n + 1) * words, 0);
            if exact {
                self.clearance.reset((n + 1) * states);
            }
        }
        let start = State::new(0.0, deviation.theta0());
        let c0 = if exact {
            match motion.state_clearance(start) {
                Some(c) => c,
                None => return Err(DeadEnd { deepest: 0, reason: NoPlanReason::Undecided }),
            }
        } else {
            0.0
        };
        // Level 1's candidates: within the turn bound from θ0, least rotation first (or
        // nearest the prediction or the corridor's middle first).
        let reach = (grid.r * lv.m) as i64 + 1;
        let aim = self.preferred.get(1).map(|&t| wrap_angle(t - deviation.theta0()));
        let mut first: Vec<(f64, f64, usize)> = (-reach..=reach)
            .map(|j| (j as f64 * grid.step() - grid.offset, j))
            .filter(|&(turn, _)| turn.abs() <= lv.turn)
            .map(|(turn, j)| {
                (aim.map_or(turn.abs(), |aim| (turn - aim).abs()), turn.abs(), grid.wrap(grid.f0 as i64 + j))
            })
            .collect();
        first.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.total_cmp(&b.1)));

        if !resume {
            self.bins.clear();
            self.bins.push(grid.f0);
            self.cursor.clear();
            self.cursor.push(0);
            self.deepest = 0;
        }
        let mut expansions = 0u64;
        let mut edges = 0u64;
        let result = loop {
            let i = self.bins.len() - 1;
            if i == n {
                break Ok(());
            }
            if expansions >= pause {
                break Err(NoPlanReason::IterationBudget);
            }
            expansions += 1;
            // (A proof found on the other thread ends it as the deadline would.)
            if expansions.is_multiple_of(DEADLINE_EVERY)
                && (Instant::now() >= search.deadline || self.stop.load(Ordering::Relaxed))
            {
                break Err(NoPlanReason::TimeBudget);
            }
            let a = self.bins[i];
            let candidate = if i == 0 {
                let k = self.cursor[i];
                self.cursor[i] += 1;
                first.get(k).map(|&(_, _, b)| b)
            } else {
                self.next_turn(i, a, &grid, lv.m).map(|d| grid.wrap(a as i64 + d))
            };
            let Some(b) = candidate else {
                // Every step from this state is exhausted: back out.
                self.bins.pop();
                self.cursor.pop();
                if self.bins.is_empty() {
                    break Err(NoPlanReason::Undecided);
                }
                continue;
            };
            let seen = (i + 1) * words + b / 64;
            if self.visited[seen] >> (b % 64) & 1 == 1 || !has(self.goal_side[i + 1], grid.bin(b)) {
                continue;
            }
            let mut ok = self.step_certified(i, a, b, lv, &grid, plane, tau);
            if !ok && exact {
                if edges >= budget {
                    self.cursor[i] -= 1; // this step again when resumed
                    break Err(NoPlanReason::IterationBudget);
                }
                edges += 1;
                ok = self.exact_step(&mut motion, i, a, b, lv, &grid, start, c0);
            }
            if ok {
                self.visited[seen] |= 1 << (b % 64);
                self.bins.push(b);
                self.cursor.push(0);
                self.deepest = self.deepest.max(i + 1);
            }
        };
        work.iterations += expansions;
        if exact {
            work.band_edges += edges;
            work.band_checks += motion.checks;
            work.checks += motion.checks;
        }
        result.map_err(|reason| DeadEnd { deepest: self.deepest, reason })
    }

    /// The next turn (in lattice steps) to try from state `a` at level i ≥ 1, advancing its
    /// cursor; `None` when every turn within the bound ±r·m has been tried. The order is by
    /// distance from a centre: no turn (least rotation), or the turn nearest the preferred
    /// orientation at level i + 1 when there is one (the prediction, or the corridor's
    /// middle); ties go the previous step's way.
    fn next_turn(&mut self, i: usize, a: usize, grid: &Grid, m: usize) -> Option<i64> {
        let most = (grid.r * m) as i64;
        let previous = if grid.signed(a, self.bins[i - 1]) < 0 { -1 } else { 1 };
        let (centre, sign) = match self.preferred_states.get(i + 1) {
            Some(&state) => {
                let want = grid.signed(state, a);
                let centre = want.clamp(-most, most);
                let sign = if want != centre { -want.signum() } else { previous };
                (centre, sign)
            }
            None => (0, previous),
        };
        loop {
            let k = self.cursor[i];
            if k > 4 * most as usize {
                return None;
            }
            self.cursor[i] += 1;
            // centre, centre ± 1, …: the sign's side first.
            let d = k.div_ceil(2) as i64;
            let turn = centre + if k % 2 == 1 { sign * d } else { -sign * d };
            if turn.abs() <= most {
                return Some(turn);
            }
        }
    }

    /// The lattice states from which level n may still be reached, by the outer masks: a
    /// state of a valid lattice plan lies in its cell's `maybe_free` bins, and a step moves
    /// at most m bins, so G_n = maybe(p_n), G_i = maybe(p_i) ∩ grow_m(G_{i+1}). The search
    /// never enters a state outside (a dead end it would otherwise explore). Computed once
    /// a solve, when a search or a proof's narrowing first needs it.
    pub(super) fn goal_side(&mut self, lv: &Levels) {
        if self.goal_side.len() == lv.n + 1 {
            return;
        }
        let owned = self.prepared.clone();
        let prepared = owned.get();
        let maybe = |p| {
            let (cx, cy) = prepared.cell_of(p);
            prepared.masks(cx, cy).0.maybe_free
        };
        self.goal_side.clear();
        self.goal_side.resize(lv.n + 1, [0; 4]);
        self.goal_side[lv.n] = maybe(self.points[lv.n]);
        for i in (0..lv.n).rev() {
            let mut g = self.goal_side[i + 1];
            for _ in 0..lv.m {
                g = grow1(g);
            }
            self.goal_side[i] = and(g, maybe(self.points[i]));
        }
        self.masks_goal_side.clone_from(&self.goal_side);
    }

    /// Points the band's searches at the middle of the corridor the masks leave: per level,
    /// the middle of the run of [`Self::goal_side`]'s bins (by the masks alone, so the same
    /// whether the proofs take turns or race) that holds the level before's middle, from
    /// θ0's bin. The least-rotation order keeps its orientation until a wall stops it, so its
    /// plans scraped the walls (the soak's 31 band plans: 1.3 mm median clearance under the
    /// reference checker) and it backed out of the dead ends beside them; in the middle they
    /// keep 23 mm, and the band's solves on the soak's 200 cost a quarter fewer instructions.
    /// They turn more: 49 rad against 26 over those 31 plans.
    pub(super) fn keep_to_corridor(&mut self, lv: &Levels) {
        self.goal_side(lv);
        self.preferred.clear();
        let mut middle = lv.b0;
        for set in &self.masks_goal_side {
            middle = run_middle(*set, middle);
            self.preferred.push(bin_center(middle));
        }
    }

    /// Whether the step of segment i from lattice state a (θ0 at level 0) to b is certified
    /// by the cell masks of `plane` or the query-time bound above `tau`: every bin the
    /// motion sweeps over its whole width, or (r = 1, a step that keeps its bin) the bin's
    /// centre.
    #[allow(clippy::too_many_arguments)]
    fn step_certified(
        &mut self,
        i: usize,
        a: usize,
        b: usize,
        lv: &Levels,
        grid: &Grid,
        plane: usize,
        tau: f64,
    ) -> bool {
        let from = if i == 0 { lv.b0 } else { grid.bin(a) };
        let whole =
            |sweep: &mut Self, bin: usize| has(sweep.seg[i][plane], bin) || sweep.bound_certifies(i, bin, true, tau);
        let mut all = true;
        for bin in super::bins::bits(sweep_range(from, grid.bin(b))) {
            if !whole(self, bin) {
                all = false;
                break;
            }
        }
        all || (grid.r == 1 && i > 0 && a == b && self.bound_certifies(i, a, false, tau))
    }

    /// Whether segment i's query-time bound for bin b (over its whole width, or at its centre
    /// only) certifies a clearance above `tau`: the rule of the search's steps and of the
    /// forward sets' (`refined_sets`).
    pub(super) fn bound_certifies(&mut self, i: usize, b: usize, whole_bin: bool, tau: f64) -> bool {
        self.bound(i, b, whole_bin) > tau
    }

    /// The query-time clearance bound of segment i and bin b (cached per solve).
    fn bound(&mut self, i: usize, b: usize, whole_bin: bool) -> f64 {
        let cache = if whole_bin { &mut self.clb } else { &mut self.clb_stay };
        if let Some(known) = cache.get(i, b) {
            return known;
        }
        // A disc holding the segment's human positions: its box's circumscribed one.
        let (lo, hi) = self.spans[i];
        let (centre, rho) = (Point2::from(0.5 * (lo.coords + hi.coords)), 0.5 * (hi - lo).norm());
        let value = self.prepared.get().inner_clearance(centre, rho, b, whole_bin);
        cache.set(i, b, value);
        value
    }

    /// The band's exact step of segment i from lattice state a (θ0 at level 0) to b, with
    /// the 1 mm checker; caches the states' clearances.
    #[allow(clippy::too_many_arguments)]
    fn exact_step(
        &mut self,
        motion: &mut MotionChecker<'_>,
        i: usize,
        a: usize,
        b: usize,
        lv: &Levels,
        grid: &Grid,
        start: State,
        c0: f64,
    ) -> bool {
        let states = grid.states();
        let (s0, s1) = (lv.s(i), lv.s(i + 1));
        let (from, ca) = if i == 0 {
            (start, c0)
        } else {
            let from = State::new(s0, grid.theta(a));
            let ca = self.clearance.get(i * states + a).unwrap_or_else(|| {
                let ca = motion.state_clearance(from).map_or(-1.0, stored_clearance);
                self.clearance.set(i * states + a, ca);
                ca
            });
            if ca < 0.0 {
                return false;
            }
            (from, f64::from(ca))
        };
        let to = if i == 0 {
            State::new(s1, start.theta - grid.offset + grid.signed(b, grid.f0) as f64 * grid.step())
        } else {
            State::new(s1, from.theta + grid.signed(b, a) as f64 * grid.step())
        };
        // The destination first (a quick reject, and its clearance covers the motion's end).
        let to_index = (i + 1) * states + b;
        let cb = self.clearance.get(to_index).unwrap_or_else(|| {
            let cb = motion.state_clearance(to).map_or(-1.0, stored_clearance);
            self.clearance.set(to_index, cb);
            cb
        });
        cb >= 0.0 && motion.motion_free_to(from, ca, to, f64::from(cb))
    }
}

/// A certified clearance as the band stores it: in f32, rounded down, so that what is read
/// back is still a lower bound.
fn stored_clearance(c: f64) -> f32 {
    let rounded = c as f32;
    if f64::from(rounded) > c { rounded.next_down() } else { rounded }
}
