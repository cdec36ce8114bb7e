//! The sweep planner: forward reachability in (s, θ) over a [`PreparedMap`] (TOPP-RA-style),
//! deterministic, no seed. It answers a deviation with a plan that is valid by construction,
//! or with a proof that no valid plan exists, usually in microseconds; where its masks cannot
//! decide (the *band*), it resolves with exact checks within the search budget.
//!
//! The problem is monotone in s: at each s the free orientations form a set F(s), and the
//! orientations reachable from (0, θ0) obey R(s + Δs) = grow(R(s), k·Δs) ∩ F(s + Δs), with
//! k = max_turn_rate. Two discretisations of it run on the 256 orientation bins:
//!
//! **Outer (the proof).** Levels s_i = i·S/n with n = ⌈S·k/w·(1 + 10⁻⁶)⌉, so k·Δs < w. If a
//! valid continuous plan θ(s) exists, θ(s_i) lies in some bin, and since (p(s_i), θ(s_i)) is
//! free, that bin's `maybe_free` bit at p(s_i)'s cell is set (a bit is cleared only when every
//! configuration of the cell and bin is blocked). θ(s_{i+1}) is within k·Δs < w of θ(s_i),
//! so its bin is at most one away: R_0 = {bin(θ0)}, R_{i+1} = grow₁(R_i) ∩ maybe_free(cell(p(s_{i+1}))),
//! and θ(s_i) ∈ R_i for every i. An empty R_i therefore **proves** that no plan valid under
//! SPEC §4's exact rule (margin 0) exists: [`PlanOutcome::NoPassage`]. The proof is only as
//! sharp as the masks: a bin is cleared where a disc of the footprint reaches about 8 cm
//! into an obstacle at 5 cm cells (see [`crate::prepared`]); passages narrower than that
//! are left to the band.
//!
//! **Inner (the plan).** Levels s_i = i·S/n with n = ⌊S·k·(1 − 10⁻⁹)/w⌋ and m = ⌊k·Δs·(1 − 10⁻⁹)/w⌋
//! (≥ 1) bins per level, so every step obeys the turn-rate bound with a hair of slack. A state
//! is a bin centre at a level (the start is θ0 itself). Between two levels the human moves
//! through the cells of the segment's bounding box (the pieces of the path between them; a
//! cell where the human disc is blocked everywhere cannot contain a point of a path that
//! passed the exact human check, so it is skipped); a step from bin a to bin b sweeps every
//! bin between. The step is certified when all those bins are set in the AND of those cells'
//! inner masks — then every configuration of the continuous motion is certainly free. So
//! R_{i+1} = dilate_m(R_i ∩ M_i within M_i), and any state reached at s = S gives a plan
//! valid by construction. It runs with the wide plane, then the margin plane, then the
//! exact (distance ≥ 0) plane, and keeps the first that reaches S: the safest certified plan.
//! Extraction intersects the forward sets with the backward-controllable ones and then walks
//! forward greedily, staying on the previous bin whenever that still reaches S (little
//! rotation), and merges equal steps into one waypoint segment.
//!
//! **Start and human path.** Both are exact under SPEC §4 (interior overlap, no margin): the
//! human's disc swept along each piece of the path against every nearby blocking square, the
//! start's robot disc and table exactly unless the masks certify them. A start that is free
//! but closer than the margin is planned, never refused; the plan then says `below_margin`.
//!
//! **Band.** Where the outer set reaches S but no inner plane does, the configurations that
//! decide are neither certainly free nor certainly blocked. The same inner levels are then
//! searched again with a 1 mm-margin [`CollisionChecker`] and [`MotionChecker`] for every step
//! the masks do not certify (restricted to the outer masks' bins), within
//! [`SweepOptions::max_band_checks`] and the [`Search`]'s deadline and iterations. It either
//! finds a valid plan or answers `no_plan` — never `infeasible`, which needs the proof.

use super::{NoPlanReason, PlanOutcome, PlanResult, Search, Timing};
use crate::collision::{CollisionChecker, MotionChecker, State};
use crate::deviation::Deviation;
use crate::plan::Plan;
use crate::prepared::{BIN_WIDTH, BINS, BinMask, CellRef, PreparedMap, bin_center, bin_of};
use crate::system::Configuration;
use nalgebra::Point2;
use serde::{Deserialize, Serialize};
use std::sync::Arc;
use std::time::Instant;
use tandem_types::Planner;

/// Settings of the sweep.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SweepOptions {
    /// Resolve the band with exact checks (otherwise a band case answers `no_plan` at once).
    pub resolve_band: bool,
    /// Most exact motion checks one band resolution may spend (besides the search's limits).
    pub max_band_checks: u64,
}

impl Default for SweepOptions {
    fn default() -> Self {
        Self { resolve_band: true, max_band_checks: 20_000 }
    }
}

/// A sweep that cannot be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SweepError {
    /// The preparation is of another map, footprint, margin or bin count.
    #[error(
        "the prepared map (key {prepared:#018x}) does not match the checker's map and footprint (key {expected:#018x}): prepare it again"
    )]
    KeyMismatch {
        /// The preparation's key.
        prepared: u64,
        /// The key a preparation of this checker would have.
        expected: u64,
    },
}

