//! Depth-first search over the inner lattice, for the two stages whose steps cost real work
//! to certify: the query-time refinement (a bound of up to nine distance lookups per bin)
//! and the band (exact motion checks).
//!
//! Why depth first: the forward sets of [`Sweep::forward`] hold every reachable state of
//! every level, which is free where the cell masks decide (a few word operations a level)
//! but costs a bound or a motion check per reachable bin where they do not. A plan needs one
//! path: depth first, stay-first, certifies only the steps along it and the dead ends it
//! backs out of, and each state is entered at most once, so it never does more work than
//! the forward sets would. Where no plan exists it visits every reachable state once, as
//! they would.

use super::bins::{and, grow1, has, set, signed, sweep_range, wrap_bin};
use super::{Levels, Sweep, Work};
use crate::collision::{MotionChecker, State};
use crate::deviation::Deviation;
use crate::planner::{NoPlanReason, Search};
use crate::prepared::{BIN_WIDTH, BINS, PreparedMap, bin_center};
use std::sync::Arc;
use std::time::Instant;

/// What certifies a step of the inner lattice.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) enum Tier {
    /// Every swept bin set in inner plane `plane` of the segment's cells, or its query-time
    /// bound at the segment's exact human positions above `tau`.
    Bound { plane: usize, tau: f64 },
    /// As `Bound { plane: 0, tau: 0.0 }`, else an exact motion check with the preparation's
    /// 1 mm checker (the band), on bins the outer masks leave open, until `checks` of them
    /// were made; with `resume`, it goes on where the last `Exact` search of this solve
    /// stopped on that budget.
    Exact { checks: u64, resume: bool },
}

/// Why a depth-first search ended without a plan, and how far it got.
#[derive(Debug, Clone, Copy)]
pub(super) struct DeadEnd {
    /// The deepest level reached by certified steps.
    pub deepest: usize,
    pub reason: NoPlanReason,
}

/// Search effort: expansions between two deadline checks.
const DEADLINE_EVERY: u64 = 16;

