//! A server process killed with SIGKILL: the peers notice through the heartbeat and their
//! deadlines, and a restarted server takes over the shared memory and serves the old client.
//!
//! The server runs in a child process: this test binary re-executes itself to run the ignored
//! test `child_server_process`, which only serves when `TANDEM_CHILD_SERVICE` is set.

// Test helpers outside #[test] functions panic on purpose: a failed setup is a failed test.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::io::{BufRead, BufReader};
use std::process::{Child, Command, Stdio};
use std::sync::Mutex;
use std::sync::mpsc::channel;
use std::time::{Duration, Instant};

use tandem_client::{
    BackupPlan, Client, ClientError, DeadlineMonitor, DeviationEvent, MonoTime, PlanStatus, PlannerGone, RequestId,
    ServerEndpoint, StopReason,
};

const CHILD_ENV: &str = "TANDEM_CHILD_SERVICE";
const CHILD_CLIENT_ENV: &str = "TANDEM_CHILD_CLIENT_SERVICE";
const CHILD_SIGNAL_ENV: &str = "TANDEM_CHILD_SIGNAL_SERVICE";

#[test]
#[ignore = "run by sigterm_shuts_the_server_down_gracefully in a child process"]
fn child_signal_server_process() {
    let Ok(name) = std::env::var(CHILD_SIGNAL_ENV) else {
        return;
    };
    let server = ServerEndpoint::builder().service(&name).handle_termination_signals(true).open().unwrap();
    server.publish_heartbeat().unwrap();
    println!("\nTANDEM-CHILD-READY");
    let started = Instant::now();
    while started.elapsed() < Duration::from_secs(60) {
        match server.wait_for_requests(Duration::ZERO) {
            Ok(requests) => drop(requests),
            Err(tandem_client::ServerError::TerminationRequested) => {
                server.shutdown();
                println!("\nTANDEM-CHILD-CLEAN-EXIT");
                return;
            }
            Err(e) => panic!("{e}"),
        }
        server.publish_heartbeat().unwrap();
        // Busy between checks, as a server is while it plans (a signal does not cut a sleep
        // short: it resumes), so that signals sent together all arrive before the next check.
        std::thread::sleep(Duration::from_millis(400));
    }
    panic!("no SIGTERM within 60 s");
}

#[test]
#[ignore = "run by kill_9_client_mid_request_is_cleaned_up in a child process"]
fn child_client_process() {
    let Ok(name) = std::env::var(CHILD_CLIENT_ENV) else {
        return;
    };
    let mut client = Client::builder().service(&name).open().unwrap();
    client.submit(&event_in(60_000)).unwrap();
    println!("\nTANDEM-CHILD-READY");
    std::thread::sleep(Duration::from_secs(60));
}

#[test]
#[ignore = "run by kill_9_server_is_noticed_and_a_restart_serves_the_old_client in a child process"]
fn child_server_process() {
    let Ok(name) = std::env::var(CHILD_ENV) else {
        return;
    };
    let server = ServerEndpoint::builder().service(&name).handle_termination_signals(false).open().unwrap();
    server.publish_heartbeat().unwrap();
    println!("\nTANDEM-CHILD-READY");
    let started = Instant::now();
    // Bounded life, in case the parent dies before killing us.
    while started.elapsed() < Duration::from_secs(60) {
        for request in server.wait_for_requests(Duration::from_millis(20)).unwrap() {
            let plan = BackupPlan {
                waypoints: vec![(0.0, 1.0)],
                robot_path: vec![[0.0, 2.2]],
                ..BackupPlan::without_path(PlanStatus::Ok, None)
            };
            request.respond_plan(&plan).unwrap();
        }
        server.publish_heartbeat().unwrap();
    }
}

fn spawn_server(name: &str) -> Child {
    spawn_child("child_server_process", CHILD_ENV, name)
}

fn spawn_child(test: &str, env: &str, name: &str) -> Child {
    let mut child = Command::new(std::env::current_exe().unwrap())
        .args(["--exact", test, "--ignored", "--nocapture", "--test-threads=1"])
        .env(env, name)
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let stdout = child.stdout.take().unwrap();
    let mut lines = BufReader::new(stdout).lines();
    loop {
        match lines.next() {
            Some(Ok(line)) if line.contains("TANDEM-CHILD-READY") => break,
            Some(Ok(_)) => continue,
            other => panic!("child server did not start: {other:?}"),
        }
    }
    // Keep draining its stdout so it never blocks on a full pipe.
    std::thread::spawn(move || for _ in lines {});
    child
}

fn event_in(ms: u64) -> DeviationEvent {
    DeviationEvent::new(1.0, vec![[0.0, 0.0], [2.0, 0.0]], MonoTime::after(Duration::from_millis(ms))).unwrap()
}

