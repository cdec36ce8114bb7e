"""The client against a real ``tandem serve``: plans, planners, refusals on both sides,
several requests at once, and a planner that is killed or shuts down under a request.

No test asserts a timing: deadlines are generous and only bound the waits.
"""

import math
import signal
import time
import unittest

import iceoryx2 as iox

from support import Daemon, sample_cases
from tandem_client import (
    Client,
    DeadlineMonitor,
    DeviationRequest,
    ErrorReason,
    GoneReason,
    InvalidRequest,
    Planner,
    PlannerGone,
    PlanStatus,
    Rejected,
    StopCause,
    TimedOut,
    TooManyInFlight,
)

DEADLINE_MS = 2000
MAX_TURN_RATE = math.pi / 4  # the SPEC's default footprint, which `tandem serve` uses
BLOCKED_START = (0.1, 0.1)  # the built-in map's outer wall

DAEMONS = {}


def setUpModule():
    iox.set_log_level_from_env_or(iox.LogLevel.Error)
    # Started together: each prepares its map before it serves.
    for tag in ("main", "killed", "shutdown"):
        DAEMONS[tag] = Daemon(tag)
    for daemon in DAEMONS.values():
        daemon.wait_ready()


def tearDownModule():
    for daemon in DAEMONS.values():
        daemon.stop()


def path_length(path):
    return sum(math.dist(a, b) for a, b in zip(path, path[1:]))


def raw_request(theta0, path):
    """A well-formed request, to be corrupted by the test."""
    deadline_ns = time.monotonic_ns() + DEADLINE_MS * 1_000_000
    request = DeviationRequest(
        deadline_ns=deadline_ns, theta0=theta0, path_len=len(path), planner=1
    )
    for slot, (x, y) in zip(request.path, path):
        slot[0], slot[1] = x, y
    return request


