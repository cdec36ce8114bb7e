"""The robot's end: send a deviation, get a backup plan back before the deadline.

One request follows docs/PROTOCOL.md, "One request": the client's own listener on
``wake/client`` is its wake-up address, its id travels in every request's user header, the
client notifies ``wake/server`` after each send and then sleeps on its listener, bounded by
the request's deadline. Nothing here spins: every wait is an iceoryx2 timed wait.
"""

import iceoryx2 as iox

from . import transport
from .deviation import check_budget_ms, check_deadline_ms, check_deviation, check_planner
from .errors import (
    BadResponse,
    GoneReason,
    NoService,
    PlannerGone,
    Rejected,
    TimedOut,
    TooManyInFlight,
    TransportError,
)
from .layouts import DeviationRequest, PlanResponse
from .liveness import Liveness
from .plan import from_response
from .transport import HEARTBEAT_TIMEOUT_S, MAX_IN_FLIGHT, SHUTDOWN, now_ns
from .vocabulary import PlanStatus

_NS_PER_MS = 1_000_000


class Pending:
    """A request in flight. ``wait()`` blocks for its outcome, ``poll()`` only looks.

    The outcome is a BackupPlan (check ``usable``: infeasible and no_plan answers are plans
    too) or one of the errors: Rejected, TimedOut, PlannerGone, BadResponse,
    TransportError. It is settled once; asking again gives the same.
    """

    def __init__(self, client, request_id, deadline_ns, port):
        self.request_id = request_id
        self.deadline_ns = deadline_ns
        self.service = client.service
        self._client = client
        self._port = port
        self._outcome = None

    @property
    def done(self):
        """Whether the outcome is known (without looking for it)."""
        return self._outcome is not None

    def poll(self):
        """The plan if it is there, None while the request is still in flight; raises the
        request's error once it ended in one."""
        if self._client._check(self):
            return self._result()
        return None

    def wait(self):
        """Blocks until the answer arrives or the deadline passes — never longer."""
        while not self._client._check(self):
            self._client._wait_for_responses(self.deadline_ns)
        return self._result()

    def _result(self):
        if isinstance(self._outcome, Exception):
            raise self._outcome
        return self._outcome


