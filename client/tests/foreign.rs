//! A foreign process creates the planner's services first, with iceoryx2's default settings
//! (the idiom of iceoryx2's own examples: `service_builder(name).event().open_or_create()`):
//! the server adapts and serves; where a setting makes that impossible it refuses with a
//! message that names the service, the setting and how to clear it.

#![allow(clippy::unwrap_used, clippy::expect_used)] // test code: a failed unwrap is a failed test

use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;

use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::event::PortFactory as EventFactory;
use tandem_client::transport::Ipc;
use tandem_client::{
    Client, DeviationEvent, DeviationRequest, MonoTime, PlanResponse, RequestHeader, ServerEndpoint, ServerError,
    ServiceConflict, ServiceNames, TransportError,
};

fn unique_name(test: &str) -> String {
    static COUNTER: AtomicU64 = AtomicU64::new(0);
    format!("test/foreign-{test}-{}-{}", std::process::id(), COUNTER.fetch_add(1, Ordering::Relaxed))
}

fn foreign_node() -> Node<Ipc> {
    NodeBuilder::new().signal_handling_mode(SignalHandlingMode::Disabled).create::<Ipc>().unwrap()
}

/// The three event services, created the way iceoryx2's examples do: every setting default.
fn default_events(node: &Node<Ipc>, names: &ServiceNames) -> Vec<EventFactory<Ipc>> {
    [&names.server_wake, &names.client_wake, &names.heartbeat]
        .into_iter()
        .map(|name| node.service_builder(name).event().open_or_create().unwrap())
        .collect()
}

fn server(name: &str) -> Result<ServerEndpoint, ServerError> {
    ServerEndpoint::builder().service(name).handle_termination_signals(false).open()
}

fn event() -> DeviationEvent {
    DeviationEvent::new(0.5, vec![[0.0, 0.0], [2.0, 0.0]], MonoTime::after(Duration::from_secs(5))).unwrap()
}

/// One request through `server`, answered with `bad_request` (`unsupported`): enough to see
/// that requests reach the server, the client is woken, and the answer comes back.
fn round_trip(server: &ServerEndpoint, client: &mut Client) {
    let id = client.submit(&event()).unwrap();
    let mut requests = Vec::new();
    for _ in 0..200 {
        server.publish_heartbeat().unwrap();
        requests = server.wait_for_requests(Duration::from_millis(50)).unwrap();
        if !requests.is_empty() {
            break;
        }
    }
    assert!(!requests.is_empty(), "the request never reached the server");
    for request in requests {
        request.reject(tandem_client::ErrorReason::Unsupported).unwrap();
    }
    let answer = client.wait_for(id);
    assert!(matches!(answer, Err(tandem_client::ClientError::Rejected { .. })), "{answer:?}");
}

#[test]
fn services_created_first_with_default_settings_are_served() {
    let name = unique_name("defaults");
    let names = ServiceNames::new(&name).unwrap();
    let node = foreign_node();
    // The request-response service too: iceoryx2's defaults allow 2 servers and 4 requests
    // in flight per client, where Tandem creates 1 and 8.
    let _plan = node
        .service_builder(&names.plan)
        .request_response::<DeviationRequest, PlanResponse>()
        .request_user_header::<RequestHeader>()
        .open_or_create()
        .unwrap();
    let _events = default_events(&node, &names);

    let server = server(&name).expect("the server adapts to the existing services");
    let mut client = Client::builder().service(&name).open().unwrap();
    round_trip(&server, &mut client);
    // iceoryx2's default allows 2 servers: a second Tandem server is still refused.
    assert!(matches!(self::server(&name), Err(ServerError::AlreadyRunning { .. })));
}

#[test]
fn event_services_created_first_with_default_settings_are_served() {
    let name = unique_name("events");
    let names = ServiceNames::new(&name).unwrap();
    let node = foreign_node();
    let _events = default_events(&node, &names);
    let server = server(&name).expect("the server adapts to the existing services");
    let mut client = Client::builder().service(&name).open().unwrap();
    round_trip(&server, &mut client);
}

