//! Planners: plain RRT and guided RRT (SPEC §7), the lattice reference search, and what they
//! share — the request ([`Search`]), the answer ([`PlanResult`]) and the one place a result's
//! status comes from ([`PlanResult::status`]).
//!
//! Each planner is an object built once per collision checker and reused across requests
//! (`Rrt::new(&checker, options)`, then `rrt.solve(&deviation, &search)`); [`AnyPlanner`]
//! holds whichever one a [`PlannerConfig`] names.

pub mod guided;
pub mod lattice;
pub mod projection;
pub mod rrt;
pub mod sweep;

pub use guided::{Guided, GuidedOptions, Predictor};
pub use lattice::{Lattice, LatticeOptions};
pub use rrt::{Rrt, RrtOptions};
pub use sweep::{Objective, OuterLevel, Sweep, SweepError, SweepOptions};

use crate::collision::{CollisionChecker, MotionChecker, State};
use crate::deviation::Deviation;
use crate::plan::{Plan, PlanStats};
use crate::prepared::{PrepareOptions, PreparedMap};
use serde::{Deserialize, Serialize};
use std::time::{Duration, Instant};
use tandem_types::{ErrorReason, PlanStatus, Planner};

/// The iteration budget of a search unless the caller gives another.
pub const DEFAULT_MAX_ITERATIONS: u64 = 100_000;

/// What one solve may spend, and its seed. The deadline is absolute, so that time spent
/// before the search (a network's inference) counts against it without any bookkeeping.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Search {
    /// Seed of the planner's randomness: the same seed gives the same plan.
    pub seed: u64,
    /// The search gives up at this instant (`no_plan`, reason time budget).
    pub deadline: Instant,
    /// The search gives up after this many iterations.
    pub max_iterations: u64,
}

impl Search {
    /// A search that may take `budget` from now, seed 0, [`DEFAULT_MAX_ITERATIONS`].
    pub fn within(budget: Duration) -> Self {
        let now = Instant::now();
        let deadline = now.checked_add(budget).unwrap_or(now + Duration::from_secs(86_400 * 365));
        Self { seed: 0, deadline, max_iterations: DEFAULT_MAX_ITERATIONS }
    }

    /// A search bounded by iterations alone (no clock), so that it is deterministic whatever
    /// the machine: for tests and training labels.
    pub fn iterations(max_iterations: u64) -> Self {
        Self { max_iterations, ..Self::within(Duration::from_secs(86_400 * 365)) }
    }

    /// The same search with `seed`.
    #[must_use]
    pub fn with_seed(mut self, seed: u64) -> Self {
        self.seed = seed;
        self
    }
}

/// How a planning request ended.
#[derive(Debug, Clone, PartialEq)]
pub enum PlanOutcome {
    /// A valid plan.
    Found(Plan),
    /// q0 itself is not free: no plan exists.
    StartInCollision,
    /// The human's own disc hits an obstacle at arc length `s`: no plan exists.
    HumanPathBlocked {
        /// Arc length of the first blocked sample (m).
        s: f64,
    },
    /// Proven (sweep planner): no valid plan under SPEC §4's exact rule reaches s = S — the
    /// outer approximation of the reachable orientations became empty.
    NoPassage {
        /// The largest s up to which a valid motion from q0 is proven to exist (the inner
        /// approximation's reach: a lower bound on how far the system can get).
        reach_s: f64,
    },
    /// The planner ran out of time or iterations (or, for the lattice, found none).
    NoPlan {
        /// Which limit it hit.
        reason: NoPlanReason,
    },
}

/// Why no plan came back although the deviation may be feasible.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum NoPlanReason {
    /// The deadline passed.
    TimeBudget,
    /// The iteration budget ran out.
    IterationBudget,
    /// The lattice search exhausted every reachable state.
    Exhausted,
    /// The lattice would exceed its node limit, or the sweep its level limit.
    TooLarge,
    /// The start or the human's path is free under the exact rule but closer to an obstacle
    /// than [`EXACT_MARGIN`]: too close to plan a certified motion from.
    WithinExactMargin,
    /// The sweep planner's exact band resolution found no plan at its resolution, and its
    /// outer approximation does not prove that none exists.
    Undecided,
}