/// What a sweep has answered so far (for tests and statistics).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct SweepCounters {
    /// Solves.
    pub solves: u64,
    /// Plans certified by the cell masks alone.
    pub certified: u64,
    /// Plans certified by the query-time refinement (exact human positions).
    pub refined: u64,
    /// Proven infeasible by the outer propagation (no passage), on the cell masks or
    /// (`refined_no_passage` of them) on the query-time refinement.
    pub no_passage: u64,
    /// Proofs that needed the query-time refinement.
    pub refined_no_passage: u64,
    /// Solves where the masks decided nothing and the band was needed.
    pub band_needed: u64,
    /// Band resolutions that found a plan.
    pub band_found: u64,
    /// Band resolutions that searched their whole lattice in vain (undecided).
    pub band_undecided: u64,
    /// Band resolutions stopped by a budget.
    pub band_budget: u64,
}

#[derive(Debug)]
enum Prepared<'a> {
    Borrowed(&'a PreparedMap),
    Shared(Arc<PreparedMap>),
}

/// The sweep planner on one checker's map and footprint; buffers are reused across solves.
#[derive(Debug)]
pub struct Sweep<'a> {
    checker: &'a CollisionChecker,
    prepared: Prepared<'a>,
    options: SweepOptions,
    counters: SweepCounters,
    /// Inner levels' human positions.
    points: Vec<Point2<f64>>,
    /// Per inner segment: the AND of its cells' (free, margin, wide) masks.
    seg: Vec<[BinMask; 3]>,
    /// Per inner segment: centre and radius of a disc holding the human's positions.
    geo: Vec<(Point2<f64>, f64)>,
    /// Per inner segment: the mask the last forward pass used.
    masks: Vec<BinMask>,
    /// Per inner segment and bin: the query-time clearance bound (NaN: not computed yet),
    /// for θ anywhere in the bin and for θ at its centre (a step that keeps its bin).
    clb: Vec<[f64; BINS]>,
    clb_stay: Vec<[f64; BINS]>,
    /// Per inner segment: the bins a step that keeps its bin may stay on (⊇ `masks`).
    stays: Vec<BinMask>,
    /// Forward sets R_i per inner level, then the controllable part of them.
    reach: Vec<BinMask>,
    /// Chosen bin per level.
    bins: Vec<usize>,
    /// Per inner segment: its box of cells and where its cells start in `cells`.
    boxes: Vec<SegmentBox>,
    /// The cells of every segment's box, in order, and their masks once read.
    cells: Vec<(i64, i64)>,
    entries: Vec<CellRef>,
    /// Which inner planes of `seg` this solve has read.
    planes_read: [bool; 3],
    /// Band: parent bin of a state reached by an exact step, its clearance, and which.
    parent: Vec<[u8; BINS]>,
    clearance: Vec<[f32; BINS]>,
    exact: Vec<BinMask>,
}

/// One level of the outer propagation, for pictures ([`Sweep::outer_trace`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OuterLevel {
    /// Arc length of the level (m).
    pub s: f64,
    /// The masks of the cell the human stands in there: F(s) at the cells' resolution.
    pub cell: crate::prepared::CellMasks,
    /// The outer reachable set after this level (empty: the proof of no passage).
    pub reach: BinMask,
}

/// The inner levels of one deviation.
#[derive(Debug, Clone, Copy)]
struct Levels {
    n: usize,
    ds: f64,
    length: f64,
    /// Bins per level step.
    m: usize,
    /// Largest rotation per level step (k·Δs·(1 − 10⁻⁹)).
    turn: f64,
    /// The start's bin and θ0's offset from its centre.
    b0: usize,
    f: f64,
}

impl Levels {
    fn s(&self, i: usize) -> f64 {
        if i >= self.n { self.length } else { i as f64 * self.ds }
    }
}

/// Most inner levels a deviation may have. Each level holds ~6 KB of buffers (clearance caches, band parents), and the buffers keep
/// their capacity: 4096 levels (a path of ~128 m at the default turn rate) bound them to
/// ~25 MB, so that no request can make a worker allocate gigabytes. Longer paths get
/// `no_plan` (too large) and the service's RRT.
const MAX_LEVELS: usize = 4096;

impl<'a> Sweep<'a> {
    /// A sweep on `checker` with the masks of `prepared`.
    ///
    /// # Errors
    /// [`SweepError::KeyMismatch`] when `prepared` was not built for this checker's map,
    /// footprint and margin.
    pub fn new(
        checker: &'a CollisionChecker,
        prepared: &'a PreparedMap,
        options: SweepOptions,
    ) -> Result<Self, SweepError> {
        let expected = PreparedMap::key_for(checker, prepared.options());
        if prepared.key() != expected {
            return Err(SweepError::KeyMismatch { prepared: prepared.key(), expected });
        }
        Ok(Self::build(checker, Prepared::Borrowed(prepared), options))
    }

    /// A sweep that owns its share of a preparation made from this very checker.
    pub(crate) fn shared(checker: &'a CollisionChecker, prepared: Arc<PreparedMap>, options: SweepOptions) -> Self {
        Self::build(checker, Prepared::Shared(prepared), options)
    }

    fn build(checker: &'a CollisionChecker, prepared: Prepared<'a>, options: SweepOptions) -> Self {
        Self {
            checker,
            prepared,
            options,
            counters: SweepCounters::default(),
            points: Vec::new(),
            seg: Vec::new(),
            geo: Vec::new(),
            masks: Vec::new(),
            clb: Vec::new(),
            clb_stay: Vec::new(),
            stays: Vec::new(),
            reach: Vec::new(),
            bins: Vec::new(),
            boxes: Vec::new(),
            cells: Vec::new(),
            entries: Vec::new(),
            planes_read: [false; 3],
            clearance: Vec::new(),
            parent: Vec::new(),
            exact: Vec::new(),
        }
    }

