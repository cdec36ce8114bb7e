//! The planner daemon behind `tandem serve`: a thin adapter between the iceoryx2 transport
//! (`tandem-client`) and the planning core, which knows nothing of it.
//!
//! Deadline policy:
//! - a request that fails validation, or whose deadline has already passed, is answered
//!   `bad_request` at once;
//! - otherwise the planner gets the time left until `deadline − response_margin` (and no
//!   more than the client's own budget hint, nor `max_budget`, 10 ms by default); below
//!   `min_budget` it refuses at once (`bad_request`, `deadline_too_short`: no search ran);
//! - the RRT checks its clock every 16 iterations, so the answer — a plan, `infeasible` or
//!   `no_plan` — leaves before the deadline: never late, never silent;
//! - waiting requests are served earliest deadline first, one worker per core.

use std::collections::BinaryHeap;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Condvar, Mutex};
use std::time::Duration;
use std::time::Instant;
use tandem_client::transport::DEFAULT_HEARTBEAT_PERIOD;
use tandem_client::{
    BackupPlan, DeviationEvent, ErrorReason, IncomingRequest, MonoTime, PlanStats, PlanStatus, Planner, ServerEndpoint,
    ServerError,
};
use tandem_core::collision::CollisionChecker;
use tandem_core::deviation::Deviation;
use tandem_core::planner::{
    DEFAULT_MAX_ITERATIONS, FallbackReason, Guided, GuidedOptions, PlanResult, Predictor, Rrt, RrtOptions, Search,
    Sweep, SweepError, SweepOptions,
};
use tandem_core::prepared::PreparedMap;
use tandem_core::system::SystemParams;
use tracing::{debug, error, info, info_span, warn};

use crate::log_budget::LogBudget;

/// Settings of the daemon.
#[derive(Debug, Clone)]
pub struct DaemonOptions {
    /// Service name (`tandem/<service>/...` in iceoryx2).
    pub service: String,
    /// Most clients connected at once; fixed when the service is created.
    pub max_clients: usize,
    /// The answer must leave this long before the deadline (IPC and wake-up time).
    pub response_margin: Duration,
    /// With less planning time than this, refuse at once as `deadline_too_short`.
    pub min_budget: Duration,
    /// Planning time per request is capped at this, whatever the deadline allows. Default
    /// 10 ms (one 100 Hz control cycle): feasible deviations take ≤ 7.5 ms at p95 on every
    /// real map, while an infeasible one would otherwise hold a worker until its deadline and
    /// make the requests queued behind it late.
    pub max_budget: Option<Duration>,
    /// Planning threads (default: one per core).
    pub workers: Option<usize>,
    /// Plain RRT's options (requests for `rrt`, and `auto` when it means plain RRT).
    pub rrt: RrtOptions,
    /// The guided planner's options, its fallback's RRT options included.
    pub guided: GuidedOptions,
    /// The sweep's options (it runs first on every request).
    pub sweep: SweepOptions,
    /// The planner for requests that leave the choice to the service (`auto`).
    pub default_planner: Planner,
    /// Iteration budget per request, besides the time budget.
    pub max_iterations: u64,
    /// Run the daemon's threads (receiving, planning, heartbeat; the calling thread is the
    /// receiving one) under `SCHED_FIFO` at this priority, so that answers keep their margin
    /// when every core is busy (a warning where the system refuses). Off by default: a
    /// real-time planner on every core can starve the rest of the machine.
    pub realtime: Option<u8>,
}

impl Default for DaemonOptions {
    fn default() -> Self {
        Self {
            service: "tandem".into(),
            max_clients: tandem_client::transport::DEFAULT_MAX_CLIENTS,
            response_margin: Duration::from_micros(3000),
            min_budget: Duration::from_micros(200),
            max_budget: Some(Duration::from_millis(10)),
            workers: None,
            rrt: RrtOptions::default(),
            guided: GuidedOptions::default(),
            sweep: SweepOptions::default(),
            // Measured (README, "When each planner is the right choice"): the sweep answers
            // with a plan or a proof in microseconds; what it leaves undecided goes to plain RRT.
            default_planner: Planner::Sweep,
            max_iterations: DEFAULT_MAX_ITERATIONS,
            realtime: None,
        }
    }
}

