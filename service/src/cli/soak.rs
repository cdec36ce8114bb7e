//! `tandem soak`: clients coming and going at a fixed rate while the service, a child
//! process, is killed with SIGKILL and restarted at seeded random intervals. Accounting in
//! `tandem::soak`.

use super::{load_map, write_json};
use anyhow::{Context, Result, bail};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitCode, Stdio};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex, PoisonError};
use std::time::{Duration, Instant};
use tandem::soak::{Ledger, LedgerVerdict, Sample, Span, plan_shape_error, rss_kb, shm_usage};
use tandem_client::{
    Client, ClientError, DeadlineMonitor, DeviationEvent, MonoTime, PlanVerdict, RequestId, StopReason,
};
use tandem_core::cases::{SamplingOptions, sample_cases};
use tandem_core::collision::{CheckerOptions, CollisionChecker};
use tandem_core::record::{CaseSpec, MapRef};
use tandem_core::system::SystemParams;

#[derive(Debug, clap::Args)]
pub struct SoakArgs {
    /// How long to run (minutes).
    #[arg(long, default_value_t = 10.0)]
    minutes: f64,
    /// Kill the service with SIGKILL at random intervals and restart it (otherwise it runs
    /// throughout).
    #[arg(long)]
    crash: bool,
    /// Service name (default: one of this process's own).
    #[arg(long)]
    service: Option<String>,
    #[arg(long, default_value_t = 4)]
    clients: usize,
    /// Requests per second per client.
    #[arg(long, default_value_t = 50.0)]
    rate: f64,
    /// Deadline of each request after it is sent (ms).
    #[arg(long, default_value_t = 50.0)]
    deadline_ms: f64,
    /// Shortest and longest time between kills (s).
    #[arg(long, default_value_t = 5.0)]
    kill_min_s: f64,
    #[arg(long, default_value_t = 30.0)]
    kill_max_s: f64,
    /// Longest time the service stays down before the restart (ms).
    #[arg(long, default_value_t = 1000.0)]
    down_max_ms: f64,
    /// Shortest and longest life of one client session (s); then it leaves and a new one opens.
    #[arg(long, default_value_t = 2.0)]
    client_min_s: f64,
    #[arg(long, default_value_t = 20.0)]
    client_max_s: f64,
    /// Resource sampling period (s).
    #[arg(long, default_value_t = 2.0)]
    sample_s: f64,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// The service's map (the built-in floor plan by default).
    #[arg(long)]
    map: Option<PathBuf>,
    /// Summary JSON file (also printed); it holds every resource sample.
    #[arg(long)]
    out: Option<PathBuf>,
}

/// What `tandem soak` prints.
#[derive(Debug, Serialize)]
struct SoakSummary {
    duration_s: f64,
    crash: bool,
    restarts: u64,
    client_sessions: u64,
    #[serde(flatten)]
    ledger: LedgerVerdict,
    service_rss_kb: Option<Span>,
    /// Of each service incarnation: its RSS at its first and last sample.
    rss_kb_by_incarnation: Vec<Span>,
    shm_bytes: Option<Span>,
    shm_files: Option<Span>,
    /// `/dev/shm` (bytes, files) before the service first started, and after its last
    /// incarnation stopped gracefully at the end: equal unless something leaked (or another
    /// iceoryx2 user on the machine came or went).
    shm_before_start: (u64, u64),
    shm_after_stop: (u64, u64),
    /// Every request ended exactly one way.
    clean: bool,
    samples: Vec<Sample>,
    seed: u64,
    command: String,
}

/// The service as a child process.
struct Service {
    child: Option<Child>,
    args: Vec<String>,
    incarnation: u64,
}

impl Service {
    fn start(args: Vec<String>) -> Result<Self> {
        let mut s = Self { child: None, args, incarnation: 0 };
        s.spawn()?;
        Ok(s)
    }

    fn spawn(&mut self) -> Result<()> {
        let exe = std::env::current_exe().context("cannot find the tandem binary")?;
        let child = Command::new(exe)
            .args(&self.args)
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .context("cannot start tandem serve")?;
        self.child = Some(child);
        self.incarnation += 1;
        Ok(())
    }

    fn pid(&self) -> Option<u32> {
        self.child.as_ref().map(Child::id)
    }