#[test]
fn kill_9_server_is_noticed_and_a_restart_serves_the_old_client() {
    let name = format!("test/crash-{}-{}", std::process::id(), MonoTime::now().as_nanos() % 1_000_000_007);
    let mut first = spawn_server(&name);

    let (dead_tx, dead_rx) = channel();
    let dead_tx = Mutex::new(dead_tx);
    let (stop_tx, stop_rx) = channel();
    let stop_tx = Mutex::new(stop_tx);
    let monitor = DeadlineMonitor::builder(move |r| {
        let _ = stop_tx.lock().unwrap().send(r);
    })
    .watch_planner(&name, Duration::from_millis(300))
    .on_planner_dead(move |why| {
        let _ = dead_tx.lock().unwrap().send(why);
    })
    .start()
    .unwrap();

    let mut client = Client::builder().service(&name).heartbeat_timeout(Duration::from_millis(300)).open().unwrap();
    assert!(client.plan(&event_in(5_000)).unwrap().is_usable());

    wait_until("the monitor sees the planner", || monitor.planner_alive() == Some(true));
    first.kill().unwrap(); // SIGKILL: no goodbye, no cleanup
    first.wait().unwrap();

    // A deviation after the crash: the monitor watches it whatever the client does, and the
    // client's request ends by its deadline, never later. (Which error depends on whether some
    // node has cleaned up the dead server yet: a timeout, a disconnect, or no server at all.)
    let event = event_in(100);
    let deviation = RequestId(1_000);
    monitor.watch_event(deviation, &event).unwrap();
    let outcome = client.submit(&event).and_then(|id| client.wait_for(id));
    match outcome {
        Err(ClientError::TimedOut { .. }) => assert!(event.deadline().has_passed()),
        Err(ClientError::ServiceGone { .. } | ClientError::NoService { .. }) => {}
        other => panic!("expected a timeout, got {other:?}"),
    }
    let stop = stop_rx.recv().unwrap();
    assert!(
        matches!(stop, StopReason::DeadlineMissed { request_id, fired_at, deadline }
            if request_id == deviation && fired_at >= deadline),
        "{stop:?}"
    );

    // The heartbeat watcher reports the dead planner.
    let why = dead_rx.recv().unwrap();
    assert!(matches!(why, PlannerGone::HeartbeatLost { .. }), "{why:?}");
    std::thread::sleep(Duration::from_millis(350));
    assert!(matches!(
        client.plan(&event_in(1_000)),
        Err(ClientError::ServiceGone { reason: PlannerGone::HeartbeatLost { .. }, .. })
    ));

    // A restarted server cleans up the dead one and serves the client that stayed open.
    let mut second = spawn_server(&name);
    let mut served = None;
    for _ in 0..200 {
        if client.planner_alive() {
            match client.plan(&event_in(2_000)) {
                Ok(plan) => {
                    served = Some(plan);
                    break;
                }
                Err(e) => eprintln!("not yet: {e}"),
            }
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    assert!(served.expect("the restarted server answers the old client").is_usable());
    // The monitor sees the new planner's heartbeat too (its own thread; give it a moment).
    for _ in 0..500 {
        if monitor.planner_alive() == Some(true) {
            break;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    assert_eq!(monitor.planner_alive(), Some(true));

    second.kill().unwrap();
    second.wait().unwrap();
    drop(client);
    drop(monitor);
}

#[test]
fn kill_9_client_mid_request_is_cleaned_up() {
    use std::sync::Arc;
    use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};

    let name = format!("test/client-crash-{}-{}", std::process::id(), MonoTime::now().as_nanos() % 1_000_000_007);
    let stop = Arc::new(AtomicBool::new(false));
    let release = Arc::new(AtomicBool::new(false));
    let cleaned = Arc::new(AtomicU64::new(0));
    let answered = Arc::new(AtomicU64::new(0));
    let (ready_tx, ready_rx) = channel();
    let server = {
        let (name, stop, release, cleaned, answered) =
            (name.clone(), Arc::clone(&stop), Arc::clone(&release), Arc::clone(&cleaned), Arc::clone(&answered));
        std::thread::spawn(move || {
            let server = ServerEndpoint::builder().service(&name).handle_termination_signals(false).open().unwrap();
            server.publish_heartbeat().unwrap();
            ready_tx.send(()).unwrap();
            let mut held = Vec::new();
            while !stop.load(Ordering::Acquire) {
                for request in server.wait_for_requests(Duration::from_millis(10)).unwrap() {
                    held.push(request);
                }
                if release.load(Ordering::Acquire) {
                    for request in held.drain(..) {
                        let plan = BackupPlan {
                            waypoints: vec![(0.0, 1.0)],
                            robot_path: vec![[0.0, 2.2]],
                            ..BackupPlan::without_path(PlanStatus::Ok, None)
                        };
                        // The doomed client is gone: this may fail, but must not hang or panic.
                        if request.respond_plan(&plan).is_ok() {
                            answered.fetch_add(1, Ordering::Relaxed);
                        }
                    }
                    cleaned.fetch_add(server.cleanup_dead_peers(), Ordering::Relaxed);
                }
                server.publish_heartbeat().unwrap();
            }
        })
    };
    ready_rx.recv().unwrap();

    let mut doomed = spawn_child("child_client_process", CHILD_CLIENT_ENV, &name);
    let doomed_pid = doomed.id();
    doomed.kill().unwrap(); // SIGKILL with its request held by the server
    doomed.wait().unwrap();
    release.store(true, Ordering::Release);

    // The server keeps serving, and the dead client's node is cleaned up (by the server's
    // periodic cleanup, or by iceoryx2 itself when a node is created or a service opened).
    let mut client = Client::builder().service(&name).open().unwrap();
    assert!(client.plan(&event_in(5_000)).unwrap().is_usable());
    for _ in 0..500 {
        if !node_of_process_exists(doomed_pid) {
            break;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    assert!(!node_of_process_exists(doomed_pid), "the dead client's node was never cleaned up");
    assert!(client.plan(&event_in(5_000)).unwrap().is_usable());
    eprintln!("server-side cleanups: {}", cleaned.load(Ordering::Relaxed));
    stop.store(true, Ordering::Release);
    server.join().unwrap();
    assert!(answered.load(Ordering::Relaxed) >= 1);
}

fn node_of_process_exists(pid: u32) -> bool {
    use iceoryx2::node::{NodeState, NodeView};
    use iceoryx2::prelude::*;
    let mut found = false;
    let _ = Node::<tandem_client::transport::Ipc>::list(Config::global_config(), |state| {
        let details = match &state {
            NodeState::Alive(view) => view.details().clone(),
            NodeState::Dead(view) => view.details().clone(),
            _ => None,
        };
        if details.is_some_and(|d| u32::try_from(d.process_id().value()).ok() == Some(pid)) {
            found = true;
            return CallbackProgression::Stop;
        }
        CallbackProgression::Continue
    });
    found
}

#[test]
fn sigterm_shuts_the_server_down_gracefully() {
    let (child, mut client) = signal_server("sigterm");
    let exit = signal_and_wait(child, "kill -TERM {pid}");
    assert!(exit.success(), "the server did not exit cleanly on SIGTERM: {exit:?}");
    // It said goodbye: the client knows at once, without waiting for a heartbeat timeout.
    assert!(matches!(
        client.plan(&event_in(1_000)),
        Err(ClientError::ServiceGone { reason: PlannerGone::ShutDown, .. })
    ));
}

/// systemd and timeout(1) send SIGCONT right after SIGTERM (so that a stopped process can act
/// on it); the SIGTERM must not be lost behind it.
#[test]
fn sigterm_then_sigcont_still_shuts_the_server_down() {
    let (child, _client) = signal_server("sigcont");
    // The SIGCONT a moment later, as timeout(1) sends it: both before the server's next check.
    let exit = signal_and_wait(child, "kill -TERM {pid}; sleep 0.02; kill -CONT {pid}");
    assert!(exit.success(), "the server did not exit cleanly on SIGTERM + SIGCONT: {exit:?}");
}

/// A child process serving with signal handling on, and a client that has seen it alive.
fn signal_server(what: &str) -> (Child, Client) {
    let name = format!("test/{what}-{}-{}", std::process::id(), MonoTime::now().as_nanos() % 1_000_000_007);
    let child = spawn_child("child_signal_server_process", CHILD_SIGNAL_ENV, &name);
    let mut client = Client::builder().service(&name).open().unwrap();
    wait_until("the client sees the planner", || client.planner_alive());
    (child, client)
}

/// Runs the shell command `signals` with `{pid}` the child's, then waits for the child.
fn signal_and_wait(mut child: Child, signals: &str) -> std::process::ExitStatus {
    let signals = signals.replace("{pid}", &child.id().to_string());
    assert!(Command::new("sh").args(["-c", &signals]).status().unwrap().success());
    child.wait().unwrap()
}

/// Polls `cond` every 5 ms; fails the test after 10 s instead of hanging.
fn wait_until(what: &str, mut cond: impl FnMut() -> bool) {
    for _ in 0..2_000 {
        if cond() {
            return;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    panic!("gave up waiting until {what}");
}