/// Why the daemon could not serve.
#[derive(Debug, thiserror::Error)]
pub enum DaemonError {
    /// The transport failed (or SIGINT/SIGTERM arrived while opening).
    #[error(transparent)]
    Transport(#[from] ServerError),
    /// The prepared map is not a preparation of the checker's map and footprint.
    #[error(transparent)]
    Preparation(#[from] SweepError),
}

/// What a daemon run did.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct ServeSummary {
    /// Requests received.
    pub requests: u64,
    /// Answers sent.
    pub answered: u64,
    /// Answers that could not be delivered (logged as errors).
    pub send_failures: u64,
}

/// Serves until SIGINT/SIGTERM or until `stop` is set. The map's collision structures live
/// in `checker`, built once by the caller; `predictor` (GuidanceNet on the same map) serves
/// the guided planner, which without it is answered by plain RRT as `fallback`.
///
/// The calling thread only receives: it answers malformed requests at once and queues the
/// rest, earliest deadline first, for one planning worker per core — so a request never
/// waits behind a whole batch.
pub fn serve(
    checker: &CollisionChecker,
    prepared: &PreparedMap,
    predictor: Option<&dyn Predictor>,
    options: &DaemonOptions,
    stop: &AtomicBool,
) -> Result<ServeSummary, DaemonError> {
    // Fail before opening the endpoint if the preparation is of another map.
    Sweep::new(checker, prepared, options.sweep)?;
    let endpoint = ServerEndpoint::builder()
        .service(options.service.clone())
        .max_clients(options.max_clients)
        .handle_termination_signals(true)
        .open()?;
    let workers = options.workers.unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get())).max(1);
    info!(service = %options.service, workers, "serving");
    let queue = JobQueue::default();
    let answered = AtomicU64::new(0);
    let failed = AtomicU64::new(0);
    let publisher = endpoint.heartbeat_publisher()?;
    let mut requests = 0u64;
    let done = AtomicBool::new(false);
    let client_warnings = LogBudget::default();
    std::thread::scope(|scope| {
        scope.spawn(|| {
            // A heartbeat late under load would make the robot's monitor call the planner dead.
            schedule_realtime(options, "heartbeat thread", true);
            while !done.load(Ordering::Relaxed) {
                if let Err(e) = publisher.publish() {
                    warn!(error = %e, "heartbeat failed");
                }
                std::thread::sleep(DEFAULT_HEARTBEAT_PERIOD);
            }
        });
        for worker in 0..workers {
            let (queue, answered, failed, client_warnings) = (&queue, &answered, &failed, &client_warnings);
            scope.spawn(move || {
                schedule_realtime(options, "planning threads", worker == 0);
                // Checked above: the preparation fits the checker.
                let Ok(mut planners) = Planners::new(checker, prepared, predictor, options) else { return };
                while let Some(request) = queue.pop() {
                    let counter = match answer_request(&mut planners, options, client_warnings, request) {
                        Answer::Sent => &answered,
                        Answer::NotDelivered => &failed,
                        Answer::Panicked => {
                            // Its buffers may be half-written: start from fresh planners.
                            if let Ok(fresh) = Planners::new(checker, prepared, predictor, options) {
                                planners = fresh;
                            }
                            &answered
                        }
                    };
                    counter.fetch_add(1, Ordering::Relaxed);
                }
            });
        }
        // This thread receives: under load a late wake-up here delays every request.
        schedule_realtime(options, "receiving thread", true);
        loop {
            if stop.load(Ordering::Relaxed) || endpoint.termination_requested() {
                break;
            }
            match endpoint.wait_for_requests(Duration::from_millis(50)) {
                Ok(batch) => {
                    requests += batch.len() as u64;
                    for request in batch {
                        queue.push(request);
                    }
                }
                Err(ServerError::TerminationRequested) => break,
                Err(e) => {
                    // A peer that died mid-request can make one receive fail; the service
                    // must outlive it: clean up dead peers and keep serving.
                    error!(error = %e, "receiving requests failed");
                    let cleaned = endpoint.cleanup_dead_peers();
                    debug!(cleaned, "dead peers cleaned up");
                    std::thread::sleep(Duration::from_millis(5));
                }
            }
        }
        queue.close();
        done.store(true, Ordering::Relaxed);
    });
    let summary = ServeSummary { requests, answered: answered.into_inner(), send_failures: failed.into_inner() };
    info!(requests = summary.requests, answered = summary.answered, "shutting down");
    endpoint.shutdown();
    Ok(summary)
}

/// Puts the calling thread under `SCHED_FIFO` when the options ask for it; `warn` says whether
/// this thread reports a refusal (one report per kind of thread).
fn schedule_realtime(options: &DaemonOptions, what: &str, warn: bool) {
    let Some(priority) = options.realtime else { return };
    let scheduling = tandem_client::realtime::make_current_thread_realtime(priority);
    match scheduling.warning() {
        Some(warning) if warn => warn!("{what}: {warning}"),
        Some(_) => {}
        None => debug!(what, ?scheduling, "thread scheduled"),
    }
}

