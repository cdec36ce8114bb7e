//! `tandem fuzz`: hostile requests (tandem::fuzz) through a running `tandem serve`; every
//! one must get a typed answer, and the service must be alive at the end.

use super::{load_map, open_client, progress_bar, write_json};
use anyhow::{Context, Result, bail};
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Mutex;
use std::time::{Duration, Instant};
use tandem::fuzz::{MutationKind, Mutator};
use tandem::soak::rss_kb;
use tandem_client::{BackupPlan, Client, ClientError, DeviationEvent, DeviationRequest, MonoTime, RequestId};
use tandem_core::cases::{SamplingOptions, sample_cases};
use tandem_core::collision::{CheckerOptions, CollisionChecker};
use tandem_core::record::{CaseSpec, MapRef, PlanRecord};
use tandem_core::system::SystemParams;

#[derive(Debug, clap::Args)]
pub struct FuzzArgs {
    #[arg(long, default_value = "tandem")]
    service: String,
    /// Requests to send, all clients together.
    #[arg(long, default_value_t = 10_000)]
    requests: u64,
    #[arg(long, default_value_t = 4)]
    clients: usize,
    /// Requests each client keeps in flight.
    #[arg(long, default_value_t = 4)]
    in_flight: usize,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// The service's map, to sample the valid requests that get corrupted (built-in by default).
    #[arg(long)]
    map: Option<PathBuf>,
    /// Deadline of the valid requests before corruption (ms after sending).
    #[arg(long, default_value_t = 50.0)]
    deadline_ms: f64,
    /// How long a client waits for any answer before it counts the request lost (ms).
    #[arg(long, default_value_t = 2000.0)]
    wait_ms: f64,
    /// The service's process id: its resident memory is reported before and after.
    #[arg(long)]
    pid: Option<u32>,
    /// Write up to --max-plans usable plans here (SPEC §10) for the reference checker
    /// (`cargo run -p tandem-tests --bin validate -- FILE`).
    #[arg(long)]
    plans_out: Option<PathBuf>,
    #[arg(long, default_value_t = 2000)]
    max_plans: usize,
    /// Summary JSON file (also printed).
    #[arg(long)]
    out: Option<PathBuf>,
}

/// What `tandem fuzz` prints.
#[derive(Debug, Default, Serialize)]
pub struct FuzzSummary {
    requests: u64,
    duration_s: f64,
    per_second: f64,
    /// Requests that got a typed answer (a plan or a status with its reason).
    answered: u64,
    /// No answer by the client's wait, or the service went away.
    lost: u64,
    /// An answer that did not pass the wire checks.
    untyped: u64,
    /// Answers `bad_request`/`internal`: a panic the daemon caught (a bug either way).
    panics: u64,
    /// A `bad_request` answer the client returned as a plan instead of a refusal (a bug).
    inconsistent: u64,
    /// Answer by status (`bad_request` split by reason).
    statuses: BTreeMap<String, u64>,
    /// Answer by corrupted field.
    by_mutation: BTreeMap<String, BTreeMap<String, u64>>,
    /// Why requests were lost.
    errors: BTreeMap<String, u64>,
    usable_plans: u64,
    plans_written: usize,
    service_alive_after: bool,
    service_rss_kb_before: Option<u64>,
    service_rss_kb_after: Option<u64>,
    seed: u64,
    command: String,
}

impl FuzzSummary {
    fn add(&mut self, kind: MutationKind, outcome: &str) {
        *self.statuses.entry(outcome.to_owned()).or_default() += 1;
        *self.by_mutation.entry(kind.to_owned()).or_default().entry(outcome.to_owned()).or_default() += 1;
    }
}