    /// Stops the service gracefully (SIGTERM): it releases its shared memory.
    fn stop(&mut self) {
        if let Some(mut child) = self.child.take() {
            let stopped = Command::new("kill").args(["-TERM", &child.id().to_string()]).status();
            if stopped.is_err() {
                let _ = child.kill();
            }
            let _ = child.wait();
        }
    }

    fn kill9(&mut self) {
        if let Some(mut child) = self.child.take() {
            let _ = child.kill(); // SIGKILL on Unix
            let _ = child.wait();
        }
    }
}

impl Drop for Service {
    fn drop(&mut self) {
        self.kill9();
    }
}

pub fn run(args: SoakArgs) -> Result<ExitCode> {
    let positive = [args.minutes, args.rate, args.deadline_ms, args.kill_min_s, args.client_min_s, args.sample_s]
        .iter()
        .all(|&v| v > 0.0);
    let finite = [args.minutes, args.kill_max_s, args.client_max_s, args.down_max_ms].iter().all(|v| v.is_finite());
    if !positive
        || !finite
        || args.down_max_ms < 0.0
        || args.clients == 0
        || args.kill_max_s < args.kill_min_s
        || args.client_max_s < args.client_min_s
    {
        bail!("durations and rates must be > 0, and each max ≥ its min");
    }
    let service = args.service.clone().unwrap_or_else(|| format!("soak-{}", std::process::id()));
    let map_ref = MapRef::from_option(args.map.as_deref());
    let map = load_map(&map_ref)?;
    let system = SystemParams::default();
    let checker = CollisionChecker::new(&map, &system, &CheckerOptions::default())?;
    let cases: Vec<CaseSpec> = sample_cases(&map, &checker, 200, args.seed, &SamplingOptions::default())?
        .into_iter()
        .map(|c| CaseSpec { theta0: c.theta0, human_path: c.human_path })
        .collect();
    let mut serve_args = vec!["serve".to_owned(), "--service".to_owned(), service.clone()];
    if let Some(m) = &args.map {
        serve_args.extend(["--map".to_owned(), m.display().to_string()]);
    }
    let shm_before = shm_usage(Path::new("/dev/shm"));
    let mut server = Service::start(serve_args)?;
    wait_until_serving(&service)?;

    let total = Duration::from_secs_f64(args.minutes * 60.0);
    let started = Instant::now();
    let ledger = Arc::new(Mutex::new(Ledger::default()));
    let sessions = AtomicU64::new(0);
    let done = AtomicBool::new(false);
    let bar = indicatif::ProgressBar::new(total.as_secs());
    bar.set_style(
        indicatif::ProgressStyle::with_template("soak [{bar:30}] {pos}/{len} s (eta {eta}) {msg}")
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar())
            .progress_chars("=> "),
    );
    let mut samples = Vec::new();
    let mut rss_by_incarnation: Vec<Vec<u64>> = vec![Vec::new()];
    let mut restarts = 0u64;
    std::thread::scope(|scope| -> Result<()> {
        for c in 0..args.clients {
            let (args, cases, ledger, sessions, done, service) = (&args, &cases, &ledger, &sessions, &done, &service);
            scope.spawn(move || client_loop(c, args, cases, &system, ledger, sessions, done, service));
        }
        let mut rng = ChaCha8Rng::seed_from_u64(args.seed ^ 0x5eed);
        let next_kill =
            |rng: &mut ChaCha8Rng| Duration::from_secs_f64(rng.random_range(args.kill_min_s..=args.kill_max_s));
        let mut kill_at = started + next_kill(&mut rng);
        let period = Duration::from_secs_f64(args.sample_s);
        let mut next_sample = started;
        while started.elapsed() < total {
            let now = Instant::now();
            if now >= next_sample {
                let rss = server.pid().and_then(rss_kb);
                let (shm_bytes, shm_files) = shm_usage(Path::new("/dev/shm"));
                if let (Some(r), Some(series)) = (rss, rss_by_incarnation.last_mut()) {
                    series.push(r);
                }
                samples.push(Sample {
                    t_s: started.elapsed().as_secs_f64(),
                    service_rss_kb: rss,
                    shm_bytes,
                    shm_files,
                });
                let v = ledger.lock().unwrap_or_else(PoisonError::into_inner).len();
                bar.set_message(format!("{v} requests, {restarts} restarts, rss {rss:?} kB, shm {shm_bytes} B"));
                bar.set_position(started.elapsed().as_secs());
                next_sample += period;
            }
            if args.crash && now >= kill_at {
                server.kill9();
                restarts += 1;
                std::thread::sleep(Duration::from_secs_f64(rng.random_range(0.0..=args.down_max_ms / 1e3)));
                server.spawn()?;
                rss_by_incarnation.push(Vec::new());
                kill_at = Instant::now() + next_kill(&mut rng);
            }
            std::thread::sleep(Duration::from_millis(50).min(next_sample.saturating_duration_since(Instant::now())));
        }
        done.store(true, Ordering::Release);
        Ok(())
    })?;
    bar.finish_and_clear();
    // The last samples, once every client has left.
    let (shm_bytes, shm_files) = shm_usage(Path::new("/dev/shm"));
    let rss = server.pid().and_then(rss_kb);
    samples.push(Sample { t_s: started.elapsed().as_secs_f64(), service_rss_kb: rss, shm_bytes, shm_files });
    server.stop();
    let shm_after = shm_usage(Path::new("/dev/shm"));

    let verdict = ledger.lock().unwrap_or_else(PoisonError::into_inner).verdict();
    let summary = SoakSummary {
        duration_s: started.elapsed().as_secs_f64(),
        crash: args.crash,
        restarts,
        client_sessions: sessions.into_inner(),
        service_rss_kb: Span::of(samples.iter().filter_map(|s| s.service_rss_kb)),
        rss_kb_by_incarnation: rss_by_incarnation.into_iter().filter_map(Span::of).collect(),
        shm_bytes: Span::of(samples.iter().map(|s| s.shm_bytes)),
        shm_files: Span::of(samples.iter().map(|s| s.shm_files)),
        shm_before_start: shm_before,
        shm_after_stop: shm_after,
        clean: verdict.clean(),
        ledger: verdict,
        samples,
        seed: args.seed,
        command: super::command_line(),
    };
    write_json(&summary, None)?;
    if let Some(path) = &args.out {
        write_json(&summary, Some(path))?;
    }
    Ok(if summary.clean { ExitCode::SUCCESS } else { ExitCode::FAILURE })
}