impl Sweep<'_> {
    /// Searches the inner levels depth first from (0, θ0) with steps certified by `tier`.
    /// Ok fills `bins` with the plan's bin per level.
    pub(super) fn depth_first(
        &mut self,
        deviation: &Deviation,
        lv: &Levels,
        tier: Tier,
        search: &Search,
        work: &mut Work,
    ) -> Result<(), DeadEnd> {
        // Not borrowed from `self`: the search mutates its buffers while it reads the map.
        let shared;
        let prepared: &PreparedMap = match &self.prepared {
            super::Prepared::Borrowed(p) => p,
            super::Prepared::Shared(p) => {
                shared = Arc::clone(p);
                &shared
            }
        };
        let (plane, tau, exact, budget, resume) = match tier {
            Tier::Bound { plane, tau } => (plane, tau, false, 0, false),
            Tier::Exact { checks, resume } => (0, 0.0, true, checks.min(search.max_iterations), resume),
        };
        self.plane(plane);
        let mut motion = MotionChecker::new(prepared.band_checker(), deviation.path());
        let n = lv.n;
        if self.goal_side.len() != n + 1 {
            self.goal_side(prepared, lv);
        }
        if !resume {
            self.visited.clear();
            self.visited.resize(n + 1, [0; 4]);
            if exact {
                self.clearance.clear();
                self.clearance.resize(n + 1, [f32::NAN; BINS]);
                self.band_edges = 0;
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
        // Level 1's candidates: within the turn bound from θ0, least rotation first.
        let mut first: Vec<(f64, usize)> = (-(lv.m as i64 + 1)..=(lv.m as i64 + 1))
            .map(|j| ((j as f64 * BIN_WIDTH - lv.f).abs(), j))
            .filter(|&(cost, _)| cost <= lv.turn)
            .map(|(cost, j)| (cost, wrap_bin(lv.b0 as i64 + j)))
            .collect();
        first.sort_by(|a, b| a.0.total_cmp(&b.0));

        if !resume {
            self.bins.clear();
            self.bins.push(lv.b0);
            self.cursor.clear();
            self.cursor.push(0);
            self.deepest = 0;
        }
        let mut expansions = 0u64;
        let result = loop {
            let i = self.bins.len() - 1;
            if i == n {
                break Ok(());
            }
            expansions += 1;
            if expansions.is_multiple_of(DEADLINE_EVERY) && Instant::now() >= search.deadline {
                break Err(NoPlanReason::TimeBudget);
            }
            let k = self.cursor[i];
            self.cursor[i] += 1;
            let a = self.bins[i];
            let candidate = if i == 0 {
                first.get(k).map(|&(_, b)| b)
            } else {
                // 0, then ±1 … ±m, the previous step's turn direction first.
                let d = k.div_ceil(2) as i64;
                let sign = if signed(a, self.bins[i - 1]) < 0 { -1 } else { 1 };
                let d = if k % 2 == 1 { sign * d } else { -sign * d };
                (k <= 2 * lv.m).then(|| wrap_bin(a as i64 + d))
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
            if has(self.visited[i + 1], b) || !has(self.goal_side[i + 1], b) {
                continue;
            }
            let mut ok = self.step_certified(i, a, b, lv, plane, tau);
            if !ok && exact {
                if self.band_edges >= budget {
                    self.cursor[i] -= 1; // this step again when resumed
                    break Err(NoPlanReason::IterationBudget);
                }
                self.band_edges += 1;
                ok = self.exact_step(&mut motion, i, a, b, lv, start, c0);
            }
            if ok {
                self.visited[i + 1] = set(self.visited[i + 1], b);
                self.bins.push(b);
                self.cursor.push(0);
                self.deepest = self.deepest.max(i + 1);
            }
        };
        work.iterations += expansions;
        if exact {
            work.band_checks += motion.checks;
            work.checks += motion.checks;
        }
        result.map_err(|reason| DeadEnd { deepest: self.deepest, reason })
    }

    /// The lattice states from which level n may still be reached, by the outer masks: a
    /// state of a valid lattice plan lies in its cell's `maybe_free` bins, and a step moves
    /// at most m bins, so G_n = maybe(p_n), G_i = maybe(p_i) ∩ grow_m(G_{i+1}). The search
    /// never enters a state outside (a dead end it would otherwise explore).
    fn goal_side(&mut self, prepared: &PreparedMap, lv: &Levels) {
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
    }

    /// Whether the step of segment i from bin a (θ0 at level 0) to bin b is certified by the
    /// cell masks of `plane` or the query-time bound above `tau`: every swept bin over its
    /// whole width, or (a step that keeps its bin) the bin's centre.
    fn step_certified(&mut self, i: usize, a: usize, b: usize, lv: &Levels, plane: usize, tau: f64) -> bool {
        let from = if i == 0 { lv.b0 } else { a };
        let whole = |sweep: &mut Self, bin: usize| has(sweep.seg[i][plane], bin) || sweep.bound(i, bin, true) > tau;
        let swept = super::bins::bits(sweep_range(from, b));
        let mut all = true;
        for bin in swept {
            if !whole(self, bin) {
                all = false;
                break;
            }
        }
        all || (i > 0 && a == b && self.bound(i, a, false) > tau)
    }

    /// The query-time clearance bound of segment i and bin b (cached per solve).
    fn bound(&mut self, i: usize, b: usize, whole_bin: bool) -> f64 {
        let cache = if whole_bin { &mut self.clb[i][b] } else { &mut self.clb_stay[i][b] };
        if cache.is_nan() {
            let (centre, rho) = self.geo[i];
            *cache = match &self.prepared {
                super::Prepared::Borrowed(p) => p.inner_clearance(centre, rho, b, whole_bin),
                super::Prepared::Shared(p) => p.inner_clearance(centre, rho, b, whole_bin),
            };
        }
        *cache
    }

    /// The band's exact step of segment i from bin a (θ0 at level 0) to bin b, with the
    /// 1 mm checker; caches the states' clearances.
    #[allow(clippy::too_many_arguments)]
    fn exact_step(
        &mut self,
        motion: &mut MotionChecker<'_>,
        i: usize,
        a: usize,
        b: usize,
        lv: &Levels,
        start: State,
        c0: f64,
    ) -> bool {
        let (s0, s1) = (lv.s(i), lv.s(i + 1));
        let (from, ca) = if i == 0 {
            (start, c0)
        } else {
            let from = State::new(s0, bin_center(a));
            let mut ca = self.clearance[i][a];
            if ca.is_nan() {
                ca = motion.state_clearance(from).map_or(-1.0, |c| c as f32);
                self.clearance[i][a] = ca;
            }
            if ca < 0.0 {
                return false;
            }
            (from, f64::from(ca))
        };
        // Quick reject: the destination itself.
        let cb = self.clearance[i + 1][b];
        if cb < 0.0 {
            return false;
        }
        if cb.is_nan() && i > 0 {
            let c = motion.state_clearance(State::new(s1, bin_center(b))).map_or(-1.0, |c| c as f32);
            self.clearance[i + 1][b] = c;
            if c < 0.0 {
                return false;
            }
        }
        let to = State::new(s1, from.theta + signed(b, if i == 0 { lv.b0 } else { a }) as f64 * BIN_WIDTH);
        let to = if i == 0 { State::new(s1, to.theta - lv.f) } else { to };
        match motion.motion_free(from, ca, to) {
            Some(c) => {
                self.clearance[i + 1][b] = c as f32;
                true
            }
            None => false,
        }
    }
}