/// Requests waiting for a worker, earliest deadline first.
#[derive(Default)]
struct JobQueue {
    state: Mutex<(BinaryHeap<Job>, bool)>,
    ready: Condvar,
}

impl std::fmt::Debug for JobQueue {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("JobQueue")
    }
}

struct Job(IncomingRequest);

impl PartialEq for Job {
    fn eq(&self, other: &Self) -> bool {
        self.0.deadline() == other.0.deadline()
    }
}
impl Eq for Job {}
impl PartialOrd for Job {
    fn partial_cmp(&self, other: &Self) -> Option<std::cmp::Ordering> {
        Some(self.cmp(other))
    }
}
impl Ord for Job {
    /// Reversed: the max-heap pops the earliest deadline.
    fn cmp(&self, other: &Self) -> std::cmp::Ordering {
        other.0.deadline().cmp(&self.0.deadline())
    }
}

impl JobQueue {
    fn push(&self, request: IncomingRequest) {
        if let Ok(mut state) = self.state.lock() {
            state.0.push(Job(request));
            self.ready.notify_one();
        }
    }

    /// The next request; `None` once the queue is closed and empty.
    fn pop(&self) -> Option<IncomingRequest> {
        let mut state = self.state.lock().ok()?;
        loop {
            if let Some(Job(request)) = state.0.pop() {
                return Some(request);
            }
            if state.1 {
                return None;
            }
            state = self.ready.wait(state).ok()?;
        }
    }

    fn close(&self) {
        if let Ok(mut state) = self.state.lock() {
            state.1 = true;
        }
        self.ready.notify_all();
    }
}

/// What became of one request.
enum Answer {
    Sent,
    NotDelivered,
    /// Decoding or planning panicked (a bug): the client got `bad_request`/`internal`.
    Panicked,
}

/// Answers one request; `client_warnings` bounds the warnings that bad requests log.
fn answer_request(
    planners: &mut Planners<'_>,
    options: &DaemonOptions,
    client_warnings: &LogBudget,
    request: IncomingRequest,
) -> Answer {
    let id = request.request_id().0;
    let span = info_span!("request", id, planner = tracing::field::Empty, budget_us = tracing::field::Empty);
    let _guard = span.enter();
    // A panic here is a bug, but it must cost one answer, not the worker and every request
    // queued behind it: the client gets a typed `internal` refusal at once.
    let outcome = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        let event = request.event()?;
        let now = MonoTime::now();
        debug!(
            queued_us = request
                .received_at()
                .saturating_duration_since(MonoTime::from_nanos(request.raw().sent_at_ns))
                .as_micros() as u64,
            waited_us = now.saturating_duration_since(request.received_at()).as_micros() as u64,
            "received"
        );
        Ok::<BackupPlan, tandem_client::WireError>(plan_event(planners, options, &event, now))
    }));
    match outcome {
        Ok(Ok(plan)) => {
            if plan.status == PlanStatus::BadRequest
                && let Some(left_out) = client_warnings.admit()
            {
                warn!(reason = ?plan.reason, left_out, "bad request");
            }
            report(request.respond_plan(&plan))
        }
        Ok(Err(e)) => {
            if let Some(left_out) = client_warnings.admit() {
                warn!(error = %e, left_out, "bad request");
            }
            report(request.reject(e.reason()))
        }
        Err(_) => {
            error!(raw = ?request.raw(), "planning this request panicked; answered `internal`");
            match report(request.reject(ErrorReason::Internal)) {
                Answer::Sent => Answer::Panicked,
                other => other,
            }
        }
    }
}

fn report(sent: Result<(), ServerError>) -> Answer {
    match sent {
        Ok(()) => Answer::Sent,
        Err(e) => {
            error!(error = %e, "answer not delivered");
            Answer::NotDelivered
        }
    }
}

/// The planners one worker reuses across requests: built once, their buffers keep the
/// capacity the largest request so far needed.
#[derive(Debug)]
pub struct Planners<'a> {
    sweep: Sweep<'a>,
    rrt: Rrt<'a>,
    guided: Guided<'a>,
    system: SystemParams,
}

impl<'a> Planners<'a> {
    /// The sweep on `prepared`, plain and guided RRT on `checker`; `predictor` (GuidanceNet
    /// on the same map) serves the guided planner, which without it answers with plain RRT as
    /// `fallback`.
    ///
    /// # Errors
    /// [`SweepError`] when `prepared` is not a preparation of `checker`'s map and footprint.
    pub fn new(
        checker: &'a CollisionChecker,
        prepared: &'a PreparedMap,
        predictor: Option<&'a dyn Predictor>,
        options: &DaemonOptions,
    ) -> Result<Self, SweepError> {
        Ok(Self {
            sweep: Sweep::new(checker, prepared, options.sweep)?,
            rrt: Rrt::new(checker, options.rrt),
            guided: Guided::with_prepared(checker, predictor, prepared, options.guided)?,
            system: *checker.system(),
        })
    }
}