pub fn run(args: FuzzArgs) -> Result<ExitCode> {
    if args.clients == 0 || args.in_flight == 0 || !(args.deadline_ms > 0.0 && args.wait_ms > 0.0) {
        bail!("--clients, --in-flight, --deadline-ms and --wait-ms must be > 0");
    }
    let map_ref = MapRef::from_option(args.map.as_deref());
    let map = load_map(&map_ref)?;
    let system = SystemParams::default();
    let checker = CollisionChecker::new(&map, &system, &CheckerOptions::default())?;
    let cases: Vec<CaseSpec> = sample_cases(&map, &checker, 100, args.seed, &SamplingOptions::default())?
        .into_iter()
        .map(|c| CaseSpec { theta0: c.theta0, human_path: c.human_path })
        .collect();
    if cases.is_empty() {
        bail!("no deviation could be sampled on {}", map_ref.label());
    }
    let rss_before = args.pid.and_then(rss_kb);
    let summary = Mutex::new(FuzzSummary { seed: args.seed, command: super::command_line(), ..Default::default() });
    let plans = Mutex::new(Vec::new());
    let bar = progress_bar(args.requests, "fuzz");
    let started = Instant::now();
    let per_client = args.requests.div_ceil(args.clients as u64);
    std::thread::scope(|scope| {
        let handles: Vec<_> = (0..args.clients)
            .map(|c| {
                let share = per_client.min(args.requests.saturating_sub(per_client * c as u64));
                let run = ClientRun { args: &args, cases: &cases, map: &map_ref, system, summary: &summary };
                let (plans, bar) = (&plans, &bar);
                scope.spawn(move || run.run(c, share, plans, bar))
            })
            .collect();
        handles.into_iter().try_for_each(|h| h.join().unwrap_or_else(|_| Err(anyhow::anyhow!("client panicked"))))
    })?;
    bar.finish_and_clear();
    let mut summary = summary.into_inner().unwrap_or_else(std::sync::PoisonError::into_inner);
    summary.duration_s = started.elapsed().as_secs_f64();
    summary.per_second = summary.requests as f64 / summary.duration_s.max(1e-9);
    summary.service_alive_after = service_alive(&args.service, &cases[0]);
    summary.service_rss_kb_before = rss_before;
    summary.service_rss_kb_after = args.pid.and_then(rss_kb);
    let plans = plans.into_inner().unwrap_or_else(std::sync::PoisonError::into_inner);
    summary.plans_written = plans.len();
    if let Some(path) = &args.plans_out {
        write_json(&plans, Some(path))?;
    }
    write_json(&summary, None)?;
    if let Some(path) = &args.out {
        write_json(&summary, Some(path))?;
    }
    let clean = summary.lost == 0
        && summary.untyped == 0
        && summary.panics == 0
        && summary.inconsistent == 0
        && summary.service_alive_after;
    Ok(if clean { ExitCode::SUCCESS } else { ExitCode::FAILURE })
}

/// Whether the service still answers a valid request.
fn service_alive(service: &str, case: &CaseSpec) -> bool {
    let Ok(mut client) = Client::builder().service(service).open() else { return false };
    let Ok(event) = DeviationEvent::new(case.theta0, case.human_path.clone(), MonoTime::after(Duration::from_secs(2)))
    else {
        return false;
    };
    client.plan(&event).is_ok()
}

struct ClientRun<'a> {
    args: &'a FuzzArgs,
    cases: &'a [CaseSpec],
    map: &'a MapRef,
    system: SystemParams,
    summary: &'a Mutex<FuzzSummary>,
}

/// A request in flight: what was done to it, and what it was.
struct Sent {
    kind: MutationKind,
    raw: DeviationRequest,
}

