//! `tandem monitor`: the fail-safe deadline monitor as its own process, for robot stacks that
//! keep it apart from the controller.
//!
//! It watches the planner's heartbeat and reads deviations from stdin, one command a line:
//! `watch ID MS` (a deviation whose deadline is MS ms from now) and `plan ID STATUS` (an
//! answer arrived: ok, fallback, infeasible, no_plan, bad_request). It prints one JSON line per
//! event on stdout — `stop` (exactly once per deviation without a valid plan by its deadline),
//! `planner_dead`, `planner_alive` — and exits at the end of stdin.

use anyhow::{Context, Result};
use std::io::{BufRead, Write};
use std::process::ExitCode;
use std::time::Duration;
use tandem_client::{BackupPlan, DeadlineMonitor, MonoTime, PlanStatus, PlannerDown, RequestId, StopReason};

#[derive(Debug, clap::Args)]
pub struct MonitorArgs {
    /// Service whose heartbeat to watch.
    #[arg(long, default_value = "tandem")]
    service: String,
    /// The planner counts as dead after this long without a heartbeat (ms).
    #[arg(long, default_value_t = 500)]
    heartbeat_timeout_ms: u64,
}

fn emit(line: serde_json::Value) {
    let mut out = std::io::stdout().lock();
    let _ = writeln!(out, "{line}");
    let _ = out.flush();
}

pub fn run(args: MonitorArgs) -> Result<ExitCode> {
    let monitor = DeadlineMonitor::builder(|reason: StopReason| {
        let late_us = match &reason {
            StopReason::DeadlineMissed { deadline, fired_at, .. } => Some(fired_at.saturating_duration_since(*deadline).as_micros() as u64),
            _ => None,
        };
        emit(serde_json::json!({"event": "stop", "id": reason.request_id().0, "reason": format!("{reason:?}"), "late_us": late_us}));
    })
    .watch_planner(args.service.clone(), Duration::from_millis(args.heartbeat_timeout_ms))
    .on_planner_dead(|why: PlannerDown| emit(serde_json::json!({"event": "planner_dead", "why": format!("{why:?}")})))
    .on_planner_alive(|| emit(serde_json::json!({"event": "planner_alive"})))
    .start()
    .context("cannot start the deadline monitor")?;

    for line in std::io::stdin().lock().lines() {
        let line = line.context("cannot read stdin")?;
        let words: Vec<&str> = line.split_whitespace().collect();
        match words.as_slice() {
            ["watch", id, ms] => match (id.parse::<u64>(), ms.parse::<f64>()) {
                (Ok(id), Ok(ms)) if ms.is_finite() && ms >= 0.0 => {
                    if let Err(e) = monitor.watch(RequestId(id), MonoTime::after(Duration::from_secs_f64(ms / 1e3))) {
                        emit(serde_json::json!({"event": "error", "line": line, "error": e.to_string()}));
                    }
                }
                _ => emit(serde_json::json!({"event": "error", "line": line, "error": "usage: watch ID MS"})),
            },
            ["plan", id, status] => {
                let status: Result<PlanStatus, _> = serde_json::from_value(serde_json::Value::String((*status).into()));
                match (id.parse::<u64>(), status) {
                    (Ok(id), Ok(status)) => {
                        let verdict = monitor.plan_arrived(RequestId(id), &BackupPlan::without_path(status, None));
                        emit(serde_json::json!({"event": "plan", "id": id, "verdict": format!("{verdict:?}")}));
                    }
                    _ => emit(serde_json::json!({"event": "error", "line": line, "error": "usage: plan ID STATUS"})),
                }
            }
            [] => {}
            _ => emit(serde_json::json!({"event": "error", "line": line, "error": "unknown command"})),
        }
    }
    // Deviations still in flight at the end of input are stopped (MonitorShutdown) on drop.
    drop(monitor);
    Ok(ExitCode::SUCCESS)
}