fn wait_until_serving(service: &str) -> Result<()> {
    let give_up = Instant::now() + Duration::from_secs(120);
    while Instant::now() < give_up {
        if Client::builder().service(service).open().is_ok() {
            return Ok(());
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    bail!("tandem serve --service {service} did not come up in 120 s")
}

fn lock(ledger: &Mutex<Ledger>) -> std::sync::MutexGuard<'_, Ledger> {
    ledger.lock().unwrap_or_else(PoisonError::into_inner)
}

/// The name the ledger gives a stop.
fn fire_reason(reason: &StopReason) -> String {
    match reason {
        StopReason::DeadlineMissed { .. } => "deadline_missed".to_owned(),
        StopReason::NoValidPlan { status, .. } => format!("no_valid_plan/{status}"),
        StopReason::RequestFailed { error, .. } => format!("request_failed/{error}"),
        StopReason::MonitorShutdown { .. } => "monitor_shutdown".to_owned(),
    }
}

fn client_error_kind(e: &ClientError) -> &'static str {
    match e {
        ClientError::NoService { .. } => "no_service",
        ClientError::ServiceGone { .. } => "service_gone",
        ClientError::TimedOut { .. } => "timed_out",
        ClientError::Rejected { .. } => "rejected",
        ClientError::BadResponse { .. } => "bad_response",
        ClientError::TooManyInFlight { .. } => "too_many_in_flight",
        ClientError::UnknownRequest { .. } => "unknown_request",
        ClientError::Transport(_) => "transport",
    }
}

