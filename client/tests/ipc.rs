//! In-process integration tests: a real iceoryx2 `ServerEndpoint` in a thread, real clients
//! and monitors. Every test uses its own planner name, so they run in parallel.

// Test helpers outside #[test] functions panic on purpose: a failed setup is a failed test.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, channel};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::Duration;

use tandem_client::transport::{DEFAULT_HEARTBEAT_TIMEOUT, Ipc};
use tandem_client::{
    BackupPlan, Client, ClientError, DeadlineMonitor, DeviationEvent, DeviationRequest, ErrorReason, IncomingRequest,
    MonoTime, PlanResponse, PlanStats, PlanStatus, PlanVerdict, Planner, PlannerGone, RequestId, ServerEndpoint,
    StopReason,
};

fn unique_name(test: &str) -> String {
    static COUNTER: AtomicU64 = AtomicU64::new(0);
    format!(
        "test/{test}-{}-{}-{}",
        std::process::id(),
        COUNTER.fetch_add(1, Ordering::Relaxed),
        MonoTime::now().as_nanos() % 1_000_000_007
    )
}

/// What the test server does with each request.
#[derive(Clone, Copy, PartialEq, Eq)]
enum Behaviour {
    /// Answer with a straight plan at θ0.
    Echo,
    /// Answer `bad_request`/`unsupported`.
    Reject,
    /// Keep the request, never answer.
    Hold,
    /// Drop the whole endpoint as soon as a request arrives.
    DieOnRequest,
}

struct TestServer {
    stop: Arc<AtomicBool>,
    beating: Arc<AtomicBool>,
    served: Arc<AtomicU64>,
    thread: Option<JoinHandle<()>>,
}

impl TestServer {
    fn start(name: &str, behaviour: Behaviour) -> Self {
        let stop = Arc::new(AtomicBool::new(false));
        let beating = Arc::new(AtomicBool::new(true));
        let served = Arc::new(AtomicU64::new(0));
        let (ready_tx, ready_rx) = channel();
        let (s, b, n) = (Arc::clone(&stop), Arc::clone(&beating), Arc::clone(&served));
        let name = name.to_owned();
        let thread = std::thread::spawn(move || {
            let server = ServerEndpoint::builder()
                .service(&name)
                .max_clients(4)
                .handle_termination_signals(false)
                .open()
                .expect("server opens");
            server.publish_heartbeat().unwrap();
            ready_tx.send(()).unwrap();
            let mut held: Vec<IncomingRequest> = Vec::new();
            while !s.load(Ordering::Acquire) {
                for request in server.wait_for_requests(Duration::from_millis(10)).unwrap() {
                    n.fetch_add(1, Ordering::Relaxed);
                    match behaviour {
                        Behaviour::Echo => match request.event() {
                            Ok(event) => request.respond_plan(&echo_plan(&event)).unwrap(),
                            Err(bad) => request.reject(bad.reason()).unwrap(),
                        },
                        Behaviour::Reject => request.reject(ErrorReason::Unsupported).unwrap(),
                        Behaviour::Hold => held.push(request),
                        Behaviour::DieOnRequest => {
                            drop(request);
                            server.shutdown();
                            return;
                        }
                    }
                }
                if b.load(Ordering::Acquire) {
                    server.publish_heartbeat().unwrap();
                }
            }
        });
        ready_rx.recv().expect("server thread started");
        Self { stop, beating, served, thread: Some(thread) }
    }

    fn stop_heartbeat(&self) {
        self.beating.store(false, Ordering::Release);
    }

    fn served(&self) -> u64 {
        self.served.load(Ordering::Relaxed)
    }

    fn join(mut self) {
        self.stop.store(true, Ordering::Release);
        if let Some(t) = self.thread.take() {
            t.join().unwrap();
        }
    }
}

impl Drop for TestServer {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Release);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

