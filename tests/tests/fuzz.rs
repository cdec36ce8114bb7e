//! Fuzzing the request path: structure-aware corruptions (`tandem::fuzz`) and random payloads
//! through the server's decoder and planner in-process, and a bounded run of `tandem fuzz`
//! through a real `tandem serve`. No panic, no hang, a typed answer every time; every usable
//! plan passes the reference checker.

#![allow(clippy::unwrap_used, clippy::expect_used)] // test code: a failed unwrap is a failed test

use proptest::prelude::*;
use std::process::{Command, Stdio};
use std::sync::OnceLock;
use std::time::Duration;
use tandem::daemon::{DaemonOptions, Planners, plan_event};
use tandem::fuzz::Mutator;
use tandem_client::{
    BackupPlan, DeviationEvent, DeviationRequest, ErrorReason, MonoTime, PlanResponse, PlanStatus, RequestId,
};
use tandem_core::cases::{SampledCase, SamplingOptions, sample_cases};
use tandem_core::collision::{CheckerOptions, CollisionChecker};
use tandem_core::map::Map;
use tandem_core::prepared::{PrepareOptions, PreparedMap};
use tandem_core::system::SystemParams;
use tandem_tests::reference::ReferenceChecker;

struct World {
    map: Map,
    checker: CollisionChecker,
    cases: Vec<SampledCase>,
}

fn world() -> &'static World {
    static WORLD: OnceLock<World> = OnceLock::new();
    WORLD.get_or_init(|| {
        let map = tandem_core::map::generate::default_map();
        let checker = CollisionChecker::new(&map, &SystemParams::default(), &CheckerOptions::default()).unwrap();
        let cases = sample_cases(&map, &checker, 30, 5, &SamplingOptions::default()).unwrap();
        World { map, checker, cases }
    })
}

fn valid_request(case: &SampledCase, now: MonoTime) -> DeviationRequest {
    DeviationEvent::new(case.theta0, case.human_path.clone(), now.saturating_add(Duration::from_millis(200)))
        .unwrap()
        .to_request(RequestId(1), now)
}

/// What the server's decoder makes of `raw`: an event that round-trips, or a refusal whose
/// reason is in the vocabulary.
fn decode_is_typed(raw: &DeviationRequest) -> Option<DeviationEvent> {
    match DeviationEvent::try_from(raw) {
        Ok(event) => {
            let again = DeviationEvent::try_from(&event.to_request(RequestId(raw.request_id), MonoTime::now()));
            assert_eq!(again.as_ref(), Ok(&event), "an accepted request does not round-trip: {raw:?}");
            Some(event)
        }
        Err(e) => {
            let reason = e.reason();
            assert_eq!(ErrorReason::from_code(reason.code()), Ok(reason), "{e}");
            assert_ne!(reason, ErrorReason::Internal, "a request's fault reported as internal: {e}");
            None
        }
    }
}

/// A planned answer is wire-able, reads back as itself, is consistent, and — if usable — valid.
fn answer_is_typed_and_valid(event: &DeviationEvent, plan: &BackupPlan) {
    let wire =
        PlanResponse::from_plan(RequestId(1), plan).unwrap_or_else(|e| panic!("unsendable answer {e}: {plan:?}"));
    BackupPlan::try_from(&wire).unwrap_or_else(|e| panic!("answer does not read back: {e}"));
    match plan.status {
        PlanStatus::BadRequest => assert!(plan.reason.is_some(), "{plan:?}"),
        PlanStatus::Infeasible => assert!(
            matches!(plan.reason, Some(ErrorReason::StartBlocked | ErrorReason::PathBlocked | ErrorReason::NoPassage)),
            "{plan:?}"
        ),
        _ => {}
    }
    assert_ne!(plan.reason, Some(ErrorReason::Internal), "{plan:?}");
    if plan.is_usable() {
        let path: Vec<[f64; 2]> = event.human_path().iter().map(|p| [p.x, p.y]).collect();
        let waypoints: Vec<[f64; 2]> = plan.waypoints.iter().map(|&(s, t)| [s, t]).collect();
        ReferenceChecker::new(&world().map, SystemParams::default())
            .check_plan(event.theta0(), &path, &waypoints)
            .unwrap_or_else(|v| panic!("invalid plan {v:?} for {event:?}"));
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 256, ..ProptestConfig::default() })]

    /// One field corrupted at a time, or random bits: the decoder always gives a typed answer.
    #[test]
    fn the_decoder_types_every_payload(seed in any::<u64>(), case in 0usize..30) {
        let now = MonoTime::now();
        let valid = valid_request(&world().cases[case % world().cases.len()], now);
        let mut mutator = Mutator::new(seed);
        for _ in 0..64 {
            let (raw, _) = mutator.next(&valid, now);
            decode_is_typed(&raw);
        }
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 48, ..ProptestConfig::default() })]

    /// The whole path the daemon runs (decode, deadline policy, sweep and RRT, wire form):
    /// a typed answer for every payload, and only valid plans.
    #[test]
    fn the_request_path_answers_every_payload(seed in any::<u64>(), case in 0usize..30) {
        static PREPARED: OnceLock<PreparedMap> = OnceLock::new();
        let w = world();
        let prepared = PREPARED.get_or_init(|| {
            let p = PreparedMap::new(&w.checker, PrepareOptions::default());
            p.prepare_all();
            p
        });
        let options = DaemonOptions::default();
        let mut planners = Planners::new(&w.checker, prepared, None, &options).unwrap();
        let mut mutator = Mutator::new(seed);
        for _ in 0..16 {
            let now = MonoTime::now();
            let valid = valid_request(&w.cases[case % w.cases.len()], now);
            let (raw, _) = mutator.next(&valid, now);
            if let Some(event) = decode_is_typed(&raw) {
                let plan = plan_event(&mut planners, &options, &event, MonoTime::now());
                answer_is_typed_and_valid(&event, &plan);
            }
        }
    }
}