/// One client slot: sessions of random length, each a fresh `Client` and `DeadlineMonitor`,
/// until `done`.
#[allow(clippy::too_many_arguments)]
fn client_loop(
    index: usize,
    args: &SoakArgs,
    cases: &[CaseSpec],
    system: &SystemParams,
    ledger: &Arc<Mutex<Ledger>>,
    sessions: &AtomicU64,
    done: &AtomicBool,
    service: &str,
) {
    let mut rng = ChaCha8Rng::seed_from_u64(args.seed.wrapping_add(index as u64 + 1));
    let period = Duration::from_secs_f64(1.0 / args.rate);
    let deadline = Duration::from_secs_f64(args.deadline_ms / 1e3);
    let mut k = index;
    while !done.load(Ordering::Acquire) {
        let Ok(mut client) = Client::builder().service(service).open() else {
            // The service is down: the robot would stay stopped; try again shortly.
            std::thread::sleep(Duration::from_millis(50));
            continue;
        };
        let session = sessions.fetch_add(1, Ordering::Relaxed);
        let stops = Arc::clone(ledger);
        let Ok(monitor) = DeadlineMonitor::new(move |reason: StopReason| {
            let key = (session, reason.request_id().0);
            stops.lock().unwrap_or_else(PoisonError::into_inner).fired(key, &fire_reason(&reason));
        }) else {
            std::thread::sleep(Duration::from_millis(50));
            continue;
        };
        let life = Duration::from_secs_f64(rng.random_range(args.client_min_s..=args.client_max_s));
        let leave_at = Instant::now() + life;
        let mut next = Instant::now();
        let mut asked: HashMap<RequestId, (f64, f64)> = HashMap::new();
        while Instant::now() < leave_at && !done.load(Ordering::Acquire) {
            k = k.wrapping_add(7919);
            let case = &cases[k % cases.len()];
            let Ok(event) = DeviationEvent::new(case.theta0, case.human_path.clone(), MonoTime::after(deadline)) else {
                continue;
            };
            let event = event.with_seed(k as u64);
            match client.submit(&event) {
                Ok(id) => {
                    lock(ledger).sent((session, id.0));
                    if monitor.watch_event(id, &event).is_err() {
                        lock(ledger).submit_failed("watch_failed");
                    }
                    asked.insert(id, (event.theta0(), event.deviation().path().length()));
                }
                Err(e) => lock(ledger).submit_failed(client_error_kind(&e)),
            }
            next += period;
            let mut session_state = Session { client: &mut client, monitor: &monitor, ledger, key: session, system };
            session_state.settle_until(&mut asked, next);
        }
        // Leave cleanly: every request in flight ends (answer or deadline) before the monitor goes.
        while client.in_flight() > 0 {
            let mut session_state = Session { client: &mut client, monitor: &monitor, ledger, key: session, system };
            session_state.settle_until(&mut asked, Instant::now() + deadline);
        }
        while monitor.in_flight() > 0 {
            std::thread::sleep(Duration::from_millis(5));
        }
        drop(monitor);
        drop(client);
    }
}

/// One client session: its client, its monitor, and where it records.
struct Session<'a> {
    client: &'a mut Client,
    monitor: &'a DeadlineMonitor,
    ledger: &'a Mutex<Ledger>,
    key: u64,
    system: &'a SystemParams,
}

impl Session<'_> {
    /// Collects answers until `until`, telling the monitor each one. `asked`: θ0 and path
    /// length of each request in flight, to check a plan's shape against what was asked.
    fn settle_until(&mut self, asked: &mut HashMap<RequestId, (f64, f64)>, until: Instant) {
        while let Some(wait) = until.checked_duration_since(Instant::now()) {
            if self.client.in_flight() == 0 {
                std::thread::sleep(wait);
                return;
            }
            let Some((id, result)) = self.client.poll_timeout(wait) else { continue };
            let key = (self.key, id.0);
            let (theta0, length) = asked.remove(&id).unwrap_or((f64::NAN, f64::NAN));
            match result {
                Ok(plan) => {
                    let verdict = self.monitor.plan_arrived(id, &plan);
                    let mut l = self.ledger.lock().unwrap_or_else(PoisonError::into_inner);
                    l.answer(&plan.status.to_string());
                    if verdict == PlanVerdict::Accepted {
                        let shape = plan_shape_error(theta0, length, self.system.max_turn_rate, &plan.waypoints);
                        l.accepted(key, shape.is_none());
                    }
                }
                Err(e) => {
                    self.ledger.lock().unwrap_or_else(PoisonError::into_inner).answer(client_error_kind(&e));
                    self.monitor.request_failed(id, client_error_kind(&e));
                }
            }
        }
    }
}
