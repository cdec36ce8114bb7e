//! The robot's end: send a deviation, get a backup plan back before the deadline.

use core::time::Duration;

use iceoryx2::pending_response::PendingResponse;
use iceoryx2::port::client::{Client as IoxClient, RequestSendError};
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::client::ClientCreateError;
use tracing::{debug, warn};

use crate::clock::MonoTime;
use crate::liveness::{Liveness, PlannerGone};
use crate::services::open_plan_service;
use crate::transport::{
    DEFAULT_HEARTBEAT_TIMEOUT, Ipc, MAX_IN_FLIGHT_PER_CLIENT, ServiceNames, TransportError, create_node, event,
    event_service, listener, notifier, notify, wait_events,
};
use crate::wire::{
    BackupPlan, DeviationEvent, DeviationRequest, ErrorReason, PlanResponse, PlanStatus, RequestHeader, RequestId,
    WireError,
};

/// What can go wrong for a request.
#[derive(Debug, thiserror::Error)]
pub enum ClientError {
    /// Nothing serves this planner name.
    #[error("no Tandem planner serves `{service}`: start the daemon, or check the planner name")]
    NoService {
        /// The planner name.
        service: String,
    },
    /// The planner was there but is gone.
    #[error("the Tandem planner `{service}` is gone: {reason}")]
    ServiceGone {
        /// The planner name.
        service: String,
        /// How it was noticed.
        reason: PlannerGone,
    },
    /// No answer by the deadline.
    #[error("no answer to request {id} by its deadline")]
    TimedOut {
        /// The request.
        id: RequestId,
    },
    /// The planner refused the request (`bad_request`).
    #[error("the planner rejected request {id}: {}", reason.map_or_else(|| "no reason given".to_owned(), |r| r.to_string()))]
    Rejected {
        /// The request.
        id: RequestId,
        /// The planner's reason.
        reason: Option<ErrorReason>,
    },
    /// The planner's answer did not pass validation.
    #[error("the planner's answer to request {id} is malformed: {source}")]
    BadResponse {
        /// The request.
        id: RequestId,
        /// What is wrong with it.
        #[source]
        source: WireError,
    },
    /// Too many requests are in flight; poll for their answers first.
    #[error("{max} requests are already in flight; poll for their answers first")]
    TooManyInFlight {
        /// The limit.
        max: usize,
    },
    /// `poll`/`plan` was asked about a request this client does not know.
    #[error("request {id} is not in flight on this client")]
    UnknownRequest {
        /// The request.
        id: RequestId,
    },
    /// The iceoryx2 plumbing failed.
    #[error(transparent)]
    Transport(#[from] TransportError),
}

/// Builds a [`Client`]: `Client::builder().service("tandem").request_timeout(ms).open()?`.
#[derive(Debug, Clone)]
pub struct ClientBuilder {
    service: String,
    request_timeout: Option<Duration>,
    heartbeat_timeout: Option<Duration>,
}

impl ClientBuilder {
    /// Talk to the planner called `name` (default `"tandem"`).
    #[must_use]
    pub fn service(mut self, name: impl Into<String>) -> Self {
        self.service = name.into();
        self
    }

    /// Wait at most this long for any answer, even when the event's deadline is later
    /// (default: the event's deadline only).
    #[must_use]
    pub fn request_timeout(mut self, timeout: Duration) -> Self {
        self.request_timeout = Some(timeout);
        self
    }

    /// Call the planner gone after this long without a heartbeat (default
    /// [`DEFAULT_HEARTBEAT_TIMEOUT`]); requests then fail at once with
    /// [`ClientError::ServiceGone`].
    #[must_use]
    pub fn heartbeat_timeout(mut self, timeout: Duration) -> Self {
        self.heartbeat_timeout = Some(timeout);
        self
    }

    /// Do not judge the planner by its heartbeat (only deadlines and disconnects count).
    #[must_use]
    pub fn ignore_heartbeat(mut self) -> Self {
        self.heartbeat_timeout = None;
        self
    }