class Client:
    """A connection to the Tandem planner called ``service``.

    Raises NoService when no daemon serves that name (yet: a daemon prepares its map before
    it opens the services). ``heartbeat_timeout_s`` is the silence after which the planner
    counts as gone; ``request_timeout_s`` caps every wait below the request's deadline.
    A client is for one thread at a time; close it (or use ``with``) to free its ports.
    """

    def __init__(self, service="tandem", *, heartbeat_timeout_s=HEARTBEAT_TIMEOUT_S,
                 request_timeout_s=None):
        self.service = service
        self._names = transport.ServiceNames(service)
        self._request_timeout_ns = None
        if request_timeout_s is not None:
            self._request_timeout_ns = int(request_timeout_s * 1e9)
        self._in_flight = []
        self._next_id = 1
        self._node = transport.create_node()
        names = self._names
        plan = transport.open_plan_service(self._node, names)
        try:
            self._port = (
                plan.client_builder()
                .max_active_requests(MAX_IN_FLIGHT)
                .backpressure_strategy(iox.BackpressureStrategy.DiscardData)
                .create()
            )
        except iox.ClientCreateError as e:
            raise TransportError(f"cannot create the client on {names.plan}: {e!r}") from e
        server_wake = transport.event_service(self._node, names.wake_server)
        client_wake = transport.event_service(self._node, names.wake_client)
        heartbeat = transport.event_service(self._node, names.heartbeat)
        self._wake_server = transport.notifier(server_wake, names.wake_server)
        self._responses = transport.listener(client_wake, names.wake_client)
        self._beats = transport.listener(heartbeat, names.heartbeat)
        # Opening the service showed the planner there: silence from now on is a lost beat.
        self._liveness = Liveness(heartbeat_timeout_s)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def close(self):
        """Drops every request in flight and releases the ports."""
        for pending in list(self._in_flight):
            self._settle(pending, TransportError("the client was closed"))
        for port in ("_port", "_wake_server", "_responses", "_beats"):
            if getattr(self, port, None) is not None:
                getattr(self, port).delete()
                setattr(self, port, None)
        self._node = None

    def plan(self, theta0, path, deadline_ms, planner="auto", seed=0, budget_ms=0):
        """Sends a deviation and blocks until its plan arrives or ``deadline_ms`` passes.

        ``path`` is the human's path p_h(0..T) as (x, y) points in metres, map frame;
        ``theta0`` the orientation (rad) at p_h(0). ``planner`` is "auto" (the service's
        choice), "rrt", "guided", "sweep" or "lattice" (which the service refuses).
        Returns a BackupPlan; raises InvalidRequest before sending anything the server
        would refuse, else as Pending.wait().
        """
        return self.submit(theta0, path, deadline_ms, planner, seed, budget_ms).wait()

    def submit(self, theta0, path, deadline_ms, planner="auto", seed=0, budget_ms=0):
        """As plan(), but returns the Pending at once."""
        theta0, points = check_deviation(theta0, path)
        planner_code = check_planner(planner)
        deadline_ms = check_deadline_ms(deadline_ms)
        budget_ms = check_budget_ms(budget_ms)
        if not 0 <= seed < 2**64:
            raise ValueError(f"seed {seed} does not fit in a u64")
        self._check_alive()
        sent_at = now_ns()
        request = DeviationRequest(
            sent_at_ns=sent_at,
            deadline_ns=sent_at + int(deadline_ms * _NS_PER_MS),
            seed=seed,
            budget_ns=int(budget_ms * _NS_PER_MS),
            theta0=theta0,
            path_len=len(points),
            planner=planner_code,
        )
        for slot, (x, y) in zip(request.path, points):
            slot[0], slot[1] = x, y
        return self._send(request, request.deadline_ns)

    def submit_raw(self, request, timeout_ms):
        """Sends a DeviationRequest as it is, unchecked, as a faulty peer could: for fault
        tests of the daemon. Its request_id is replaced by the client's own; the client
        gives up after ``timeout_ms`` whatever the request's deadline says."""
        raw = DeviationRequest.from_buffer_copy(request)
        return self._send(raw, now_ns() + int(timeout_ms * _NS_PER_MS))

    def poll(self, timeout_s=0.0):
        """The requests that have finished (removed from the in-flight ones; read each with
        poll() or wait(), which return at once). Blocks up to ``timeout_s``, and never past
        the earliest deadline in flight, until at least one has."""
        until = now_ns() + int(timeout_s * 1e9)
        while True:
            finished = [p for p in list(self._in_flight) if self._check(p)]
            if finished or not self._in_flight or now_ns() >= until:
                return finished
            self._wait_for_responses(min([until] + [p.deadline_ns for p in self._in_flight]))

    @property
    def in_flight(self):
        """How many requests are in flight."""
        return len(self._in_flight)

    def planner_alive(self):
        """Whether a heartbeat arrived within the heartbeat timeout (and no goodbye)."""
        self._read_heartbeats()
        return self._liveness.verdict() is None

    def _check_alive(self):
        self._read_heartbeats()
        verdict = self._liveness.verdict()
        if verdict is not None:
            raise PlannerGone(self.service, *verdict)

    def _send(self, request, deadline_ns):
        if self._request_timeout_ns is not None:
            deadline_ns = min(deadline_ns, now_ns() + self._request_timeout_ns)
        if len(self._in_flight) >= MAX_IN_FLIGHT:
            raise TooManyInFlight(f"{MAX_IN_FLIGHT} requests in flight; poll for answers first")
        request.request_id = self._next_id
        self._next_id += 1
        try:
            loan = self._port.loan_uninit()
            loan.user_header().contents.wake_listener = self._responses.id.value
            port = loan.write_payload(request).send()
        except (iox.LoanError, iox.RequestSendError) as e:
            if "ExceedsMaxActiveRequests" in str(e):
                raise TooManyInFlight(str(e)) from e
            raise TransportError(f"cannot send on {self._names.plan}: {e!r}") from e
        if port.number_of_server_connections == 0:
            port.delete()
            raise NoService(self.service)
        try:
            # Without this the server finds the request only at its 50 ms fallback poll.
            self._wake_server.notify_with_custom_event_id(iox.EventId.new(transport.SIGNAL))
        except iox.NotifierNotifyError as e:
            port.delete()
            raise TransportError(f"cannot notify {self._names.wake_server}: {e!r}") from e
        pending = Pending(self, request.request_id, deadline_ns, port)
        self._in_flight.append(pending)
        return pending

    def _wait_for_responses(self, until_ns):
        ids = transport.wait(self._responses, until_ns - now_ns())
        if SHUTDOWN in ids:
            # The goodbye is broadcast on wake/client too: a sleeping client learns it now.
            self._liveness.observe({SHUTDOWN})

    def _read_heartbeats(self):
        self._liveness.observe(transport.wait(self._beats, 0))

    def _receive(self, pending):
        """The outcome carried by a response, or None when none is there."""
        try:
            response = pending._port.receive()
        except iox.ReceiveError as e:
            return TransportError(f"cannot receive on {self._names.plan}: {e!r}")
        if response is None:
            return None
        raw = PlanResponse.from_buffer_copy(response.payload().contents)
        response.delete()
        try:
            plan = from_response(raw)
        except BadResponse as e:
            return e
        if plan.sent_at_ns > pending.deadline_ns:
            # Sent after the deadline: the robot's fail-safe has acted on it already.
            return TimedOut(pending.request_id)
        if plan.status is PlanStatus.BAD_REQUEST:
            return Rejected(pending.request_id, plan.reason)
        return plan

    def _check(self, pending):
        """Settles ``pending`` if its outcome is known now; True when it is settled."""
        if pending.done:
            return True
        outcome = self._receive(pending)
        if outcome is None:
            self._read_heartbeats()
            verdict = self._liveness.verdict()
            if not pending._port.is_connected:
                # Read once more: the answer may have landed just before the disconnect.
                why = GoneReason.SHUT_DOWN if self._liveness.shut_down else GoneReason.DISCONNECTED
                outcome = self._receive(pending) or PlannerGone(self.service, why)
            elif now_ns() >= pending.deadline_ns:
                if verdict is None:
                    outcome = TimedOut(pending.request_id)
                else:
                    outcome = PlannerGone(self.service, *verdict)
            elif verdict is not None and verdict[0] is GoneReason.SHUT_DOWN:
                outcome = PlannerGone(self.service, *verdict)
            else:
                return False
        self._settle(pending, outcome)
        return True

    def _settle(self, pending, outcome):
        pending._outcome = outcome
        pending._port.delete()
        self._in_flight.remove(pending)