impl NoPlanReason {
    /// A sentence for plan JSON's `reason`.
    pub fn describe(self) -> &'static str {
        match self {
            NoPlanReason::TimeBudget => "time budget exhausted",
            NoPlanReason::IterationBudget => "iteration budget exhausted",
            NoPlanReason::Exhausted => "no backup path exists at the lattice's resolution",
            NoPlanReason::TooLarge => "the search would exceed its size limit (the path is too long for it)",
            NoPlanReason::WithinExactMargin => "the start or the human's path is within 1 mm of an obstacle",
            NoPlanReason::Undecided => "no plan found at the sweep's resolution, and none proven impossible",
        }
    }
}

/// A planner's answer: the outcome, what it cost, and who answered.
#[derive(Debug, Clone, PartialEq)]
pub struct PlanResult {
    /// What came of it.
    pub outcome: PlanOutcome,
    /// What it cost.
    pub stats: PlanStats,
    /// The planner that produced the outcome (plain RRT when the guided one fell back).
    pub planner: Planner,
    /// Set when the guided planner could not run and plain RRT answered instead: why.
    pub fallback: Option<FallbackReason>,
}

impl PlanResult {
    /// The plan, if one was found.
    pub fn plan(&self) -> Option<&Plan> {
        match &self.outcome {
            PlanOutcome::Found(p) => Some(p),
            _ => None,
        }
    }

    /// The SPEC §10 status of this result — the one derivation every output uses (wire,
    /// plan JSON, load records).
    pub fn status(&self) -> PlanStatus {
        match (&self.outcome, &self.fallback) {
            (PlanOutcome::Found(_), None) => PlanStatus::Ok,
            (PlanOutcome::Found(_), Some(_)) => PlanStatus::Fallback,
            (
                PlanOutcome::StartInCollision | PlanOutcome::HumanPathBlocked { .. } | PlanOutcome::NoPassage { .. },
                _,
            ) => PlanStatus::Infeasible,
            (PlanOutcome::NoPlan { .. }, _) => PlanStatus::NoPlan,
        }
    }

    /// A sentence on why there is no plan (or why the fallback answered); `None` for `ok`.
    pub fn reason(&self) -> Option<String> {
        match &self.outcome {
            PlanOutcome::Found(_) => self.fallback.as_ref().map(|why| format!("fallback: {why}")),
            PlanOutcome::StartInCollision => Some("the start configuration is not free".into()),
            PlanOutcome::HumanPathBlocked { s } => Some(format!("the human's own path is blocked at s = {s:.2} m")),
            PlanOutcome::NoPassage { reach_s } => Some(format!(
                "no passage: no valid motion reaches the end of the path (proven; a valid one reaches s = {reach_s:.2} m)"
            )),
            PlanOutcome::NoPlan { reason } => Some(reason.describe().into()),
        }
    }

    /// SPEC §10 `reach_s` for infeasible results: how far the system can get — 0 when the
    /// start is blocked, the human's blocked sample when the path is (an upper bound), the
    /// proven reach for no passage; `None` otherwise.
    pub fn reach_s(&self) -> Option<f64> {
        match self.outcome {
            PlanOutcome::StartInCollision => Some(0.0),
            PlanOutcome::HumanPathBlocked { s } => Some(s),
            PlanOutcome::NoPassage { reach_s } => Some(reach_s),
            PlanOutcome::Found(_) | PlanOutcome::NoPlan { .. } => None,
        }
    }

    /// The SPEC §10 `reason` code of an infeasible result (`start_blocked`, `path_blocked`,
    /// `no_passage`).
    pub fn infeasible_reason(&self) -> Option<ErrorReason> {
        match self.outcome {
            PlanOutcome::StartInCollision => Some(ErrorReason::StartBlocked),
            PlanOutcome::HumanPathBlocked { .. } => Some(ErrorReason::PathBlocked),
            PlanOutcome::NoPassage { .. } => Some(ErrorReason::NoPassage),
            PlanOutcome::Found(_) | PlanOutcome::NoPlan { .. } => None,
        }
    }
}

