//! The iceoryx2 plumbing shared by both sides, and the server end the daemon uses.
//!
//! # Services
//!
//! A planner called `<name>` is four iceoryx2 services ([`ServiceNames`]):
//!
//! | service | pattern | who notifies / sends | who waits |
//! |---|---|---|---|
//! | `tandem/<name>/plan` | request-response [`DeviationRequest`] (user header [`RequestHeader`]) → [`PlanResponse`] | clients | the server |
//! | `tandem/<name>/wake/server` | event | clients, after each request | the server |
//! | `tandem/<name>/wake/client` | event | the server: after each response to the one client that asked, on shutdown to all | clients |
//! | `tandem/<name>/heartbeat` | event | the server, every [`DEFAULT_HEARTBEAT_PERIOD`] | clients, monitors |
//!
//! # Wake-ups
//!
//! iceoryx2 servers and clients cannot be waited on, and nothing in Tandem may spin (busy
//! polling collapses when both cores of the robot computer are busy). So every send is
//! followed by a notification on an event service beside it, and the other side blocks in
//! `Listener::timed_wait`. The order "drain, wait, drain" makes this race-free: an event sent
//! before the wait makes the wait return at once.
//!
//! The client wake-up is targeted, as in iceoryx2's `request_response_with_events` example:
//! every client has its own listener on `wake/client` and writes that listener's id into each
//! request's user header ([`RequestHeader::wake_listener`]); after sending the response the
//! server notifies that one listener (`Notifier::for_each_listener` and its single-listener
//! `Monofier`). Other clients sleep on. The goodbye of a graceful shutdown is still a broadcast
//! on `wake/client` (and on `heartbeat`), so every client learns it at once.
//!
//! # Liveness
//!
//! A process killed with `kill -9` is not noticed by its peers until some node runs dead-node
//! cleanup, and a client waiting on a dead server sees nothing. So:
//! - the **client's deadline** is the only safe bound, and every wait here is bounded by it;
//! - the server publishes a **heartbeat** ([`ServerEndpoint::publish_heartbeat`], or a
//!   [`HeartbeatPublisher`] in a timer thread, every [`DEFAULT_HEARTBEAT_PERIOD`]); clients and
//!   the [`DeadlineMonitor`](crate::DeadlineMonitor) call a planner gone
//!   ([`PlannerGone`](crate::PlannerGone)) after [`DEFAULT_HEARTBEAT_TIMEOUT`] of silence, and
//!   the server says goodbye on a graceful shutdown. The monitor sleeps on the heartbeat with
//!   an iceoryx2 `WaitSet` deadline (`WaitSet::attach_deadline`), which wakes it when a beat is
//!   overdue; a client reads the heartbeat without waiting, whenever it sends or checks;
//! - the server runs **dead-node cleanup** when it starts (so a restarted daemon takes over the
//!   shared memory of the one that crashed, and serves the clients that are still open, without
//!   anyone removing files by hand) and then every [`DEFAULT_CLEANUP_INTERVAL`] (so clients
//!   that died mid-request free their slots).

use core::time::Duration;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Instant;

use iceoryx2::active_request::ActiveRequest;
use iceoryx2::port::listener::{Listener, ListenerCreateError, ListenerWaitError};
use iceoryx2::port::notifier::{Notifier, NotifierCreateError, NotifierNotifyError};
use iceoryx2::port::server::Server;
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::event::PortFactory as EventFactory;
use iceoryx2::service::port_factory::server::ServerCreateError;
use tracing::{debug, info, warn};

use crate::clock::MonoTime;
use crate::services::{PlanSettings, ServiceConflict, open_event_service, open_plan_service};
use crate::wire::{
    BackupPlan, DeviationEvent, DeviationRequest, ErrorReason, PlanResponse, RequestHeader, RequestId, WireError,
};

/// The iceoryx2 service flavour used throughout: inter-process, with thread-safe ports so that
/// a [`crate::Client`], a [`ServerEndpoint`] or an [`IncomingRequest`] can move between threads.
pub type Ipc = ipc_threadsafe::Service;

