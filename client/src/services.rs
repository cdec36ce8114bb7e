//! Opening a planner's iceoryx2 services, whoever created them first.
//!
//! iceoryx2 fixes a service's settings when it is created and, when a peer opens it, checks
//! every setting that peer set explicitly: `max_notifiers(32)` on open means "at least 32". A
//! foreign process that created `wake/server` first with iceoryx2's defaults (16 notifiers, the
//! idiom of iceoryx2's own examples: `service_builder(name).event().open_or_create()`) would so
//! lock out a Tandem peer that asks for 32. So every Tandem side here opens with **no**
//! settings, then checks only what Tandem really depends on, and creates a service with
//! Tandem's settings only where none exists:
//!
//! - event services ([`check_event`]): Tandem sends event ids up to
//!   `event::MONITOR_STOP` (so `event_id_max_value` must reach it), and iceoryx2's own
//!   notifier lifecycle events must not reuse Tandem's ids (a dropped notifier's event would
//!   read as a goodbye, a dead one's as a heartbeat). Capacity is not judged up front: a port
//!   that finds the service full fails with [`TransportError::Full`]. A service `deadline` is
//!   tolerated (its missed-deadline report on notify is not a failure: the notification was
//!   delivered).
//! - the request-response service (`open_plan_service`): iceoryx2 always checks the payload
//!   and header types (they are the protocol); everything else is adapted to.
//!
//! Where a setting conflicts, [`ServiceConflict`] names the service, the setting, both values,
//! and how to clear it: a live service never changes its settings.

use core::time::Duration;

use iceoryx2::prelude::*;
use iceoryx2::service::builder::event::{EventCreateError, EventOpenError};
use iceoryx2::service::builder::request_response::{RequestResponseCreateError, RequestResponseOpenError};
use iceoryx2::service::port_factory::event::PortFactory as EventFactory;
use iceoryx2::service::port_factory::request_response::PortFactory as RequestResponseFactory;
use iceoryx2::service::static_config::event::StaticConfig as EventConfig;

use crate::transport::{Ipc, MAX_IN_FLIGHT_PER_CLIENT, TransportError, event};
use crate::wire::{DeviationRequest, PlanResponse, RequestHeader};

/// The request-response service of one planner, as both sides open it.
pub(crate) type PlanFactory = RequestResponseFactory<Ipc, DeviationRequest, RequestHeader, PlanResponse, ()>;

/// How long opening keeps retrying while another process creates or removes the service.
const SETTLE_TIMEOUT: Duration = Duration::from_secs(2);
const SETTLE_STEP: Duration = Duration::from_millis(5);

/// How to clear a conflict; shared by every message that names one.
pub const HOW_TO_CLEAR: &str = "iceoryx2 never changes the settings of a service that a live process holds: \
stop the processes that hold it (`iox2 service details <service>` lists its nodes and their pids), then \
start again. Services left behind by processes that died are removed by `tandem serve` itself when it \
starts (iceoryx2's dead-node cleanup, `Node::try_cleanup_dead_nodes`) and recreated with Tandem's settings";

/// A service exists with a setting Tandem cannot work with.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("service `{service}` exists with {setting} = {existing}, but Tandem needs {needed}. {HOW_TO_CLEAR}")]
pub struct ServiceConflict {
    /// The iceoryx2 service name.
    pub service: String,
    /// The iceoryx2 setting, as iceoryx2's builder names it.
    pub setting: &'static str,
    /// What the existing service has.
    pub existing: String,
    /// What Tandem needs.
    pub needed: String,
}

/// What Tandem needs of an existing event service (see the [module docs](self)).
///
/// # Errors
/// The first conflicting setting.
pub fn check_event(service: &str, config: &EventConfig) -> Result<(), ServiceConflict> {
    let conflict = |setting, existing: String, needed: String| ServiceConflict {
        service: service.to_owned(),
        setting,
        existing,
        needed,
    };
    if config.event_id_max_value() < event::MONITOR_STOP {
        return Err(conflict(
            "event_id_max_value",
            config.event_id_max_value().to_string(),
            format!("at least {}", event::MONITOR_STOP),
        ));
    }
    let own = [event::SIGNAL, event::SHUTDOWN, event::MONITOR_STOP];
    for (setting, id) in [
        ("notifier_created_event", config.notifier_created_event()),
        ("notifier_dropped_event", config.notifier_dropped_event()),
        ("notifier_dead_event", config.notifier_dead_event()),
    ] {
        if let Some(id) = id.filter(|id| own.contains(&id.as_value())) {
            return Err(conflict(
                setting,
                id.as_value().to_string(),
                format!("none or an id other than {own:?} (Tandem's own event ids)"),
            ));
        }
    }
    Ok(())
}