/// Corner values that the random draws may miss, each alone in an otherwise valid request.
#[test]
fn every_hostile_value_in_every_field_gets_a_typed_answer() {
    let w = world();
    let now = MonoTime::now();
    let valid = valid_request(&w.cases[0], now);
    let mut requests = Vec::new();
    for &v in &tandem::fuzz::HOSTILE_F64 {
        let mut r = valid;
        r.theta0 = v;
        requests.push(r);
        for i in [0, 1, 63] {
            for axis in 0..2 {
                let mut r = valid;
                r.path[i][axis] = v;
                requests.push(r);
            }
        }
    }
    for len in [0, 1, 2, 63, 64, 65, u32::MAX] {
        requests.push(DeviationRequest { path_len: len, ..valid });
    }
    for code in 0..=u8::MAX {
        requests.push(DeviationRequest { planner: code, ..valid });
        requests.push(DeviationRequest { reserved: [code, 0, 0], ..valid });
    }
    for t in [0, 1, now.as_nanos() - 1, now.as_nanos() + 1, u64::MAX] {
        requests.push(DeviationRequest { deadline_ns: t, ..valid });
        requests.push(DeviationRequest { budget_ns: t, ..valid });
        requests.push(DeviationRequest { sent_at_ns: t, ..valid });
    }
    requests.push(DeviationRequest::ZEROED);
    let prepared = PreparedMap::new(&w.checker, PrepareOptions::default());
    let options = DaemonOptions::default();
    let mut planners = Planners::new(&w.checker, &prepared, None, &options).unwrap();
    for raw in &requests {
        if let Some(event) = decode_is_typed(raw) {
            let plan = plan_event(&mut planners, &options, &event, MonoTime::now());
            answer_is_typed_and_valid(&event, &plan);
        }
    }
}

/// A bounded `tandem fuzz` run through a real `tandem serve`: every request answered with a
/// typed answer, none lost, no panic caught, the service alive with its memory reported, and
/// every usable plan valid by the reference checker.
#[test]
fn tandem_fuzz_through_a_real_service_loses_nothing() {
    let name = tandem_tests::unique_service("fuzz");
    let mut serve = Command::new(tandem_tests::tandem_binary())
        .args(["serve", "--service", &name])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let dir = tempfile::tempdir().unwrap();
    let plans = dir.path().join("plans.json");
    let pid = serve.id().to_string();
    let out = Command::new(tandem_tests::tandem_binary())
        .args(["fuzz", "--service", &name, "--requests", "2000", "--seed", "11", "--pid", &pid])
        .arg("--plans-out")
        .arg(&plans)
        .stderr(Stdio::null())
        .output()
        .unwrap();
    let _ = serve.kill();
    let _ = serve.wait();
    let stdout = String::from_utf8_lossy(&out.stdout);
    let summary: serde_json::Value = serde_json::from_str(&stdout).unwrap_or_else(|e| panic!("{e}: {stdout}"));
    assert!(out.status.success(), "{summary:#}");
    assert_eq!(summary["requests"], 2000, "{summary:#}");
    assert_eq!(summary["answered"], 2000, "{summary:#}");
    for zero in ["lost", "untyped", "panics", "inconsistent"] {
        assert_eq!(summary[zero], 0, "{zero}: {summary:#}");
    }
    assert_eq!(summary["service_alive_after"], true);
    assert!(summary["service_rss_kb_after"].as_u64().is_some(), "{summary:#}");
    let records: Vec<tandem_core::record::PlanRecord> =
        serde_json::from_str(&std::fs::read_to_string(&plans).unwrap()).unwrap();
    assert!(!records.is_empty(), "no usable plan among the valid requests");
    let reference = ReferenceChecker::new(&world().map, SystemParams::default());
    for r in &records {
        reference.check_plan(r.theta0, &r.human_path, &r.waypoints).unwrap_or_else(|v| panic!("{v:?}: {r:?}"));
    }
}