/// How often the daemon publishes its heartbeat (`tandem serve` beats every 50 ms).
pub const DEFAULT_HEARTBEAT_PERIOD: Duration = Duration::from_millis(50);
/// How long clients and monitors wait for a heartbeat before they call the planner gone
/// (ten periods: a daemon that misses a few beats under load is not called dead).
pub const DEFAULT_HEARTBEAT_TIMEOUT: Duration = Duration::from_millis(500);
/// How often the server removes the resources of dead peers.
pub const DEFAULT_CLEANUP_INTERVAL: Duration = Duration::from_secs(1);
/// Default most clients per planner.
pub const DEFAULT_MAX_CLIENTS: usize = 8;
/// Most requests one client may have in flight at once.
pub const MAX_IN_FLIGHT_PER_CLIENT: usize = 8;

/// Event ids. Every event service is built by [`event_service`] with the same settings, so
/// either side may create it.
pub(crate) mod event {
    /// wake/server: a request was sent. wake/client: a response to this client was sent.
    /// heartbeat: a beat.
    pub(crate) const SIGNAL: usize = 1;
    /// wake/client, heartbeat: the server is shutting down gracefully (sent to every listener).
    pub(crate) const SHUTDOWN: usize = 2;
    /// heartbeat: a monitor wakes its own watcher thread, and no other listener, to stop it.
    pub(crate) const MONITOR_STOP: usize = 3;
    /// Sent by iceoryx2 when a dead node's notifier is cleaned up: a hint to look again.
    pub(crate) const PEER_DEAD: usize = 4;
    pub(crate) const MAX: usize = 7;
    pub(crate) const MAX_PORTS: usize = 32;
    pub(crate) const MAX_NODES: usize = 64;
}

type BoxError = Box<dyn std::error::Error + Send + Sync + 'static>;

/// A failure of the iceoryx2 plumbing.
#[derive(Debug, thiserror::Error)]
pub enum TransportError {
    /// The planner name cannot form iceoryx2 service names.
    #[error("`{name}` is not a valid planner name: {reason}")]
    InvalidName {
        /// The name given.
        name: String,
        /// What is wrong with it.
        reason: String,
    },
    /// The iceoryx2 node could not be created.
    #[error("cannot create the iceoryx2 node: {0}")]
    Node(#[source] BoxError),
    /// A service could not be opened or created.
    #[error("cannot open service `{service}`: {source}")]
    Service {
        /// The iceoryx2 service name.
        service: String,
        /// iceoryx2's error.
        #[source]
        source: BoxError,
    },
    /// A service exists with settings Tandem cannot work with (created first by another
    /// process); the message says how to clear it.
    #[error(transparent)]
    Conflict(#[from] ServiceConflict),
    /// A service has no room for one more port or node of this kind.
    #[error(
        "service `{service}` is full: all {} its `{setting}` allows are in use; stop idle peers, or stop every process of this planner so that `tandem serve` recreates the service with Tandem's settings",
        limit.map_or_else(|| "that".to_owned(), |n| n.to_string())
    )]
    Full {
        /// The iceoryx2 service name.
        service: String,
        /// The iceoryx2 setting that bounds it (`max_listeners`, `max_clients`, ...).
        setting: &'static str,
        /// The bound, where known.
        limit: Option<usize>,
    },
    /// A port could not be created.
    #[error("cannot create the {port} on `{service}`: {source}")]
    Port {
        /// Which port.
        port: &'static str,
        /// The iceoryx2 service name.
        service: String,
        /// iceoryx2's error.
        #[source]
        source: BoxError,
    },
    /// Sending, receiving, waiting or notifying failed.
    #[error("{op} on `{service}` failed: {source}")]
    Io {
        /// What was being done.
        op: &'static str,
        /// The iceoryx2 service name.
        service: String,
        /// iceoryx2's error.
        #[source]
        source: BoxError,
    },
}

impl TransportError {
    pub(crate) fn io(op: &'static str, service: &ServiceName, source: impl Into<BoxError>) -> Self {
        Self::Io { op, service: service.to_string(), source: source.into() }
    }

    pub(crate) fn port(port: &'static str, service: &ServiceName, source: impl Into<BoxError>) -> Self {
        Self::Port { port, service: service.to_string(), source: source.into() }
    }
}

/// The four iceoryx2 service names of one planner (see the [module docs](self)).
#[derive(Debug, Clone)]
pub struct ServiceNames {
    name: String,
    /// `tandem/<name>/plan`, request-response.
    pub plan: ServiceName,
    /// `tandem/<name>/wake/server`, event.
    pub server_wake: ServiceName,
    /// `tandem/<name>/wake/client`, event: one listener per client, woken alone for its own
    /// responses (see the [module docs](self)).
    pub client_wake: ServiceName,
    /// `tandem/<name>/heartbeat`, event.
    pub heartbeat: ServiceName,
}

