//! `tandem load`: clients sending deviation events to a running service at a fixed rate,
//! recording end-to-end latency, IPC overhead, statuses and deadline misses.

use super::{load_map, open_client, write_json};
use anyhow::{Result, bail};
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::{Duration, Instant};
use tandem_client::realtime::{CONTROLLER_PRIORITY, make_current_thread_realtime};
use tandem_client::{BackupPlan, ClientError, DeviationEvent, MonoTime, Planner, RequestId};
use tandem_core::cases::{SamplingOptions, sample_cases};
use tandem_core::collision::{CheckerOptions, CollisionChecker};
use tandem_core::record::{CaseSpec, CasesFile, MapRef, PlanRecord};
use tandem_core::stats::{LowerTail, Tail};
use tandem_core::system::SystemParams;

#[derive(Debug, clap::Args)]
pub struct LoadArgs {
    #[arg(long, default_value = "tandem")]
    service: String,
    #[arg(long, default_value_t = 4)]
    clients: usize,
    /// Requests per second per client.
    #[arg(long, default_value_t = 50.0)]
    rate: f64,
    #[arg(long, default_value_t = 10.0)]
    seconds: f64,
    /// Deadline of each request after it is sent (ms).
    #[arg(long, default_value_t = 20.0)]
    deadline_ms: f64,
    /// Deviations to send (`tandem plan --cases` format); sampled on `--map` otherwise.
    #[arg(long)]
    cases: Option<PathBuf>,
    /// The service's map, to sample deviations on (the built-in floor plan by default).
    #[arg(long)]
    map: Option<PathBuf>,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// auto (the service's choice), rrt or guided.
    #[arg(long, default_value = "auto")]
    planner: PlannerArg,
    /// Results file (summary and every plan received).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Run the client threads under `SCHED_FIFO`, as a robot's controller would, so that on
    /// a busy machine the answer margin measured is the service's, not the clients' own
    /// starvation.
    #[arg(long)]
    realtime: bool,
}

/// `--planner`: `auto` leaves the choice to the service, otherwise a planner's name.
#[derive(Debug, Clone, Copy)]
struct PlannerArg(Option<Planner>);

impl std::str::FromStr for PlannerArg {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "auto" => Ok(Self(None)),
            name => name.parse().map(|p| Self(Some(p))).map_err(|e| format!("{e}, or auto")),
        }
    }
}

/// One request's fate.
#[derive(Debug)]
struct Outcome {
    case: usize,
    latency: Option<Duration>,
    /// Deadline minus arrival of the answer (ms; negative when late); `None` without one.
    margin_ms: Option<f64>,
    answer: Result<BackupPlan, String>,
}

impl Outcome {
    fn failed(case: usize, error: String) -> Self {
        Self { case, latency: None, margin_ms: None, answer: Err(error) }
    }

    /// No answer, or one after the deadline.
    fn late(&self) -> bool {
        self.margin_ms.is_none_or(|m| m < 0.0)
    }
}

pub fn run(args: LoadArgs) -> Result<ExitCode> {
    if !(args.rate > 0.0 && args.seconds > 0.0 && args.deadline_ms > 0.0 && args.clients > 0) {
        bail!("--clients, --rate, --seconds and --deadline-ms must be > 0");
    }
    let (map_label, system, cases) = load_cases(&args)?;
    let deadline = Duration::from_secs_f64(args.deadline_ms / 1e3);
    let started = Instant::now();
    let outcomes: Vec<Outcome> = std::thread::scope(|scope| {
        let handles: Vec<_> = (0..args.clients)
            .map(|c| {
                let cases = &cases;
                let args = &args;
                scope.spawn(move || run_client(c, args, cases, deadline))
            })
            .collect();
        handles
            .into_iter()
            .map(|h| h.join().unwrap_or_else(|_| Err(anyhow::anyhow!("client thread panicked"))))
            .collect::<Result<Vec<_>>>()
    })?
    .into_iter()
    .flatten()
    .collect();
    eprintln!("{} requests in {:.1} s", outcomes.len(), started.elapsed().as_secs_f64());

    let map_ref = MapRef::parse(&map_label)?;
    let summary = Summary::of(&outcomes);
    eprintln!("{}", serde_json::to_string_pretty(&summary)?);
    if let Some(out) = &args.out {
        let plans: Vec<PlanRecord> = outcomes
            .iter()
            .filter_map(|o| o.answer.as_ref().ok().map(|plan| record(&map_ref, &system, &cases[o.case], o, plan)))
            .collect();
        write_json(&LoadResults { summary, plans }, Some(out))?;
        eprintln!("wrote {}", out.display());
    }
    Ok(ExitCode::SUCCESS)
}