    /// Connects to the planner's services.
    ///
    /// # Errors
    /// [`ClientError::NoService`] when no daemon has created the planner's service;
    /// [`ClientError::Transport`] for anything else iceoryx2 refuses.
    pub fn open(self) -> Result<Client, ClientError> {
        let names = ServiceNames::new(&self.service)?;
        // The robot owns its signals: the client installs no handler.
        let node = create_node("tandem-client", false)?;
        let Some(plan) = open_plan_service(&node, &names.plan, None)? else {
            return Err(ClientError::NoService { service: names.name().to_owned() });
        };
        // A service created by a foreign process may allow fewer requests in flight.
        let max_in_flight = MAX_IN_FLIGHT_PER_CLIENT.min(plan.static_config().max_active_requests_per_client()).max(1);
        let client = plan
            .client_builder()
            .max_active_requests(max_in_flight)
            .backpressure_strategy(BackpressureStrategy::DiscardData)
            .create()
            .map_err(|e| match e {
                ClientCreateError::ExceedsMaxSupportedClients => TransportError::Full {
                    service: names.plan.to_string(),
                    setting: "max_clients",
                    limit: Some(plan.static_config().max_clients()),
                },
                e => TransportError::port("client", &names.plan, e),
            })?;
        let server_wake = event_service(&node, &names.server_wake)?;
        let client_wake = event_service(&node, &names.client_wake)?;
        let heartbeat = event_service(&node, &names.heartbeat)?;
        // This client's own wake-up listener: its id travels in every request's header, and
        // the server wakes it alone for this client's answers.
        let response_listener = listener(&client_wake, &names.client_wake)?;
        Ok(Client {
            client,
            request_notifier: notifier(&server_wake, &names.server_wake)?,
            header: RequestHeader { wake_listener: response_listener.id().value() },
            response_listener,
            heartbeat_listener: listener(&heartbeat, &names.heartbeat)?,
            in_flight: Vec::with_capacity(max_in_flight),
            max_in_flight,
            next_id: 1,
            // Opening the service showed that the planner is there: silence from now on is a
            // lost heartbeat.
            liveness: Liveness::new(self.heartbeat_timeout, true),
            request_timeout: self.request_timeout,
            names,
            _node: node,
        })
    }
}

type PlanPending = PendingResponse<Ipc, DeviationRequest, RequestHeader, PlanResponse, ()>;

#[derive(Debug)]
struct InFlight {
    id: RequestId,
    deadline: MonoTime,
    pending: PlanPending,
}

/// A connection to one Tandem planner.
///
/// ```no_run
/// # fn main() -> Result<(), Box<dyn std::error::Error>> {
/// use std::time::Duration;
/// use tandem_client::{Client, DeviationEvent, MonoTime};
/// let mut client = Client::builder().service("tandem").open()?;
/// let event = DeviationEvent::new(1.57, vec![[0.0, 0.0], [3.0, 0.0]], MonoTime::after(Duration::from_millis(5)))?;
/// let plan = client.plan(&event)?;
/// # Ok(()) }
/// ```
#[derive(Debug)]
pub struct Client {
    // Ports first: fields drop in order, and ports go before the node.
    in_flight: Vec<InFlight>,
    client: IoxClient<Ipc, DeviationRequest, RequestHeader, PlanResponse, ()>,
    request_notifier: Notifier<Ipc>,
    response_listener: Listener<Ipc>,
    heartbeat_listener: Listener<Ipc>,
    header: RequestHeader,
    /// Most requests in flight: [`MAX_IN_FLIGHT_PER_CLIENT`], or fewer where the service
    /// allows fewer.
    max_in_flight: usize,
    next_id: u64,
    liveness: Liveness,
    request_timeout: Option<Duration>,
    names: ServiceNames,
    _node: Node<Ipc>,
}

impl Client {
    /// A builder for the planner called `"tandem"`.
    #[must_use]
    pub fn builder() -> ClientBuilder {
        ClientBuilder {
            service: "tandem".to_owned(),
            request_timeout: None,
            heartbeat_timeout: Some(DEFAULT_HEARTBEAT_TIMEOUT),
        }
    }

    /// Sends `event` and blocks (without spinning) until its answer arrives or its deadline
    /// (capped by the request timeout) passes — never longer.
    ///
    /// A `no_plan` or `infeasible` answer is `Ok`: check [`BackupPlan::is_usable`].
    ///
    /// # Errors
    /// [`ClientError::TimedOut`] at the deadline, [`ClientError::ServiceGone`],
    /// [`ClientError::NoService`], [`ClientError::Rejected`], [`ClientError::BadResponse`],
    /// [`ClientError::TooManyInFlight`], [`ClientError::Transport`].
    pub fn plan(&mut self, event: &DeviationEvent) -> Result<BackupPlan, ClientError> {
        let id = self.submit(event)?;
        self.wait_for(id)
    }

    /// Blocks until the answer to `id` (sent with [`Client::submit`]) arrives or its deadline
    /// passes.
    ///
    /// # Errors
    /// As [`Client::plan`]; [`ClientError::UnknownRequest`] for an id not in flight.
    pub fn wait_for(&mut self, id: RequestId) -> Result<BackupPlan, ClientError> {
        loop {
            let index = self.index_of(id).ok_or(ClientError::UnknownRequest { id })?;
            if let Some(result) = self.check(index)? {
                return result;
            }
            let deadline = self.in_flight.get(index).map_or(MonoTime::from_nanos(0), |f| f.deadline);
            wait_events(&self.response_listener, deadline.remaining(), &self.names.client_wake)?;
        }
    }

