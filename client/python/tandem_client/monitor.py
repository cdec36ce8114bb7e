"""The fail-safe for one request: a usable plan in time, or the stop callback, exactly once.

The monitor trusts neither the planner nor the code that waits for the plan. Its own thread
sleeps on the planner's heartbeat (its own node and listener) until the deadline or until the
heartbeat has been silent for the timeout, whichever is first, and then calls ``on_stop``
unless ``plan_arrived`` saw a usable plan before. A planner killed with ``kill -9`` in the
middle of a request is therefore caught when its heartbeat stops, before the deadline.

``on_stop`` runs on the monitor's thread or on the caller's (for an unusable answer, a failed
request, or closing a monitor that still watches): keep it short — set a flag, send a stop —
and do not close the monitor from it.
"""

import dataclasses
import enum
import logging
import threading

from . import transport
from .liveness import Liveness
from .transport import HEARTBEAT_TIMEOUT_S, now_ns

_log = logging.getLogger("tandem_client")


class StopCause(enum.Enum):
    """Why the stop callback fired."""

    DEADLINE_MISSED = "deadline_missed"
    PLANNER_GONE = "planner_gone"
    NO_VALID_PLAN = "no_valid_plan"
    REQUEST_FAILED = "request_failed"
    MONITOR_CLOSED = "monitor_closed"


@dataclasses.dataclass(frozen=True)
class StopReason:
    """What the stop callback is told."""

    cause: StopCause
    request_id: int
    detail: str


class DeadlineMonitor:
    """Watches ``pending`` (a client.Pending) and calls ``on_stop(StopReason)`` at most once.

    It fires when the deadline passes without a usable plan reported to ``plan_arrived``,
    when the planner's heartbeat is silent for ``heartbeat_timeout_s`` or it says goodbye,
    when ``plan_arrived`` gets an unusable or late plan, when ``request_failed`` is called,
    and when it is closed while still watching. Use it as a context manager::

        with DeadlineMonitor(pending, stop_robot) as monitor:
            try:
                monitor.plan_arrived(pending.wait())
            except TandemError as e:
                monitor.request_failed(e)
    """

    def __init__(self, pending, on_stop, *, heartbeat_timeout_s=HEARTBEAT_TIMEOUT_S):
        self.request_id = pending.request_id
        self.deadline_ns = pending.deadline_ns
        self._on_stop = on_stop
        self._timeout_s = heartbeat_timeout_s
        self._lock = threading.Lock()
        self._armed = True
        self._fired = None
        names = transport.ServiceNames(pending.service)
        self._node = transport.create_node()
        beats = transport.event_service(self._node, names.heartbeat)
        self._beats = transport.listener(beats, names.heartbeat)
        self._thread = threading.Thread(
            target=self._watch, name=f"tandem-monitor-{self.request_id}", daemon=True
        )
        self._thread.start()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    @property
    def fired(self):
        """The StopReason it fired with, or None."""
        return self._fired

    def plan_arrived(self, plan):
        """Reports the answer; True when it is a usable plan in time (nothing fires)."""
        if plan.usable and now_ns() <= self.deadline_ns and plan.sent_at_ns <= self.deadline_ns:
            with self._lock:
                accepted = self._armed
                self._armed = False
            return accepted
        if plan.usable:
            self._fire(StopCause.DEADLINE_MISSED, "the plan came after the deadline")
        else:
            self._fire(StopCause.NO_VALID_PLAN, f"the answer is {plan.status} ({plan.reason})")
        return False

    def request_failed(self, error):
        """Reports that the request ended without an answer; stops now unless already done."""
        self._fire(StopCause.REQUEST_FAILED, str(error))

    def close(self):
        """Stops watching; a request still watched is stopped for (MONITOR_CLOSED)."""
        self._fire(StopCause.MONITOR_CLOSED, "closed while the request was in flight")
        # The thread sees the monitor disarmed at its next wake-up: the next heartbeat.
        self._thread.join()
        if self._beats is not None:
            self._beats.delete()
            self._beats = None
        self._node = None

    def _watch(self):
        liveness = Liveness(self._timeout_s)
        while self._armed:
            if now_ns() >= self.deadline_ns:
                self._fire(StopCause.DEADLINE_MISSED, "no usable plan by the deadline")
                return
            verdict = liveness.verdict()
            if verdict is not None:
                why, silent_for_s = verdict
                detail = why.value
                if silent_for_s is not None:
                    detail = f"no heartbeat for {silent_for_s:.3f} s"
                self._fire(StopCause.PLANNER_GONE, detail)
                return
            until = min(self.deadline_ns, liveness.silence_ends_ns())
            liveness.observe(transport.wait(self._beats, until - now_ns()))

    def _fire(self, cause, detail):
        with self._lock:
            if not self._armed:
                return
            self._armed = False
            self._fired = StopReason(cause, self.request_id, detail)
        _log.warning(
            "fail-safe: stopping the robot for request #%d: %s (%s)",
            self.request_id, cause.value, detail,
        )
        try:
            self._on_stop(self._fired)
        except Exception:  # noqa: BLE001 - a failing callback must not kill the monitor
            _log.exception("the stop callback raised")