impl ServiceNames {
    /// The names for the planner called `name` (letters, digits, `_`, `-`, `.`, and `/` between
    /// segments).
    ///
    /// # Errors
    /// [`TransportError::InvalidName`] for an empty name, other characters, or one too long for
    /// iceoryx2.
    pub fn new(name: &str) -> Result<Self, TransportError> {
        let invalid = |reason: &str| TransportError::InvalidName { name: name.to_owned(), reason: reason.to_owned() };
        if name.is_empty() {
            return Err(invalid("it is empty"));
        }
        if name.starts_with('/') || name.ends_with('/') || name.contains("//") {
            return Err(invalid("`/` may only separate non-empty segments"));
        }
        if let Some(c) = name.chars().find(|c| !(c.is_ascii_alphanumeric() || "_-./".contains(*c))) {
            return Err(invalid(&format!("character {c:?} is not allowed (use letters, digits, `_`, `-`, `.`, `/`)")));
        }
        let make =
            |suffix: &str| ServiceName::new(&format!("tandem/{name}/{suffix}")).map_err(|e| invalid(&format!("{e:?}")));
        Ok(Self {
            name: name.to_owned(),
            plan: make("plan")?,
            server_wake: make("wake/server")?,
            client_wake: make("wake/client")?,
            heartbeat: make("heartbeat")?,
        })
    }

    /// The planner's name, as given.
    #[must_use]
    pub fn name(&self) -> &str {
        &self.name
    }
}

pub(crate) fn create_node(role: &str, handle_signals: bool) -> Result<Node<Ipc>, TransportError> {
    let name = NodeName::new(role).map_err(|e| TransportError::Node(format!("node name {role:?}: {e:?}").into()))?;
    let mode =
        if handle_signals { SignalHandlingMode::HandleTerminationRequests } else { SignalHandlingMode::Disabled };
    NodeBuilder::new()
        .name(&name)
        .signal_handling_mode(mode)
        .create::<Ipc>()
        .map_err(|e| TransportError::Node(e.into()))
}

/// Opens an event service as it exists, or creates it with Tandem's settings
/// ([`services`](crate::services)).
pub(crate) fn event_service(node: &Node<Ipc>, name: &ServiceName) -> Result<EventFactory<Ipc>, TransportError> {
    open_event_service(node, name)
}

pub(crate) fn listener(factory: &EventFactory<Ipc>, name: &ServiceName) -> Result<Listener<Ipc>, TransportError> {
    factory.listener_builder().create().map_err(|e| match e {
        ListenerCreateError::ExceedsMaxSupportedListeners => TransportError::Full {
            service: name.to_string(),
            setting: "max_listeners",
            limit: Some(factory.static_config().max_listeners()),
        },
        e => TransportError::port("listener", name, e),
    })
}

pub(crate) fn notifier(factory: &EventFactory<Ipc>, name: &ServiceName) -> Result<Notifier<Ipc>, TransportError> {
    factory.notifier_builder().default_event_id(EventId::new(event::SIGNAL)).create().map_err(|e| match e {
        NotifierCreateError::ExceedsMaxSupportedNotifiers => TransportError::Full {
            service: name.to_string(),
            setting: "max_notifiers",
            limit: Some(factory.static_config().max_notifiers()),
        },
        e => TransportError::port("notifier", name, e),
    })
}

/// A notification's outcome: a service created by another process with a `deadline` reports
/// a missed one after delivering the notification, which is no failure for Tandem.
fn delivered(result: Result<(), NotifierNotifyError>) -> Result<(), NotifierNotifyError> {
    match result {
        Err(NotifierNotifyError::MissedDeadline) => Ok(()),
        other => other,
    }
}

pub(crate) fn notify(notifier: &Notifier<Ipc>, id: usize, name: &ServiceName) -> Result<(), TransportError> {
    delivered(notifier.notify_with_custom_event_id(EventId::new(id)).map(|_| ()))
        .map_err(|e| TransportError::io("notify", name, e))
}