/// Opens the event service `name` as it exists (checked by [`check_event`]), or creates it
/// with Tandem's settings.
pub(crate) fn open_event_service(node: &Node<Ipc>, name: &ServiceName) -> Result<EventFactory<Ipc>, TransportError> {
    let service_error = |source: String| TransportError::Service { service: name.to_string(), source: source.into() };
    settle(name, || match node.service_builder(name).event().open() {
        Ok(factory) => {
            check_event(name.as_str(), factory.static_config()).map_err(TransportError::Conflict)?;
            Ok(Some(factory))
        }
        Err(EventOpenError::DoesNotExist) => {
            match node
                .service_builder(name)
                .event()
                .max_listeners(event::MAX_PORTS)
                .max_notifiers(event::MAX_PORTS)
                .max_nodes(event::MAX_NODES)
                .event_id_max_value(event::MAX)
                .notifier_dead_event(EventId::new(event::PEER_DEAD))
                .create()
            {
                Ok(factory) => Ok(Some(factory)),
                Err(EventCreateError::AlreadyExists | EventCreateError::IsBeingCreatedByAnotherInstance) => Ok(None),
                Err(e) => Err(service_error(format!("{e:?}"))),
            }
        }
        Err(EventOpenError::IsMarkedForDestruction | EventOpenError::HangsInCreation) => Ok(None),
        Err(EventOpenError::ExceedsMaxNumberOfNodes) => {
            Err(TransportError::Full { service: name.to_string(), setting: "max_nodes", limit: None })
        }
        Err(e) => Err(service_error(format!("{e:?}"))),
    })
}

/// Opens the planner's request-response service as it exists, or (`create`: the server)
/// creates it with Tandem's settings; a client (`create == false`) gets `Ok(None)` when it
/// does not exist.
pub(crate) fn open_plan_service(
    node: &Node<Ipc>,
    name: &ServiceName,
    create: Option<PlanSettings>,
) -> Result<Option<PlanFactory>, TransportError> {
    let service_error = |source: String| TransportError::Service { service: name.to_string(), source: source.into() };
    let builder = || {
        node.service_builder(name)
            .request_response::<DeviationRequest, PlanResponse>()
            .request_user_header::<RequestHeader>()
    };
    settle(name, || match builder().open() {
        Ok(factory) => Ok(Some(Some(factory))),
        Err(RequestResponseOpenError::DoesNotExist) => {
            let Some(settings) = create else { return Ok(Some(None)) };
            match builder()
                .max_servers(1)
                .max_clients(settings.max_clients)
                .max_nodes(settings.max_clients.saturating_add(4))
                .max_active_requests_per_client(MAX_IN_FLIGHT_PER_CLIENT)
                .max_response_buffer_size(2)
                .create()
            {
                Ok(factory) => Ok(Some(Some(factory))),
                Err(
                    RequestResponseCreateError::AlreadyExists
                    | RequestResponseCreateError::IsBeingCreatedByAnotherInstance
                    | RequestResponseCreateError::HangsInCreation,
                ) => Ok(None),
                Err(e) => Err(service_error(format!("{e:?}"))),
            }
        }
        Err(RequestResponseOpenError::IsMarkedForDestruction | RequestResponseOpenError::HangsInCreation) => Ok(None),
        Err(RequestResponseOpenError::IncompatibleRequestOrResponseType) => {
            Err(TransportError::Conflict(type_conflict(node, name)))
        }
        Err(RequestResponseOpenError::ExceedsMaxNumberOfNodes) => {
            Err(TransportError::Full { service: name.to_string(), setting: "max_nodes", limit: None })
        }
        Err(e) => Err(service_error(format!("{e:?}"))),
    })
}

/// The settings a server creates the request-response service with.
#[derive(Debug, Clone, Copy)]
pub(crate) struct PlanSettings {
    pub(crate) max_clients: usize,
}

/// What the existing request-response service carries instead of Tandem's types.
fn type_conflict(node: &Node<Ipc>, name: &ServiceName) -> ServiceConflict {
    let needed = format!(
        "request {} / user header {} / response {}",
        type_text::<DeviationRequest>(),
        type_text::<RequestHeader>(),
        type_text::<PlanResponse>()
    );
    let existing = match Ipc::details(name, node.config(), MessagingPattern::RequestResponse) {
        Ok(Some(details)) => {
            let rr = details.static_details.request_response();
            let (request, response) = (rr.request_message_type_details(), rr.response_message_type_details());
            let text = |t: &iceoryx2::service::static_config::message_type_details::TypeDetail| {
                format!("`{}` ({} B, align {})", t.type_name(), t.size(), t.alignment())
            };
            format!(
                "request {} / user header {} / response {}",
                text(&request.payload),
                text(&request.user_header),
                text(&response.payload)
            )
        }
        _ => "other types".to_owned(),
    };
    ServiceConflict { service: name.to_string(), setting: "request/response types", existing, needed }
}

fn type_text<T: crate::wire::WireType>() -> String {
    format!("`{}` ({} B, align {})", T::TYPE_NAME, core::mem::size_of::<T>(), core::mem::align_of::<T>())
}

/// Repeats `attempt` while it answers `Ok(None)` (the service is being created or removed by
/// another process), for at most [`SETTLE_TIMEOUT`].
fn settle<T>(
    name: &ServiceName,
    mut attempt: impl FnMut() -> Result<Option<T>, TransportError>,
) -> Result<T, TransportError> {
    let give_up = std::time::Instant::now() + SETTLE_TIMEOUT;
    loop {
        if let Some(done) = attempt()? {
            return Ok(done);
        }
        if std::time::Instant::now() >= give_up {
            return Err(TransportError::Service {
                service: name.to_string(),
                source: format!(
                    "it is being created and removed by another process for over {SETTLE_TIMEOUT:?}; try again"
                )
                .into(),
            });
        }
        std::thread::sleep(SETTLE_STEP);
    }
}