    /// The outer propagation of `deviation` level by level (the one [`Sweep::solve`] uses for
    /// its proofs, with the query-time refinement): what `tandem render --cspace` draws.
    pub fn outer_trace(&self, deviation: &Deviation) -> Vec<OuterLevel> {
        let mut trace = Vec::new();
        self.outer(deviation, self.checker.system().max_turn_rate, true, Some(&mut trace));
        trace
    }

    /// The preparation it plans on.
    pub fn prepared(&self) -> &PreparedMap {
        match &self.prepared {
            Prepared::Borrowed(p) => p,
            Prepared::Shared(p) => p,
        }
    }

    /// What it has answered so far.
    pub fn counters(&self) -> SweepCounters {
        self.counters
    }

    /// The checker it was built on.
    pub fn checker(&self) -> &'a CollisionChecker {
        self.checker
    }

    /// Plans one deviation: a certified plan, a proof of infeasibility, or (band) exact
    /// checks within `search`'s deadline and iterations.
    pub fn solve(&mut self, deviation: &Deviation, search: &Search) -> PlanResult {
        let timing = Timing { started: Instant::now(), inference_ms: None, planner: Planner::Sweep };
        self.counters.solves += 1;
        let mut work = Work::default();
        let outcome = self.run(deviation, search, &mut work);
        let mut stats = timing.stats(work.iterations, work.levels, work.checks);
        if let PlanOutcome::Found(plan) = &outcome {
            stats.total_rotation = Some(plan.waypoints.windows(2).map(|w| (w[1].theta - w[0].theta).abs()).sum());
            stats.min_clearance = Some(work.min_clearance);
            stats.below_margin = Some(work.min_clearance < self.prepared().safety_margin());
        }
        if work.band_used {
            stats.band_checks = Some(work.band_checks);
        }
        PlanResult { outcome, stats, planner: Planner::Sweep, fallback: None }
    }

    fn run(&mut self, deviation: &Deviation, search: &Search, work: &mut Work) -> PlanOutcome {
        let path = deviation.path();
        let length = path.length();
        let system = *self.checker.system();
        let k = system.max_turn_rate;
        let Some(lv) = inner_levels(length, k, deviation.theta0()) else {
            return PlanOutcome::NoPlan { reason: NoPlanReason::TooLarge };
        };
        work.levels = lv.n as u64;

        // Start: exact, unless the masks certify it.
        let band = self.prepared().band_checker();
        let p0 = path.start();
        work.checks += 1;
        // The distance field's bound first, the exact disc test only near obstacles.
        let human0 = self.prepared().point_clearance(p0) - system.human_radius;
        if human0 < self.prepared().safety_margin() && band.exact_disc_clearance(p0, system.human_radius) < 0.0 {
            return PlanOutcome::StartInCollision;
        }
        let q0 = Configuration::new(p0, deviation.theta0());
        let (cx, cy) = self.prepared().cell_of(p0);
        let certified = has(self.prepared().masks(cx, cy).0.free, lv.b0)
            || self.prepared().inner_clearance(p0, 0.0, lv.b0, true) > 0.0;
        if !certified {
            work.checks += 1;
            if !self.prepared().band_checker().exact_parts_free(&q0) {
                return PlanOutcome::StartInCollision;
            }
        }
        // Human path (exact) and the inner masks of every segment.
        if let Err(s) = self.segments(deviation, &lv, work) {
            return PlanOutcome::HumanPathBlocked { s };
        }

        // Inner: wide, margin, exact planes; the first that reaches S.
        let margin = self.prepared().safety_margin();
        let wide = self.prepared().options().wide_clearance.max(margin);
        let mut reach_s = 0.0;
        for (plane, threshold) in [(2usize, wide), (1, margin), (0, 0.0)] {
            let reached = self.forward(plane, None, &lv);
            work.iterations += reached as u64;
            if reached == lv.n {
                self.extract(&lv);
                // (A plan on the wide plane is wide clear throughout; else the clearance
                // reads the narrower planes, all read by the passes before this one.)
                let robot = self.certified_clearance(&lv, threshold, margin, wide, false);
                work.min_clearance = robot.min(work.human_clearance);
                self.counters.certified += 1;
                return PlanOutcome::Found(self.plan(deviation, &lv));
            }
            if plane == 0 {
                reach_s = if reached == 0 { 0.0 } else { lv.s(reached) };
            }
        }

        // Outer: proof of infeasibility?
        let (outer_iterations, proven) = self.outer(deviation, k, false, None);
        work.iterations += outer_iterations;
        if proven {
            self.counters.no_passage += 1;
            return PlanOutcome::NoPassage { reach_s };
        }

        // The same two propagations with query-time bounds at the exact human positions.
        self.clb.clear();
        self.clb.resize(lv.n, [f64::NAN; BINS]);
        self.clb_stay.clear();
        self.clb_stay.resize(lv.n, [f64::NAN; BINS]);
        for (plane, threshold) in [(1usize, margin), (0, 0.0)] {
            let reached = self.forward(plane, Some(threshold), &lv);
            work.iterations += reached as u64;
            if reached == lv.n {
                self.extract(&lv);
                let robot = self.certified_clearance(&lv, threshold, margin, wide, true);
                work.min_clearance = robot.min(work.human_clearance);
                self.counters.refined += 1;
                return PlanOutcome::Found(self.plan(deviation, &lv));
            }
            if plane == 0 {
                reach_s = if reached == 0 { 0.0 } else { lv.s(reached) };
            }
        }
        let (outer_iterations, proven) = self.outer(deviation, k, true, None);
        work.iterations += outer_iterations;
        if proven {
            self.counters.no_passage += 1;
            self.counters.refined_no_passage += 1;
            return PlanOutcome::NoPassage { reach_s };
        }

        self.counters.band_needed += 1;
        if !self.options.resolve_band {
            return PlanOutcome::NoPlan { reason: NoPlanReason::Undecided };
        }
        work.band_used = true;
        match self.band(deviation, &lv, search, work) {
            Ok(()) => {
                self.counters.band_found += 1;
                // The 1 mm checker certifies a positive clearance between samples, no more.
                work.min_clearance = 0.0f64.min(work.human_clearance);
                PlanOutcome::Found(self.plan(deviation, &lv))
            }
            Err(reason) => {
                if reason == NoPlanReason::Undecided {
                    self.counters.band_undecided += 1;
                } else {
                    self.counters.band_budget += 1;
                }
                PlanOutcome::NoPlan { reason }
            }
        }
    }

    /// Checks the human's disc along every piece of the path exactly, and ANDs each inner
    /// segment's cell masks. Err: the arc length where the human's disc is blocked.
    ///
    /// Memory, not arithmetic, is what this costs (a 6 m path touches ~150 cells of a
    /// 60 MB preparation and reads the distance field): so the cells are first listed, then
    /// read in one tight loop (independent loads overlap), then ANDed; and one distance
    /// lookup clears the human for as far along the path as it proves the wide clearance.
    fn segments(&mut self, deviation: &Deviation, lv: &Levels, work: &mut Work) -> Result<(), f64> {
        let prepared = match &self.prepared {
            Prepared::Borrowed(p) => *p,
            Prepared::Shared(p) => &**p,
        };
        let path = deviation.path();
        self.points.clear();
        self.points.extend((0..=lv.n).map(|i| path.point_at(lv.s(i))));
        human_along_path(prepared, path, lv, &self.points, self.checker.system().human_radius, work)?;

        // Each segment's box of cells; a box equal to the previous one reuses its AND.
        let res = prepared.resolution();
        let eps = 1e-9 * res.max(1.0);
        self.boxes.clear();
        self.cells.clear();
        let vertex_s = path.vertex_s();
        let vertices = path.points();
        let mut v = 1usize; // first vertex not yet passed
        for i in 0..lv.n {
            let (s0, s1) = (lv.s(i), lv.s(i + 1));
            let (a, b) = (self.points[i], self.points[i + 1]);
            let (mut lo, mut hi) = (Point2::new(a.x.min(b.x), a.y.min(b.y)), Point2::new(a.x.max(b.x), a.y.max(b.y)));
            while v < vertex_s.len() && vertex_s[v] < s1 {
                if vertex_s[v] > s0 {
                    let p = vertices[v];
                    lo = Point2::new(lo.x.min(p.x), lo.y.min(p.y));
                    hi = Point2::new(hi.x.max(p.x), hi.y.max(p.y));
                }
                v += 1;
            }
            let (x0, y0) = prepared.cell_of(Point2::new(lo.x - eps, lo.y - eps));
            let (x1, y1) = prepared.cell_of(Point2::new(hi.x + eps, hi.y + eps));
            let centre = Point2::from(0.5 * (lo.coords + hi.coords));
            let radius = 0.5 * (hi - lo).norm();
            let cells = (x0, y0, x1, y1);
            let repeat = self.boxes.last().is_some_and(|last: &SegmentBox| last.cells == cells);
            let first = self.cells.len();
            if !repeat {
                // At 5 cm cells a segment's box spans at most 2 × 2 cells; on a finer map
                // more, but never more than MAX_BOX_CELLS² (such a segment certifies nothing).
                for iy in y0..=y1.min(y0 + MAX_BOX_CELLS - 1) {
                    for ix in x0..=x1.min(x0 + MAX_BOX_CELLS - 1) {
                        self.cells.push((ix, iy));
                    }
                }
            }
            self.boxes.push(SegmentBox {
                cells,
                centre,
                radius,
                first,
                repeat,
                complete: x1 - x0 < MAX_BOX_CELLS && y1 - y0 < MAX_BOX_CELLS,
            });
        }
        // Where every listed cell's masks are (independent loads); the planes are read and
        // ANDed only when a pass needs them (`plane`).
        self.entries.clear();
        self.entries.extend(self.cells.iter().map(|&(ix, iy)| prepared.cell_ref(ix, iy)));
        self.geo.clear();
        self.geo.extend(self.boxes.iter().map(|sb| (sb.centre, sb.radius)));
        self.seg.clear();
        self.seg.resize(lv.n, [[0; 4]; 3]);
        self.planes_read = [false; 3];
        Ok(())
    }

    /// Inner plane `plane` (0 free, 1 margin, 2 wide) of every segment: the AND of its cells'
    /// masks, into `seg[i][plane]` (read once per solve).
    fn plane(&mut self, plane: usize) {
        if self.planes_read[plane] {
            return;
        }
        self.planes_read[plane] = true;
        let prepared = match &self.prepared {
            Prepared::Borrowed(p) => *p,
            Prepared::Shared(p) => &**p,
        };
        for i in 0..self.boxes.len() {
            let sb = self.boxes[i];
            if sb.repeat && i > 0 {
                self.seg[i][plane] = self.seg[i - 1][plane];
                continue;
            }
            let end = self.boxes.get(i + 1).map_or(self.cells.len(), |next| next.first);
            let mut acc = [u64::MAX; 4];
            let mut any = false;
            for cell in &self.entries[sb.first..end] {
                if cell.human_blocked {
                    continue;
                }
                any = true;
                acc = and(acc, *prepared.entry(*cell).inner(plane));
            }
            // A clamped (huge) box certifies nothing.
            self.seg[i][plane] = if any && sb.complete { acc } else { [0; 4] };
        }
    }

    /// The forward inner sets of `plane` into `reach` (index = level); returns the last level
    /// reached (n: the goal).
    /// With `refined = Some(τ)`, a bin is also certified where the query-time bound at the
    /// segment's exact human positions exceeds τ.
    fn forward(&mut self, plane: usize, refined: Option<f64>, lv: &Levels) -> usize {
        self.plane(plane);
        self.reach.clear();
        self.reach.resize(lv.n + 1, [0; 4]);
        self.masks.clear();
        self.masks.resize(lv.n, [0; 4]);
        self.stays.clear();
        self.stays.resize(lv.n, [0; 4]);
        self.reach[0] = single(lv.b0);
        for i in 0..lv.n {
            let mut mask = self.seg[i][plane];
            let mut stay = mask;
            if let Some(tau) = refined {
                mask = or(mask, self.refined_bits(i, andnot(self.candidates(i, lv), mask), tau, true));
                if i > 0 {
                    stay = or(mask, self.refined_bits(i, andnot(self.reach[i], mask), tau, false));
                }
            }
            self.masks[i] = mask;
            self.stays[i] = stay;
            let next = if i == 0 { start_set(lv, mask) } else { step(self.reach[i], lv.m, mask, stay) };
            if is_empty(next) {
                return i;
            }
            self.reach[i + 1] = next;
        }
        lv.n
    }

    /// The bins a step of segment i may sweep from the states reached at level i.
    fn candidates(&self, i: usize, lv: &Levels) -> BinMask {
        if i == 0 { grow(single(lv.b0), lv.m + 1) } else { grow(self.reach[i], lv.m) }
    }

    /// The bins of `candidates` whose query-time bound on segment i exceeds `tau` (cached).
    fn refined_bits(&mut self, i: usize, candidates: BinMask, tau: f64, whole_bin: bool) -> BinMask {
        let prepared = match &self.prepared {
            Prepared::Borrowed(p) => *p,
            Prepared::Shared(p) => &**p,
        };
        let (centre, rho) = self.geo[i];
        let mut m = [0; 4];
        for b in bits(candidates) {
            let cache = if whole_bin { &mut self.clb[i][b] } else { &mut self.clb_stay[i][b] };
            let mut c = *cache;
            if c.is_nan() {
                c = prepared.inner_clearance(centre, rho, b, whole_bin);
                *cache = c;
            }
            if c > tau {
                m = set(m, b);
            }
        }
        m
    }

    /// From the forward sets of `plane`: the controllable states, then a greedy walk from the
    /// start that keeps its bin whenever that still reaches S. Fills `bins`.
    fn extract(&mut self, lv: &Levels) {
        // Backward: C_i = R_i ∩ (states with a certified step into C_{i+1}).
        for i in (1..lv.n).rev() {
            let back = step(self.reach[i + 1], lv.m, self.masks[i], self.stays[i]);
            self.reach[i] = and(self.reach[i], back);
        }
        self.bins.clear();
        self.bins.push(lv.b0);
        // Level 1: the start's successors, nearest to θ0 first.
        let first = and(self.reach[1], start_set(lv, self.masks[0]));
        let mut best = lv.b0;
        let mut best_cost = f64::INFINITY;
        for j in -(lv.m as i64 + 1)..=(lv.m as i64 + 1) {
            let b = wrap_bin(lv.b0 as i64 + j);
            let cost = (j as f64 * BIN_WIDTH - lv.f).abs();
            if has(first, b) && cost < best_cost {
                (best, best_cost) = (b, cost);
            }
        }
        self.bins.push(best);
        for i in 1..lv.n {
            let here = self.bins[i];
            let next = and(step(single(here), lv.m, self.masks[i], self.stays[i]), self.reach[i + 1]);
            let mut chosen = here;
            'search: for d in 0..=lv.m as i64 {
                for sign in [1i64, -1] {
                    let b = wrap_bin(here as i64 + sign * d);
                    if has(next, b) {
                        chosen = b;
                        break 'search;
                    }
                }
            }
            self.bins.push(chosen);
        }
    }

    /// The certified clearance of the robot and table along the chosen bins: per segment the
    /// highest plane that holds every swept bin.
    /// `refined`: this solve's query-time bounds are valid (else they are stale).
    fn certified_clearance(&self, lv: &Levels, found: f64, margin: f64, wide: f64, refined: bool) -> f64 {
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
                bits(swept)
                    .map(|b| cache.get(i).map_or(found, |c| if c[b].is_nan() { found } else { c[b].max(found) }))
                    .fold(f64::INFINITY, f64::min)
            };
            let here = if covered(2) {
                wide
            } else if covered(1) {
                margin
            } else {
                refined()
            };
            c = c.min(here.max(found));
        }
        c
    }

    /// The outer propagation; returns its levels and whether it proved infeasibility.
    /// With `refined`, bins are also removed where the query-time test at the exact human
    /// position proves them blocked.
    fn outer(
        &self,
        deviation: &Deviation,
        k: f64,
        refined: bool,
        mut trace: Option<&mut Vec<OuterLevel>>,
    ) -> (u64, bool) {
        let path = deviation.path();
        let length = path.length();
        let x = length * k / BIN_WIDTH * (1.0 + 1e-6);
        if !(x.is_finite() && x < (MAX_LEVELS * 4) as f64) {
            return (0, false);
        }
        let n = (x.ceil() as usize).max(1);
        let ds = length / n as f64;
        let prepared = self.prepared();
        let (b0, _) = bin_of(deviation.theta0());
        let (cx, cy) = prepared.cell_of(path.start());
        let masks = prepared.masks(cx, cy).0;
        let mut r = and(single(b0), masks.maybe_free);
        if let Some(t) = trace.as_deref_mut() {
            t.push(OuterLevel { s: 0.0, cell: *masks, reach: r });
        }
        if is_empty(r) {
            // The exact start check passed: the masks must agree. Claim nothing if not.
            return (0, false);
        }
        for i in 1..=n {
            let s = if i == n { length } else { i as f64 * ds };
            let p = path.point_at(s);
            let (cx, cy) = prepared.cell_of(p);
            let masks = prepared.masks(cx, cy).0;
            r = and(grow1(r), masks.maybe_free);
            if refined {
                for b in bits(r) {
                    if prepared.certainly_blocked_at(p, b) {
                        r[b / 64] &= !(1 << (b % 64));
                    }
                }
            }
            if let Some(t) = trace.as_deref_mut() {
                t.push(OuterLevel { s, cell: *masks, reach: r });
            }
            if is_empty(r) {
                return (i as u64, true);
            }
        }
        (n as u64, false)
    }

    /// The band: the inner levels again, with exact 1 mm-margin motion checks for the steps
    /// the exact plane's masks do not certify. Ok fills `bins`.
    fn band(
        &mut self,
        deviation: &Deviation,
        lv: &Levels,
        search: &Search,
        work: &mut Work,
    ) -> Result<(), NoPlanReason> {
        self.plane(0);
        // Not borrowed from `self`: the band mutates its buffers while it reads the map.
        let shared;
        let prepared: &PreparedMap = match &self.prepared {
            Prepared::Borrowed(p) => p,
            Prepared::Shared(p) => {
                shared = Arc::clone(p);
                &shared
            }
        };
        let mut motion = MotionChecker::new(prepared.band_checker(), deviation.path());
        let n = lv.n;
        self.reach.clear();
        self.reach.resize(n + 1, [0; 4]);
        self.exact.clear();
        self.exact.resize(n + 1, [0; 4]);
        self.parent.resize(n + 1, [0; BINS]);
        self.clearance.resize(n + 1, [f32::NAN; BINS]);
        self.masks.resize(n, [0; 4]);
        self.stays.resize(n, [0; 4]);
        let budget = self.options.max_band_checks.min(search.max_iterations);
        let mut edges = 0u64;
        let result = (|| {
            let start = State::new(0.0, deviation.theta0());
            let Some(c0) = motion.state_clearance(start) else { return Err(NoPlanReason::Undecided) };
            self.reach[0] = single(lv.b0);
            for i in 0..n {
                self.clearance[i + 1] = [f32::NAN; BINS];
                let tile = self.seg[i][0];
                let mask = or(tile, self.refined_bits(i, andnot(self.candidates(i, lv), tile), 0.0, true));
                let stay =
                    if i > 0 { or(mask, self.refined_bits(i, andnot(self.reach[i], mask), 0.0, false)) } else { mask };
                self.masks[i] = mask;
                self.stays[i] = stay;
                let (s0, s1) = (lv.s(i), lv.s(i + 1));
                let cell = prepared.cell_of(self.points[i + 1]);
                let maybe = prepared.masks(cell.0, cell.1).0.maybe_free;
                let (certified, candidates) = if i == 0 {
                    let c = start_set(lv, mask);
                    (c, and(start_range(lv), maybe))
                } else {
                    (step(self.reach[i], lv.m, mask, stay), and(grow(self.reach[i], lv.m), maybe))
                };
                let mut found = certified;
                for b in bits(andnot(candidates, certified)) {
                    if edges >= budget {
                        return Err(NoPlanReason::IterationBudget);
                    }
                    if edges.is_multiple_of(16) && Instant::now() >= search.deadline {
                        return Err(NoPlanReason::TimeBudget);
                    }
                    let to_theta =
                        |from_bin: usize, from_theta: f64| from_theta + signed(b, from_bin) as f64 * BIN_WIDTH;
                    if i == 0 {
                        edges += 1;
                        let to = State::new(s1, to_theta(lv.b0, deviation.theta0() - lv.f));
                        if let Some(c) = motion.motion_free(start, c0, to) {
                            (found, self.exact[1]) = (set(found, b), set(self.exact[1], b));
                            self.parent[1][b] = lv.b0 as u8;
                            self.clearance[1][b] = c as f32;
                        }
                        continue;
                    }
                    // Quick reject: the destination itself.
                    edges += 1;
                    if motion.state_clearance(State::new(s1, bin_center(b))).is_none() {
                        continue;
                    }
                    'parents: for d in 0..=lv.m as i64 {
                        for sign in [1i64, -1] {
                            if d == 0 && sign < 0 {
                                continue;
                            }
                            let a = wrap_bin(b as i64 - sign * d);
                            if !has(self.reach[i], a) {
                                continue;
                            }
                            let from = State::new(s0, bin_center(a));
                            let mut ca = self.clearance[i][a];
                            if ca.is_nan() {
                                ca = motion.state_clearance(from).map_or(-1.0, |c| c as f32);
                                self.clearance[i][a] = ca;
                            }
                            if ca < 0.0 {
                                continue;
                            }
                            edges += 1;
                            let to = State::new(s1, to_theta(a, bin_center(a)));
                            if let Some(c) = motion.motion_free(from, f64::from(ca), to) {
                                (found, self.exact[i + 1]) = (set(found, b), set(self.exact[i + 1], b));
                                self.parent[i + 1][b] = a as u8;
                                self.clearance[i + 1][b] = c as f32;
                                break 'parents;
                            }
                        }
                    }
                }
                if is_empty(found) {
                    return Err(NoPlanReason::Undecided);
                }
                self.reach[i + 1] = found;
            }
            Ok(())
        })();
        work.iterations += edges;
        work.band_checks = motion.checks;
        work.checks += motion.checks;
        result?;
        // Walk back from the end state nearest (in bins) to the start's.
        let end = bits(self.reach[n]).min_by_key(|&b| signed(b, lv.b0).unsigned_abs()).unwrap_or(lv.b0);
        self.bins.clear();
        self.bins.resize(n + 1, lv.b0);
        self.bins[n] = end;
        for i in (1..n).rev() {
            let b = self.bins[i + 1];
            self.bins[i] = if has(self.exact[i + 1], b) {
                usize::from(self.parent[i + 1][b])
            } else {
                let from = and(step(single(b), lv.m, self.masks[i], self.stays[i]), self.reach[i]);
                (0..=lv.m as i64)
                    .flat_map(|d| [d, -d])
                    .map(|d| wrap_bin(b as i64 + d))
                    .find(|&a| has(from, a))
                    .unwrap_or(b)
            };
        }
        self.bins[0] = lv.b0;
        Ok(())
    }

    /// The plan through `bins`: unwrapped θ from θ0, equal steps merged.
    fn plan(&self, deviation: &Deviation, lv: &Levels) -> Plan {
        let theta0 = deviation.theta0();
        let mut waypoints = vec![State::new(0.0, theta0)];
        if lv.n == 0 {
            waypoints.push(State::new(lv.length, theta0));
            return Plan { waypoints };
        }
        let mut theta = theta0 - lv.f + signed(self.bins[1], lv.b0) as f64 * BIN_WIDTH;
        if lv.n == 1 {
            waypoints.push(State::new(lv.length, theta));
            return Plan { waypoints };
        }
        // Level 1 is a corner unless the first step (from θ0) equals the next one.
        let step = |i: usize| signed(self.bins[i + 1], self.bins[i]);
        let first_equal = lv.f == 0.0 && signed(self.bins[1], lv.b0) == step(1);
        if !first_equal {
            waypoints.push(State::new(lv.s(1), theta));
        }
        for i in 1..lv.n {
            theta += step(i) as f64 * BIN_WIDTH;
            let corner = i + 1 == lv.n || step(i) != step(i + 1);
            if corner {
                waypoints.push(State::new(lv.s(i + 1), theta));
            }
        }
        Plan { waypoints }
    }
}