/// Wakes only the listener with id `listener` (a `UniqueListenerId` value) on `notifier`'s
/// service, with event `id`, the way iceoryx2's `request_response_with_events` example does.
/// Returns `false` when no such listener is connected (it is gone: nothing to wake).
pub(crate) fn notify_listener(
    notifier: &Notifier<Ipc>,
    listener: u128,
    id: usize,
    name: &ServiceName,
) -> Result<bool, TransportError> {
    let mut result = Ok(false);
    notifier.for_each_listener(|monofier, details| {
        if details.listener_id.value() != listener {
            return CallbackProgression::Continue;
        }
        result = delivered(monofier.notify_with_custom_event_id(EventId::new(id)))
            .map(|()| true)
            .map_err(|e| TransportError::io("notify a listener", name, e));
        CallbackProgression::Stop
    });
    result
}

/// Waits on `listener` for at most `timeout` and returns the ids it saw (deduplicated, small).
pub(crate) fn wait_events(
    listener: &Listener<Ipc>,
    timeout: Duration,
    name: &ServiceName,
) -> Result<EventSet, TransportError> {
    let mut seen = EventSet::default();
    let result = if timeout.is_zero() {
        listener.try_wait(|a| seen.insert(a.id.as_value()))
    } else {
        listener.timed_wait(|a| seen.insert(a.id.as_value()), timeout)
    };
    match result {
        Ok(_) | Err(ListenerWaitError::InterruptSignal) => Ok(seen),
        Err(e) => Err(TransportError::io("wait", name, e)),
    }
}

/// The set of event ids one wait returned.
#[derive(Debug, Default, Clone, Copy)]
pub(crate) struct EventSet(u32);

impl EventSet {
    pub(crate) fn insert(&mut self, id: usize) {
        if id < 32 {
            self.0 |= 1 << id;
        }
    }

    pub(crate) fn contains(self, id: usize) -> bool {
        id < 32 && self.0 & (1 << id) != 0
    }
}

/// Removes the resources of dead nodes; returns how many were removed.
pub(crate) fn cleanup_dead_nodes(node: &Node<Ipc>) -> u64 {
    let state = node.try_cleanup_dead_nodes();
    if state.cleanups > 0 {
        info!(cleanups = state.cleanups, "removed the shared-memory resources of dead iceoryx2 nodes");
    }
    if state.failed_cleanups > 0 {
        debug!(failed = state.failed_cleanups, "some dead iceoryx2 nodes could not be cleaned up");
    }
    state.cleanups
}

