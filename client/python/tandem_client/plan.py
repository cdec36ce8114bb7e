"""BackupPlan: a PlanResponse checked once and turned into plain Python values.

The response lives in shared memory that the server controls; nothing in it is trusted
until from_response has checked the codes, the lengths against the capacities and that
every number is finite — the checks the Rust client makes.
"""

import dataclasses
import math

from .errors import BadResponse
from .layouts import (
    FLAG_BELOW_MARGIN,
    FLAG_MIN_CLEARANCE,
    FLAG_REACH_S,
    FLAG_TOTAL_ROTATION,
    MAX_PATH_POINTS,
    MAX_WAYPOINTS,
)
from .vocabulary import ErrorReason, Planner, PlanStatus


@dataclasses.dataclass(frozen=True)
class BackupPlan:
    """The answer to one deviation. Follow it only when ``usable``.

    ``waypoints`` are (s, θ) with θ unwrapped, ``robot_path`` the robot's pivot at each
    waypoint, ``theta_at_vertices`` θ at each human path vertex. ``reach_s`` (with
    infeasible/no_plan) is how far the system certainly gets; ``min_clearance`` and
    ``total_rotation`` are None where the planner does not know them. Time stamps are
    CLOCK_MONOTONIC ns (time.monotonic_ns()).
    """

    request_id: int
    status: PlanStatus
    reason: ErrorReason | None
    planner: Planner | None
    waypoints: list[tuple[float, float]]
    robot_path: list[tuple[float, float]]
    theta_at_vertices: list[float]
    reach_s: float | None
    min_clearance: float | None
    below_margin: bool
    total_rotation: float | None
    time_ms: float
    inference_ms: float
    iterations: int
    collision_checks: int
    received_at_ns: int
    sent_at_ns: int

    @property
    def usable(self):
        """Whether the robot may follow this plan (status ok or fallback)."""
        return self.status.usable


def _code(enum, code, what, request_id, unset_ok):
    if code == 0 and unset_ok:
        return None
    try:
        return enum(code)
    except ValueError:
        raise BadResponse(request_id, f"unknown {what} code {code}") from None


def from_response(raw):
    """The BackupPlan a layouts.PlanResponse stands for, or BadResponse."""
    rid = raw.request_id
    status = _code(PlanStatus, raw.status, "status", rid, unset_ok=False)
    planner = _code(Planner, raw.planner, "planner", rid, unset_ok=True)
    reason = _code(ErrorReason, raw.reason, "reason", rid, unset_ok=True)
    n, nv = raw.waypoint_len, raw.vertex_len
    if n > MAX_WAYPOINTS:
        raise BadResponse(rid, f"{n} waypoints, more than the {MAX_WAYPOINTS} a response carries")
    if nv > MAX_PATH_POINTS:
        raise BadResponse(rid, f"{nv} vertex values, more than the {MAX_PATH_POINTS} it carries")
    if status.usable and n == 0:
        raise BadResponse(rid, f"a {status} plan without waypoints")
    flags = raw.flags

    def optional(bit, value):
        return value if flags & bit else None

    plan = BackupPlan(
        request_id=rid,
        status=status,
        reason=reason,
        planner=planner,
        waypoints=[(w[0], w[1]) for w in raw.waypoints[:n]],
        robot_path=[(p[0], p[1]) for p in raw.robot_path[:n]],
        theta_at_vertices=list(raw.theta_at_vertices[:nv]),
        reach_s=optional(FLAG_REACH_S, raw.reach_s),
        min_clearance=optional(FLAG_MIN_CLEARANCE, raw.min_clearance),
        below_margin=bool(flags & FLAG_BELOW_MARGIN),
        total_rotation=optional(FLAG_TOTAL_ROTATION, raw.total_rotation),
        time_ms=raw.time_ms,
        inference_ms=raw.inference_ms,
        iterations=raw.iterations,
        collision_checks=raw.collision_checks,
        received_at_ns=raw.received_at_ns,
        sent_at_ns=raw.sent_at_ns,
    )
    numbers = [v for pair in plan.waypoints + plan.robot_path for v in pair]
    numbers += plan.theta_at_vertices + [plan.time_ms, plan.inference_ms]
    optionals = (plan.reach_s, plan.min_clearance, plan.total_rotation)
    numbers += [v for v in optionals if v is not None]
    if not all(math.isfinite(v) for v in numbers):
        raise BadResponse(rid, "a number in the plan is not finite")
    return plan
