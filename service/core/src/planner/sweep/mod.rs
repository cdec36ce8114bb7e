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
//! A plane is decided by its backward-controllable sets alone (B_n = every bin,
//! B_i = dilate_m(B_{i+1} within M_i): a plan exists where a certified first step from θ0
//! enters B_1), since every state a certified step from a reachable state reaches is
//! reachable; only the exact plane's forward sets are computed, for `reach_s` (and where they
//! do not reach S, no plane holds a plan: the planes nest). Extraction walks forward
//! greedily inside the B_i, staying on the previous bin whenever that still reaches S
//! (little rotation), and merges equal steps into one waypoint segment.
//!
//! **Start and human path.** Both are exact under SPEC §4 (interior overlap, no margin): the
//! human's disc swept along each piece of the path against every nearby blocking square, the
//! start's robot disc and table exactly unless the masks certify them. A start that is free
//! but closer than the margin is planned, never refused; the plan then says `below_margin`.
//!
//! **Query-time refinement.** Where the masks decide nothing, both approximations are
//! sharpened at the exact human positions. The inner lattice is searched depth first
//! (`depth_first`) with a step certified where the masks or the query-time bound hold
//! ([`PreparedMap::inner_clearance`]: no cell radius, exact lattice rounding), at the margin
//! and then at 0. A search that takes more than `REFINED_PROBE` expansions on a plane hands
//! it to the forward sets with the same rule (`refined_sets`): they compute a bound only for
//! the bins a reachable state may sweep, and take the search's own plan at a bounded cost
//! (the search's dead ends made 12 of the bench's 48 such solves take 0.6–1.3 ms). The
//! outer propagation runs again with the human at the exact position of each level, testing
//! discs inscribed in the table's corners too ([`PreparedMap::outer_disc_slack`]), on the
//! bins from which the end is still reachable by the masks, never on a bin its cell's inner
//! mask certifies free (no sound test can block it), and a disc only where the human has
//! moved farther than its last test's slack.
//!
//! **Band.** Where that fails too, the configurations that decide are neither certainly
//! free nor certainly blocked. The inner lattice is searched depth first again with a 1 mm
//! margin [`CollisionChecker`] and [`MotionChecker`](crate::collision::MotionChecker) for every step nothing certifies
//! (restricted to the outer masks' bins), within [`SweepOptions::max_band_checks`] and the
//! [`Search`]'s deadline and iterations: on the bin centres, then on a lattice four times
//! finer in θ. It either finds a valid plan or answers `no_plan` — never `infeasible`,
//! which needs a proof. The query-time proofs are tried meanwhile (`proofs`): the refined
//! one above, the *sharp* one (each bin tested as 16 sub-bins, the table's exact rectangle
//! shrunk by how far it turns, exact distances where the lattice rounds), and the same test
//! on a lattice finer in θ and s (`fine_proof`). They take turns with the search: the
//! refined proof first; the sharp one after `BAND_PROBE_CHECKS` steps, which most band
//! plans need fewer than, or before the first step where the refined proof's reachable set
//! narrowed to `SHARP_FIRST_BINS` bins (there a proof is the likelier answer); the fine one
//! last. Where the query-time search found no certified first step (a start nearer the
//! walls than its bounds certify), the band's first `STEPS_FIRST_CHECKS` steps go before
//! the refined proof, since exact checks plan many such starts in a few steps. With
//! [`SweepOptions::parallel_proofs`] they run on a second thread instead and whichever side
//! decides first stops the other. Both give the same answers.
//!
//! **What a proof that fails still tells.** A valid plan's bin at each outer level lies in
//! the backward-controllable part of a query-time proof's reachable sets, proven or not, so
//! the next proof tests only those bins and the searches never enter a state outside them
//! (`narrow_goal_side`; `Prover::run`). And the query-time search pauses after
//! `REFINED_PAUSE` expansions for the refined proof (and the sharp one, where the refined
//! one narrows to `SHARP_FIRST_BINS`): a search that long mostly ends without a plan. A
//! proof found there reports `reach_s` from the search so far.
//!
//! **Following a prediction** ([`Sweep::follow`], the guided planner's second try): the
//! query-time refinement's depth-first search with each level's candidates taken nearest a
//! predicted θ̂(s) first, then the band's exact checks within a budget; plans only, never a
//! proof, so the caller searches on when it finds none.
//!
//! Order and cost (the bench's 200 willow deviations, l = 6 m; `cargo bench -p tandem-benches
//! --bench core -- sweep`, per-query p50 on the 2-core VM, whose speed moves by up to a half
//! between sessions): about half are certified by the masks (15–38 µs, ~131 000
//! instructions, the memory they read prefetched: see `segments`), a tenth proven by them
//! (~147 000), a quarter certified at query time (0.07–0.19 ms), a sixth left to the band
//! (0.19–0.69 ms), and none undecided (docs/sweep-log.md, part 3d).
//! `benches/examples/sweep_classes.rs` solves one class in a loop, for profilers.