/// What can go wrong on the server side.
#[derive(Debug, thiserror::Error)]
pub enum ServerError {
    /// The iceoryx2 plumbing failed.
    #[error(transparent)]
    Transport(#[from] TransportError),
    /// Another live server already serves this planner name.
    #[error("another Tandem server already serves `{service}`; stop it or choose another name")]
    AlreadyRunning {
        /// The planner name.
        service: String,
    },
    /// SIGINT or SIGTERM arrived: call [`ServerEndpoint::shutdown`] and exit.
    #[error("termination requested (SIGINT/SIGTERM); shut the endpoint down")]
    TerminationRequested,
    /// The plan does not fit on the wire (a `bad_request`/`internal` answer was sent instead).
    #[error("the plan cannot be sent: {0}")]
    Wire(#[from] WireError),
}

/// Builds a [`ServerEndpoint`]: `ServerEndpoint::builder().service("tandem").max_clients(4).open()?`.
#[derive(Debug, Clone)]
pub struct ServerEndpointBuilder {
    service: String,
    max_clients: usize,
    handle_signals: bool,
    cleanup_interval: Duration,
}

impl ServerEndpointBuilder {
    /// Serve the planner called `name` (default `"tandem"`).
    #[must_use]
    pub fn service(mut self, name: impl Into<String>) -> Self {
        self.service = name.into();
        self
    }

    /// Accept at most `n` clients (default [`DEFAULT_MAX_CLIENTS`]). Fixed when the service is
    /// first created: a server that finds it created (by an earlier server, or a foreign
    /// process) with room for fewer serves as many as it allows, and warns.
    #[must_use]
    pub fn max_clients(mut self, n: usize) -> Self {
        self.max_clients = n.max(1);
        self
    }

    /// Whether the endpoint installs SIGINT/SIGTERM handlers and reports them as
    /// [`ServerError::TerminationRequested`] (default `true`: a daemon must release its shared
    /// memory on exit), from then on, whatever signals follow. Turn it off in tests and in
    /// processes that handle signals themselves.
    #[must_use]
    pub fn handle_termination_signals(mut self, on: bool) -> Self {
        self.handle_signals = on;
        self
    }

    /// How often dead peers are cleaned up, from [`ServerEndpoint::publish_heartbeat`]
    /// (default [`DEFAULT_CLEANUP_INTERVAL`]).
    #[must_use]
    pub fn dead_node_cleanup_interval(mut self, every: Duration) -> Self {
        self.cleanup_interval = every;
        self
    }

    /// Cleans up dead nodes, then opens (or creates) the planner's services and its ports.
    ///
    /// # Errors
    /// [`ServerError::AlreadyRunning`] when a live server holds the service;
    /// [`ServerError::Transport`] for anything iceoryx2 refuses.
    pub fn open(self) -> Result<ServerEndpoint, ServerError> {
        let names = ServiceNames::new(&self.service)?;
        let node = create_node("tandem-server", self.handle_signals)?;
        // A daemon that crashed left its node behind; take its resources over before opening.
        cleanup_dead_nodes(&node);
        let termination = if self.handle_signals {
            // The first check installs iceoryx2's handlers (once a process); ours go on top
            // and chain to them.
            let _ = node.wait(Duration::ZERO);
            Some(TerminationFlag::register()?)
        } else {
            None
        };

        let settings = PlanSettings { max_clients: self.max_clients };
        let plan = open_plan_service(&node, &names.plan, Some(settings))?
            .ok_or_else(|| TransportError::Service { service: names.plan.to_string(), source: "vanished".into() })?;
        // The service may have been created by another process, with iceoryx2's defaults
        // (up to 2 servers): a live server is seen by count, not by a refused port.
        let already_running = || ServerError::AlreadyRunning { service: names.name().to_owned() };
        if plan.dynamic_config().number_of_servers() > 0 {
            return Err(already_running());
        }
        let server = match plan.server_builder().backpressure_strategy(BackpressureStrategy::DiscardData).create() {
            Ok(server) => server,
            Err(ServerCreateError::ExceedsMaxSupportedServers) => return Err(already_running()),
            Err(e) => return Err(TransportError::port("server", &names.plan, e).into()),
        };
        if plan.dynamic_config().number_of_servers() > 1 {
            // Two servers started at once: both give way rather than share the clients.
            return Err(already_running());
        }
        let limits = plan.static_config();
        if limits.max_clients() < self.max_clients {
            warn!(
                service = %names.plan,
                max_clients = limits.max_clients(),
                asked = self.max_clients,
                "the plan service was created by another process with fewer clients than asked; serving at most its {}",
                limits.max_clients()
            );
        }

        let server_wake = event_service(&node, &names.server_wake)?;
        let client_wake = event_service(&node, &names.client_wake)?;
        let heartbeat = event_service(&node, &names.heartbeat)?;
        for (name, setting, have) in [
            (&names.server_wake, "max_notifiers", server_wake.static_config().max_notifiers()),
            (&names.client_wake, "max_listeners", client_wake.static_config().max_listeners()),
            (&names.heartbeat, "max_listeners", heartbeat.static_config().max_listeners()),
        ] {
            // One port per client on each (the server's own are of the other kind).
            if have < self.max_clients {
                warn!(
                    service = %name,
                    setting,
                    have,
                    asked = self.max_clients,
                    "created by another process with room for fewer clients than asked; more clients than it allows are refused"
                );
            }
        }
        let request_listener = listener(&server_wake, &names.server_wake)?;
        let response_notifier = Arc::new(notifier(&client_wake, &names.client_wake)?);
        let heartbeat_notifier = notifier(&heartbeat, &names.heartbeat)?;
        info!(service = names.name(), max_clients = self.max_clients, "Tandem server endpoint open");

        Ok(ServerEndpoint {
            server,
            request_listener,
            response_notifier,
            heartbeat_notifier,
            heartbeat,
            names,
            termination,
            cleanup_interval: self.cleanup_interval,
            last_cleanup: Mutex::new(Instant::now()),
            node,
        })
    }
}

type PlanServer = Server<Ipc, DeviationRequest, RequestHeader, PlanResponse, ()>;
type PlanActiveRequest = ActiveRequest<Ipc, DeviationRequest, RequestHeader, PlanResponse, ()>;

/// The planner daemon's end of the IPC.
///
/// ```no_run
/// # fn main() -> Result<(), tandem_client::ServerError> {
/// use std::time::Duration;
/// use tandem_client::{ServerEndpoint, ServerError};
/// let server = ServerEndpoint::builder().service("tandem").max_clients(4).open()?;
/// loop {
///     let requests = match server.wait_for_requests(Duration::from_millis(100)) {
///         Ok(requests) => requests,
///         Err(ServerError::TerminationRequested) => break,
///         Err(e) => return Err(e),
///     };
///     for request in requests {
///         match request.event() {
///             Ok(event) => { /* plan, then */ let _ = request.respond_plan(&plan(&event)); }
///             Err(bad) => { let _ = request.reject(bad.reason()); }
///         }
///     }
///     server.publish_heartbeat()?;
/// }
/// server.shutdown();
/// # Ok(()) }
/// # fn plan(_: &tandem_client::DeviationEvent) -> tandem_client::BackupPlan { unimplemented!() }
/// ```
#[derive(Debug)]
pub struct ServerEndpoint {
    // Ports first: fields drop in order, and ports go before the node.
    server: PlanServer,
    request_listener: Listener<Ipc>,
    response_notifier: Arc<Notifier<Ipc>>,
    heartbeat_notifier: Notifier<Ipc>,
    heartbeat: EventFactory<Ipc>,
    names: ServiceNames,
    /// Set by SIGINT/SIGTERM; `None` with signal handling off.
    termination: Option<TerminationFlag>,
    cleanup_interval: Duration,
    last_cleanup: Mutex<Instant>,
    node: Node<Ipc>,
}

/// A flag that SIGINT and SIGTERM set and nothing clears. iceoryx2 alone keeps only the last
/// of the dozen signals it catches (SIGCONT and SIGURG among them), and reading it clears it:
/// the SIGCONT that systemd and timeout(1) send right after SIGTERM erased the SIGTERM, and
/// the daemon served on (3 of 12 `timeout 8 tandem serve` runs).
#[derive(Debug)]
struct TerminationFlag {
    raised: Arc<AtomicBool>,
    registrations: Vec<signal_hook::SigId>,
}

impl TerminationFlag {
    fn register() -> Result<Self, TransportError> {
        let raised = Arc::new(AtomicBool::new(false));
        let mut registrations = Vec::new();
        for signal in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
            let id = signal_hook::flag::register(signal, Arc::clone(&raised))
                .map_err(|e| TransportError::Node(format!("install the handler of signal {signal}: {e}").into()))?;
            registrations.push(id);
        }
        Ok(Self { raised, registrations })
    }

    fn raised(&self) -> bool {
        self.raised.load(Ordering::Relaxed)
    }
}

impl Drop for TerminationFlag {
    fn drop(&mut self) {
        for id in self.registrations.drain(..) {
            signal_hook::low_level::unregister(id);
        }
    }
}

impl ServerEndpoint {
    /// A builder for the planner called `"tandem"` with [`DEFAULT_MAX_CLIENTS`].
    #[must_use]
    pub fn builder() -> ServerEndpointBuilder {
        ServerEndpointBuilder {
            service: "tandem".to_owned(),
            max_clients: DEFAULT_MAX_CLIENTS,
            handle_signals: true,
            cleanup_interval: DEFAULT_CLEANUP_INTERVAL,
        }
    }

