//! `tandem load`: clients sending deviation events to a running service at a fixed rate,
//! recording end-to-end latency, IPC overhead, statuses and deadline misses.

use super::{load_map, write_json};
use anyhow::{Context, Result, bail};
use hdrhistogram::Histogram;
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::{Duration, Instant};
use tandem::cases::{SamplingOptions, sample_cases};
use tandem::collision::{CheckerOptions, CollisionChecker};
use tandem::record::{CaseSpec, CasesFile, MapRef, PlanRecord, Status};
use tandem::system::SystemParams;
use tandem_client::{BackupPlan, Client, ClientError, DeviationEvent, MonoTime, PlanStatus, PlannerPreference, RequestId};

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
    #[arg(long, value_parser = parse_preference, default_value = "auto")]
    planner: PlannerPreference,
    /// Results file (summary and every plan received).
    #[arg(long)]
    out: Option<PathBuf>,
}

fn parse_preference(s: &str) -> Result<PlannerPreference, String> {
    match s {
        "auto" => Ok(PlannerPreference::Auto),
        "rrt" => Ok(PlannerPreference::Rrt),
        "guided" => Ok(PlannerPreference::Guided),
        _ => Err("expected auto, rrt or guided".into()),
    }
}

/// One request's fate.
#[derive(Debug)]
struct Outcome {
    case: usize,
    latency: Option<Duration>,
    late: bool,
    answer: Result<BackupPlan, String>,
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
        handles.into_iter().map(|h| h.join().unwrap_or_else(|_| Err(anyhow::anyhow!("client thread panicked")))).collect::<Result<Vec<_>>>()
    })?
    .into_iter()
    .flatten()
    .collect();
    eprintln!("{} requests in {:.1} s", outcomes.len(), started.elapsed().as_secs_f64());

    let map_ref = MapRef::parse(&map_label)?;
    let summary = summarize(&outcomes);
    eprintln!("{}", serde_json::to_string_pretty(&summary)?);
    if let Some(out) = &args.out {
        let plans: Vec<PlanRecord> = outcomes
            .iter()
            .filter_map(|o| o.answer.as_ref().ok().map(|plan| record(&map_ref, &system, &cases[o.case], o, plan)))
            .collect();
        write_json(&serde_json::json!({ "summary": summary, "plans": plans }), Some(out))?;
        eprintln!("wrote {}", out.display());
    }
    Ok(ExitCode::SUCCESS)
}