/// Plans one validated event under the deadline policy (pure: no transport).
///
/// The sweep runs first, whatever was asked: it proves infeasibility in microseconds, and a
/// proven `infeasible` goes out at once. Otherwise `auto`/`sweep` requests get the sweep's
/// plan (or, where it cannot decide, plain RRT's as `fallback`), and `rrt`/`guided` requests
/// get that planner's plan — or the sweep's as `fallback` when that planner finds none in time.
pub fn plan_event(
    planners: &mut Planners<'_>,
    options: &DaemonOptions,
    event: &DeviationEvent,
    now: MonoTime,
) -> BackupPlan {
    let started = Instant::now();
    let deadline = event.deadline();
    if deadline.has_passed() || deadline <= now {
        return BackupPlan::without_path(PlanStatus::BadRequest, Some(ErrorReason::DeadlinePassed));
    }
    let planner = event.planner().unwrap_or(options.default_planner);
    if planner == Planner::Lattice {
        // The lattice is a yardstick with no time bound: never on the real-time path.
        return BackupPlan::without_path(PlanStatus::BadRequest, Some(ErrorReason::Unsupported));
    }
    let respond_by =
        MonoTime::from_nanos(deadline.as_nanos().saturating_sub(options.response_margin.as_nanos() as u64));
    let mut budget = respond_by.saturating_duration_since(now);
    for cap in [event.budget(), options.max_budget].into_iter().flatten() {
        budget = budget.min(cap);
    }
    tracing::Span::current().record("budget_us", budget.as_micros() as u64);
    if budget < options.min_budget {
        // Refused at once with its own reason: `no_plan` would claim a search that never ran.
        debug!(budget_us = budget.as_micros() as u64, "deadline too tight to plan");
        return BackupPlan::without_path(PlanStatus::BadRequest, Some(ErrorReason::DeadlineTooShort));
    }
    tracing::Span::current().record("planner", planner.name());
    let search = Search { seed: event.seed(), deadline: started + budget, max_iterations: options.max_iterations };
    let deviation = event.deviation();
    let swept = planners.sweep.solve(deviation, &search);
    let mut result = match (planner, swept.status()) {
        (_, PlanStatus::Infeasible) | (Planner::Sweep, PlanStatus::Ok) => swept,
        (Planner::Sweep, _) => {
            debug!(reason = ?swept.reason(), "sweep undecided: plain RRT answers");
            let mut rrt = planners.rrt.solve(deviation, &search);
            rrt.fallback = rrt.plan().is_some().then_some(FallbackReason::SweepUndecided);
            rrt
        }
        (requested, _) => {
            // Without a model, or when the prediction fails, the guided planner answers with
            // plain RRT and says so: the plan goes out as `fallback`, never as a guided one.
            let own = match requested {
                Planner::Guided => planners.guided.solve(deviation, &search),
                _ => planners.rrt.solve(deviation, &search),
            };
            match (own.plan(), swept.plan()) {
                (None, Some(_)) => PlanResult { fallback: Some(FallbackReason::NotFoundInTime(requested)), ..swept },
                _ => own,
            }
        }
    };
    result.stats.time_ms = started.elapsed().as_secs_f64() * 1e3;
    debug!(time_ms = result.stats.time_ms, inference_ms = ?result.stats.inference_ms, iterations = result.stats.iterations, checks = result.stats.collision_checks, "planned");
    to_backup_plan(deviation, &planners.system, &result)
}

/// The wire form of a planner's result.
pub fn to_backup_plan(deviation: &Deviation, system: &SystemParams, result: &PlanResult) -> BackupPlan {
    let mut plan = BackupPlan::without_path(result.status(), result.infeasible_reason());
    plan.planner = Some(result.planner);
    plan.reach_s = result.reach_s();
    plan.stats = PlanStats {
        time_ms: result.stats.time_ms,
        inference_ms: result.stats.inference_ms.unwrap_or(0.0),
        iterations: result.stats.iterations,
        collision_checks: result.stats.collision_checks,
        min_clearance: result.stats.min_clearance,
        below_margin: result.stats.below_margin.unwrap_or(false),
        total_rotation: result.stats.total_rotation,
        ..PlanStats::default()
    };
    if let Some(p) = result.plan() {
        plan.waypoints = p.waypoints.iter().map(|w| (w.s, w.theta)).collect();
        plan.robot_path = p.robot_path(deviation, system).iter().map(|r| [r.x, r.y]).collect();
        plan.theta_at_vertices = p.theta_at_vertices(deviation);
    }
    plan
}