    /// The service names served.
    #[must_use]
    pub fn names(&self) -> &ServiceNames {
        &self.names
    }

    /// Blocks (without spinning) until at least one request is there or `timeout` has passed,
    /// and returns every request that is there (possibly none).
    ///
    /// # Errors
    /// [`ServerError::TerminationRequested`] after SIGINT/SIGTERM (when signal handling is on);
    /// [`ServerError::Transport`] when iceoryx2 fails.
    pub fn wait_for_requests(&self, timeout: Duration) -> Result<Vec<IncomingRequest>, ServerError> {
        self.check_termination()?;
        let mut requests = self.drain()?;
        if requests.is_empty() {
            wait_events(&self.request_listener, timeout, &self.names.server_wake)?;
            self.check_termination()?;
            requests = self.drain()?;
        }
        Ok(requests)
    }

    fn drain(&self) -> Result<Vec<IncomingRequest>, ServerError> {
        let mut out = Vec::new();
        loop {
            match self.server.receive() {
                Ok(Some(active)) => out.push(IncomingRequest {
                    received_at: MonoTime::now(),
                    active,
                    notifier: Arc::clone(&self.response_notifier),
                    service: self.names.client_wake,
                }),
                Ok(None) => return Ok(out),
                Err(e) if out.is_empty() => {
                    return Err(TransportError::io("receive", &self.names.plan, e).into());
                }
                Err(e) => {
                    // Deliver what was read; the error will show again on the next call.
                    warn!(error = %e, "receiving requests failed after {} requests", out.len());
                    return Ok(out);
                }
            }
        }
    }