use super::guided::Guidance;
use super::{NoPlanReason, PlanOutcome, PlanResult, Search, Timing};
use crate::collision::CollisionChecker;
use crate::deviation::Deviation;
use crate::plan::Plan;
use crate::prepared::{BIN_WIDTH, BINS, BinMask, PreparedMap, bin_of};
use crate::system::Configuration;
use nalgebra::Point2;
use serde::{Deserialize, Serialize};
use std::sync::Arc;
use std::sync::atomic::AtomicBool;
use std::time::Instant;
use tandem_types::Planner;

mod band;
pub(crate) mod bins;
mod depth_first;
mod fine_proof;
mod inner;
mod least_cost;
mod proofs;
mod refined_sets;

use band::EarlyProofs;
use bins::*;
use depth_first::{DeadEnd, FINE_RESOLUTION, Grid, Tier};
use proofs::{Proof, Prover};
use refined_sets::SetsEnd;

/// Settings of the sweep.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SweepOptions {
    /// Resolve the band with exact checks (otherwise a band case answers `no_plan` at once).
    pub resolve_band: bool,
    /// Most exact motion checks one band resolution may spend (besides the search's limits).
    pub max_band_checks: u64,
    /// Where the band is needed, run the query-time proofs on a second thread while the
    /// band searches for a plan, instead of taking turns with it: the same answers. Off by
    /// default: it pays where a woken thread starts at once (a band solve of the bench's
    /// takes a third less time on an idle machine), but on a VM whose idle cores wake
    /// late — this project's 2-core one starts such a thread 0.07–4.6 ms after it is
    /// spawned — it made the loaded service's tail worse (README, "Soak").
    pub parallel_proofs: bool,
    /// What a plan the masks certify is best at.
    pub objective: Objective,
}

impl Default for SweepOptions {
    fn default() -> Self {
        Self { resolve_band: true, max_band_checks: 20_000, parallel_proofs: false, objective: Objective::Clearance }
    }
}

/// What the sweep's plan is best at, among the plans its masks certify (a plan the query-time
/// search or the band finds is the first it meets, either way: least rotation first, and in
/// the band the corridor's middle first).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Objective {
    /// The safest: the widest clearance plane that holds a plan (10 cm, the margin, 0), then
    /// little rotation (a lazy walk: keep the bin while that still reaches S, else turn the
    /// least; cheap, not always the least).
    #[default]
    Clearance,
    /// The least total rotation, keeping the margin where a plan that does exists (the
    /// margin plane, then 0; the wide plane is not preferred): exact on the inner lattice,
    /// for about 0.3 M instructions more per plan (a masks-certified solve is ~0.15 M).
    Rotation,
    /// On the safest plan's plane, as far in angle from the orientations it does not
    /// certify as the turn bound allows, up to 11.25° (paths up to ~110 m; beyond, the least
    /// rotation there): the plans least hurt by being off by a few degrees, the labels of
    /// the shipped GuidanceNet (they guide better than the safest plans: README).
    Centre,
}

