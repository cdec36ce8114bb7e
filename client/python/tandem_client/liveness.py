"""Whether the planner is there, judged from its heartbeat (docs/PROTOCOL.md, "Liveness").

The daemon notifies ``heartbeat`` with SIGNAL every 50 ms and with SHUTDOWN on a graceful
exit. A daemon killed with ``kill -9`` says nothing, so silence for the heartbeat timeout is
the verdict. Both the client and the monitor use this one bookkeeping.
"""

from .errors import GoneReason
from .transport import SHUTDOWN, SIGNAL, now_ns


class Liveness:
    """Heartbeat bookkeeping, fed with the event ids a heartbeat listener returned.

    Watching starts when the caller knows the planner was there (it opened its service or
    sent it a request), so silence from then on is a lost heartbeat.
    """

    def __init__(self, timeout_s):
        self.timeout_ns = int(timeout_s * 1e9)
        self.last_beat_ns = now_ns()
        self.shut_down = False

    def observe(self, ids):
        """Takes in one drain; a goodbye wins over a beat in the same drain, a later beat
        (a restarted daemon) revives the planner."""
        if SIGNAL in ids or SHUTDOWN in ids:
            self.last_beat_ns = now_ns()
        if SIGNAL in ids:
            self.shut_down = False
        if SHUTDOWN in ids:
            self.shut_down = True

    def verdict(self):
        """None while the planner counts as alive, else (GoneReason, silent_for_s)."""
        if self.shut_down:
            return GoneReason.SHUT_DOWN, None
        silent_ns = now_ns() - self.last_beat_ns
        if silent_ns <= self.timeout_ns:
            return None
        return GoneReason.HEARTBEAT_LOST, silent_ns / 1e9

    def silence_ends_ns(self):
        """When the current silence becomes a verdict (monotonic ns)."""
        return self.last_beat_ns + self.timeout_ns
