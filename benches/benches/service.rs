//! The service's hot paths: one IPC round trip (client ↔ server endpoint, echoing a fixed
//! plan) and one end-to-end request (a feasible deviation) through the real daemon, per planner.
//!
//! `cargo bench -p tandem-benches --bench service`

#![allow(clippy::expect_used)] // a benchmark without its setup has nothing to measure

use criterion::{Criterion, criterion_group, criterion_main};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};
use tandem::daemon::{DaemonOptions, serve};
use tandem_client::{BackupPlan, Client, DeviationEvent, MonoTime, PlanStatus, Planner, ServerEndpoint};
use tandem_core::cases::{SamplingOptions, sample_cases};
use tandem_core::collision::{CheckerOptions, CollisionChecker};
use tandem_core::prepared::{PrepareOptions, PreparedMap};
use tandem_core::system::SystemParams;

fn open_client(name: &str) -> Client {
    let give_up = Instant::now() + Duration::from_secs(10);
    loop {
        match Client::builder().service(name).open() {
            Ok(c) => return c,
            Err(_) if Instant::now() < give_up => std::thread::sleep(Duration::from_millis(20)),
            Err(e) => panic!("no service {name}: {e}"),
        }
    }
}

fn ipc_round_trip(c: &mut Criterion) {
    let name = format!("bench-ipc-{}", std::process::id());
    let stop = AtomicBool::new(false);
    let endpoint =
        ServerEndpoint::builder().service(name.clone()).handle_termination_signals(false).open().expect("server");
    let heartbeat = endpoint.heartbeat_publisher().expect("heartbeat");
    let mut plan = BackupPlan::without_path(PlanStatus::Ok, None);
    plan.planner = Some(Planner::Rrt);
    plan.waypoints = vec![(0.0, 0.0), (2.0, 0.1)];
    plan.robot_path = vec![[2.2, 0.0], [4.2, 0.2]];
    plan.theta_at_vertices = vec![0.0, 0.1];
    std::thread::scope(|scope| {
        let server = scope.spawn(|| {
            let mut last_beat = Instant::now();
            while !stop.load(Ordering::Relaxed) {
                if last_beat.elapsed() > Duration::from_millis(50) {
                    let _ = heartbeat.publish();
                    last_beat = Instant::now();
                }
                for request in endpoint.wait_for_requests(Duration::from_millis(20)).unwrap_or_default() {
                    let _ = request.respond_plan(&plan);
                }
            }
        });
        let mut client = open_client(&name);
        c.bench_function("ipc_round_trip", |b| {
            b.iter(|| {
                let event =
                    DeviationEvent::new(0.0, vec![[0.0, 0.0], [2.0, 0.0]], MonoTime::after(Duration::from_secs(1)))
                        .expect("event");
                client.plan(&event).expect("answer")
            })
        });
        stop.store(true, Ordering::Relaxed);
        let _ = server.join();
    });
}

fn end_to_end(c: &mut Criterion) {
    let map = tandem_core::map::generate::default_map();
    let checker = CollisionChecker::new(&map, &SystemParams::default(), &CheckerOptions::default()).expect("checker");
    // Feasible deviations only: an infeasible one spends its whole budget by design, which
    // would measure the budget, not the request.
    let lattice = tandem_core::planner::Lattice::new(&checker, Default::default());
    let cases: Vec<_> = sample_cases(&map, &checker, 200, 3, &SamplingOptions::default())
        .expect("cases")
        .into_iter()
        .filter(|c| c.deviation().is_some_and(|d| lattice.solve(&d).plan().is_some()))
        .collect();
    let name = format!("bench-e2e-{}", std::process::id());
    let stop = AtomicBool::new(false);
    let options = DaemonOptions { service: name.clone(), ..Default::default() };
    let prepared = PreparedMap::new(&checker, PrepareOptions::default());
    prepared.prepare_all();
    std::thread::scope(|scope| {
        let daemon = scope.spawn(|| serve(&checker, &prepared, None, &options, &stop));
        let mut client = open_client(&name);
        let mut group = c.benchmark_group("end_to_end_request");
        #[allow(clippy::single_element_loop)] // the guided planner joins once the daemon loads a model
        for (label, planner) in [("rrt", Planner::Rrt)] {
            let mut k = 0usize;
            group.bench_function(label, |b| {
                b.iter(|| {
                    k += 1;
                    let case = &cases[k % cases.len()];
                    let event = DeviationEvent::new(
                        case.theta0,
                        case.human_path.clone(),
                        MonoTime::after(Duration::from_millis(100)),
                    )
                    .expect("event")
                    .with_planner(planner)
                    .with_seed(k as u64);
                    client.plan(&event).expect("answer")
                })
            });
        }
        group.finish();
        stop.store(true, Ordering::Relaxed);
        let _ = daemon.join();
    });
}

criterion_group! {
    name = service;
    config = Criterion::default().sample_size(30).measurement_time(Duration::from_secs(3)).warm_up_time(Duration::from_secs(1));
    targets = ipc_round_trip, end_to_end
}
criterion_main!(service);