impl Objective {
    /// Every objective, by its name.
    pub const ALL: [(Objective, &'static str); 3] =
        [(Objective::Clearance, "clearance"), (Objective::Rotation, "rotation"), (Objective::Centre, "centre")];
}

impl std::fmt::Display for Objective {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let name = Self::ALL.iter().find(|(o, _)| o == self).map_or("?", |(_, name)| name);
        f.write_str(name)
    }
}

impl std::str::FromStr for Objective {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        Self::ALL
            .iter()
            .find(|(_, name)| *name == s)
            .map(|(o, _)| *o)
            .ok_or_else(|| format!("unknown objective `{s}`: clearance, rotation or centre"))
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
    /// Solves where the masks and the query-time refinement decided nothing: the band.
    pub band_needed: u64,
    /// Band resolutions that found a plan.
    pub band_found: u64,
    /// Band resolutions that searched their whole lattice in vain (undecided).
    pub band_undecided: u64,
    /// Band resolutions stopped by a budget.
    pub band_budget: u64,
}

#[derive(Debug, Clone)]
enum Prepared<'a> {
    Borrowed(&'a PreparedMap),
    Shared(Arc<PreparedMap>),
}

impl Prepared<'_> {
    fn get(&self) -> &PreparedMap {
        match self {
            Prepared::Borrowed(p) => p,
            Prepared::Shared(p) => p,
        }
    }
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
    /// Per inner segment: the corners of a box holding the human's positions (the query-time
    /// bounds' disc is derived from it where one is needed); empty until a search needs it.
    spans: Vec<(Point2<f64>, Point2<f64>)>,
    /// Per inner segment and bin: the query-time clearance bound once computed, for θ
    /// anywhere in the bin and for θ at its centre (a step that keeps its bin).
    clb: BoundCache,
    clb_stay: BoundCache,
    /// Per inner level: a plane's backward-controllable sets ([`Sweep::controllable`]), or
    /// the exact plane's forward sets ([`Sweep::forward`]), or the query-time refinement's
    /// forward sets made controllable (`refined_sets`).
    reach: Vec<BinMask>,
    /// The query-time refinement's sets (`refined_sets`): per inner segment the bins
    /// certified over their whole width, and (from segment 1) the bins certified at their
    /// centre only.
    whole: Vec<BinMask>,
    stay: Vec<BinMask>,
    /// Chosen bin per level.
    bins: Vec<usize>,
    /// Per level and bin: the least cost (bins) still needed to reach S
    /// ([`Objective::Rotation`], [`Objective::Centre`]).
    to_go: Vec<[i16; BINS]>,
    /// Depth-first search: states entered per level, the next step to try per level on the
    /// current path, and (band) each state's clearance under the 1 mm checker (negative:
    /// blocked).
    visited: Vec<u64>,
    cursor: Vec<usize>,
    /// Per level: the bins from which the end may still be reached ([`Self::goal_side`]);
    /// empty until a depth-first search of this solve needs it.
    goal_side: Vec<BinMask>,
    /// [`Self::goal_side`] as the masks alone give it, before any proof narrowed it: what the
    /// band's corridor follows ([`Sweep::keep_to_corridor`]), the same on either thread.
    masks_goal_side: Vec<BinMask>,
    clearance: KnownValues<f32>,
    /// The orientation lattice `bins` is on.
    grid: Grid,
    /// Depth-first search: deepest level reached.
    deepest: usize,
    /// Per level: the orientation the depth-first search steers to first, the prediction
    /// ([`Sweep::follow`]) or, in the band, the corridor's middle ([`Sweep::keep_to_corridor`]);
    /// empty: least rotation first.
    preferred: Vec<f64>,
    /// `preferred` on the lattice of the running depth-first search.
    preferred_states: Vec<usize>,
    /// Set by the proof thread once it has proven no passage: the band's search stops
    /// (shared with that thread, hence not a plain bool).
    stop: Arc<AtomicBool>,
    /// The backward-controllable sets per outer level of this solve's last query-time proof
    /// that proved nothing ([`Prover::run`]); empty: none yet.
    outer_sets: Vec<BinMask>,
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

/// Expansions of the query-time refinement's search before it pauses for the proofs. Of the
/// soak's 200 deviations (README), 29 of the 31 refined plans took fewer than 2 200
/// iterations, while 17 of the 42 deviations left to the proofs and the band searched 4 700
/// to 37 000 in vain first.
const REFINED_PAUSE: u64 = 4000;

/// Expansions of the query-time refinement's search on a plane before the forward sets take
/// over. Most refined plans need fewer; the bench's searches that needed more took
/// 0.6–1.3 ms, the sets 0.3–0.6 ms. Of the bench's 48 refined solves, 3 now pay for both
/// (up to 0.11 ms more); with 1 000, 11 did.
const REFINED_PROBE: u64 = 2000;

/// Most bounds the query-time refinement's forward sets compute on a plane before the
/// depth-first search goes on instead (~0.25 µs a bound). On the bench's and the soak's 200
/// the sets ran 78 times, needed at most 1 904 and never reached this.
const REFINED_SET_BOUNDS: u64 = 6000;

/// Most inner levels a deviation may have. Each level holds ~10 KB of buffers (query-time
/// bounds, the band's state clearances on the finer lattice), and the buffers keep their
/// capacity: 4096 levels (a path of ~128 m at the default turn rate) bound them to ~40 MB,
/// so that no request can make a worker allocate gigabytes. Longer paths get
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
            spans: Vec::new(),
            clb: BoundCache::default(),
            clb_stay: BoundCache::default(),
            reach: Vec::new(),
            whole: Vec::new(),
            stay: Vec::new(),
            bins: Vec::new(),
            to_go: Vec::new(),
            visited: Vec::new(),
            cursor: Vec::new(),
            goal_side: Vec::new(),
            masks_goal_side: Vec::new(),
            clearance: KnownValues::default(),
            grid: Grid::new(1, 0.0),
            deepest: 0,
            preferred: Vec::new(),
            preferred_states: Vec::new(),
            stop: Arc::new(AtomicBool::new(false)),
            outer_sets: Vec::new(),
        }
    }

    /// The outer propagation of `deviation` level by level (the one [`Sweep::solve`] uses for
    /// its proofs, with the query-time refinement): what `tandem render --cspace` draws.
    pub fn outer_trace(&self, deviation: &Deviation) -> Vec<OuterLevel> {
        let mut trace = Vec::new();
        // No deadline: a picture waits for the whole propagation.
        let search = Search::iterations(u64::MAX);
        self.prover(deviation, &search).outer(Proof::Sharp, Some(&mut trace), None);
        trace
    }

    /// The preparation it plans on.
    pub fn prepared(&self) -> &PreparedMap {
        self.prepared.get()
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
        self.preferred.clear();
        let outcome = self.run(deviation, search, &mut work);
        self.result(outcome, &work, timing)
    }

    /// Plans along a predicted orientation θ̂(s): the guided planner's first try, cheap
    /// because the prepared map certifies most steps. The inner lattice is searched depth
    /// first as in the query-time refinement, but each level's candidates are taken nearest
    /// θ̂ first, so the first descent is the prediction itself (on the lattice, within the
    /// turn bound) and a wrong stretch costs only the detour around it. Steps are certified
    /// by the masks or the query-time bounds at the margin, then at 0, then by at most
    /// `exact_checks` exact motion checks (the band's). A found plan is valid by
    /// construction; its `iterations` count the lattice steps tried (as many as its
    /// `tree_size`, the levels: the prediction was taken as it is). `None`: nothing found
    /// on those terms, and nothing proven either — the caller searches on.
    pub fn follow(
        &mut self,
        deviation: &Deviation,
        guidance: &Guidance,
        exact_checks: u64,
        search: &Search,
        timing: Timing,
    ) -> Option<PlanResult> {
        let mut work = Work::default();
        let lv = self.prologue(deviation, &mut work).ok()?;
        self.preferred.clear();
        self.preferred.extend((0..=lv.n).map(|i| guidance.at(lv.s(i))));
        let (mut found, mut out_of_time) = (None, false);
        match self.refined_plan(deviation, &lv, search, &mut work, false) {
            Ok(plan) => found = Some(plan),
            Err(end) => out_of_time = end.reason == NoPlanReason::TimeBudget,
        }
        // Exact checks where the masks cannot decide: on the bin centres, then (where they
        // hold no plan) on the band's finer lattice, within `exact_checks` in all.
        for resolution in [1, FINE_RESOLUTION] {
            let checks = exact_checks.saturating_sub(work.band_edges);
            if found.is_some() || out_of_time || checks == 0 {
                break;
            }
            work.band_used = true;
            let tier = Tier::Exact { checks, resolution, resume: false };
            match self.depth_first(deviation, &lv, tier, search, &mut work) {
                Ok(()) => {
                    work.min_clearance = 0.0f64.min(work.human_clearance);
                    found = Some(self.plan(deviation, &lv));
                }
                Err(end) if end.reason != NoPlanReason::Undecided => break,
                Err(_) => {}
            }
        }
        self.preferred.clear();
        let plan = found?;
        Some(self.result(PlanOutcome::Found(plan), &work, timing))
    }

    /// The query-time refinement: the inner lattice depth first, steps certified by the
    /// masks or the query-time bounds at the margin, then at 0. Ok: the plan (its certified
    /// clearance in `work`). Err: the deepest level reached, and why it ended (the time
    /// budget ends it at once; a proof at the pause, in `work.early`, too).
    ///
    /// A search that has not found a plan after `REFINED_PROBE` expansions on a plane hands
    /// it to the forward sets (`refined_sets`), which decide it at a bounded cost (unless
    /// they run past `REFINED_SET_BOUNDS` bounds; then the search goes on). With `pausing`,
    /// a search that has not found a plan after `REFINED_PAUSE` expansions (of both planes)
    /// pauses for the proofs ([`Self::early_proofs`]) and, where they prove nothing, goes on
    /// narrowed by their sets: a search that long usually ends without a plan.
    fn refined_plan(
        &mut self,
        deviation: &Deviation,
        lv: &Levels,
        search: &Search,
        work: &mut Work,
        pausing: bool,
    ) -> Result<Plan, DeadEnd> {
        let margin = self.prepared().safety_margin();
        let wide = self.prepared().options().wide_clearance.max(margin);
        self.reset_bounds(lv);
        let mut deepest = 0;
        // (Expansions count as iterations; the pause is after that many over both planes.)
        let paused_at = work.iterations + REFINED_PAUSE;
        for (plane, threshold) in [(1usize, margin), (0, 0.0)] {
            let mut resume = false;
            // (Following a prediction, the search alone: the sets do not aim.)
            let mut sets_tried = !self.preferred.is_empty();
            let found = loop {
                let mut pause =
                    if pausing && work.early.is_none() { paused_at.saturating_sub(work.iterations) } else { u64::MAX };
                if !sets_tried {
                    pause = pause.min(REFINED_PROBE);
                }
                let tier = Tier::Bound { plane, tau: threshold, pause, resume };
                match self.depth_first(deviation, lv, tier, search, work) {
                    Ok(()) => break true,
                    Err(end) if end.reason == NoPlanReason::TimeBudget => {
                        return Err(DeadEnd { deepest: deepest.max(end.deepest), reason: end.reason });
                    }
                    Err(end) if end.reason == NoPlanReason::IterationBudget => {
                        deepest = deepest.max(end.deepest);
                        resume = true;
                        if !sets_tried {
                            sets_tried = true;
                            match self.refined_sets(deviation, lv, (plane, threshold), REFINED_SET_BOUNDS, search, work)
                            {
                                SetsEnd::Reached => break true,
                                SetsEnd::Blocked { deepest: d } => {
                                    deepest = deepest.max(d);
                                    break false;
                                }
                                SetsEnd::Unfinished => continue,
                            }
                        }
                        if self.early_proofs(deviation, lv, search, work).proven.is_some() {
                            return Err(DeadEnd { deepest, reason: NoPlanReason::Undecided });
                        }
                    }
                    Err(end) => {
                        deepest = deepest.max(end.deepest);
                        break false;
                    }
                }
            };
            if found {
                let robot = self.certified_clearance(lv, threshold, margin, wide, true);
                work.min_clearance = robot.min(work.human_clearance);
                return Ok(self.plan(deviation, lv));
            }
        }
        Err(DeadEnd { deepest, reason: NoPlanReason::Undecided })
    }

    /// The answer of one solve, with what it cost.
    fn result(&self, outcome: PlanOutcome, work: &Work, timing: Timing) -> PlanResult {
        let mut stats = timing.stats(work.iterations, work.levels, work.checks);
        if let PlanOutcome::Found(plan) = &outcome {
            stats.total_rotation = Some(plan.waypoints.windows(2).map(|w| (w[1].theta - w[0].theta).abs()).sum());
            stats.min_clearance = Some(work.min_clearance);
            stats.below_margin = Some(work.min_clearance < self.prepared().safety_margin());
        }
        if work.band_used {
            stats.band_checks = Some(work.band_checks);
        }
        PlanResult { outcome, stats, planner: timing.planner, fallback: None }
    }

    /// Fresh query-time bound caches for `lv`'s segments.
    fn reset_bounds(&mut self, lv: &Levels) {
        self.clb.reset(lv.n);
        self.clb_stay.reset(lv.n);
    }

    /// What every search of a deviation starts with: its inner levels, the start (exact,
    /// unless the masks certify it) and the human's path (exact), with each segment's cells
    /// listed. Err: the outcome that ends the solve there.
    fn prologue(&mut self, deviation: &Deviation, work: &mut Work) -> Result<Levels, PlanOutcome> {
        let path = deviation.path();
        let system = *self.checker.system();
        let Some(lv) = inner_levels(path.length(), system.max_turn_rate, deviation.theta0()) else {
            return Err(PlanOutcome::NoPlan { reason: NoPlanReason::TooLarge });
        };
        work.levels = lv.n as u64;

        // Start: exact, unless the masks certify it.
        let band = self.prepared().band_checker();
        let p0 = path.start();
        work.checks += 1;
        // The distance field's bound first, the exact disc test only near obstacles.
        let human0 = self.prepared().point_clearance(p0) - system.human_radius;
        if human0 < self.prepared().safety_margin() && band.exact_disc_clearance(p0, system.human_radius) < 0.0 {
            return Err(PlanOutcome::StartInCollision);
        }
        let q0 = Configuration::new(p0, deviation.theta0());
        let (cx, cy) = self.prepared().cell_of(p0);
        let certified = has(self.prepared().masks(cx, cy).0.free, lv.b0)
            || self.prepared().inner_clearance(p0, 0.0, lv.b0, true) > 0.0;
        if !certified {
            work.checks += 1;
            if !self.prepared().band_checker().exact_parts_free(&q0) {
                return Err(PlanOutcome::StartInCollision);
            }
        }
        // Human path (exact) and the inner masks of every segment.
        self.segments(deviation, &lv, work).map_err(|s| PlanOutcome::HumanPathBlocked { s })?;
        Ok(lv)
    }

    fn run(&mut self, deviation: &Deviation, search: &Search, work: &mut Work) -> PlanOutcome {
        let lv = match self.prologue(deviation, work) {
            Ok(lv) => lv,
            Err(outcome) => return outcome,
        };

        // Inner: wide, margin, exact planes; the first that holds a plan. Each is decided by
        // its backward-controllable sets alone, except the exact plane: its forward sets go
        // first, since they give `reach_s` where no plane holds a plan, and where they do not
        // reach S no plane holds one (the planes nest) and its backward pass is skipped.
        let margin = self.prepared().safety_margin();
        let wide = self.prepared().options().wide_clearance.max(margin);
        let planes: &[(usize, f64)] = match self.options.objective {
            Objective::Clearance | Objective::Centre => &[(2, wide), (1, margin), (0, 0.0)],
            Objective::Rotation => &[(1, margin), (0, 0.0)],
        };
        let mut exact_reached = None;
        for &(plane, threshold) in planes {
            if plane == 0 {
                let reached = self.forward(0, &lv);
                work.iterations += reached as u64;
                exact_reached = Some(reached);
                if reached < lv.n {
                    break;
                }
            }
            let (plan, levels) = self.controllable(plane, &lv);
            work.iterations += levels as u64;
            if plan {
                self.extract(&lv, plane);
                self.grid = Grid::new(1, deviation.theta0());
                // (A plan on the wide plane is wide clear throughout; else the clearance
                // reads the narrower planes, all read by the passes before this one.)
                let robot =
                    if plane == 2 { wide } else { self.certified_clearance(&lv, threshold, margin, wide, false) };
                work.min_clearance = robot.min(work.human_clearance);
                self.counters.certified += 1;
                return PlanOutcome::Found(self.plan(deviation, &lv));
            }
        }
        // How far the exact plane certifies.
        let reached = exact_reached.unwrap_or_else(|| self.forward(0, &lv));
        let mut reach_s = if reached == 0 { 0.0 } else { lv.s(reached) };

        // Outer: proof of infeasibility?
        let masks = self.prover(deviation, search).outer(Proof::Masks, None, None);
        work.iterations += masks.levels;
        if masks.proven {
            self.counters.no_passage += 1;
            return PlanOutcome::NoPassage { reach_s };
        }

        // Query-time bounds at the exact human positions, depth first (`depth_first`).
        match self.refined_plan(deviation, &lv, search, work, true) {
            Ok(plan) => {
                self.counters.refined += 1;
                return PlanOutcome::Found(plan);
            }
            Err(end) if end.reason == NoPlanReason::TimeBudget => {
                return PlanOutcome::NoPlan { reason: end.reason };
            }
            Err(end) => {
                work.stuck_at_start = end.deepest == 0;
                reach_s = f64::max(reach_s, if end.deepest == 0 { 0.0 } else { lv.s(end.deepest) });
            }
        }
        self.resolve(deviation, &lv, search, reach_s, work)
    }

    /// A prover of `deviation` on this sweep's preparation (for the proofs on this thread).
    fn prover<'p>(&'p self, deviation: &'p Deviation, search: &Search) -> Prover<'p> {
        let k = self.checker.system().max_turn_rate;
        Prover { prepared: self.prepared(), deviation, k, search: *search, stop: &self.stop }
    }
}