    /// Whether SIGINT/SIGTERM arrived (always `false` when signal handling is off).
    #[must_use]
    pub fn termination_requested(&self) -> bool {
        self.termination.as_ref().is_some_and(TerminationFlag::raised)
    }

    fn check_termination(&self) -> Result<(), ServerError> {
        if self.termination_requested() {
            return Err(ServerError::TerminationRequested);
        }
        Ok(())
    }

    /// Tells clients and monitors that the planner is alive; call it every
    /// [`DEFAULT_HEARTBEAT_PERIOD`] (or use [`ServerEndpoint::heartbeat_publisher`]). Every
    /// cleanup interval it also removes dead peers.
    ///
    /// # Errors
    /// [`ServerError::Transport`] when the notification fails.
    pub fn publish_heartbeat(&self) -> Result<(), ServerError> {
        notify(&self.heartbeat_notifier, event::SIGNAL, &self.names.heartbeat)?;
        let due = {
            let mut last = self.last_cleanup.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
            let due = last.elapsed() >= self.cleanup_interval;
            if due {
                *last = Instant::now();
            }
            due
        };
        if due {
            self.cleanup_dead_peers();
        }
        Ok(())
    }

    /// A heartbeat sender with its own port, to move into a timer thread so that heartbeats
    /// keep coming while the main thread plans.
    ///
    /// # Errors
    /// [`ServerError::Transport`] when the port cannot be created.
    pub fn heartbeat_publisher(&self) -> Result<HeartbeatPublisher, ServerError> {
        Ok(HeartbeatPublisher {
            notifier: notifier(&self.heartbeat, &self.names.heartbeat)?,
            service: self.names.heartbeat,
        })
    }

    /// Removes the shared-memory resources of dead nodes (clients that crashed, an earlier
    /// daemon); returns how many nodes were removed.
    pub fn cleanup_dead_peers(&self) -> u64 {
        cleanup_dead_nodes(&self.node)
    }

    /// Says goodbye to clients and monitors and releases the shared memory. Dropping the
    /// endpoint does the same.
    pub fn shutdown(self) {
        drop(self);
    }
}

impl Drop for ServerEndpoint {
    fn drop(&mut self) {
        // Best effort: clients then see ServiceGone at once instead of at their deadline.
        let _ = notify(&self.heartbeat_notifier, event::SHUTDOWN, &self.names.heartbeat);
        // A broadcast: every client's listener gets the goodbye.
        let _ = notify(&self.response_notifier, event::SHUTDOWN, &self.names.client_wake);
        info!(service = self.names.name(), "Tandem server endpoint shut down");
    }
}

/// Sends heartbeats from any thread; see [`ServerEndpoint::heartbeat_publisher`].
#[derive(Debug)]
pub struct HeartbeatPublisher {
    notifier: Notifier<Ipc>,
    service: ServiceName,
}

impl HeartbeatPublisher {
    /// Sends one heartbeat.
    ///
    /// # Errors
    /// [`ServerError::Transport`] when the notification fails.
    pub fn publish(&self) -> Result<(), ServerError> {
        Ok(notify(&self.notifier, event::SIGNAL, &self.service)?)
    }
}

/// One request read by the server, to be answered once with [`IncomingRequest::respond`],
/// [`IncomingRequest::respond_plan`] or [`IncomingRequest::reject`]. Dropping it unanswered
/// leaves the client to its deadline.
#[derive(Debug)]
pub struct IncomingRequest {
    active: PlanActiveRequest,
    received_at: MonoTime,
    notifier: Arc<Notifier<Ipc>>,
    service: ServiceName,
}

impl IncomingRequest {
    /// The raw payload, as the client wrote it (unvalidated).
    #[must_use]
    pub fn raw(&self) -> &DeviationRequest {
        self.active.payload()
    }