/// One inner segment's box of cells (padded-grid coordinates, inclusive).
#[derive(Debug, Clone, Copy)]
struct SegmentBox {
    cells: (i64, i64, i64, i64),
    /// Centre and radius of a disc holding the human's positions on the segment.
    centre: Point2<f64>,
    radius: f64,
    /// Index of its first cell in `Sweep::cells`.
    first: usize,
    /// Same cells as the segment before (its cells are not listed again).
    repeat: bool,
    /// Every cell of the box is listed (false: the box was clamped).
    complete: bool,
}

/// Most cells per side of one segment's box that the sweep reads.
const MAX_BOX_CELLS: i64 = 8;

/// The human's disc along every piece of the path, exactly under SPEC §4 where the distance
/// field cannot clear it. One lookup at q with clearance c > wide clears the path for arc
/// length c − wide on from q (distance is 1-Lipschitz and arc length bounds distance), and
/// the plan's reported clearance never exceeds the wide clearance, so nothing is lost by not
/// looking closer there. Err: the start of the level segment where the disc is blocked.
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
    let vertex_s = path.vertex_s();
    let vertices = path.points();
    work.human_clearance = f64::INFINITY;
    let mut cleared_to = f64::NEG_INFINITY; // arc length up to which the human is ≥ wide clear
    let mut v = 1usize;
    for i in 0..lv.n {
        let (s0, s1) = (lv.s(i), lv.s(i + 1));
        // The pieces of the path between the two levels: (start, its s), …, (end, s1).
        let mut from = (points[i], s0);
        loop {
            let to = if v < vertex_s.len() && vertex_s[v] < s1 {
                let vertex = (vertices[v], vertex_s[v]);
                v += 1;
                if vertex.1 <= s0 {
                    continue;
                }
                vertex
            } else {
                (points[i + 1], s1)
            };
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
            if to.1 >= s1 {
                break;
            }
            from = to;
        }
    }
    Ok(())
}

