//! `tandem serve` across processes: valid plans, bad requests, clients and the service
//! killed mid-request, a restart, and a short soak. Each test has its own service name.

#![allow(clippy::unwrap_used, clippy::expect_used)] // test code: a failed unwrap is a failed test

use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};
use tandem_client::{
    BackupPlan, Client, ClientError, DeadlineMonitor, DeviationEvent, DeviationRequest, ErrorReason, MonoTime,
    PlanStatus, RequestId, StopReason,
};
use tandem_core::cases::{SamplingOptions, sample_cases};
use tandem_core::collision::{CheckerOptions, CollisionChecker};
use tandem_core::planner::{Lattice, LatticeOptions, PlanOutcome, Search, Sweep, SweepOptions};
use tandem_core::prepared::PreparedMap;
use tandem_core::system::SystemParams;
use tandem_tests::reference::ReferenceChecker;

/// A `tandem serve` child process, killed when dropped.
struct Service {
    child: Child,
    name: String,
}

impl Service {
    fn start(name: &str, extra: &[&str]) -> Self {
        let child = Command::new(tandem_tests::tandem_binary())
            .args(["serve", "--service", name])
            .args(extra)
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        Self { child, name: name.into() }
    }

    fn client(&self) -> Client {
        let give_up = Instant::now() + Duration::from_secs(60);
        loop {
            match Client::builder().service(&self.name).open() {
                Ok(c) => return c,
                Err(e) if Instant::now() < give_up => {
                    let _ = e;
                    std::thread::sleep(Duration::from_millis(50));
                }
                Err(e) => panic!("service {} never came up: {e}", self.name),
            }
        }
    }

    fn kill9(&mut self) {
        let _ = Command::new("kill").args(["-9", &self.child.id().to_string()]).status();
        let _ = self.child.wait();
    }
}

