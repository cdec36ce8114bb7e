//! Measures one IPC round trip through `Client::plan` ↔ `ServerEndpoint` (server in a second
//! thread, echoing a fixed response; both sides block on iceoryx2 event listeners, nothing
//! spins) and the deadline monitor's firing jitter (fired time − deadline).
//!
//! ```text
//! CARGO_TARGET_DIR=/work/target-client cargo run --release -p tandem-client --example roundtrip -- [requests] [jitter_samples] [load_threads] [clients]
//! ```
//!
//! `load_threads` (default 0) starts that many busy-looping threads first, to measure with
//! every core busy (the load generator is the only thing here that spins).
//!
//! `clients` (default 1) runs that many clients at once, each in its own thread and each
//! doing `requests` round trips against the one server; the percentiles are over all of them.

use std::error::Error;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::channel;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use tandem_client::{
    BackupPlan, Client, DeadlineMonitor, DeviationEvent, MonoTime, PlanResponse, PlanStats, PlanStatus, Planner,
    RequestId, ServerEndpoint, StopReason,
};

fn percentile(sorted: &[f64], p: f64) -> f64 {
    tandem_types::stats::quantile(sorted, p / 100.0).unwrap_or(f64::NAN)
}

fn summary(label: &str, us: Vec<f64>) {
    let us = tandem_types::stats::sorted_finite(us);
    println!(
        "{label}: n={} p50={:.1} µs p90={:.1} µs p99={:.1} µs max={:.1} µs",
        us.len(),
        percentile(&us, 50.0),
        percentile(&us, 90.0),
        percentile(&us, 99.0),
        us.last().copied().unwrap_or(f64::NAN)
    );
}