/// Per inner segment and bin, a query-time bound once computed (a solve computes bounds on
/// few segments; writing every segment's 2 KB of NaNs at the start of a solve took
/// 0.1–0.3 ms at 6 m, measured in `tandem eval`).
#[derive(Debug, Default)]
struct BoundCache(KnownValues<f64>);

impl BoundCache {
    /// Forgets every entry and makes room for `segments`.
    fn reset(&mut self, segments: usize) {
        self.0.reset(segments * BINS);
    }

    fn get(&self, i: usize, b: usize) -> Option<f64> {
        self.0.get(i * BINS + b)
    }

    fn set(&mut self, i: usize, b: usize, value: f64) {
        self.0.set(i * BINS + b, value);
    }
}

/// Values written during one search, of many that could be: the values are kept from search
/// to search and only the bits saying which this search has written are cleared, one bit a
/// value. (Zeroing the query-time bounds' blocks was three quarters of a query-time
/// refinement's cache misses, ~400 KB a solve, callgrind; the band's state clearances are up
/// to 790 KB at 6 m on the fine lattice.)
#[derive(Debug, Default)]
struct KnownValues<T> {
    values: Vec<T>,
    known: Vec<u64>,
}

impl<T: Copy + Default> KnownValues<T> {
    /// Forgets every value and makes room for `len`.
    fn reset(&mut self, len: usize) {
        if self.values.len() < len {
            self.values.resize(len, T::default());
        }
        self.known.clear();
        self.known.resize(len.div_ceil(64), 0);
    }

    /// Value k, if this search has written it.
    fn get(&self, k: usize) -> Option<T> {
        let written = self.known.get(k / 64).is_some_and(|w| w >> (k % 64) & 1 == 1);
        written.then(|| self.values[k])
    }

    fn set(&mut self, k: usize, value: T) {
        self.known[k / 64] |= 1 << (k % 64);
        self.values[k] = value;
    }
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
    /// Exact steps the band has checked (of [`SweepOptions::max_band_checks`]).
    band_edges: u64,
    /// The proofs taken at the refinement's pause, if it paused.
    early: Option<EarlyProofs>,
    /// The query-time search found no certified first step.
    stuck_at_start: bool,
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

#[cfg(test)]
mod tests {
    use super::*;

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
