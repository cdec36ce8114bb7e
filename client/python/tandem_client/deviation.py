"""The client-side check of a deviation: the rules the server applies, applied before sending.

A request that would be refused costs a round trip and, worse, a deadline; refusing it here
with the server's own reason gives the caller the same answer at once. The rules are those
of docs/PROTOCOL.md (and client/types/src/deviation.rs, which the server runs).
"""

import math

from .errors import InvalidRequest
from .layouts import MAX_PATH_POINTS
from .vocabulary import ErrorReason, preference_code

MAX_COORDINATE = 1e5
MAX_THETA0 = 1e4
MIN_PATH_LENGTH = 1e-3


def _number(field, value):
    """A finite float, or the refusal the server would send for it."""
    value = float(value)
    if not math.isfinite(value):
        raise InvalidRequest(ErrorReason.NON_FINITE, f"{field} must be finite (got {value})")
    return value


def check_deviation(theta0, path):
    """θ0 and the path as floats, or InvalidRequest with the server's reason.

    ``path`` is a sequence of (x, y) points, p_h(0) first: 2 to 64 of them, finite,
    |x|, |y| ≤ 1e5, at least 1 mm long in all; |θ0| ≤ 1e4.
    """
    theta0 = _number("theta0", theta0)
    if abs(theta0) > MAX_THETA0:
        raise InvalidRequest(ErrorReason.OUT_OF_RANGE, f"|theta0| = {abs(theta0)} > {MAX_THETA0}")
    points = [tuple(p) for p in path]
    if len(points) < 2:
        reason = ErrorReason.TOO_FEW_POINTS if points else ErrorReason.EMPTY_PATH
        raise InvalidRequest(reason, "the path needs its start p_h(0) and one more point")
    if len(points) > MAX_PATH_POINTS:
        raise InvalidRequest(
            ErrorReason.PATH_TOO_LONG, f"{len(points)} points, at most {MAX_PATH_POINTS}"
        )
    checked = []
    for i, point in enumerate(points):
        if len(point) != 2:
            raise ValueError(f"path[{i}] is not an (x, y) pair: {point!r}")
        xy = []
        for axis, value in zip("xy", point):
            value = _number(f"path[{i}].{axis}", value)
            if abs(value) > MAX_COORDINATE:
                detail = f"|path[{i}].{axis}| = {abs(value)} > {MAX_COORDINATE}"
                raise InvalidRequest(ErrorReason.OUT_OF_RANGE, detail)
            xy.append(value)
        checked.append(tuple(xy))
    # Summed as the server sums it (sqrt of squares, not hypot), so both round alike.
    length = sum(
        math.sqrt((b[0] - a[0]) ** 2 + (b[1] - a[1]) ** 2) for a, b in zip(checked, checked[1:])
    )
    if length < MIN_PATH_LENGTH:
        raise InvalidRequest(
            ErrorReason.ZERO_LENGTH, f"the path is {length} m long, at least {MIN_PATH_LENGTH} m"
        )
    return theta0, checked


def check_planner(planner):
    """The planner byte for "auto", a planner name or a Planner; InvalidRequest otherwise."""
    try:
        return preference_code(planner)
    except (ValueError, AttributeError) as e:
        raise InvalidRequest(ErrorReason.UNKNOWN_CODE, str(e)) from None


def check_deadline_ms(deadline_ms):
    """A relative deadline in ms must be finite and in the future."""
    deadline_ms = _number("deadline_ms", deadline_ms)
    if deadline_ms <= 0:
        raise InvalidRequest(
            ErrorReason.DEADLINE_PASSED, f"deadline_ms = {deadline_ms} is not in the future"
        )
    return deadline_ms


def check_budget_ms(budget_ms):
    """A planning-time hint in ms: finite, ≥ 0 (0 = the service's)."""
    budget_ms = _number("budget_ms", budget_ms)
    if budget_ms < 0:
        raise InvalidRequest(ErrorReason.OUT_OF_RANGE, f"budget_ms = {budget_ms} is negative")
    return budget_ms
