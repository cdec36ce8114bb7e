"""The three payloads of docs/PROTOCOL.md as ctypes structures.

iceoryx2 matches a service's types by name, size and alignment only, so these must be the
Rust ``#[repr(C)]`` layouts byte for byte. ctypes lays a Structure out like a C compiler
does, which is what ``#[repr(C)]`` promises; the checks at the bottom of this module make a
drift from the published offsets fail at import instead of misreading shared memory.
"""

import ctypes
import sys

MAX_PATH_POINTS = 64
MAX_WAYPOINTS = 256

_Point = ctypes.c_double * 2


class _U128(ctypes.Union):
    """A u128 with Rust's x86-64 alignment of 16.

    ctypes has no 128-bit integer, and two u64 words alone would give alignment 8, which
    iceoryx2 refuses. ``c_longdouble`` is 16 bytes with alignment 16 on x86-64 and aarch64
    Linux, so it lends the union the right alignment; it is never read.
    """

    _fields_ = [("words", ctypes.c_uint64 * 2), ("_align", ctypes.c_longdouble)]


class RequestHeader(ctypes.Structure):
    """The request user header: which listener on ``wake/client`` the server wakes."""

    _fields_ = [("_wake_listener", _U128)]

    @staticmethod
    def type_name():
        """The name iceoryx2 matches against the Rust type."""
        return "tandem::RequestHeader.v1"

    @property
    def wake_listener(self):
        """The listener id as a Python int (little-endian words)."""
        words = self._wake_listener.words
        return words[0] | (words[1] << 64)

    @wake_listener.setter
    def wake_listener(self, value):
        self._wake_listener.words[0] = value & 0xFFFF_FFFF_FFFF_FFFF
        self._wake_listener.words[1] = value >> 64


class DeviationRequest(ctypes.Structure):
    """A deviation event, client to server (unvalidated: anything a peer wrote)."""

    _fields_ = [
        ("request_id", ctypes.c_uint64),
        ("sent_at_ns", ctypes.c_uint64),
        ("deadline_ns", ctypes.c_uint64),
        ("seed", ctypes.c_uint64),
        ("budget_ns", ctypes.c_uint64),
        ("theta0", ctypes.c_double),
        ("path", _Point * MAX_PATH_POINTS),
        ("path_len", ctypes.c_uint32),
        ("planner", ctypes.c_uint8),
        ("reserved", ctypes.c_uint8 * 3),
    ]

    @staticmethod
    def type_name():
        """The name iceoryx2 matches against the Rust type."""
        return "tandem::DeviationRequest.v1"


class PlanResponse(ctypes.Structure):
    """A plan (or a refusal), server to client (unvalidated until plan.from_response)."""

    _fields_ = [
        ("request_id", ctypes.c_uint64),
        ("received_at_ns", ctypes.c_uint64),
        ("sent_at_ns", ctypes.c_uint64),
        ("time_ms", ctypes.c_double),
        ("inference_ms", ctypes.c_double),
        ("iterations", ctypes.c_uint64),
        ("collision_checks", ctypes.c_uint64),
        ("reach_s", ctypes.c_double),
        ("min_clearance", ctypes.c_double),
        ("total_rotation", ctypes.c_double),
        ("waypoints", _Point * MAX_WAYPOINTS),
        ("robot_path", _Point * MAX_WAYPOINTS),
        ("theta_at_vertices", ctypes.c_double * MAX_PATH_POINTS),
        ("waypoint_len", ctypes.c_uint32),
        ("vertex_len", ctypes.c_uint32),
        ("status", ctypes.c_uint8),
        ("planner", ctypes.c_uint8),
        ("reason", ctypes.c_uint8),
        ("flags", ctypes.c_uint8),
        ("reserved", ctypes.c_uint8 * 4),
    ]

    @staticmethod
    def type_name():
        """The name iceoryx2 matches against the Rust type."""
        return "tandem::PlanResponse.v2"


# Bits of PlanResponse.flags.
FLAG_REACH_S = 1
FLAG_MIN_CLEARANCE = 2
FLAG_BELOW_MARGIN = 4
FLAG_TOTAL_ROTATION = 8

# docs/PROTOCOL.md, "Layouts": (size, alignment, offset of every field in order).
PUBLISHED = {
    RequestHeader: (16, 16, [0]),
    DeviationRequest: (1080, 8, [0, 8, 16, 24, 32, 40, 48, 1072, 1076, 1077]),
    PlanResponse: (
        8800,
        8,
        [0, 8, 16, 24, 32, 40, 48, 56, 64, 72, 80, 4176, 8272, 8784, 8788,
         8792, 8793, 8794, 8795, 8796],
    ),
}


def layout(struct):
    """(size, alignment, field offsets) of a structure as ctypes laid it out."""
    offsets = [getattr(struct, name).offset for name, _ in struct._fields_]
    return ctypes.sizeof(struct), ctypes.alignment(struct), offsets


if sys.byteorder != "little":
    raise ImportError("the Tandem wire format is little-endian")
for _struct, _expected in PUBLISHED.items():
    if layout(_struct) != _expected:
        raise ImportError(
            f"{_struct.__name__} is laid out as {layout(_struct)}, "
            f"not as docs/PROTOCOL.md publishes it: {_expected}"
        )