    /// The client's id of this request.
    #[must_use]
    pub fn request_id(&self) -> RequestId {
        RequestId(self.raw().request_id)
    }

    /// When the server read it.
    #[must_use]
    pub fn received_at(&self) -> MonoTime {
        self.received_at
    }

    /// The deadline the client asked for (unvalidated: 0 when missing).
    #[must_use]
    pub fn deadline(&self) -> MonoTime {
        MonoTime::from_nanos(self.raw().deadline_ns)
    }

    /// The validated deviation event.
    ///
    /// # Errors
    /// The [`WireError`] that makes it invalid; answer with
    /// `request.reject(error.reason())`.
    pub fn event(&self) -> Result<DeviationEvent, WireError> {
        DeviationEvent::try_from(self.raw())
    }

    /// Whether the client still waits for the answer (it may have timed out, or died).
    #[must_use]
    pub fn client_waiting(&self) -> bool {
        self.active.is_connected()
    }

    /// Sends `response` (its request id and time stamps are filled in here) and wakes the
    /// client that sent the request, and no other.
    ///
    /// # Errors
    /// [`ServerError::Transport`] when iceoryx2 cannot send (e.g. the client is gone).
    pub fn respond(self, response: &PlanResponse) -> Result<(), ServerError> {
        let mut out = *response;
        out.request_id = self.raw().request_id;
        out.received_at_ns = self.received_at.as_nanos();
        let loan = self.active.loan_uninit().map_err(|e| TransportError::io("loan a response", &self.service, e))?;
        out.sent_at_ns = MonoTime::now().as_nanos();
        loan.write_payload(out).send().map_err(|e| TransportError::io("send a response", &self.service, e))?;
        let listener = self.active.user_header().wake_listener;
        if !notify_listener(&self.notifier, listener, event::SIGNAL, &self.service)? {
            debug!(request_id = out.request_id, "the client's wake-up listener is gone; answer sent, nobody woken");
        }
        Ok(())
    }

    /// Sends `plan`. A plan that does not fit on the wire is answered with `bad_request`
    /// (reason `internal`) and reported as [`ServerError::Wire`].
    ///
    /// # Errors
    /// [`ServerError::Wire`] or [`ServerError::Transport`].
    pub fn respond_plan(self, plan: &BackupPlan) -> Result<(), ServerError> {
        match PlanResponse::from_plan(self.request_id(), plan) {
            Ok(response) => self.respond(&response),
            Err(e) => {
                let id = self.request_id();
                self.respond(&PlanResponse::rejected(id, ErrorReason::Internal))?;
                Err(e.into())
            }
        }
    }

    /// Answers `bad_request` with `reason`.
    ///
    /// # Errors
    /// [`ServerError::Transport`] when iceoryx2 cannot send.
    pub fn reject(self, reason: ErrorReason) -> Result<(), ServerError> {
        let id = self.request_id();
        self.respond(&PlanResponse::rejected(id, reason))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn assert_send<T: Send>() {}
    fn assert_sync<T: Sync>() {}

    #[test]
    fn endpoint_types_can_move_between_threads() {
        assert_send::<ServerEndpoint>();
        assert_send::<IncomingRequest>();
        assert_send::<HeartbeatPublisher>();
        assert_sync::<ServerEndpoint>();
    }

    #[test]
    fn service_names_follow_the_scheme() {
        let names = ServiceNames::new("lab/robot-1").unwrap();
        assert_eq!(names.plan.as_str(), "tandem/lab/robot-1/plan");
        assert_eq!(names.server_wake.as_str(), "tandem/lab/robot-1/wake/server");
        assert_eq!(names.client_wake.as_str(), "tandem/lab/robot-1/wake/client");
        assert_eq!(names.heartbeat.as_str(), "tandem/lab/robot-1/heartbeat");
    }

    #[test]
    fn bad_service_names_are_refused() {
        for bad in ["", "/x", "x/", "a//b", "sp ace", "ümlaut", &"x".repeat(300)] {
            assert!(matches!(ServiceNames::new(bad), Err(TransportError::InvalidName { .. })), "{bad:?}");
        }
    }
}
