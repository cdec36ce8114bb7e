"""What can go wrong for a request, one exception type per thing the caller acts on.

Every exception derives from TandemError. A robot's fail-safe treats all of them alike (no
usable plan: stop); the types say why, for logs and tests.
"""

import enum


class TandemError(Exception):
    """Base class of everything this package raises."""


class InvalidRequest(TandemError, ValueError):
    """Refused before sending, with the reason the server would have answered."""

    def __init__(self, reason, detail):
        super().__init__(f"{reason}: {detail}")
        self.reason = reason
        self.detail = detail


class Rejected(TandemError):
    """The planner answered bad_request; ``reason`` says why (None if it gave none)."""

    def __init__(self, request_id, reason):
        why = reason or "no reason given"
        super().__init__(f"the planner rejected request #{request_id}: {why}")
        self.request_id = request_id
        self.reason = reason


class TimedOut(TandemError):
    """No answer by the deadline (or one sent after it: the fail-safe has acted already)."""

    def __init__(self, request_id):
        super().__init__(f"no answer to request #{request_id} by its deadline")
        self.request_id = request_id


class GoneReason(enum.Enum):
    """How a planner was found gone."""

    HEARTBEAT_LOST = "heartbeat_lost"
    SHUT_DOWN = "shut_down"
    DISCONNECTED = "disconnected"


class PlannerGone(TandemError):
    """The planner was there and is gone: silent heartbeat, goodbye, or a dropped request."""

    def __init__(self, service, why, silent_for_s=None):
        if why is GoneReason.HEARTBEAT_LOST:
            text = f"no heartbeat for {silent_for_s:.3f} s"
        elif why is GoneReason.SHUT_DOWN:
            text = "it shut down"
        else:
            text = "it dropped the request without an answer"
        super().__init__(f"the Tandem planner {service!r} is gone: {text}")
        self.service = service
        self.why = why
        self.silent_for_s = silent_for_s


class NoService(TandemError):
    """No planner serves this name (not started, still preparing its map, or misspelt)."""

    def __init__(self, service):
        super().__init__(
            f"no Tandem planner serves {service!r}: start the daemon, or check the name"
        )
        self.service = service


class TooManyInFlight(TandemError):
    """The client has as many requests in flight as the service allows; poll first."""


class BadResponse(TandemError):
    """The planner's answer does not pass validation (a peer built from another layout)."""

    def __init__(self, request_id, detail):
        super().__init__(f"the planner's answer to request #{request_id} is malformed: {detail}")
        self.request_id = request_id
        self.detail = detail


class TransportError(TandemError):
    """iceoryx2 refused something (a port, a send, a wait); the cause is chained."""