#[test]
fn a_service_deadline_set_by_a_foreign_creator_does_not_fail_notifications() {
    let name = unique_name("deadline");
    let names = ServiceNames::new(&name).unwrap();
    let node = foreign_node();
    let _events: Vec<_> = [&names.server_wake, &names.client_wake, &names.heartbeat]
        .into_iter()
        .map(|n| node.service_builder(n).event().deadline(Duration::from_nanos(1)).create().unwrap())
        .collect();
    let server = server(&name).unwrap();
    let mut client = Client::builder().service(&name).open().unwrap();
    std::thread::sleep(Duration::from_millis(2));
    round_trip(&server, &mut client);
}

fn conflict_of(result: Result<ServerEndpoint, ServerError>) -> ServiceConflict {
    match result {
        Err(ServerError::Transport(TransportError::Conflict(conflict))) => conflict,
        other => panic!("expected a conflict, got {other:?}"),
    }
}

#[test]
fn a_lifecycle_event_that_reuses_a_tandem_id_is_refused_with_the_setting_named() {
    let name = unique_name("dropped");
    let names = ServiceNames::new(&name).unwrap();
    let node = foreign_node();
    // A dropped notifier would send id 2, Tandem's goodbye: every client would think the
    // planner shut down.
    let _wake =
        node.service_builder(&names.client_wake).event().notifier_dropped_event(EventId::new(2)).create().unwrap();
    let conflict = conflict_of(server(&name));
    assert_eq!(conflict.service, names.client_wake.to_string());
    assert_eq!(conflict.setting, "notifier_dropped_event");
    assert_eq!(conflict.existing, "2");
    let message = conflict.to_string();
    for part in [names.client_wake.as_str(), "notifier_dropped_event", "iox2 service details", "stop the processes"] {
        assert!(message.contains(part), "{message:?} lacks {part:?}");
    }
    // A client is refused the same way.
    let client = Client::builder().service(&name).open();
    assert!(client.is_err());
}

#[test]
fn too_small_an_event_id_range_is_refused() {
    let name = unique_name("ids");
    let names = ServiceNames::new(&name).unwrap();
    let node = foreign_node();
    let _beat = node.service_builder(&names.heartbeat).event().event_id_max_value(1).create().unwrap();
    let conflict = conflict_of(server(&name));
    assert_eq!((conflict.setting, conflict.existing.as_str()), ("event_id_max_value", "1"));
}

#[test]
fn a_plan_service_with_other_types_is_refused_with_both_type_names() {
    let name = unique_name("types");
    let names = ServiceNames::new(&name).unwrap();
    let node = foreign_node();
    let _plan = node.service_builder(&names.plan).request_response::<u64, u64>().create().unwrap();
    let conflict = conflict_of(server(&name));
    assert_eq!(conflict.setting, "request/response types");
    assert!(conflict.existing.contains("u64"), "{conflict:?}");
    assert!(conflict.needed.contains("tandem::DeviationRequest.v1"), "{conflict:?}");
}

#[test]
fn a_plan_service_for_fewer_clients_is_served_up_to_its_limit() {
    let name = unique_name("few");
    let names = ServiceNames::new(&name).unwrap();
    let node = foreign_node();
    let _plan = node
        .service_builder(&names.plan)
        .request_response::<DeviationRequest, PlanResponse>()
        .request_user_header::<RequestHeader>()
        .max_clients(1)
        .max_active_requests_per_client(1)
        .create()
        .unwrap();
    let server = server(&name).unwrap();
    let mut first = Client::builder().service(&name).open().unwrap();
    round_trip(&server, &mut first);
    // The service allows one request in flight, and the client knows it.
    let _id = first.submit(&event()).unwrap();
    assert!(matches!(first.submit(&event()), Err(tandem_client::ClientError::TooManyInFlight { max: 1 })));
    // A second client finds it full, and is told which setting bounds it.
    match Client::builder().service(&name).open() {
        Err(tandem_client::ClientError::Transport(TransportError::Full { setting, limit, .. })) => {
            assert_eq!((setting, limit), ("max_clients", Some(1)));
        }
        other => panic!("expected a full service, got {other:?}"),
    }
}