fn main() -> Result<(), Box<dyn Error>> {
    let mut args = std::env::args().skip(1);
    let requests: usize = args.next().map(|a| a.parse()).transpose()?.unwrap_or(10_000);
    let jitter_samples: usize = args.next().map(|a| a.parse()).transpose()?.unwrap_or(2_000);
    let load_threads: usize = args.next().map(|a| a.parse()).transpose()?.unwrap_or(0);
    let clients: usize = args.next().map(|a| a.parse()).transpose()?.unwrap_or(1).max(1);
    let name = format!("bench/roundtrip-{}", std::process::id());
    let stop_load = Arc::new(AtomicBool::new(false));
    let load: Vec<_> = (0..load_threads)
        .map(|_| {
            let stop = Arc::clone(&stop_load);
            std::thread::spawn(move || {
                let mut x = 0u64;
                while !stop.load(Ordering::Relaxed) {
                    x = std::hint::black_box(x.wrapping_mul(6_364_136_223_846_793_005).wrapping_add(1));
                }
            })
        })
        .collect();
    println!("load threads: {load_threads}, clients: {clients}");

    // --- server thread ---------------------------------------------------------------------
    let stop = Arc::new(AtomicBool::new(false));
    let (ready_tx, ready_rx) = channel();
    let server_stop = Arc::clone(&stop);
    let server_name = name.clone();
    let server = std::thread::spawn(move || -> Result<(), String> {
        let endpoint = ServerEndpoint::builder()
            .service(&server_name)
            .max_clients(clients + 1)
            .handle_termination_signals(false)
            .open()
            .map_err(|e| e.to_string())?;
        let plan = BackupPlan {
            status: PlanStatus::Ok,
            planner: Some(Planner::Guided),
            waypoints: (0..32).map(|i| (f64::from(i) * 0.1, 1.5)).collect(),
            robot_path: (0..32).map(|i| [f64::from(i) * 0.1, 2.2]).collect(),
            theta_at_vertices: vec![1.5; 4],
            stats: PlanStats::default(),
            reason: None,
            reach_s: None,
        };
        let response = PlanResponse::from_plan(RequestId(0), &plan).map_err(|e| e.to_string())?;
        endpoint.publish_heartbeat().map_err(|e| e.to_string())?;
        let _ = ready_tx.send(());
        let mut last_beat = Instant::now();
        while !server_stop.load(Ordering::Acquire) {
            for request in endpoint.wait_for_requests(Duration::from_millis(50)).map_err(|e| e.to_string())? {
                request.respond(&response).map_err(|e| e.to_string())?;
            }
            if last_beat.elapsed() >= Duration::from_millis(100) {
                endpoint.publish_heartbeat().map_err(|e| e.to_string())?;
                last_beat = Instant::now();
            }
        }
        Ok(())
    });
    ready_rx.recv()?;

    // --- round trips -----------------------------------------------------------------------
    let threads: Vec<_> = (0..clients)
        .map(|_| {
            let name = name.clone();
            std::thread::spawn(move || round_trips(&name, requests).map_err(|e| e.to_string()))
        })
        .collect();
    let (mut round_trip_us, mut to_server_us, mut to_client_us) = (Vec::new(), Vec::new(), Vec::new());
    for thread in threads {
        let (rt, ts, tc) = thread.join().map_err(|_| "client thread panicked")??;
        round_trip_us.extend(rt);
        to_server_us.extend(ts);
        to_client_us.extend(tc);
    }
    println!("IPC round trip, Client::plan -> ServerEndpoint -> response (event wake-ups on both sides):");
    summary("  round trip        ", round_trip_us);
    summary("  client -> server  ", to_server_us);
    summary("  server -> client  ", to_client_us);
    stop.store(true, Ordering::Release);
    server.join().map_err(|_| "server thread panicked")??;

    // --- monitor jitter --------------------------------------------------------------------
    let (tx, rx) = channel();
    let tx = Mutex::new(tx);
    let monitor = DeadlineMonitor::new(move |reason| {
        let now = MonoTime::now();
        if let StopReason::DeadlineMissed { deadline, fired_at, .. } = reason {
            let _ = tx.lock().map(|tx| tx.send((deadline, fired_at, now)));
        }
    })?;
    let mut decided_us = Vec::with_capacity(jitter_samples);
    let mut called_us = Vec::with_capacity(jitter_samples);
    for i in 0..jitter_samples {
        // Deadlines 1.0–3.0 ms ahead, spread deterministically.
        let ahead = Duration::from_micros(1_000 + (i as u64 * 7_919) % 2_000);
        monitor.watch(RequestId(i as u64), MonoTime::after(ahead))?;
        let (deadline, fired_at, called_at) = rx.recv()?;
        decided_us.push(fired_at.saturating_duration_since(deadline).as_secs_f64() * 1e6);
        called_us.push(called_at.saturating_duration_since(deadline).as_secs_f64() * 1e6);
    }
    println!("Deadline monitor jitter (fired time - deadline), deadlines 1-3 ms ahead:");
    summary("  decision (fired_at)     ", decided_us);
    summary("  stop action entered     ", called_us);
    stop_load.store(true, Ordering::Relaxed);
    for t in load {
        let _ = t.join();
    }
    Ok(())
}

type Samples = (Vec<f64>, Vec<f64>, Vec<f64>);

/// One client's round trips: (round trip, client -> server, server -> client) in µs.
fn round_trips(name: &str, requests: usize) -> Result<Samples, Box<dyn Error>> {
    let mut client = Client::builder().service(name).open()?;
    let path = vec![[0.0, 0.0], [1.0, 0.0], [2.0, 0.0], [3.0, 0.0]];
    let warmup = requests / 10;
    let mut round_trip_us = Vec::with_capacity(requests);
    let mut to_server_us = Vec::with_capacity(requests);
    let mut to_client_us = Vec::with_capacity(requests);
    for i in 0..warmup + requests {
        let event = DeviationEvent::new(1.5, path.clone(), MonoTime::after(Duration::from_millis(100)))?;
        let t0 = MonoTime::now();
        let plan = client.plan(&event)?;
        let t1 = MonoTime::now();
        if i >= warmup {
            round_trip_us.push(t1.saturating_duration_since(t0).as_secs_f64() * 1e6);
            let received = MonoTime::from_nanos(plan.stats.received_at_ns);
            let sent = MonoTime::from_nanos(plan.stats.sent_at_ns);
            to_server_us.push(received.saturating_duration_since(t0).as_secs_f64() * 1e6);
            to_client_us.push(t1.saturating_duration_since(sent).as_secs_f64() * 1e6);
        }
    }
    Ok((round_trip_us, to_server_us, to_client_us))
}