fn echo_plan(event: &DeviationEvent) -> BackupPlan {
    let path = event.deviation().path().to_pairs();
    let mut s = 0.0;
    let mut waypoints = vec![(0.0, event.theta0())];
    for pair in path.windows(2) {
        s += ((pair[1][0] - pair[0][0]).powi(2) + (pair[1][1] - pair[0][1]).powi(2)).sqrt();
        waypoints.push((s, event.theta0()));
    }
    let robot = |p: [f64; 2]| [p[0] + 2.2 * event.theta0().cos(), p[1] + 2.2 * event.theta0().sin()];
    BackupPlan {
        status: PlanStatus::Ok,
        planner: Some(Planner::Guided),
        robot_path: path.iter().map(|&p| robot(p)).collect(),
        waypoints,
        theta_at_vertices: vec![event.theta0(); path.len()],
        stats: PlanStats {
            time_ms: 0.5,
            inference_ms: 0.2,
            iterations: 3,
            collision_checks: 30,
            ..PlanStats::default()
        },
        reason: None,
        reach_s: None,
    }
}

fn event_in(ms: u64) -> DeviationEvent {
    DeviationEvent::new(1.5, vec![[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]], MonoTime::after(Duration::from_millis(ms)))
        .unwrap()
}

fn recording_monitor() -> (DeadlineMonitor, Receiver<StopReason>) {
    let (tx, rx) = channel();
    let tx = Mutex::new(tx);
    let m = DeadlineMonitor::new(move |r| {
        let _ = tx.lock().unwrap().send(r);
    })
    .unwrap();
    (m, rx)
}

#[test]
fn request_response_round_trip_through_the_server_endpoint() {
    let name = unique_name("roundtrip");
    let server = TestServer::start(&name, Behaviour::Echo);
    let mut client = Client::builder().service(&name).open().unwrap();
    let event = event_in(5_000).with_seed(11);
    let before = MonoTime::now();
    let plan = client.plan(&event).unwrap();
    let after = MonoTime::now();
    assert_eq!(plan, BackupPlan { stats: plan.stats, ..echo_plan(&event) });
    assert!(plan.is_usable());
    assert!(before.as_nanos() <= plan.stats.received_at_ns);
    assert!(plan.stats.received_at_ns <= plan.stats.sent_at_ns);
    assert!(plan.stats.sent_at_ns <= after.as_nanos());
    assert_eq!(client.in_flight(), 0);
    // And again, on the same connection.
    assert!(client.plan(&event_in(5_000)).unwrap().is_usable());
    assert_eq!(server.served(), 2);
    server.join();
}

#[test]
fn submitted_requests_come_back_through_poll() {
    let name = unique_name("poll");
    let _server = TestServer::start(&name, Behaviour::Echo);
    let mut client = Client::builder().service(&name).open().unwrap();
    let ids: Vec<RequestId> = (0..3).map(|_| client.submit(&event_in(5_000)).unwrap()).collect();
    let mut done = Vec::new();
    while done.len() < ids.len() {
        let (id, result) = client.poll_timeout(Duration::from_secs(5)).expect("an answer before the deadline");
        assert!(result.unwrap().is_usable());
        done.push(id);
    }
    done.sort();
    assert_eq!(done, ids);
    assert!(client.poll().is_none());
}

#[test]
fn rejection_is_a_typed_error_with_its_reason() {
    let name = unique_name("reject");
    let _server = TestServer::start(&name, Behaviour::Reject);
    let mut client = Client::builder().service(&name).open().unwrap();
    match client.plan(&event_in(5_000)) {
        Err(ClientError::Rejected { reason, .. }) => {
            assert_eq!(reason, Some(ErrorReason::Unsupported))
        }
        other => panic!("expected Rejected, got {other:?}"),
    }
}

#[test]
fn no_server_means_no_service() {
    let name = unique_name("nobody");
    assert!(matches!(Client::builder().service(&name).open(), Err(ClientError::NoService { .. })));
}