impl ClientRun<'_> {
    fn run(
        &self,
        index: usize,
        count: u64,
        plans: &Mutex<Vec<PlanRecord>>,
        bar: &indicatif::ProgressBar,
    ) -> Result<()> {
        let mut client = open_client(&self.args.service)?;
        let mut mutator = Mutator::new(self.args.seed.wrapping_mul(1000).wrapping_add(index as u64));
        let deadline = Duration::from_secs_f64(self.args.deadline_ms / 1e3);
        let wait = Duration::from_secs_f64(self.args.wait_ms / 1e3);
        let mut in_flight: BTreeMap<RequestId, Sent> = BTreeMap::new();
        let (mut sent, mut k) = (0u64, index);
        while sent < count || !in_flight.is_empty() {
            while sent < count && in_flight.len() < self.args.in_flight {
                k = k.wrapping_add(7919);
                let case = &self.cases[k % self.cases.len()];
                let now = MonoTime::now();
                let valid = DeviationEvent::new(case.theta0, case.human_path.clone(), now.saturating_add(deadline))
                    .context("a sampled case is invalid")?
                    .with_seed(k as u64)
                    .to_request(RequestId(0), now);
                let (raw, kind) = mutator.next(&valid, now);
                sent += 1;
                match client.submit_unchecked(raw, MonoTime::after(wait)) {
                    Ok(id) => {
                        in_flight.insert(id, Sent { kind, raw });
                    }
                    Err(e) => self.lost(kind, &e, bar),
                }
            }
            if let Some((id, result)) = client.poll_timeout(wait) {
                if let Some(request) = in_flight.remove(&id) {
                    self.settle(&request, result, plans, bar);
                }
            } else if client.in_flight() == 0 && !in_flight.is_empty() {
                bail!("{} requests in flight that the client no longer knows", in_flight.len());
            }
        }
        Ok(())
    }

    fn lost(&self, kind: MutationKind, e: &ClientError, bar: &indicatif::ProgressBar) {
        let mut s = self.summary.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
        s.requests += 1;
        s.lost += 1;
        s.add(kind, "lost");
        *s.errors.entry(e.to_string()).or_default() += 1;
        bar.inc(1);
    }

    fn settle(
        &self,
        request: &Sent,
        result: Result<BackupPlan, ClientError>,
        plans: &Mutex<Vec<PlanRecord>>,
        bar: &indicatif::ProgressBar,
    ) {
        let outcome = match &result {
            Ok(plan) => plan.status.to_string(),
            Err(ClientError::Rejected { reason, .. }) => {
                format!("bad_request/{}", reason.map_or_else(|| "none".to_owned(), |r| r.to_string()))
            }
            Err(ClientError::BadResponse { .. }) => "untyped".to_owned(),
            Err(e) => return self.lost(request.kind, e, bar),
        };
        if let Ok(plan) = &result
            && plan.is_usable()
            && let Ok(event) = DeviationEvent::try_from(&request.raw)
        {
            let mut plans = plans.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
            if plans.len() < self.args.max_plans {
                plans.push(record(self.map, &self.system, &event, plan));
            }
        }
        let mut s = self.summary.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
        s.requests += 1;
        match &result {
            Ok(plan) => {
                s.answered += 1;
                s.usable_plans += u64::from(plan.is_usable());
                s.inconsistent += u64::from(plan.status == tandem_client::PlanStatus::BadRequest);
            }
            Err(ClientError::Rejected { reason, .. }) => {
                s.answered += 1;
                s.panics += u64::from(*reason == Some(tandem_client::ErrorReason::Internal));
            }
            Err(_) => s.untyped += 1,
        }
        s.add(request.kind, &outcome);
        bar.inc(1);
    }
}

/// The SPEC §10 record of a usable plan, for the reference checker.
fn record(map: &MapRef, system: &SystemParams, event: &DeviationEvent, plan: &BackupPlan) -> PlanRecord {
    let path: Vec<[f64; 2]> = event.human_path().iter().map(|p| [p.x, p.y]).collect();
    let mut r = PlanRecord::new(map, system, event.theta0(), path, plan.status, plan.planner);
    r.waypoints = plan.waypoints.iter().map(|&(s, t)| [s, t]).collect();
    r.robot_path = plan.robot_path.clone();
    r.theta_at_vertices = plan.theta_at_vertices.clone();
    r
}