    /// Sends `event` without waiting; the answer comes from [`Client::poll`] (or
    /// [`Client::wait_for`]).
    ///
    /// # Errors
    /// [`ClientError::ServiceGone`] when the planner is known to be gone (no heartbeat, shut
    /// down), [`ClientError::NoService`] when no server is connected,
    /// [`ClientError::TooManyInFlight`], [`ClientError::Transport`].
    pub fn submit(&mut self, event: &DeviationEvent) -> Result<RequestId, ClientError> {
        self.read_heartbeats()?;
        if let Some(reason) = self.liveness.verdict() {
            return Err(self.gone(reason));
        }
        if self.in_flight.len() >= self.max_in_flight {
            return Err(ClientError::TooManyInFlight { max: self.max_in_flight });
        }
        let id = RequestId(self.next_id);
        self.next_id = self.next_id.wrapping_add(1);
        self.send(event.to_request(id, MonoTime::now()), event.deadline())
    }

    /// Sends a raw, unvalidated request, as a faulty or hostile peer could: for fault tests
    /// of the daemon (NaN, oversized paths, missing deadlines). Its `request_id` is replaced by
    /// the client's own; the client still gives up at `deadline`.
    ///
    /// # Errors
    /// As [`Client::submit`].
    #[doc(hidden)]
    pub fn submit_unchecked(
        &mut self,
        mut request: DeviationRequest,
        deadline: MonoTime,
    ) -> Result<RequestId, ClientError> {
        self.read_heartbeats()?;
        if self.in_flight.len() >= self.max_in_flight {
            return Err(ClientError::TooManyInFlight { max: self.max_in_flight });
        }
        let id = RequestId(self.next_id);
        self.next_id = self.next_id.wrapping_add(1);
        request.request_id = id.0;
        self.send(request, deadline)
    }

    fn send(&mut self, request: DeviationRequest, deadline: MonoTime) -> Result<RequestId, ClientError> {
        let id = RequestId(request.request_id);
        let deadline = match self.request_timeout {
            Some(t) => deadline.min(MonoTime::after(t)),
            None => deadline,
        };

        let mut loan = self.client.loan_uninit().map_err(|e| self.send_error(e.into()))?;
        *loan.user_header_mut() = self.header;
        let pending = loan.write_payload(request).send().map_err(|e| self.send_error(e))?;
        if pending.number_of_server_connections() == 0 {
            return Err(ClientError::NoService { service: self.names.name().to_owned() });
        }
        notify(&self.request_notifier, event::SIGNAL, &self.names.server_wake)?;
        debug!(%id, deadline_ns = deadline.as_nanos(), "deviation sent");
        self.in_flight.push(InFlight { id, deadline, pending });
        Ok(id)
    }

    /// Returns one finished request, if any, without blocking: an answer, or the error it
    /// ended with (e.g. [`ClientError::TimedOut`] once its deadline has passed).
    pub fn poll(&mut self) -> Option<(RequestId, Result<BackupPlan, ClientError>)> {
        if let Err(e) = wait_events(&self.response_listener, Duration::ZERO, &self.names.client_wake) {
            warn!(error = %e, "draining response wake-ups failed");
        }
        for index in 0..self.in_flight.len() {
            let id = self.in_flight.get(index)?.id;
            match self.check(index) {
                Ok(Some(result)) => return Some((id, result)),
                Ok(None) => {}
                Err(e) => {
                    self.forget(id);
                    return Some((id, Err(e)));
                }
            }
        }
        None
    }

    /// As [`Client::poll`], but blocks (without spinning) up to `timeout`, and never past the
    /// earliest deadline in flight, for something to finish.
    pub fn poll_timeout(&mut self, timeout: Duration) -> Option<(RequestId, Result<BackupPlan, ClientError>)> {
        let until = MonoTime::after(timeout);
        loop {
            if let Some(done) = self.poll() {
                return Some(done);
            }
            let earliest = self.in_flight.iter().map(|f| f.deadline).min()?;
            let wait = until.min(earliest).remaining();
            if wait.is_zero() && until.has_passed() {
                return None;
            }
            if let Err(e) = wait_events(&self.response_listener, wait, &self.names.client_wake) {
                warn!(error = %e, "waiting for responses failed");
                return None;
            }
        }
    }

    /// How many requests are in flight.
    #[must_use]
    pub fn in_flight(&self) -> usize {
        self.in_flight.len()
    }

    /// Whether a heartbeat arrived within the heartbeat timeout (always `true` when heartbeats
    /// are ignored).
    pub fn planner_alive(&mut self) -> bool {
        let _ = self.read_heartbeats();
        self.liveness.verdict().is_none()
    }

    fn index_of(&self, id: RequestId) -> Option<usize> {
        self.in_flight.iter().position(|f| f.id == id)
    }