#[test]
fn unanswered_request_times_out_at_its_deadline_and_the_monitor_fires_once() {
    let name = unique_name("hold");
    let _server = TestServer::start(&name, Behaviour::Hold);
    let mut client = Client::builder().service(&name).open().unwrap();
    let (monitor, stops) = recording_monitor();
    let event = event_in(50);
    let id = client.submit(&event).unwrap();
    monitor.watch_event(id, &event).unwrap();
    match client.wait_for(id) {
        Err(ClientError::TimedOut { id: timed_out }) => assert_eq!(timed_out, id),
        other => panic!("expected TimedOut, got {other:?}"),
    }
    assert!(event.deadline().has_passed());
    let reason = stops.recv().unwrap();
    assert!(matches!(reason, StopReason::DeadlineMissed { request_id, fired_at, deadline }
        if request_id == id && fired_at >= deadline && deadline == event.deadline()));
    assert!(stops.recv_timeout(Duration::from_millis(100)).is_err(), "fired twice");
}

#[test]
fn answered_request_never_fires_the_monitor() {
    let name = unique_name("intime");
    let _server = TestServer::start(&name, Behaviour::Echo);
    let mut client = Client::builder().service(&name).open().unwrap();
    let (monitor, stops) = recording_monitor();
    let event = event_in(2_000);
    let id = client.submit(&event).unwrap();
    monitor.watch_event(id, &event).unwrap();
    let plan = client.wait_for(id).unwrap();
    assert_eq!(monitor.plan_arrived(id, &plan), PlanVerdict::Accepted);
    // Wait past the deadline: nothing may fire.
    std::thread::sleep(event.deadline().remaining() + Duration::from_millis(50));
    drop(monitor);
    assert!(stops.try_recv().is_err());
}

#[test]
fn monitor_fires_when_the_server_endpoint_is_dropped_mid_request() {
    let name = unique_name("dies");
    let server = TestServer::start(&name, Behaviour::DieOnRequest);
    let mut client = Client::builder().service(&name).open().unwrap();
    let (monitor, stops) = recording_monitor();
    let event = event_in(300);
    let id = client.submit(&event).unwrap();
    monitor.watch_event(id, &event).unwrap();
    // The client learns at once (goodbye event / disconnect), not at the deadline.
    match client.wait_for(id) {
        Err(ClientError::ServiceGone { reason, .. }) => {
            assert!(matches!(reason, PlannerGone::ShutDown | PlannerGone::Disconnected), "{reason:?}");
        }
        other => panic!("expected ServiceGone, got {other:?}"),
    }
    // The monitor does not rely on the client: it fires at the deadline, exactly once.
    let reason = stops.recv().unwrap();
    assert!(matches!(reason, StopReason::DeadlineMissed { request_id, fired_at, deadline }
        if request_id == id && fired_at >= deadline));
    assert!(stops.recv_timeout(Duration::from_millis(100)).is_err());
    server.join();
    // Later requests fail fast and typed.
    assert!(matches!(client.plan(&event_in(200)), Err(ClientError::ServiceGone { .. })));
}

#[test]
fn heartbeat_loss_is_reported_before_any_deviation() {
    let name = unique_name("heartbeat");
    let server = TestServer::start(&name, Behaviour::Echo);
    let (alive_tx, alive_rx) = channel();
    let (dead_tx, dead_rx) = channel();
    let (alive_tx, dead_tx) = (Mutex::new(alive_tx), Mutex::new(dead_tx));
    let monitor = DeadlineMonitor::builder(|_| {})
        .watch_planner(&name, Duration::from_millis(200))
        .on_planner_alive(move || {
            let _ = alive_tx.lock().unwrap().send(());
        })
        .on_planner_dead(move |why| {
            let _ = dead_tx.lock().unwrap().send(why);
        })
        .start()
        .unwrap();
    alive_rx.recv().unwrap();
    assert_eq!(monitor.planner_alive(), Some(true));
    server.stop_heartbeat();
    let why = dead_rx.recv().unwrap();
    assert!(matches!(why, PlannerGone::HeartbeatLost { silent_for } if silent_for >= Duration::from_millis(200)));
    assert_eq!(monitor.planner_alive(), Some(false));
    // A client also refuses to rely on a silent planner.
    let mut client = Client::builder().service(&name).heartbeat_timeout(Duration::from_millis(200)).open().unwrap();
    std::thread::sleep(Duration::from_millis(250));
    assert!(matches!(
        client.plan(&event_in(1_000)),
        Err(ClientError::ServiceGone { reason: PlannerGone::HeartbeatLost { .. }, .. })
    ));
    drop(monitor);
    server.join();
}