impl Drop for Service {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn checker() -> (tandem_core::map::Map, CollisionChecker) {
    let map = tandem_core::map::generate::default_map();
    let checker = CollisionChecker::new(&map, &SystemParams::default(), &CheckerOptions::default()).unwrap();
    (map, checker)
}

fn event(case: &tandem_core::cases::SampledCase, deadline: Duration) -> DeviationEvent {
    DeviationEvent::new(case.theta0, case.human_path.clone(), MonoTime::after(deadline)).unwrap()
}

/// Plans the first time the service answers (it may still be starting its heartbeat).
fn plan_retrying(client: &mut Client, make: impl Fn() -> DeviationEvent) -> BackupPlan {
    let give_up = Instant::now() + Duration::from_secs(60);
    loop {
        match client.plan(&make()) {
            Ok(plan) => return plan,
            Err(e) if Instant::now() < give_up => {
                let _ = e;
                std::thread::sleep(Duration::from_millis(50));
            }
            Err(e) => panic!("no answer: {e}"),
        }
    }
}

fn assert_valid(map: &tandem_core::map::Map, case: &tandem_core::cases::SampledCase, plan: &BackupPlan) {
    let reference = ReferenceChecker::new(map, SystemParams::default());
    let waypoints: Vec<[f64; 2]> = plan.waypoints.iter().map(|&(s, t)| [s, t]).collect();
    reference
        .check_plan(case.theta0, &case.human_path, &waypoints)
        .unwrap_or_else(|v| panic!("invalid plan {v:?} for {case:?}"));
}

/// An `infeasible` answer names its proof and how far the system gets.
fn assert_proof_is_whole(plan: &BackupPlan) {
    if plan.status == PlanStatus::Infeasible {
        assert!(
            matches!(plan.reason, Some(ErrorReason::StartBlocked | ErrorReason::PathBlocked | ErrorReason::NoPassage)),
            "{plan:?}"
        );
        assert!(plan.reach_s.is_some_and(f64::is_finite), "{plan:?}");
    }
}

#[test]
fn a_client_gets_valid_plans_from_a_spawned_service() {
    let (map, checker) = checker();
    let service = Service::start(&tandem_tests::unique_service("valid"), &[]);
    let mut client = service.client();
    let cases = sample_cases(&map, &checker, 25, 9, &SamplingOptions::default()).unwrap();
    let mut ok = 0;
    for case in &cases {
        let plan = plan_retrying(&mut client, || event(case, Duration::from_millis(500)));
        assert!(matches!(plan.status, PlanStatus::Ok | PlanStatus::NoPlan | PlanStatus::Infeasible), "{plan:?}");
        assert_proof_is_whole(&plan);
        if plan.is_usable() {
            ok += 1;
            assert_valid(&map, case, &plan);
        }
    }
    assert!(ok > cases.len() / 2, "only {ok} of {} planned", cases.len());
}

#[test]
fn bad_requests_get_bad_request_and_the_service_keeps_serving() {
    let (map, checker) = checker();
    let service = Service::start(&tandem_tests::unique_service("bad"), &[]);
    let mut client = service.client();
    let case = &sample_cases(&map, &checker, 1, 4, &SamplingOptions::default()).unwrap()[0];
    let _ = plan_retrying(&mut client, || event(case, Duration::from_millis(500)));

    let good = event(case, Duration::from_secs(5)).to_request(RequestId(0), MonoTime::now());
    type Fault = (&'static str, fn(&mut DeviationRequest), ErrorReason);
    let faults: [Fault; 10] = [
        ("NaN θ0", |r| r.theta0 = f64::NAN, ErrorReason::NonFinite),
        ("infinite point", |r| r.path[1][0] = f64::INFINITY, ErrorReason::NonFinite),
        ("too many points", |r| r.path_len = 65, ErrorReason::PathTooLong),
        ("empty path", |r| r.path_len = 0, ErrorReason::EmptyPath),
        ("one point", |r| r.path_len = 1, ErrorReason::TooFewPoints),
        ("a point at (1e15, 1e15)", |r| r.path[1] = [1e15, 1e15], ErrorReason::OutOfRange),
        ("θ0 = 1e17", |r| r.theta0 = 1e17, ErrorReason::OutOfRange),
        ("a reserved byte set", |r| r.reserved[1] = 9, ErrorReason::ReservedNotZero),
        ("a 1 ns budget", |r| r.budget_ns = 1, ErrorReason::DeadlineTooShort),
        (
            "deadline in the past",
            |r| r.deadline_ns = MonoTime::now().as_nanos() - 1_000_000,
            ErrorReason::DeadlinePassed,
        ),
    ];
    for (what, fault, reason) in faults {
        let mut request = good;
        fault(&mut request);
        let id = client.submit_unchecked(request, MonoTime::after(Duration::from_secs(5))).unwrap();
        match client.wait_for(id) {
            Err(ClientError::Rejected { reason: got, .. }) => assert_eq!(got, Some(reason), "{what}"),
            other => panic!("{what}: expected bad_request, got {other:?}"),
        }
    }
    // A start in collision is a well-formed request with no possible plan.
    let blocked =
        DeviationEvent::new(0.0, vec![[0.2, 0.2], [1.2, 0.2]], MonoTime::after(Duration::from_secs(5))).unwrap();
    assert_eq!(client.plan(&blocked).unwrap().status, PlanStatus::Infeasible);
    // And the service still plans.
    assert!(matches!(
        client.plan(&event(case, Duration::from_secs(5))).unwrap().status,
        PlanStatus::Ok | PlanStatus::NoPlan
    ));
}

#[test]
fn a_client_killed_mid_request_leaves_the_service_serving_others() {
    let (map, checker) = checker();
    let service = Service::start(&tandem_tests::unique_service("client-kill"), &[]);
    let mut client = service.client();
    let case = &sample_cases(&map, &checker, 1, 5, &SamplingOptions::default()).unwrap()[0];
    let _ = plan_retrying(&mut client, || event(case, Duration::from_millis(500)));
    // A second client process, busy sending requests, killed with SIGKILL.
    for _ in 0..2 {
        let mut victim = Command::new(tandem_tests::tandem_binary())
            .args([
                "load",
                "--service",
                &service.name,
                "--clients",
                "2",
                "--rate",
                "200",
                "--seconds",
                "30",
                "--deadline-ms",
                "50",
            ])
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        std::thread::sleep(Duration::from_millis(700));
        let _ = Command::new("kill").args(["-9", &victim.id().to_string()]).status();
        let _ = victim.wait();
        for _ in 0..5 {
            let plan = client.plan(&event(case, Duration::from_secs(2))).unwrap();
            assert!(matches!(plan.status, PlanStatus::Ok | PlanStatus::NoPlan));
        }
    }
}

/// Deviations the sweep can decide neither way and the lattice finds no plan for: the
/// service then runs plain RRT on them, which (uncapped) stays busy until their deadline, in
/// flight for long enough to kill the service under them. (The sweep answers every other
/// deviation within milliseconds.)
fn slow_cases(
    map: &tandem_core::map::Map,
    checker: &CollisionChecker,
    n: usize,
) -> Vec<tandem_core::cases::SampledCase> {
    let lattice = Lattice::new(checker, LatticeOptions::default());
    let prepared = PreparedMap::new(checker, Default::default());
    let mut sweep = Sweep::new(checker, &prepared, SweepOptions::default()).unwrap();
    sample_cases(map, checker, 2000, 21, &SamplingOptions::default())
        .unwrap()
        .into_iter()
        .filter(|c| {
            let d = c.deviation().unwrap();
            matches!(sweep.solve(&d, &Search::within(Duration::from_secs(10))).outcome, PlanOutcome::NoPlan { .. })
                && lattice.solve(&d).plan().is_none()
        })
        .take(n)
        .collect()
}

#[test]
fn killing_the_service_fires_every_monitor_once_and_a_restart_serves_the_same_clients() {
    let (map, checker) = checker();
    let slow = slow_cases(&map, &checker, 3);
    assert_eq!(slow.len(), 3, "the built-in map has deviations that neither the sweep nor the lattice decides");
    let name = tandem_tests::unique_service("kill");
    // No budget cap: the infeasible deviations then stay in flight until their deadlines.
    let mut service = Service::start(&name, &["--max-budget-ms", "0"]);
    let mut client = service.client();
    let _ = plan_retrying(&mut client, || event(&slow[0], Duration::from_millis(300)));

    let (tx, stops) = mpsc::channel();
    let monitor = DeadlineMonitor::builder(move |reason: StopReason| {
        let _ = tx.send((reason, MonoTime::now()));
    })
    .start()
    .unwrap();
    let mut deadlines = Vec::new();
    for (i, case) in slow.iter().enumerate() {
        let e = event(case, Duration::from_millis(1500 + 200 * i as u64));
        let id = client.submit(&e).unwrap();
        monitor.watch_event(id, &e).unwrap();
        deadlines.push((id, e.deadline()));
    }
    std::thread::sleep(Duration::from_millis(200));
    service.kill9();
    // Every in-flight deviation is stopped exactly once, at (not before) its deadline.
    let mut fired = Vec::new();
    while fired.len() < deadlines.len() {
        let (reason, at) = stops.recv_timeout(Duration::from_secs(30)).expect("the monitor fires");
        fired.push((reason.request_id(), at));
        if let StopReason::DeadlineMissed { deadline, fired_at, .. } = reason {
            assert!(fired_at >= deadline);
            assert!(fired_at.saturating_duration_since(deadline) < Duration::from_secs(1), "fired late");
        }
    }
    for (id, deadline) in &deadlines {
        let (_, at) = fired.iter().find(|(f, _)| f == id).expect("fired for every request");
        assert!(*at >= *deadline);
    }
    assert!(stops.recv_timeout(Duration::from_millis(500)).is_err(), "fired more than once");
    // The client's own requests end too (dead service or timeout), not hang.
    while client.in_flight() > 0 {
        if let Some((_, result)) = client.poll_timeout(Duration::from_secs(5)) {
            assert!(
                matches!(result, Err(ClientError::ServiceGone { .. } | ClientError::TimedOut { .. })),
                "{result:?}"
            );
        }
    }

    // A restarted service serves the same client, with no manual cleanup.
    let restarted = Service::start(&name, &[]);
    let feasible = &sample_cases(&map, &checker, 1, 8, &SamplingOptions::default()).unwrap()[0];
    let plan = plan_retrying(&mut client, || event(feasible, Duration::from_millis(500)));
    assert!(matches!(plan.status, PlanStatus::Ok | PlanStatus::NoPlan | PlanStatus::Infeasible));
    assert_proof_is_whole(&plan);
    drop(restarted);
}

#[test]
fn a_short_soak_loses_no_response_and_leaves_no_deadline_unanswered() {
    let (map, checker) = checker();
    let cases = sample_cases(&map, &checker, 60, 13, &SamplingOptions::default()).unwrap();
    let service = Service::start(&tandem_tests::unique_service("soak"), &["--max-budget-ms", "20"]);
    let _warm = plan_retrying(&mut service.client(), || event(&cases[0], Duration::from_millis(500)));
    let (stop_tx, stops) = mpsc::channel();
    let results: Vec<(usize, usize, usize)> = std::thread::scope(|scope| {
        let handles: Vec<_> = (0..3)
            .map(|c| {
                let (service, cases, map) = (&service, &cases, &map);
                let stop_tx = stop_tx.clone();
                scope.spawn(move || {
                    // One monitor per client: request ids are per client.
                    let monitor = DeadlineMonitor::builder(move |reason: StopReason| {
                        let _ = stop_tx.send(reason);
                    })
                    .start()
                    .unwrap();
                    let mut client = service.client();
                    let (mut answered, mut usable) = (0, 0);
                    let sent = 80;
                    for k in 0..sent {
                        let case = &cases[(c * 17 + k) % cases.len()];
                        let e = event(case, Duration::from_millis(300));
                        let id = client.submit(&e).unwrap();
                        monitor.watch_event(id, &e).unwrap();
                        let plan = client.wait_for(id).expect("answered before the deadline");
                        answered += 1;
                        if matches!(monitor.plan_arrived(id, &plan), tandem_client::PlanVerdict::Accepted) {
                            usable += 1;
                            assert_valid(map, case, &plan);
                        }
                        std::thread::sleep(Duration::from_millis(5));
                    }
                    (sent, answered, usable)
                })
            })
            .collect();
        handles.into_iter().map(|h| h.join().unwrap()).collect()
    });
    for (sent, answered, usable) in &results {
        assert_eq!(sent, answered, "lost responses");
        assert!(*usable > 0);
    }
    // Stops only for deviations answered without a usable plan (no_plan), never for a
    // deadline that passed unanswered.
    drop(stop_tx);
    for reason in stops.try_iter() {
        assert!(matches!(reason, StopReason::NoValidPlan { .. }), "{reason:?}");
    }
}

/// Guided requests are planned with the shipped GuidanceNet (inference timed); with
/// `--no-model` the same request is answered by plain RRT, marked `fallback`.
#[test]
fn guided_requests_use_guidancenet_and_fall_back_without_a_model() {
    use tandem_client::Planner;
    let (map, checker) = checker();
    let cases = sample_cases(&map, &checker, 8, 21, &SamplingOptions::default()).unwrap();
    // No planning cap and a 2 s deadline: the outcome must not depend on the machine's load.
    let guided =
        |case: &tandem_core::cases::SampledCase| event(case, Duration::from_secs(2)).with_planner(Planner::Guided);
    let with_model = Service::start(&tandem_tests::unique_service("guided"), &["--max-budget-ms", "0"]);
    let mut client = with_model.client();
    let mut ok = 0;
    for case in &cases {
        let plan = plan_retrying(&mut client, || guided(case));
        if plan.status == PlanStatus::Ok {
            ok += 1;
            assert_eq!(plan.planner, Some(Planner::Guided));
            assert!(plan.stats.inference_ms > 0.0 && plan.stats.inference_ms <= plan.stats.time_ms);
            assert_valid(&map, case, &plan);
        } else if plan.status == PlanStatus::Fallback {
            // The guided planner found none in time; the sweep's plan answers.
            assert_eq!(plan.planner, Some(Planner::Sweep), "{plan:?}");
            assert_valid(&map, case, &plan);
        } else {
            assert!(matches!(plan.status, PlanStatus::NoPlan | PlanStatus::Infeasible), "{plan:?}");
            assert_proof_is_whole(&plan);
        }
    }
    assert!(ok > cases.len() / 2, "only {ok} of {} planned", cases.len());
    drop(client);
    drop(with_model);
    let without = Service::start(&tandem_tests::unique_service("nomodel"), &["--no-model", "--max-budget-ms", "0"]);
    let mut client = without.client();
    let plan = plan_retrying(&mut client, || guided(&cases[0]));
    if plan.is_usable() {
        assert_eq!(plan.status, PlanStatus::Fallback);
        assert_eq!(plan.planner, Some(Planner::Rrt));
        assert_valid(&map, &cases[0], &plan);
    }
}

/// A foreign process that created all four services first with iceoryx2's default settings
/// (as iceoryx2's own examples do, `open_or_create()` with nothing set) neither stops
/// `tandem serve` nor breaks it: it starts, and a client gets valid plans.
#[test]
fn tandem_serve_starts_and_serves_when_a_foreign_process_created_its_services_first() {
    use iceoryx2::prelude::{NodeBuilder, SignalHandlingMode};
    let (map, checker) = checker();
    let name = tandem_tests::unique_service("foreign");
    let names = tandem_client::ServiceNames::new(&name).unwrap();
    let node = NodeBuilder::new()
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<tandem_client::transport::Ipc>()
        .unwrap();
    let _plan = node
        .service_builder(&names.plan)
        .request_response::<DeviationRequest, tandem_client::PlanResponse>()
        .request_user_header::<tandem_client::RequestHeader>()
        .open_or_create()
        .unwrap();
    let _events: Vec<_> = [&names.server_wake, &names.client_wake, &names.heartbeat]
        .into_iter()
        .map(|n| node.service_builder(n).event().open_or_create().unwrap())
        .collect();
    let mut service = Service::start(&name, &[]);
    let mut client = service.client();
    let cases = sample_cases(&map, &checker, 5, 3, &SamplingOptions::default()).unwrap();
    let mut usable = 0;
    for case in &cases {
        let plan = plan_retrying(&mut client, || event(case, Duration::from_millis(500)));
        assert_proof_is_whole(&plan);
        if plan.is_usable() {
            usable += 1;
            assert_valid(&map, case, &plan);
        }
    }
    assert!(usable > 0, "no plan from a service whose services a foreign process created");
    assert!(service.child.try_wait().unwrap().is_none(), "tandem serve exited");
}

/// Where iceoryx2 makes serving impossible (here: a foreign creator made iceoryx2 send
/// Tandem's goodbye id whenever a notifier is dropped), `tandem serve` refuses with a message
/// that names the service, the setting and how to clear it.
#[test]
fn tandem_serve_refuses_a_conflicting_service_with_a_message_that_says_what_to_do() {
    use iceoryx2::prelude::{EventId, NodeBuilder, SignalHandlingMode};
    let name = tandem_tests::unique_service("conflict");
    let names = tandem_client::ServiceNames::new(&name).unwrap();
    let node = NodeBuilder::new()
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<tandem_client::transport::Ipc>()
        .unwrap();
    let _beat = node.service_builder(&names.heartbeat).event().notifier_dead_event(EventId::new(1)).create().unwrap();
    let out = Command::new(tandem_tests::tandem_binary()).args(["serve", "--service", &name]).output().unwrap();
    assert_eq!(out.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&out.stderr);
    for part in [names.heartbeat.as_str(), "notifier_dead_event = 1", "iox2 service details", "dead-node cleanup"] {
        assert!(stderr.contains(part), "stderr lacks {part:?}: {stderr}");
    }
}
