//! `tandem monitor`: the fail-safe deadline monitor as its own process, for robot stacks that
//! keep it apart from the controller.
//!
//! It watches the planner's heartbeat and reads deviations from stdin, one command a line:
//! `watch ID MS` (a deviation whose deadline is MS ms from now) and `plan ID STATUS` (an
//! answer arrived: ok, fallback, infeasible, no_plan, bad_request). It prints one JSON line per
//! event on stdout — `started` (with the deadline thread's scheduling), `stop` (exactly once per
//! deviation without a valid plan by its deadline), `planner_dead`, `planner_alive` — and exits
//! at the end of stdin.

use anyhow::{Context, Result};
use serde::Serialize;
use std::io::{BufRead, Write};
use std::process::ExitCode;
use std::time::Duration;
use tandem_client::realtime::MONITOR_PRIORITY;
use tandem_client::{
    BackupPlan, DeadlineMonitor, MonoTime, PlanStatus, PlanVerdict, PlannerGone, RequestId, Scheduling, StopReason,
};

#[derive(Debug, clap::Args)]
pub struct MonitorArgs {
    /// Service whose heartbeat to watch.
    #[arg(long, default_value = "tandem")]
    service: String,
    /// The planner counts as dead after this long without a heartbeat (ms).
    #[arg(long, default_value_t = 500)]
    heartbeat_timeout_ms: u64,
    /// Run the deadline thread under the normal scheduler instead of SCHED_FIFO.
    #[arg(long)]
    no_realtime: bool,
}

/// One line of the monitor's output.
#[derive(Debug, Serialize)]
#[serde(tag = "event", rename_all = "snake_case")]
enum Event<'a> {
    /// The monitor runs: how its deadline thread is scheduled, and a warning where
    /// real-time scheduling was refused (firing may then be late under load).
    Started {
        #[serde(flatten)]
        scheduling: &'a Scheduling,
        warning: Option<String>,
    },
    /// The robot must stop for deviation `id`.
    Stop {
        id: u64,
        /// `deadline_missed`, `no_valid_plan`, `request_failed` or `monitor_shutdown`.
        reason: &'static str,
        /// How long after the deadline the stop fired (deadline_missed only).
        late_us: Option<u64>,
        /// The answer's status (no_valid_plan only).
        status: Option<PlanStatus>,
        /// The reason in words.
        detail: String,
    },
    /// The planner's heartbeat stopped (or never came).
    PlannerDead {
        /// `never_seen`, `heartbeat_lost`, `shut_down` or `disconnected`.
        why: &'static str,
        /// The reason in words.
        detail: String,
    },
    /// Heartbeats are back.
    PlannerAlive,
    /// What the monitor made of a `plan` line.
    Plan { id: u64, verdict: &'static str },
    /// A line it could not use.
    Error { line: &'a str, error: String },
}

fn emit(event: &Event<'_>) {
    let mut out = std::io::stdout().lock();
    if let Ok(line) = serde_json::to_string(event) {
        let _ = writeln!(out, "{line}");
    }
    let _ = out.flush();
}

fn stop_event(reason: &StopReason) -> Event<'static> {
    let id = reason.request_id().0;
    match reason {
        StopReason::DeadlineMissed { deadline, fired_at, .. } => {
            let late = fired_at.saturating_duration_since(*deadline).as_micros() as u64;
            let detail = format!("no usable plan by the deadline; fired {late} µs after it");
            Event::Stop { id, reason: "deadline_missed", late_us: Some(late), status: None, detail }
        }
        StopReason::NoValidPlan { status, .. } => {
            let detail = format!("the answer was {status}: no plan to follow");
            Event::Stop { id, reason: "no_valid_plan", late_us: None, status: Some(*status), detail }
        }
        StopReason::RequestFailed { error, .. } => {
            Event::Stop { id, reason: "request_failed", late_us: None, status: None, detail: error.clone() }
        }
        StopReason::MonitorShutdown { .. } => {
            let detail = "the monitor stopped while the deviation was in flight".to_owned();
            Event::Stop { id, reason: "monitor_shutdown", late_us: None, status: None, detail }
        }
    }
}

fn dead_event(why: PlannerGone) -> Event<'static> {
    let kind = match why {
        PlannerGone::NeverSeen { .. } => "never_seen",
        PlannerGone::HeartbeatLost { .. } => "heartbeat_lost",
        PlannerGone::ShutDown => "shut_down",
        PlannerGone::Disconnected => "disconnected",
    };
    Event::PlannerDead { why: kind, detail: why.to_string() }
}

fn verdict_name(verdict: PlanVerdict) -> &'static str {
    match verdict {
        PlanVerdict::Accepted => "accepted",
        PlanVerdict::Stopping => "stopping",
        PlanVerdict::TooLate => "too_late",
        PlanVerdict::NotWatched => "not_watched",
    }
}

pub fn run(args: MonitorArgs) -> Result<ExitCode> {
    let monitor = DeadlineMonitor::builder(|reason: StopReason| emit(&stop_event(&reason)))
        .watch_planner(args.service.clone(), Duration::from_millis(args.heartbeat_timeout_ms))
        .on_planner_dead(|why: PlannerGone| emit(&dead_event(why)))
        .on_planner_alive(|| emit(&Event::PlannerAlive))
        .realtime((!args.no_realtime).then_some(MONITOR_PRIORITY))
        .start()
        .context("cannot start the deadline monitor")?;
    emit(&Event::Started { scheduling: monitor.scheduling(), warning: monitor.scheduling().warning() });

    for line in std::io::stdin().lock().lines() {
        let line = line.context("cannot read stdin")?;
        let words: Vec<&str> = line.split_whitespace().collect();
        let error = |error: String| emit(&Event::Error { line: &line, error });
        match words.as_slice() {
            ["watch", id, ms] => match (id.parse::<u64>(), ms.parse::<f64>()) {
                (Ok(id), Ok(ms)) if ms.is_finite() && ms >= 0.0 => {
                    if let Err(e) = monitor.watch(RequestId(id), MonoTime::after(Duration::from_secs_f64(ms / 1e3))) {
                        error(e.to_string());
                    }
                }
                _ => error("usage: watch ID MS".into()),
            },
            ["plan", id, status] => match (id.parse::<u64>(), status.parse::<PlanStatus>()) {
                (Ok(id), Ok(status)) => {
                    let verdict = monitor.plan_arrived(RequestId(id), &BackupPlan::without_path(status, None));
                    emit(&Event::Plan { id, verdict: verdict_name(verdict) });
                }
                _ => error("usage: plan ID STATUS".into()),
            },
            [] => {}
            _ => error("unknown command".into()),
        }
    }
    // Deviations still in flight at the end of input are stopped (MonitorShutdown) on drop.
    drop(monitor);
    Ok(ExitCode::SUCCESS)
}