/// What one solve spent and learned.
#[derive(Debug, Default)]
struct Work {
    iterations: u64,
    levels: u64,
    checks: u64,
    human_clearance: f64,
    min_clearance: f64,
    band_used: bool,
    band_checks: u64,
}

/// The inner levels of a path of `length` at turn rate `k`; `None` when too many.
fn inner_levels(length: f64, k: f64, theta0: f64) -> Option<Levels> {
    let slack = 1.0 - 1e-9;
    let x = length * k * slack / BIN_WIDTH;
    if !(x.is_finite() && x <= MAX_LEVELS as f64) {
        return None;
    }
    let mut n = (x.floor() as usize).max(1);
    // Floating point: make sure one bin per level fits (n = 1 means a path shorter than a bin).
    while n > 1 && (k * (length / n as f64) * slack / BIN_WIDTH).floor() < 1.0 {
        n -= 1;
    }
    let ds = length / n as f64;
    let turn = k * ds * slack;
    let m = (turn / BIN_WIDTH).floor() as usize;
    let (b0, f) = bin_of(theta0);
    Some(Levels { n, ds, length, m: m.min(BINS / 4), turn, b0, f })
}

// --- bin sets --------------------------------------------------------------------------------

fn single(b: usize) -> BinMask {
    set([0; 4], b)
}
fn set(mut m: BinMask, b: usize) -> BinMask {
    m[(b / 64) & 3] |= 1 << (b % 64);
    m
}
fn has(m: BinMask, b: usize) -> bool {
    m[(b / 64) & 3] >> (b % 64) & 1 == 1
}
fn and(a: BinMask, b: BinMask) -> BinMask {
    [a[0] & b[0], a[1] & b[1], a[2] & b[2], a[3] & b[3]]
}
fn or(a: BinMask, b: BinMask) -> BinMask {
    [a[0] | b[0], a[1] | b[1], a[2] | b[2], a[3] | b[3]]
}
fn andnot(a: BinMask, b: BinMask) -> BinMask {
    [a[0] & !b[0], a[1] & !b[1], a[2] & !b[2], a[3] & !b[3]]
}
fn is_empty(m: BinMask) -> bool {
    (m[0] | m[1] | m[2] | m[3]) == 0
}
/// Every bin next to a bin of `m` (the circle wraps).
fn grow1(m: BinMask) -> BinMask {
    let up = [m[0] << 1 | m[3] >> 63, m[1] << 1 | m[0] >> 63, m[2] << 1 | m[1] >> 63, m[3] << 1 | m[2] >> 63];
    let down = [m[0] >> 1 | m[1] << 63, m[1] >> 1 | m[2] << 63, m[2] >> 1 | m[3] << 63, m[3] >> 1 | m[0] << 63];
    [m[0] | up[0] | down[0], m[1] | up[1] | down[1], m[2] | up[2] | down[2], m[3] | up[3] | down[3]]
}
fn grow(mut m: BinMask, steps: usize) -> BinMask {
    for _ in 0..steps {
        m = grow1(m);
    }
    m
}
/// Bins reachable from `from ∩ within` by up to `steps` single-bin moves that stay in `within`.
fn dilate_within(from: BinMask, steps: usize, within: BinMask) -> BinMask {
    let mut m = and(from, within);
    for _ in 0..steps {
        m = and(grow1(m), within);
    }
    m
}
/// One level step: moves of up to `steps` bins through bins of `turn` (every swept bin
/// certified for its whole width), or staying on a bin of `stay` (certified at its centre).
fn step(from: BinMask, steps: usize, turn: BinMask, stay: BinMask) -> BinMask {
    or(dilate_within(from, steps, turn), and(from, stay))
}
fn wrap_bin(b: i64) -> usize {
    b.rem_euclid(BINS as i64) as usize
}
/// The signed circular difference b − a in bins, in [−128, 128).
fn signed(b: usize, a: usize) -> i64 {
    (b as i64 - a as i64 + BINS as i64 / 2).rem_euclid(BINS as i64) - BINS as i64 / 2
}
/// The bins swept from bin a to bin b the short way, both included.
fn sweep_range(a: usize, b: usize) -> BinMask {
    let d = signed(b, a);
    let mut m = single(a);
    for t in 1..=d.unsigned_abs() {
        m = set(m, wrap_bin(a as i64 + d.signum() * t as i64));
    }
    m
}
/// The level-1 bins a step from θ0 may reach within the turn-rate bound.
fn start_range(lv: &Levels) -> BinMask {
    let mut m = [0; 4];
    for j in -(lv.m as i64 + 1)..=(lv.m as i64 + 1) {
        if (j as f64 * BIN_WIDTH - lv.f).abs() <= lv.turn {
            m = set(m, wrap_bin(lv.b0 as i64 + j));
        }
    }
    m
}
/// The level-1 bins certified reachable from θ0: within the bound, every swept bin in `mask`.
fn start_set(lv: &Levels, mask: BinMask) -> BinMask {
    let mut m = [0; 4];
    for b in bits(start_range(lv)) {
        let swept = sweep_range(lv.b0, b);
        if and(swept, mask) == swept {
            m = set(m, b);
        }
    }
    m
}
/// The bins of `m`, ascending.
fn bits(m: BinMask) -> impl Iterator<Item = usize> {
    (0..4).flat_map(move |w| {
        let mut word = m[w];
        std::iter::from_fn(move || {
            if word == 0 {
                return None;
            }
            let t = word.trailing_zeros() as usize;
            word &= word - 1;
            Some(w * 64 + t)
        })
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bin_sets_wrap_around() {
        assert_eq!(grow1(single(0)), set(set(single(0), 1), 255));
        assert_eq!(signed(1, 255), 2);
        assert_eq!(signed(255, 1), -2);
        assert_eq!(sweep_range(254, 1), set(set(set(single(254), 255), 0), 1));
        assert_eq!(dilate_within(single(10), 3, set(set(single(10), 11), 13)), set(single(10), 11));
        assert_eq!(bits(set(single(3), 200)).collect::<Vec<_>>(), vec![3, 200]);
    }

    #[test]
    fn levels_turn_one_bin_within_the_bound() {
        for length in [0.01, 0.05, 1.0, 2.0, 6.0, 37.3] {
            let lv = inner_levels(length, std::f64::consts::FRAC_PI_4, 0.3).unwrap();
            assert!(lv.m as f64 * BIN_WIDTH <= lv.turn, "{length}");
            assert!(lv.turn <= std::f64::consts::FRAC_PI_4 * lv.ds * (1.0 - 1e-9) + 1e-15);
            if length > 0.05 {
                assert_eq!(lv.m, 1, "{length}");
            }
        }
    }
}