fn load_cases(args: &LoadArgs) -> Result<(String, SystemParams, Vec<CaseSpec>)> {
    if let Some(path) = &args.cases {
        let file = CasesFile::read(path)?;
        let cases: Vec<CaseSpec> = file.specs().into_iter().filter_map(Result::ok).collect();
        if cases.is_empty() {
            bail!("{}: no usable cases", path.display());
        }
        return Ok((file.map_ref(args.map.as_deref())?.label(), file.system_for(None)?, cases));
    }
    let map_ref = MapRef::from_option(args.map.as_deref());
    let map = load_map(&map_ref)?;
    let system = SystemParams::default();
    let checker = CollisionChecker::new(&map, &system, &CheckerOptions::default())?;
    let cases = sample_cases(&map, &checker, 200, args.seed, &SamplingOptions::default())?
        .into_iter()
        .map(|c| CaseSpec { theta0: c.theta0, human_path: c.human_path })
        .collect();
    Ok((map_ref.label(), system, cases))
}

/// One client: opens, sends at the rate, collects every answer or its failure.
fn run_client(index: usize, args: &LoadArgs, cases: &[CaseSpec], deadline: Duration) -> Result<Vec<Outcome>> {
    if args.realtime {
        let scheduling = make_current_thread_realtime(CONTROLLER_PRIORITY);
        if let Some(warning) = scheduling.warning().filter(|_| index == 0) {
            eprintln!("warning: load clients: {warning}");
        }
    }
    let mut client = open_client(&args.service)?;
    let period = Duration::from_secs_f64(1.0 / args.rate);
    let total = (args.seconds * args.rate).round() as usize;
    let mut in_flight: BTreeMap<RequestId, (usize, MonoTime, MonoTime)> = BTreeMap::new();
    let mut outcomes = Vec::with_capacity(total);
    let start = Instant::now();
    for k in 0..total {
        let case = (index * 7919 + k) % cases.len();
        let sent_at = MonoTime::now();
        let due = sent_at.saturating_add(deadline);
        let event = DeviationEvent::new(cases[case].theta0, cases[case].human_path.clone(), due)
            .map(|e| match args.planner.0 {
                Some(planner) => e.with_planner(planner),
                None => e.with_service_planner(),
            })
            .map(|e| e.with_seed(k as u64));
        match event.map_err(|e| e.to_string()).and_then(|e| client.submit(&e).map_err(|e| e.to_string())) {
            Ok(id) => {
                in_flight.insert(id, (case, sent_at, due));
            }
            Err(e) => outcomes.push(Outcome::failed(case, e)),
        }
        // Collect answers until the next send is due.
        let next = start + period * (k as u32 + 1);
        while let Some(wait) = next.checked_duration_since(Instant::now()) {
            if in_flight.is_empty() {
                std::thread::sleep(wait);
                break;
            }
            if let Some((id, result)) = client.poll_timeout(wait) {
                settle(&mut in_flight, &mut outcomes, id, result);
            }
        }
    }
    // Drain: every request in flight ends by its deadline, answered or timed out.
    let give_up = Instant::now() + deadline + Duration::from_secs(2);
    while !in_flight.is_empty() && Instant::now() < give_up {
        if let Some((id, result)) = client.poll_timeout(Duration::from_millis(50)) {
            settle(&mut in_flight, &mut outcomes, id, result);
        }
    }
    for (_, (case, _, _)) in in_flight {
        outcomes.push(Outcome::failed(case, "no answer and no timeout".into()));
    }
    Ok(outcomes)
}

fn settle(
    in_flight: &mut BTreeMap<RequestId, (usize, MonoTime, MonoTime)>,
    outcomes: &mut Vec<Outcome>,
    id: RequestId,
    result: Result<BackupPlan, ClientError>,
) {
    let Some((case, sent_at, due)) = in_flight.remove(&id) else { return };
    let now = MonoTime::now();
    let latency = now.saturating_duration_since(sent_at);
    match result {
        Ok(plan) => {
            let margin_ms = (due.as_nanos() as f64 - now.as_nanos() as f64) / 1e6;
            outcomes.push(Outcome { case, latency: Some(latency), margin_ms: Some(margin_ms), answer: Ok(plan) });
        }
        Err(e) => outcomes.push(Outcome::failed(case, error_kind(&e))),
    }
}

