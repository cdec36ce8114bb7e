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
//! one above, the *sharp* one (quarter-bin tests, the table's exact rectangle shrunk by how
//! far it turns, exact distances where the lattice rounds), and the sharp test on a lattice
//! finer in θ and s (`fine_proof`). They take turns with the search: the refined proof
//! first; the sharp one after `BAND_PROBE_CHECKS` steps, which most band plans need fewer
//! than, or before the first step where the refined proof's reachable set narrowed to
//! `SHARP_FIRST_BINS` bins (there a proof is the likelier answer); the fine one last. Where
//! the query-time search found no certified first step (a start nearer the walls than its
//! bounds certify), the band's first `STEPS_FIRST_CHECKS` steps go before the refined proof,
//! since exact checks plan many such starts in a few steps. With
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
//! between sessions): about half are certified by the masks (21–38 µs, ~151 000
//! instructions, the memory they read prefetched: see `segments`), a tenth proven by them
//! (~153 000), a quarter certified at query time (0.11–0.19 ms), a sixth left to the band
//! (0.40–0.69 ms), and one undecided (the whole band budget, 6–10 ms).
//! `benches/examples/sweep_classes.rs` solves one class in a loop, for profilers.

use super::guided::Guidance;
use super::{NoPlanReason, PlanOutcome, PlanResult, Search, Timing};
use crate::collision::{CollisionChecker, State};
use crate::deviation::Deviation;
use crate::map::floor_to_i64;
use crate::plan::Plan;
use crate::prepared::{BIN_WIDTH, BINS, BinMask, CellMasks, PreparedMap, bin_of};
use crate::system::Configuration;
use nalgebra::Point2;
use serde::{Deserialize, Serialize};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;
use tandem_types::Planner;

pub(crate) mod bins;
mod depth_first;
mod fine_proof;
mod least_cost;
mod proofs;
mod refined_sets;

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
    /// Forward sets R_i per inner level, then the controllable part of them.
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

/// Exact steps a band search checks before it pauses for the next proof.
const BAND_PROBE_CHECKS: u64 = 1000;

