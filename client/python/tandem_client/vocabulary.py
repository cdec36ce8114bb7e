"""Statuses, planners and reasons: the byte codes of docs/PROTOCOL.md.

The names are the snake_case names the Rust side prints (plan JSON, the CLI), so a status
reads the same in both languages: ``str(PlanStatus.NO_PLAN) == "no_plan"``. Codes start at
1; 0 on the wire means "unset" and has no member here.
"""

import enum


class _Named(enum.IntEnum):
    """An IntEnum whose str() is the Rust snake_case name."""

    def __str__(self):
        return self.name.lower()

    @classmethod
    def from_name(cls, name):
        """The member for a snake_case name; ValueError for an unknown one."""
        try:
            return cls[name.upper()]
        except KeyError:
            names = ", ".join(str(m) for m in cls)
            raise ValueError(f"unknown {cls.__name__} {name!r} (one of: {names})") from None


class PlanStatus(_Named):
    """The outcome of a request. Only OK and FALLBACK carry a plan to follow."""

    OK = 1
    FALLBACK = 2
    INFEASIBLE = 3
    NO_PLAN = 4
    BAD_REQUEST = 5

    @property
    def usable(self):
        """Whether a plan with this status may be followed."""
        return self in (PlanStatus.OK, PlanStatus.FALLBACK)


class Planner(_Named):
    """A planner, as a response names the one that answered."""

    RRT = 1
    GUIDED = 2
    LATTICE = 3
    SWEEP = 4


class ErrorReason(_Named):
    """Why a request was refused (bad_request) or why no plan exists (infeasible)."""

    EMPTY_PATH = 1
    PATH_TOO_LONG = 2
    NON_FINITE = 3
    MISSING_DEADLINE = 4
    UNKNOWN_CODE = 5
    DEADLINE_PASSED = 6
    OVERLOADED = 7
    INTERNAL = 8
    UNSUPPORTED = 9
    TOO_FEW_POINTS = 10
    START_BLOCKED = 11
    PATH_BLOCKED = 12
    NO_PASSAGE = 13
    OUT_OF_RANGE = 14
    ZERO_LENGTH = 15
    RESERVED_NOT_ZERO = 16
    DEADLINE_TOO_SHORT = 17


AUTO = "auto"


def preference_code(planner):
    """The request's planner byte: 1 = "auto" (the service's choice), else 1 + Planner code.

    Takes "auto", a planner name ("rrt", "guided", "lattice", "sweep") or a Planner.
    """
    if planner == AUTO:
        return 1
    if not isinstance(planner, Planner):
        planner = Planner.from_name(planner)
    return 1 + planner.value
