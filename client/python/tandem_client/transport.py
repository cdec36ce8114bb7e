"""The iceoryx2 plumbing: service names, the published settings, events and waits.

Everything here follows docs/PROTOCOL.md, "Services" and "One request". Ports are used from
one thread at a time; iceoryx2 releases the GIL while a listener waits, so a monitor thread
sleeping on the heartbeat does not hold up the caller.
"""

import re
import time

import iceoryx2 as iox

from .errors import NoService, TransportError
from .layouts import DeviationRequest, PlanResponse, RequestHeader

# Event ids.
SIGNAL = 1
SHUTDOWN = 2
PEER_DEAD = 4

# The settings every peer of the event services uses (iceoryx2 refuses other explicit ones).
_EVENT_MAX_PORTS = 32
_EVENT_MAX_NODES = 64
_EVENT_ID_MAX = 7

HEARTBEAT_TIMEOUT_S = 0.5
MAX_IN_FLIGHT = 8

_NAME = re.compile(r"[A-Za-z0-9_.\-]+(/[A-Za-z0-9_.\-]+)*")


class ServiceNames:
    """The four iceoryx2 service names of the planner called ``name``."""

    def __init__(self, name):
        if not _NAME.fullmatch(name):
            raise ValueError(
                f"{name!r} is not a planner name: use letters, digits, _ - . "
                "and / between non-empty segments"
            )
        self.name = name
        self.plan = f"tandem/{name}/plan"
        self.wake_server = f"tandem/{name}/wake/server"
        self.wake_client = f"tandem/{name}/wake/client"
        self.heartbeat = f"tandem/{name}/heartbeat"


def create_node():
    """A node that installs no signal handler: the robot's process owns its signals."""
    try:
        return (
            iox.NodeBuilder.new()
            .signal_handling_mode(iox.SignalHandlingMode.Disabled)
            .create(iox.ServiceType.Ipc)
        )
    except iox.NodeCreationFailure as e:
        raise TransportError(f"cannot create the iceoryx2 node: {e!r}") from e


def open_plan_service(node, names):
    """Opens ``plan`` with its types only: explicit settings on open are lower bounds that a
    daemon started with other limits (``--max-clients``) would fail."""
    try:
        return (
            node.service_builder(iox.ServiceName.new(names.plan))
            .request_response(DeviationRequest, PlanResponse)
            .request_header(RequestHeader)
            .open()
        )
    except iox.RequestResponseOpenError as e:
        if "DoesNotExist" in str(e):
            raise NoService(names.name) from None
        raise TransportError(f"cannot open {names.plan}: {e!r}") from e


def event_service(node, name):
    """Opens (or creates: either side may) an event service with the published settings."""
    try:
        return (
            node.service_builder(iox.ServiceName.new(name))
            .event()
            .max_listeners(_EVENT_MAX_PORTS)
            .max_notifiers(_EVENT_MAX_PORTS)
            .max_nodes(_EVENT_MAX_NODES)
            .event_id_max_value(_EVENT_ID_MAX)
            .notifier_dead_event(iox.EventId.new(PEER_DEAD))
            .open_or_create()
        )
    except iox.EventOpenOrCreateError as e:
        raise TransportError(f"cannot open {name}: {e!r}") from e


def listener(service, name):
    """A new listener on an event service."""
    try:
        return service.listener_builder().create()
    except iox.ListenerCreateError as e:
        raise TransportError(f"cannot create a listener on {name}: {e!r}") from e


def notifier(service, name):
    """A new notifier on an event service, sending SIGNAL by default."""
    try:
        return service.notifier_builder().default_event_id(iox.EventId.new(SIGNAL)).create()
    except iox.NotifierCreateError as e:
        raise TransportError(f"cannot create a notifier on {name}: {e!r}") from e


def wait(listener_port, timeout_ns):
    """The event ids that arrive within ``timeout_ns`` (≤ 0: only those already there).

    Returns at once when an event is there, so "check, wait, check" never misses one. An
    interrupted wait returns what it has; Python raises KeyboardInterrupt on its own.
    """
    try:
        if timeout_ns <= 0:
            events = listener_port.try_wait()
        else:
            events = listener_port.timed_wait(iox.Duration.from_nanos(int(timeout_ns)))
    except iox.ListenerWaitError:
        return set()
    return {e.id.as_value for e in events}


def now_ns():
    """CLOCK_MONOTONIC in ns, the clock of every time stamp on the wire."""
    return time.monotonic_ns()