/// What went wrong, without the request's id, so that the summary counts kinds of failure.
fn error_kind(e: &ClientError) -> String {
    match e {
        ClientError::TimedOut { .. } => "no answer by the deadline".to_owned(),
        ClientError::Rejected { reason, .. } => {
            format!("rejected: {}", reason.map_or_else(|| "no reason given".to_owned(), |r| r.to_string()))
        }
        other => other.to_string(),
    }
}

/// The load file: the summary and every plan received.
#[derive(Debug, Serialize)]
struct LoadResults {
    summary: Summary,
    plans: Vec<PlanRecord>,
}

/// What `tandem load` prints and writes: counts, latency and its IPC share, statuses.
#[derive(Debug, Serialize)]
struct Summary {
    sent: usize,
    answered: u64,
    lost: u64,
    deadline_missed: u64,
    /// End-to-end latency as the client saw it (ms).
    latency_ms: Option<Tail>,
    /// Latency minus the server's own time (ms): the IPC and wake-up share.
    ipc_ms: Option<Tail>,
    /// How long before its deadline each answer arrived (ms): the service aims for its
    /// response margin (3 ms by default) when a search uses its whole budget.
    margin_ms: Option<LowerTail>,
    statuses: BTreeMap<String, u64>,
    /// Why the lost requests got no answer, by error message.
    errors: BTreeMap<String, u64>,
    /// `no_plan` answers use the whole budget by design, so they and the plans tell
    /// different stories.
    latency_ms_by_status: BTreeMap<String, Tail>,
}

impl Summary {
    fn of(outcomes: &[Outcome]) -> Self {
        let (mut latency, mut ipc) = (Vec::new(), Vec::new());
        let margins: Vec<f64> = outcomes.iter().filter_map(|o| o.margin_ms).collect();
        let mut statuses: BTreeMap<String, u64> = BTreeMap::new();
        let mut errors: BTreeMap<String, u64> = BTreeMap::new();
        let mut by_status: BTreeMap<String, Vec<f64>> = BTreeMap::new();
        let (mut answered, mut lost, mut missed) = (0u64, 0u64, 0u64);
        for o in outcomes {
            missed += u64::from(o.late());
            match (&o.answer, o.latency) {
                (Ok(plan), Some(l)) => {
                    answered += 1;
                    *statuses.entry(plan.status.to_string()).or_default() += 1;
                    by_status.entry(plan.status.to_string()).or_default().push(l.as_secs_f64() * 1e3);
                    let server = Duration::from_nanos(plan.stats.sent_at_ns.saturating_sub(plan.stats.received_at_ns));
                    latency.push(l.as_secs_f64() * 1e3);
                    ipc.push(l.saturating_sub(server).as_secs_f64() * 1e3);
                }
                (Err(e), _) => {
                    lost += 1;
                    *errors.entry(e.clone()).or_default() += 1;
                }
                (Ok(_), None) => lost += 1,
            }
        }
        Self {
            sent: outcomes.len(),
            answered,
            lost,
            deadline_missed: missed,
            latency_ms: Tail::of(&latency),
            ipc_ms: Tail::of(&ipc),
            margin_ms: LowerTail::of(&margins),
            statuses,
            errors,
            latency_ms_by_status: by_status.into_iter().filter_map(|(s, v)| Some((s, Tail::of(&v)?))).collect(),
        }
    }
}

/// The SPEC §10 record of an answer.
fn record(map: &MapRef, system: &SystemParams, case: &CaseSpec, outcome: &Outcome, plan: &BackupPlan) -> PlanRecord {
    let mut r = PlanRecord::new(map, system, case.theta0, case.human_path.clone(), plan.status, plan.planner);
    r.reason = plan.reason.map(|x| x.to_string());
    r.waypoints = plan.waypoints.iter().map(|&(s, t)| [s, t]).collect();
    r.robot_path = plan.robot_path.clone();
    r.theta_at_vertices = plan.theta_at_vertices.clone();
    r.stats.time_ms = plan.stats.time_ms;
    r.stats.inference_ms = (plan.stats.inference_ms > 0.0).then_some(plan.stats.inference_ms);
    r.stats.iterations = plan.stats.iterations;
    r.stats.collision_checks = plan.stats.collision_checks;
    r.case = Some(outcome.case);
    r.latency_ms = outcome.latency.map(|l| l.as_secs_f64() * 1e3);
    r
}