#[test]
fn graceful_shutdown_and_a_missing_planner_are_reported() {
    let name = unique_name("goodbye");
    let (dead_tx, dead_rx) = channel();
    let dead_tx = Mutex::new(dead_tx);
    let monitor = DeadlineMonitor::builder(|_| {})
        .watch_planner(&name, DEFAULT_HEARTBEAT_TIMEOUT)
        .on_planner_dead(move |why| {
            let _ = dead_tx.lock().unwrap().send(why);
        })
        .start()
        .unwrap();
    // Never there.
    assert!(matches!(dead_rx.recv().unwrap(), PlannerGone::NeverSeen { .. }));
    // Comes up, then shuts down gracefully: reported without waiting for the timeout.
    let server = TestServer::start(&name, Behaviour::Echo);
    wait_until("the monitor sees the planner", || monitor.planner_alive() == Some(true));
    server.join();
    assert_eq!(dead_rx.recv().unwrap(), PlannerGone::ShutDown);
}

#[test]
fn restarted_server_serves_old_clients() {
    let name = unique_name("restart");
    let first = TestServer::start(&name, Behaviour::Echo);
    let mut client = Client::builder().service(&name).open().unwrap();
    assert!(client.plan(&event_in(5_000)).unwrap().is_usable());
    first.join();
    let second = TestServer::start(&name, Behaviour::Echo);
    wait_until("the client sees the planner", || client.planner_alive());
    assert!(client.plan(&event_in(5_000)).unwrap().is_usable());
    assert_eq!(second.served(), 1);
}

#[test]
fn only_one_server_per_planner() {
    let name = unique_name("twice");
    let _first = TestServer::start(&name, Behaviour::Echo);
    let second = ServerEndpoint::builder().service(&name).max_clients(4).handle_termination_signals(false).open();
    assert!(matches!(second, Err(tandem_client::ServerError::AlreadyRunning { .. })), "{second:?}");
    // Asking for more clients than the live service was created with changes nothing: a
    // server is live, and that is what the refusal says.
    let bigger = ServerEndpoint::builder().service(&name).max_clients(16).handle_termination_signals(false).open();
    assert!(matches!(bigger, Err(tandem_client::ServerError::AlreadyRunning { .. })), "{bigger:?}");
}