/// Exact steps the band takes before the refined proof where the query-time search found no
/// certified first step (a start nearer the walls than its bounds can certify, which exact
/// checks often plan in a few steps). Of the bench's 200 deviations, 13 band plans and 2
/// refined proofs start so. Taking the refined proof first, 5 of those plans cost 0.8–1.7 M
/// instructions; with 30 exact steps first they cost 0.3–0.6 M. Of the rest, one plan pays
/// 13 % more and one proof 62 % more (0.59 → 0.95 M). With 100 steps that proof paid 2.6×
/// and a sixth plan gained; with 300, 7.8× and nine gained (callgrind, `sweep_classes`).
const STEPS_FIRST_CHECKS: u64 = 30;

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

    /// The proofs at the refinement's pause: the refined one, and the sharp one too where
    /// the refined one's set narrows to `SHARP_FIRST_BINS` (as the band would take them
    /// first); each narrows the searches after it. Kept in `work.early`, so that none runs
    /// twice in a solve.
    fn early_proofs(&mut self, deviation: &Deviation, lv: &Levels, search: &Search, work: &mut Work) -> EarlyProofs {
        let refined = self.proof_narrowing(deviation, lv, search, Proof::Refined, work);
        let mut early = EarlyProofs { refined, sharp: false, proven: refined.proven.then_some(Proof::Refined) };
        if !refined.proven && self.options.resolve_band && refined.sharp_next() {
            early.sharp = true;
            if self.proof_narrowing(deviation, lv, search, Proof::Sharp, work).proven {
                early.proven = Some(Proof::Sharp);
            }
        }
        work.early = Some(early);
        early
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

        // Inner: wide, margin, exact planes; the first that reaches S.
        let margin = self.prepared().safety_margin();
        let wide = self.prepared().options().wide_clearance.max(margin);
        let mut reach_s = 0.0;
        let planes: &[(usize, f64)] = match self.options.objective {
            Objective::Clearance | Objective::Centre => &[(2, wide), (1, margin), (0, 0.0)],
            Objective::Rotation => &[(1, margin), (0, 0.0)],
        };
        for &(plane, threshold) in planes {
            let reached = self.forward(plane, &lv);
            work.iterations += reached as u64;
            if reached == lv.n {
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
            if plane == 0 {
                reach_s = if reached == 0 { 0.0 } else { lv.s(reached) };
            }
        }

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

    /// What the masks and the query-time search leave open: the query-time proofs against
    /// the band's exact search for a plan. With [`SweepOptions::parallel_proofs`] the
    /// proofs run on a thread of their own and the side that decides first stops the other;
    /// otherwise they take turns (the refined proof, the bin centres up to
    /// `BAND_PROBE_CHECKS` steps, the sharp proof — first, where the refined proof's set
    /// narrowed to `SHARP_FIRST_BINS` — the rest of the bin centres, the finer lattice, the
    /// fine proof; where the search found no certified first step, the first
    /// `STEPS_FIRST_CHECKS` steps before the refined proof). The answer is the same either
    /// way (a valid plan and a proof cannot both exist, and the time budget aside each side's
    /// result is its own), and so is a proof's `reach_s`: how far the masks and the
    /// query-time search got.
    fn resolve(
        &mut self,
        deviation: &Deviation,
        lv: &Levels,
        search: &Search,
        reach_s: f64,
        work: &mut Work,
    ) -> PlanOutcome {
        self.stop.store(false, Ordering::Relaxed);
        let early = work.early.and_then(|e| e.proven).map(BandEnd::Proven);
        let raced = if early.is_none() && self.options.resolve_band && self.options.parallel_proofs {
            self.race(deviation, lv, search, work)
        } else {
            None
        };
        match early.or(raced).unwrap_or_else(|| self.take_turns(deviation, lv, search, work)) {
            BandEnd::Found => {
                self.counters.band_needed += 1;
                self.band_plan(deviation, lv, work)
            }
            BandEnd::Proven(proof) => {
                // (The refined proof decides before the band is needed.)
                self.counters.band_needed += u64::from(proof != Proof::Refined);
                self.counters.no_passage += 1;
                self.counters.refined_no_passage += 1;
                PlanOutcome::NoPassage { reach_s }
            }
            BandEnd::Ended(reason) => {
                self.counters.band_needed += 1;
                match reason {
                    NoPlanReason::Undecided => self.counters.band_undecided += 1,
                    _ => self.counters.band_budget += 1,
                }
                PlanOutcome::NoPlan { reason }
            }
        }
    }

    /// The query-time proofs on a second thread while this one searches the band; `None`
    /// when no thread could be started.
    fn race(&mut self, deviation: &Deviation, lv: &Levels, search: &Search, work: &mut Work) -> Option<BandEnd> {
        // Not borrowed from `self`, which the band's search mutates.
        let (stop, prepared) = (Arc::clone(&self.stop), self.prepared.clone());
        let k = self.checker.system().max_turn_rate;
        let prover = Prover { prepared: prepared.get(), deviation, k, search: *search, stop: &stop };
        // (The proofs taken at the refinement's pause are not taken again.)
        let done = work.early.map_or(0, |e| 1 + usize::from(e.sharp));
        let within = self.outer_sets.clone();
        std::thread::scope(|scope| {
            let proofs = std::thread::Builder::new().name("sweep-proofs".into()).spawn_scoped(scope, || {
                let found = prover.first_proof(done, within);
                if found.1.is_some() {
                    prover.stop.store(true, Ordering::Relaxed);
                }
                found
            });
            let proofs = proofs.ok()?;
            work.band_used = true;
            let band = self.band(deviation, lv, search, work, Turns::Never);
            if band == BandEnd::Found {
                // No proof can succeed now: stop looking for one.
                stop.store(true, Ordering::Relaxed);
            }
            // (A proof thread that panicked proved nothing.)
            let (levels, proof) = proofs.join().unwrap_or((0, None));
            work.iterations += levels;
            // The next search of this sweep starts unstopped.
            stop.store(false, Ordering::Relaxed);
            // A plan is valid by construction and a proof sound: never both.
            debug_assert!(band != BandEnd::Found || proof.is_none(), "a plan and a proof of {deviation:?}");
            Some(match proof {
                Some(proof) if band != BandEnd::Found => BandEnd::Proven(proof),
                _ => band,
            })
        })
    }

    /// The query-time proofs and the band's search taking turns on this thread.
    fn take_turns(&mut self, deviation: &Deviation, lv: &Levels, search: &Search, work: &mut Work) -> BandEnd {
        if work.stuck_at_start && work.early.is_none() && self.options.resolve_band {
            work.band_used = true;
            return self.band(deviation, lv, search, work, Turns::StepsFirst);
        }
        let refined = match work.early {
            Some(early) => early.refined,
            None => self.proof_narrowing(deviation, lv, search, Proof::Refined, work),
        };
        if refined.proven {
            return BandEnd::Proven(Proof::Refined);
        }
        if !self.options.resolve_band {
            return BandEnd::Ended(NoPlanReason::Undecided);
        }
        work.band_used = true;
        let turns = if work.early.is_some_and(|e| e.sharp) {
            Turns::FineOnly
        } else if refined.sharp_next() {
            Turns::SharpFirst
        } else {
            Turns::AfterProbe
        };
        self.band(deviation, lv, search, work, turns)
    }

    /// The band's exact search, along the middle of the corridor the masks leave: the bin
    /// centres first, pausing after `BAND_PROBE_CHECKS` steps (most band plans need fewer),
    /// then the rest of them, then (where they have no plan) the finer lattice; the proofs
    /// take their `turns` in between.
    fn band(&mut self, deviation: &Deviation, lv: &Levels, search: &Search, work: &mut Work, turns: Turns) -> BandEnd {
        // (Only `solve` gets here, with no prediction to follow.)
        self.keep_to_corridor(lv);
        let end = self.band_stretches(deviation, lv, search, work, turns);
        self.preferred.clear();
        end
    }

    /// [`Self::band`]'s stretches and the proofs' turns between them.
    fn band_stretches(
        &mut self,
        deviation: &Deviation,
        lv: &Levels,
        search: &Search,
        work: &mut Work,
        turns: Turns,
    ) -> BandEnd {
        let take_turn = |sweep: &mut Self, proof: Proof, work: &mut Work| {
            sweep.proof_narrowing(deviation, lv, search, proof, work).proven
        };
        let mut sharp_taken = turns == Turns::SharpFirst;
        if sharp_taken && take_turn(self, Proof::Sharp, work) {
            return BandEnd::Proven(Proof::Sharp);
        }
        let mut ended = NoPlanReason::Undecided;
        for stretch in turns.stretches() {
            let left = self.options.max_band_checks.saturating_sub(work.band_edges);
            let checks = stretch.checks.map_or(left, |c| left.min(c));
            let go_on =
                if stretch.resume { ended == NoPlanReason::IterationBudget } else { ended == NoPlanReason::Undecided };
            if !go_on || checks == 0 {
                continue;
            }
            let tier = Tier::Exact { checks, resolution: stretch.resolution, resume: stretch.resume };
            ended = match self.depth_first(deviation, lv, tier, search, work) {
                Ok(()) => return BandEnd::Found,
                Err(end) => end.reason,
            };
            if ended == NoPlanReason::TimeBudget {
                break;
            }
            match stretch.then {
                Some(Proof::Refined) => {
                    let refined = self.proof_narrowing(deviation, lv, search, Proof::Refined, work);
                    if refined.proven {
                        return BandEnd::Proven(Proof::Refined);
                    }
                    // The sharp proof at once where the set is narrow (as in `take_turns`), or
                    // where the bin centres are done (as after a probe).
                    if refined.sharp_next() || ended == NoPlanReason::Undecided {
                        sharp_taken = true;
                        if take_turn(self, Proof::Sharp, work) {
                            return BandEnd::Proven(Proof::Sharp);
                        }
                    }
                }
                Some(Proof::Sharp) if !sharp_taken => {
                    sharp_taken = true;
                    if take_turn(self, Proof::Sharp, work) {
                        return BandEnd::Proven(Proof::Sharp);
                    }
                }
                _ => {}
            }
        }
        if turns != Turns::Never && ended != NoPlanReason::TimeBudget && take_turn(self, Proof::Fine, work) {
            return BandEnd::Proven(Proof::Fine);
        }
        BandEnd::Ended(ended)
    }

    /// Runs one query-time proof; where it proves nothing, its sets narrow the searches and
    /// the proofs after it ([`Self::narrow_goal_side`], [`Prover::run`]).
    fn proof_narrowing(
        &mut self,
        deviation: &Deviation,
        lv: &Levels,
        search: &Search,
        proof: Proof,
        work: &mut Work,
    ) -> proofs::ProofRun {
        let mut sets = Vec::new();
        let run = self.prover(deviation, search).run(proof, &self.outer_sets, &mut sets);
        work.iterations += run.levels;
        if !sets.is_empty() {
            self.narrow_goal_side(lv, &sets);
            self.outer_sets = sets;
        }
        run
    }

    /// Narrows the depth-first searches' goal side by an outer propagation that proved
    /// nothing, `controllable` its backward-controllable sets B_j per outer level
    /// (s_j = j·S/N, N + 1 of them). A valid plan's orientation lies in a bin of B_j at s_j
    /// and moves less than a bin between outer levels, so at an inner level
    /// s ∈ [s_j, s_{j+1}] it lies in a bin of grow₁(B_j) ∩ grow₁(B_{j+1}): the searches,
    /// which only look for plans, need not enter any other state (`tests/tests/sweep.rs`
    /// checks that the decisions stay the same).
    fn narrow_goal_side(&mut self, lv: &Levels, controllable: &[BinMask]) {
        self.goal_side(lv);
        let last = controllable.len() - 1;
        let ds = lv.length / last as f64;
        for i in 1..=lv.n {
            let s = lv.s(i);
            let allowed = if i == lv.n {
                controllable[last]
            } else {
                let j = ((s / ds).floor().max(0.0) as usize).min(last - 1);
                and(grow1(controllable[j]), grow1(controllable[j + 1]))
            };
            self.goal_side[i] = and(self.goal_side[i], allowed);
        }
    }

    /// The plan the band found (in `bins`).
    fn band_plan(&mut self, deviation: &Deviation, lv: &Levels, work: &mut Work) -> PlanOutcome {
        self.counters.band_found += 1;
        // The 1 mm checker certifies a positive clearance between samples, no more.
        work.min_clearance = 0.0f64.min(work.human_clearance);
        PlanOutcome::Found(self.plan(deviation, lv))
    }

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
    fn segments(&mut self, deviation: &Deviation, lv: &Levels, work: &mut Work) -> Result<(), f64> {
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
        path.points_at_into((0..=lv.n).map(|i| lv.s(i)), &mut self.points);
        prepared.prefetch_along(&self.points);
        human_along_path(prepared, path, lv, &self.points, self.checker.system().human_radius, work)?;

        let res = prepared.resolution();
        let eps = 1e-9 * res.max(1.0) / res; // in cells
        // The cells holding p − ε and p + ε: a box's cells are rounded outwards.
        let corners = |p: Point2<f64>| {
            let (x, y) = prepared.grid_coords(p);
            ((floor_to_i64(x - eps), floor_to_i64(y - eps)), (floor_to_i64(x + eps), floor_to_i64(y + eps)))
        };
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
    fn spans(&mut self, path: &crate::deviation::HumanPath, lv: &Levels) {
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
    /// reached (n: the goal).
    fn forward(&mut self, plane: usize, lv: &Levels) -> usize {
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

    /// The plan the objective asks for, from the forward sets of `plane` that reached S.
    /// Fills `bins`.
    fn extract(&mut self, lv: &Levels, plane: usize) {
        match self.options.objective {
            Objective::Clearance => self.lazy_walk(lv, plane),
            Objective::Rotation => self.least_cost_walk(lv, plane, false),
            Objective::Centre => self.least_cost_walk(lv, plane, true),
        }
    }

    /// The controllable states, then a greedy walk from the start through them that keeps
    /// its bin whenever that still reaches S, and otherwise turns the least.
    fn lazy_walk(&mut self, lv: &Levels, plane: usize) {
        // Backward: C_i = R_i ∩ (states with a certified step into C_{i+1}).
        for i in (1..lv.n).rev() {
            let back = dilate_within(self.reach[i + 1], lv.m, self.seg[i][plane]);
            self.reach[i] = and(self.reach[i], back);
        }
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
    fn plan(&self, deviation: &Deviation, lv: &Levels) -> Plan {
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
fn greedy_step(here: usize, m: usize, mask: BinMask, next: BinMask, sign: i64) -> usize {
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
fn nearest_first_step(lv: &Levels, first: BinMask) -> usize {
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

/// Where the proofs take their turns in the band's search.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Turns {
    /// Nowhere: they run on a thread of their own.
    Never,
    /// The sharp proof after the first `BAND_PROBE_CHECKS` steps, the fine one at the end.
    AfterProbe,
    /// The sharp proof before the first step, the fine one at the end.
    SharpFirst,
    /// The fine one at the end (the sharp one ran at the refinement's pause).
    FineOnly,
    /// The refined proof after the first `STEPS_FIRST_CHECKS` steps, the sharp one after
    /// `BAND_PROBE_CHECKS`, the fine one at the end: where the query-time search found no
    /// certified first step, so that the refined proof has not run yet.
    StepsFirst,
}

/// One stretch of the band's exact search: its lattice (`resolution` elements a bin), at most
/// `checks` exact steps (`None`: what the budget leaves), whether it resumes the stretch
/// before, and the proof that follows where it ends without a plan, in time.
#[derive(Debug, Clone, Copy)]
struct Stretch {
    resolution: usize,
    checks: Option<u64>,
    resume: bool,
    then: Option<Proof>,
}

impl Turns {
    /// The band's stretches in order: the bin centres in one or two probes and the rest,
    /// then the finer lattice.
    fn stretches(self) -> &'static [Stretch] {
        const fn centres(checks: Option<u64>, resume: bool, then: Option<Proof>) -> Stretch {
            Stretch { resolution: 1, checks, resume, then }
        }
        const REST: Stretch = centres(None, true, None);
        const FINER: Stretch = Stretch { resolution: FINE_RESOLUTION, checks: None, resume: false, then: None };
        const AFTER_PROBE: &[Stretch] = &[centres(Some(BAND_PROBE_CHECKS), false, Some(Proof::Sharp)), REST, FINER];
        const STEPS_FIRST: &[Stretch] = &[
            centres(Some(STEPS_FIRST_CHECKS), false, Some(Proof::Refined)),
            centres(Some(BAND_PROBE_CHECKS - STEPS_FIRST_CHECKS), true, Some(Proof::Sharp)),
            REST,
            FINER,
        ];
        const PLAIN: &[Stretch] = &[centres(Some(BAND_PROBE_CHECKS), false, None), REST, FINER];
        match self {
            Turns::AfterProbe => AFTER_PROBE,
            Turns::StepsFirst => STEPS_FIRST,
            Turns::Never | Turns::SharpFirst | Turns::FineOnly => PLAIN,
        }
    }
}

/// Where the refined proof's reachable set narrows to this many bins or fewer at some level,
/// the sharp proof goes before the band's exact steps instead of after the first
/// `BAND_PROBE_CHECKS` of them. Of the band solves of the bench's deviations on six of the
/// shared maps, 7 narrowed to one bin and the sharp proof decided all 7; of the 135 others,
/// 122 had plans (119 on the bin centres) and 11 the sharp proof. Soak (README): answers over
/// 2 ms 468 → 376 at 1 bin, but 495 at 2 bins, where 8 of 24 such solves had plans and paid
/// for the proof first.
const SHARP_FIRST_BINS: usize = 1;

impl proofs::ProofRun {
    /// Whether the sharp proof goes next: this proof's set narrowed to `SHARP_FIRST_BINS`.
    fn sharp_next(&self) -> bool {
        self.narrowest <= SHARP_FIRST_BINS
    }
}

/// How the band's resolution ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum BandEnd {
    /// A plan (in the sweep's `bins`).
    Found,
    /// No passage, by this proof.
    Proven(Proof),
    /// Neither, for this reason.
    Ended(NoPlanReason),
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

/// The query-time proofs taken where the refinement's search paused (`REFINED_PAUSE`).
#[derive(Debug, Clone, Copy)]
struct EarlyProofs {
    refined: proofs::ProofRun,
    /// Whether the sharp proof ran too.
    sharp: bool,
    /// The proof that decided, if one did.
    proven: Option<Proof>,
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