class Planning(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        cls.cases = sample_cases()
        cls.client = Client(DAEMONS["main"].name)

    @classmethod
    def tearDownClass(cls):
        cls.client.close()

    def assert_valid_shape(self, plan, theta0, path):
        """A light sanity check (the Rust tests check validity against the map)."""
        self.assertTrue(plan.usable, plan)
        s = [w[0] for w in plan.waypoints]
        self.assertEqual(plan.waypoints[0], (0.0, theta0))
        self.assertTrue(all(b > a for a, b in zip(s, s[1:])), s)
        self.assertAlmostEqual(s[-1], path_length(path), places=6)
        for (s0, t0), (s1, t1) in zip(plan.waypoints, plan.waypoints[1:]):
            self.assertLessEqual(abs(t1 - t0), MAX_TURN_RATE * (s1 - s0) + 1e-9)
        self.assertEqual(len(plan.robot_path), len(plan.waypoints))
        self.assertEqual(len(plan.theta_at_vertices), len(path))
        self.assertIsNotNone(plan.planner)

    def test_valid_deviations_are_answered_with_plans(self):
        for theta0, path in self.cases:
            with self.subTest(points=len(path)):
                plan = self.client.plan(theta0, path, DEADLINE_MS)
                self.assertEqual(plan.status, PlanStatus.OK)
                self.assert_valid_shape(plan, theta0, path)

    def test_each_planner_preference(self):
        theta0, path = self.cases[1]
        for planner in ("auto", "rrt", "guided", "sweep", Planner.RRT):
            with self.subTest(planner=str(planner)):
                plan = self.client.plan(theta0, path, DEADLINE_MS, planner=planner, seed=7)
                self.assert_valid_shape(plan, theta0, path)
                if plan.status is PlanStatus.OK and planner != "auto":
                    self.assertEqual(str(plan.planner), str(planner))
        with self.assertRaises(Rejected) as e:
            self.client.plan(theta0, path, DEADLINE_MS, planner="lattice")
        self.assertEqual(e.exception.reason, ErrorReason.UNSUPPORTED)

    def test_a_start_in_a_wall_is_infeasible_with_a_reason(self):
        x, y = BLOCKED_START
        plan = self.client.plan(0.0, [(x, y), (x + 2.0, y)], DEADLINE_MS)
        self.assertEqual(plan.status, PlanStatus.INFEASIBLE)
        self.assertEqual(plan.reason, ErrorReason.START_BLOCKED)
        self.assertFalse(plan.usable)
        self.assertEqual(plan.waypoints, [])

    def test_bad_input_is_refused_before_sending(self):
        theta0, path = self.cases[0]
        for args, reason in [
            ((theta0, path[:1], DEADLINE_MS), ErrorReason.TOO_FEW_POINTS),
            ((math.nan, path, DEADLINE_MS), ErrorReason.NON_FINITE),
            ((theta0, [(2e5, 0.0)] + path[1:], DEADLINE_MS), ErrorReason.OUT_OF_RANGE),
            ((1e5, path, DEADLINE_MS), ErrorReason.OUT_OF_RANGE),
            ((theta0, path, 0), ErrorReason.DEADLINE_PASSED),
            ((theta0, path, DEADLINE_MS, "astar"), ErrorReason.UNKNOWN_CODE),
            ((theta0, path, DEADLINE_MS, "auto", 0, math.nan), ErrorReason.NON_FINITE),
        ]:
            with self.subTest(reason=str(reason)), self.assertRaises(InvalidRequest) as e:
                self.client.submit(*args)
            self.assertEqual(e.exception.reason, reason)
        self.assertEqual(self.client.in_flight, 0)

    def test_the_server_refuses_what_the_client_would_have(self):
        theta0, path = self.cases[0]

        def corrupt(**fields):
            request = raw_request(theta0, path)
            for name, value in fields.items():
                setattr(request, name, value)
            return request

        still = raw_request(theta0, [path[0]] * 64)
        reserved = corrupt()
        reserved.reserved[1] = 7
        inf_point = corrupt()
        inf_point.path[1][0] = math.inf
        far_point = corrupt()
        far_point.path[0][1] = -2e5
        now = time.monotonic_ns()
        for request, reason in [
            (corrupt(path_len=0), ErrorReason.EMPTY_PATH),
            (corrupt(path_len=1), ErrorReason.TOO_FEW_POINTS),
            (corrupt(path_len=65), ErrorReason.PATH_TOO_LONG),
            (corrupt(theta0=math.nan), ErrorReason.NON_FINITE),
            (inf_point, ErrorReason.NON_FINITE),
            (far_point, ErrorReason.OUT_OF_RANGE),
            (corrupt(theta0=2e4), ErrorReason.OUT_OF_RANGE),
            (still, ErrorReason.ZERO_LENGTH),
            (reserved, ErrorReason.RESERVED_NOT_ZERO),
            (corrupt(planner=0), ErrorReason.UNKNOWN_CODE),
            (corrupt(planner=9), ErrorReason.UNKNOWN_CODE),
            (corrupt(deadline_ns=0), ErrorReason.MISSING_DEADLINE),
            (corrupt(deadline_ns=now - 1_000_000), ErrorReason.DEADLINE_PASSED),
            (corrupt(budget_ns=1), ErrorReason.DEADLINE_TOO_SHORT),
        ]:
            with self.subTest(reason=str(reason)), self.assertRaises(Rejected) as e:
                self.client.submit_raw(request, DEADLINE_MS).wait()
            self.assertEqual(e.exception.reason, reason)
        # The same request uncorrupted is planned.
        self.assertTrue(self.client.submit_raw(corrupt(), DEADLINE_MS).wait().usable)

    def test_several_requests_in_flight_at_once(self):
        x, y = BLOCKED_START
        deviations = self.cases + [(0.0, [(x, y), (x + 2.0, y)])]
        pending = {}
        for i, (theta0, path) in enumerate(deviations):
            pending[self.client.submit(theta0, path, DEADLINE_MS, seed=i).request_id] = i
        self.assertEqual(self.client.in_flight, len(deviations))
        plans = {}
        while self.client.in_flight:
            for done in self.client.poll(timeout_s=DEADLINE_MS / 1000):
                plans[pending[done.request_id]] = done.wait()
        self.assertEqual(sorted(plans), list(range(len(deviations))))
        for i, (theta0, path) in enumerate(self.cases):
            self.assert_valid_shape(plans[i], theta0, path)
        self.assertEqual(plans[len(self.cases)].status, PlanStatus.INFEASIBLE)

    def test_at_most_eight_in_flight(self):
        theta0, path = self.cases[0]
        waiting = [self.client.submit(theta0, path, DEADLINE_MS) for _ in range(8)]
        with self.assertRaises(TooManyInFlight):
            self.client.submit(theta0, path, DEADLINE_MS)
        self.assertTrue(all(p.wait().usable for p in waiting))


class PlannerDies(unittest.TestCase):
    def test_kill_9_mid_request_fires_the_monitor_once_and_the_client_calls_it_gone(self):
        daemon = DAEMONS["killed"]
        theta0, path = sample_cases(n=1)[0]
        stops = []
        with Client(daemon.name) as client:
            self.assertTrue(client.plan(theta0, path, DEADLINE_MS).usable)
            # Frozen, the daemon takes the request but never answers; then it is killed.
            daemon.signal(signal.SIGSTOP)
            pending = client.submit(theta0, path, deadline_ms=1500)
            with DeadlineMonitor(pending, stops.append) as monitor:
                daemon.kill9()
                with self.assertRaises(PlannerGone) as e:
                    monitor.plan_arrived(pending.wait())
                monitor.request_failed(e.exception)
            # Silent heartbeats, or the dead server's port already cleaned up by iceoryx2's
            # dead-node cleanup: either way gone without a goodbye.
            self.assertIn(e.exception.why, (GoneReason.HEARTBEAT_LOST, GoneReason.DISCONNECTED))
            self.assertEqual(len(stops), 1, stops)
            self.assertIn(stops[0].cause, (StopCause.PLANNER_GONE, StopCause.DEADLINE_MISSED))
            self.assertEqual(stops[0].request_id, pending.request_id)
            self.assertFalse(client.planner_alive())
            with self.assertRaises(PlannerGone) as e:
                client.submit(theta0, path, DEADLINE_MS)
            self.assertEqual(e.exception.why, GoneReason.HEARTBEAT_LOST)

    def test_a_graceful_shutdown_is_told_at_once(self):
        daemon = DAEMONS["shutdown"]
        theta0, path = sample_cases(n=1)[0]
        with Client(daemon.name) as client:
            self.assertTrue(client.plan(theta0, path, DEADLINE_MS).usable)
            daemon.signal(signal.SIGTERM)
            daemon.process.wait()
            with self.assertRaises(PlannerGone) as e:
                client.submit(theta0, path, DEADLINE_MS)
            self.assertEqual(e.exception.why, GoneReason.SHUT_DOWN)

    def test_a_usable_plan_in_time_fires_nothing(self):
        theta0, path = sample_cases(n=1)[0]
        stops = []
        with Client(DAEMONS["main"].name) as client:
            pending = client.submit(theta0, path, DEADLINE_MS)
            with DeadlineMonitor(pending, stops.append) as monitor:
                self.assertTrue(monitor.plan_arrived(pending.wait()))
        self.assertEqual(stops, [])

    def test_an_unusable_answer_stops_at_once(self):
        x, y = BLOCKED_START
        stops = []
        with Client(DAEMONS["main"].name) as client:
            pending = client.submit(0.0, [(x, y), (x + 1.0, y)], DEADLINE_MS)
            with DeadlineMonitor(pending, stops.append) as monitor:
                self.assertFalse(monitor.plan_arrived(pending.wait()))
        self.assertEqual([s.cause for s in stops], [StopCause.NO_VALID_PLAN])


class Timeouts(unittest.TestCase):
    def test_a_request_timeout_below_the_deadline_bounds_the_wait(self):
        theta0, path = sample_cases(n=1)[0]
        daemon = DAEMONS["main"]
        with Client(daemon.name, request_timeout_s=1e-9) as client:
            # The cap has passed before the answer can be sent: a timeout, never a late plan.
            with self.assertRaises(TimedOut):
                client.plan(theta0, path, DEADLINE_MS)


if __name__ == "__main__":
    unittest.main()