/// The wake-up is targeted: answers to client A wake A's listener alone, and a bystander's
/// listener on the same `wake/client` service sees no event — until the goodbye, which reaches
/// every listener. No timing bound: the server answers requests in order, so when A's last
/// answer is back, the wake-ups of all earlier answers have been sent.
#[test]
fn a_response_wakes_only_the_client_that_asked() {
    use iceoryx2::prelude::*;
    let name = unique_name("targeted");
    let server = TestServer::start(&name, Behaviour::Echo);
    let names = tandem_client::ServiceNames::new(&name).unwrap();

    // Client B's listener, seen from outside: a raw listener on the clients' wake-up service.
    let node = NodeBuilder::new().signal_handling_mode(SignalHandlingMode::Disabled).create::<Ipc>().unwrap();
    let wake = node.service_builder(&names.client_wake).event().open().unwrap();
    let bystander = wake.listener_builder().create().unwrap();
    // And a real client B with nothing in flight.
    let mut b = Client::builder().service(&name).open().unwrap();

    let mut a = Client::builder().service(&name).open().unwrap();
    for _ in 0..10 {
        assert!(a.plan(&event_in(5_000)).unwrap().is_usable());
    }
    let mut seen = Vec::new();
    bystander.try_wait(|e| seen.push(e.id.as_value())).unwrap();
    assert!(seen.is_empty(), "client A's answers woke a bystander: events {seen:?}");
    assert!(b.poll().is_none());
    // B is served as well, and its answer does not wake the bystander either.
    assert!(b.plan(&event_in(5_000)).unwrap().is_usable());
    assert!(a.plan(&event_in(5_000)).unwrap().is_usable());
    bystander.try_wait(|e| seen.push(e.id.as_value())).unwrap();
    assert!(seen.is_empty(), "answers woke a bystander: events {seen:?}");
    assert_eq!(server.served(), 12);

    // The goodbye still reaches everyone.
    server.join();
    bystander.try_wait(|e| seen.push(e.id.as_value())).unwrap();
    assert!(!seen.is_empty(), "the shutdown goodbye did not reach the bystander");
    assert!(matches!(b.plan(&event_in(1_000)), Err(ClientError::ServiceGone { reason: PlannerGone::ShutDown, .. })));
}

/// A peer that bypasses `DeviationEvent` and writes garbage straight into shared memory.
#[test]
fn server_survives_garbage_and_vanishing_clients() {
    use iceoryx2::prelude::*;
    let name = unique_name("garbage");
    let server = TestServer::start(&name, Behaviour::Echo);
    let names = tandem_client::ServiceNames::new(&name).unwrap();

    let node = NodeBuilder::new().signal_handling_mode(SignalHandlingMode::Disabled).create::<Ipc>().unwrap();
    let service = node
        .service_builder(&names.plan)
        .request_response::<DeviationRequest, PlanResponse>()
        .request_user_header::<tandem_client::RequestHeader>()
        .open()
        .unwrap();
    let raw = service.client_builder().create().unwrap();
    let wake = node.service_builder(&names.server_wake).event().open().unwrap();
    let notifier = wake.notifier_builder().create().unwrap();

    let valid = event_in(5_000).to_request(RequestId(1), MonoTime::now());
    let mut garbage = Vec::new();
    for (i, mutate) in [
        (|r: &mut DeviationRequest| r.path_len = 10_000) as fn(&mut DeviationRequest),
        |r| r.path_len = 0,
        |r| r.theta0 = f64::NAN,
        |r| r.path[0][1] = f64::INFINITY,
        |r| r.planner = 200,
        |r| r.deadline_ns = 0,
    ]
    .into_iter()
    .enumerate()
    {
        let mut request = valid;
        request.request_id = 100 + i as u64;
        mutate(&mut request);
        garbage.push(request);
    }
    for chunk in garbage.chunks(4) {
        let pending: Vec<_> = chunk.iter().map(|r| raw.send_copy(*r).unwrap()).collect();
        notifier.notify().unwrap();
        for p in pending {
            let response = loop {
                if let Some(response) = p.receive().unwrap() {
                    break *response.payload();
                }
                std::thread::sleep(Duration::from_millis(1));
            };
            let plan = BackupPlan::try_from(&response).unwrap();
            assert_eq!(plan.status, PlanStatus::BadRequest);
            assert!(plan.reason.is_some());
        }
    }

    // A client that vanishes with a request in flight.
    let mut doomed = Client::builder().service(&name).open().unwrap();
    doomed.submit(&event_in(5_000)).unwrap();
    drop(doomed);

    // The server still serves well-behaved clients.
    let mut client = Client::builder().service(&name).open().unwrap();
    assert!(client.plan(&event_in(5_000)).unwrap().is_usable());
    // 6 garbage + 1 good; the vanished client's request may or may not have been read.
    assert!(server.served() >= 7);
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