fn load_cases(args: &LoadArgs) -> Result<(String, SystemParams, Vec<CaseSpec>)> {
    if let Some(path) = &args.cases {
        let text = std::fs::read_to_string(path).with_context(|| format!("{}: cannot read", path.display()))?;
        let file: CasesFile = serde_json::from_str(&text).with_context(|| format!("{}: not a cases file", path.display()))?;
        let cases: Vec<CaseSpec> = file.cases.into_iter().filter_map(|c| serde_json::from_value(c).ok()).collect();
        if cases.is_empty() {
            bail!("{}: no usable cases", path.display());
        }
        let label = MapRef::resolve(args.map.as_deref(), file.map.as_deref())?.label();
        return Ok((label, file.system.unwrap_or_default(), cases));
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
            .map(|e| e.with_planner(args.planner).with_seed(k as u64));
        match event.map_err(|e| e.to_string()).and_then(|e| client.submit(&e).map_err(|e| e.to_string())) {
            Ok(id) => {
                in_flight.insert(id, (case, sent_at, due));
            }
            Err(e) => outcomes.push(Outcome { case, latency: None, late: true, answer: Err(e) }),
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
        outcomes.push(Outcome { case, latency: None, late: true, answer: Err("no answer and no timeout".into()) });
    }
    Ok(outcomes)
}

fn open_client(service: &str) -> Result<Client> {
    let give_up = Instant::now() + Duration::from_secs(10);
    loop {
        match Client::builder().service(service).open() {
            Ok(c) => return Ok(c),
            Err(ClientError::NoService { .. }) if Instant::now() < give_up => std::thread::sleep(Duration::from_millis(50)),
            Err(e) => return Err(e).with_context(|| format!("cannot reach service `{service}` (is `tandem serve --service {service}` running?)")),
        }
    }
}

fn settle(in_flight: &mut BTreeMap<RequestId, (usize, MonoTime, MonoTime)>, outcomes: &mut Vec<Outcome>, id: RequestId, result: Result<BackupPlan, ClientError>) {
    let Some((case, sent_at, due)) = in_flight.remove(&id) else { return };
    let now = MonoTime::now();
    let latency = now.saturating_duration_since(sent_at);
    match result {
        Ok(plan) => outcomes.push(Outcome { case, latency: Some(latency), late: now > due, answer: Ok(plan) }),
        Err(e) => outcomes.push(Outcome { case, latency: None, late: true, answer: Err(e.to_string()) }),
    }
}

fn summarize(outcomes: &[Outcome]) -> serde_json::Value {
    let mut latency = Histogram::<u64>::new(3).ok();
    let mut ipc = Histogram::<u64>::new(3).ok();
    let mut statuses: BTreeMap<String, u64> = BTreeMap::new();
    // Latency per status: `no_plan` answers use the whole budget by design, so they and the
    // plans tell different stories.
    let mut by_status: BTreeMap<String, Vec<f64>> = BTreeMap::new();
    let (mut answered, mut lost, mut missed) = (0u64, 0u64, 0u64);
    for o in outcomes {
        missed += u64::from(o.late);
        match (&o.answer, o.latency) {
            (Ok(plan), Some(l)) => {
                answered += 1;
                *statuses.entry(plan.status.to_string()).or_default() += 1;
                by_status.entry(plan.status.to_string()).or_default().push(l.as_secs_f64() * 1e3);
                let server = Duration::from_nanos(plan.stats.sent_at_ns.saturating_sub(plan.stats.received_at_ns));
                if let Some(h) = latency.as_mut() {
                    let _ = h.record(l.as_nanos() as u64);
                }
                if let Some(h) = ipc.as_mut() {
                    let _ = h.record(l.saturating_sub(server).as_nanos() as u64);
                }
            }
            _ => lost += 1,
        }
    }
    let ms = |h: &Option<Histogram<u64>>, q: f64| h.as_ref().filter(|h| !h.is_empty()).map(|h| h.value_at_quantile(q) as f64 / 1e6);
    let max = latency.as_ref().filter(|h| !h.is_empty()).map(|h| h.max() as f64 / 1e6);
    serde_json::json!({
        "sent": outcomes.len(),
        "answered": answered,
        "lost": lost,
        "deadline_missed": missed,
        "latency_ms": {"p50": ms(&latency, 0.5), "p99": ms(&latency, 0.99), "p999": ms(&latency, 0.999), "max": max},
        "ipc_ms": {"p50": ms(&ipc, 0.5), "p99": ms(&ipc, 0.99)},
        "statuses": statuses,
        "latency_ms_by_status": by_status.into_iter().map(|(status, mut v)| {
            v.sort_by(f64::total_cmp);
            let q = |p: f64| v[((v.len() - 1) as f64 * p).round() as usize];
            (status, serde_json::json!({"p50": q(0.5), "p99": q(0.99)}))
        }).collect::<BTreeMap<_, _>>(),
    })
}

/// The SPEC §10 record of an answer.
fn record(map: &MapRef, system: &SystemParams, case: &CaseSpec, outcome: &Outcome, plan: &BackupPlan) -> PlanRecord {
    let status = match plan.status {
        PlanStatus::Ok => Status::Ok,
        PlanStatus::Fallback => Status::Fallback,
        PlanStatus::Infeasible => Status::Infeasible,
        PlanStatus::NoPlan => Status::NoPlan,
        PlanStatus::BadRequest => Status::BadRequest,
    };
    let planner = plan.planner.map_or_else(|| "none".to_string(), |p| p.to_string());
    let mut r = PlanRecord::new(map, system, case.theta0, case.human_path.clone(), status, &planner);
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