/// Why a request was answered by another planner than the one that should have: the plan
/// goes out as `fallback`.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FallbackReason {
    /// The sweep could not decide (the band) and plain RRT found the plan.
    #[error("the sweep could not decide within its resolution; plain RRT found the plan")]
    SweepUndecided,
    /// The requested planner found no plan in time; the sweep's plan answers.
    #[error("{0} found no plan in time; the sweep's plan answers")]
    NotFoundInTime(tandem_types::Planner),
    /// No model is loaded.
    #[error("no guidance model loaded")]
    NoModel,
    /// The predictor failed.
    #[error("the prediction failed: {0}")]
    PredictionFailed(String),
    /// The prediction does not fit the deviation.
    #[error("the prediction is unusable: {0}")]
    BadPrediction(#[from] guided::GuidanceError),
}

/// Which planner to build, with its options: one enum instead of parallel option structs.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum PlannerConfig {
    /// Plain RRT.
    Rrt(RrtOptions),
    /// Guided RRT (its RRT options are those its fallback uses too).
    Guided(GuidedOptions),
    /// The lattice yardstick.
    Lattice(LatticeOptions),
    /// The sweep over a prepared map.
    Sweep(SweepOptions),
}

impl PlannerConfig {
    /// The default configuration of `planner`.
    pub fn default_for(planner: Planner) -> Self {
        match planner {
            Planner::Rrt => Self::Rrt(RrtOptions::default()),
            Planner::Guided => Self::Guided(GuidedOptions::default()),
            Planner::Lattice => Self::Lattice(LatticeOptions::default()),
            Planner::Sweep => Self::Sweep(SweepOptions::default()),
        }
    }

    /// The planner it configures.
    pub fn planner(&self) -> Planner {
        match self {
            Self::Rrt(_) => Planner::Rrt,
            Self::Guided(_) => Planner::Guided,
            Self::Lattice(_) => Planner::Lattice,
            Self::Sweep(_) => Planner::Sweep,
        }
    }
}