    fn forget(&mut self, id: RequestId) {
        self.in_flight.retain(|f| f.id != id);
    }

    /// Checks request `index`: `Some` when it is finished (and removes it).
    fn check(&mut self, index: usize) -> Result<Option<Result<BackupPlan, ClientError>>, ClientError> {
        let Some(entry) = self.in_flight.get(index) else {
            return Ok(None);
        };
        let id = entry.id;
        let received = match entry.pending.receive() {
            Ok(Some(response)) => Some(BackupPlan::try_from(response.payload())),
            Ok(None) => None,
            Err(e) => {
                let e = TransportError::io("receive a response", &self.names.plan, e);
                self.forget(id);
                return Err(e.into());
            }
        };
        let result = match received {
            Some(answer) => classify(id, entry.deadline, answer),
            None => {
                self.read_heartbeats()?;
                let Some(entry) = self.in_flight.get(index) else {
                    return Ok(None);
                };
                let entry_deadline = entry.deadline;
                if !entry.pending.is_connected() {
                    // Read once more: the answer may have landed just before the disconnect
                    // (the server closes its end of each request when it has answered). It
                    // is judged exactly like one read on the first try.
                    match entry.pending.receive() {
                        Ok(Some(response)) => classify(id, entry_deadline, BackupPlan::try_from(response.payload())),
                        _ => {
                            let reason = match self.liveness.verdict() {
                                Some(PlannerGone::ShutDown) => PlannerGone::ShutDown,
                                _ => PlannerGone::Disconnected,
                            };
                            Err(self.gone(reason))
                        }
                    }
                } else if entry_deadline.has_passed() {
                    match self.liveness.verdict() {
                        Some(reason) => Err(self.gone(reason)),
                        None => Err(ClientError::TimedOut { id }),
                    }
                } else if let Some(reason @ PlannerGone::ShutDown) = self.liveness.verdict() {
                    Err(self.gone(reason))
                } else {
                    return Ok(None);
                }
            }
        };
        self.forget(id);
        Ok(Some(result))
    }

    fn read_heartbeats(&mut self) -> Result<(), TransportError> {
        let seen = wait_events(&self.heartbeat_listener, Duration::ZERO, &self.names.heartbeat)?;
        self.liveness.observe(seen);
        Ok(())
    }

    fn gone(&self, reason: PlannerGone) -> ClientError {
        ClientError::ServiceGone { service: self.names.name().to_owned(), reason }
    }

    fn send_error(&self, e: RequestSendError) -> ClientError {
        match e {
            RequestSendError::ExceedsMaxActiveRequests => ClientError::TooManyInFlight { max: self.max_in_flight },
            e => TransportError::io("send a request", &self.names.plan, e).into(),
        }
    }
}

/// What an answer read off the wire means for request `id`: the one judgement, wherever the
/// answer was read.
fn classify(
    id: RequestId,
    deadline: MonoTime,
    answer: Result<BackupPlan, WireError>,
) -> Result<BackupPlan, ClientError> {
    match answer {
        // Sent after the deadline: the fail-safe has already acted on it.
        Ok(plan) if plan.stats.sent_at_ns > deadline.as_nanos() => Err(ClientError::TimedOut { id }),
        Ok(plan) if plan.status == PlanStatus::BadRequest => Err(ClientError::Rejected { id, reason: plan.reason }),
        Ok(plan) => Ok(plan),
        Err(source) => Err(ClientError::BadResponse { id, source }),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Regression: an answer read on the second try, after the server had closed its end of
    /// the request, skipped the checks: `bad_request` came back as `Ok` and a late answer as
    /// a plan (737 of 10^6 requests in `tandem fuzz`). Both reads now go through `classify`.
    #[test]
    fn every_answer_is_judged_the_same_way() {
        let deadline = MonoTime::from_nanos(1_000);
        let rejected = BackupPlan::without_path(PlanStatus::BadRequest, Some(ErrorReason::NonFinite));
        assert!(matches!(
            classify(RequestId(1), deadline, Ok(rejected)),
            Err(ClientError::Rejected { reason: Some(ErrorReason::NonFinite), .. })
        ));
        let mut late = BackupPlan::without_path(PlanStatus::NoPlan, None);
        late.stats.sent_at_ns = 1_001;
        assert!(matches!(classify(RequestId(1), deadline, Ok(late)), Err(ClientError::TimedOut { .. })));
        let fine = BackupPlan::without_path(PlanStatus::Infeasible, Some(ErrorReason::PathBlocked));
        assert!(classify(RequestId(1), deadline, Ok(fine)).is_ok());
    }

    #[test]
    fn client_can_move_between_threads() {
        fn assert_send<T: Send>() {}
        assert_send::<Client>();
    }
}
