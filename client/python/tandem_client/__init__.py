"""Python client of the Tandem backup-path planner daemon (``tandem serve``).

Written against docs/PROTOCOL.md: iceoryx2 0.10 shared memory, the same statuses and reasons
as the Rust client::

    from tandem_client import Client
    with Client("tandem") as client:
        plan = client.plan(1.57, [(3.0, 2.0), (6.0, 2.0)], deadline_ms=20)
        if plan.usable:
            follow(plan.waypoints)
"""

from .client import Client, Pending
from .errors import (
    BadResponse,
    GoneReason,
    InvalidRequest,
    NoService,
    PlannerGone,
    Rejected,
    TandemError,
    TimedOut,
    TooManyInFlight,
    TransportError,
)
from .layouts import DeviationRequest, PlanResponse, RequestHeader
from .monitor import DeadlineMonitor, StopCause, StopReason
from .plan import BackupPlan
from .vocabulary import ErrorReason, Planner, PlanStatus

__all__ = [
    "BackupPlan",
    "BadResponse",
    "Client",
    "DeadlineMonitor",
    "DeviationRequest",
    "ErrorReason",
    "GoneReason",
    "InvalidRequest",
    "NoService",
    "Pending",
    "PlanResponse",
    "PlanStatus",
    "Planner",
    "PlannerGone",
    "Rejected",
    "RequestHeader",
    "StopCause",
    "StopReason",
    "TandemError",
    "TimedOut",
    "TooManyInFlight",
    "TransportError",
]