/// Whichever planner a [`PlannerConfig`] names, for callers that choose at run time.
#[derive(Debug)]
pub enum AnyPlanner<'a> {
    /// Plain RRT.
    Rrt(Rrt<'a>),
    /// Guided RRT.
    Guided(Guided<'a>),
    /// The lattice.
    Lattice(Lattice<'a>),
    /// The sweep (boxed: it holds its level buffers).
    Sweep(Box<Sweep<'a>>),
}

impl<'a> AnyPlanner<'a> {
    /// Builds the planner `config` names on `checker`. `predictor` serves the guided planner,
    /// which without one answers with plain RRT and says so ([`FallbackReason::NoModel`]).
    /// A sweep config prepares `checker`'s map itself (lazily, per tile); to share one
    /// preparation between planners, use [`AnyPlanner::with_prepared`].
    pub fn new(checker: &'a CollisionChecker, config: &PlannerConfig, predictor: Option<&'a dyn Predictor>) -> Self {
        match *config {
            PlannerConfig::Rrt(options) => Self::Rrt(Rrt::new(checker, options)),
            PlannerConfig::Guided(options) => Self::Guided(Guided::new(checker, predictor, options)),
            PlannerConfig::Lattice(options) => Self::Lattice(Lattice::new(checker, options)),
            PlannerConfig::Sweep(options) => {
                let prepared = std::sync::Arc::new(PreparedMap::new(checker, PrepareOptions::default()));
                Self::Sweep(Box::new(Sweep::shared(checker, prepared, options)))
            }
        }
    }

    /// [`AnyPlanner::new`], with the sweep planning on `prepared` when given, and the guided
    /// planner following its prediction there first.
    ///
    /// # Errors
    /// [`SweepError`] when `prepared` is not a preparation of `checker`'s map and footprint.
    pub fn with_prepared(
        checker: &'a CollisionChecker,
        config: &PlannerConfig,
        predictor: Option<&'a dyn Predictor>,
        prepared: Option<&'a PreparedMap>,
    ) -> Result<Self, SweepError> {
        match (config, prepared) {
            (PlannerConfig::Sweep(options), Some(prepared)) => {
                Ok(Self::Sweep(Box::new(Sweep::new(checker, prepared, *options)?)))
            }
            (PlannerConfig::Guided(options), Some(prepared)) => {
                Ok(Self::Guided(Guided::with_prepared(checker, predictor, prepared, *options)?))
            }
            _ => Ok(Self::new(checker, config, predictor)),
        }
    }

    /// Plans one deviation (the lattice ignores `search`: it is a yardstick, not real-time).
    pub fn solve(&mut self, deviation: &Deviation, search: &Search) -> PlanResult {
        match self {
            Self::Rrt(p) => p.solve(deviation, search),
            Self::Guided(p) => p.solve(deviation, search),
            Self::Lattice(p) => p.solve(deviation),
            Self::Sweep(p) => p.solve(deviation, search),
        }
    }
}

/// When a request began and what came before the search, so that a planner's stats are
/// built once, with the inference already in them.
#[derive(Debug, Clone, Copy)]
pub struct Timing {
    /// When the request began.
    pub started: Instant,
    /// The network's inference time, for the guided planner.
    pub inference_ms: Option<f64>,
    /// The planner the result is credited to.
    pub planner: Planner,
}

impl Timing {
    /// Plain RRT, starting now.
    pub fn from_now() -> Self {
        Self { started: Instant::now(), inference_ms: None, planner: Planner::Rrt }
    }

    fn stats(&self, iterations: u64, tree_size: u64, collision_checks: u64) -> PlanStats {
        PlanStats {
            time_ms: elapsed_ms(self.started),
            inference_ms: self.inference_ms,
            iterations,
            tree_size,
            collision_checks,
            ..PlanStats::default()
        }
    }
}

/// The margin (m) of the checker that plans where the user's margin cannot be kept: a hair
/// of conservatism against the exact rule of SPEC §4, and what lets motion checks sample.
pub const EXACT_MARGIN: f64 = 1e-3;

/// SPEC §4's exact verdict on the start and on the human's own disc along the path: the
/// outcome that proves no plan can exist, or `None` when both are free.
pub(crate) fn exactly_blocked(checker: &CollisionChecker, deviation: &Deviation) -> Option<PlanOutcome> {
    let path = deviation.path();
    if !checker.exact_free(&crate::system::Configuration::new(path.start(), deviation.theta0())) {
        return Some(PlanOutcome::StartInCollision);
    }
    let r = checker.system().human_radius;
    let blocked = path.points().windows(2).position(|w| checker.exact_segment_disc_clearance(w[0], w[1], r) < 0.0)?;
    // The first blocked point of that segment, to 1 mm: step by the exact clearance (the
    // disc cannot meet an obstacle before it has moved that far), at least 1 mm.
    let (s0, s1) = (path.vertex_s().get(blocked).copied()?, path.vertex_s().get(blocked + 1).copied()?);
    let mut s = s0;
    while s < s1 {
        let c = checker.exact_disc_clearance(path.point_at(s), r);
        if c < 0.0 {
            break;
        }
        s += c.max(1e-3);
    }
    Some(PlanOutcome::HumanPathBlocked { s: s.min(s1) })
}

/// The checks that decide "no plan exists" before any search: q0 free, the human's path free.
/// Returns the start's certified clearance when the search may go on.
pub(crate) fn precheck(motion: &mut MotionChecker, deviation: &Deviation) -> Result<f64, PlanOutcome> {
    let c0 = motion.state_clearance(State::new(0.0, deviation.theta0())).ok_or(PlanOutcome::StartInCollision)?;
    motion.human_path_free().map_err(|s| PlanOutcome::HumanPathBlocked { s })?;
    Ok(c0)
}

/// Milliseconds since `start`.
pub(crate) fn elapsed_ms(start: Instant) -> f64 {
    start.elapsed().as_secs_f64() * 1e3
}
