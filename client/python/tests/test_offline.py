"""What needs no daemon: the layouts, the codes, the client-side checks, response validation."""

import ctypes
import math
import unittest

from tandem_client import (
    BadResponse,
    DeviationRequest,
    ErrorReason,
    InvalidRequest,
    Planner,
    PlanResponse,
    PlanStatus,
    RequestHeader,
)
from tandem_client.deviation import check_deviation, check_planner
from tandem_client.layouts import FLAG_BELOW_MARGIN, FLAG_REACH_S, PUBLISHED, layout
from tandem_client.plan import from_response


class Layouts(unittest.TestCase):
    def test_sizes_alignments_and_offsets_are_the_published_ones(self):
        for struct, expected in PUBLISHED.items():
            self.assertEqual(layout(struct), expected, struct.__name__)
        self.assertEqual(ctypes.sizeof(RequestHeader), 16)
        self.assertEqual(ctypes.sizeof(DeviationRequest), 1080)
        self.assertEqual(ctypes.sizeof(PlanResponse), 8800)

    def test_type_names_carry_the_versions(self):
        self.assertEqual(RequestHeader.type_name(), "tandem::RequestHeader.v1")
        self.assertEqual(DeviationRequest.type_name(), "tandem::DeviationRequest.v1")
        self.assertEqual(PlanResponse.type_name(), "tandem::PlanResponse.v2")

    def test_a_u128_listener_id_round_trips(self):
        header = RequestHeader()
        value = (0x0123_4567_89AB_CDEF << 64) | 0xFEDC_BA98_7654_3210
        header.wake_listener = value
        self.assertEqual(header.wake_listener, value)
        self.assertEqual(bytes(header)[:8], (0xFEDC_BA98_7654_3210).to_bytes(8, "little"))


class Vocabulary(unittest.TestCase):
    def test_codes_and_names_are_rusts(self):
        statuses = [(1, "ok"), (2, "fallback"), (3, "infeasible"), (4, "no_plan"),
                    (5, "bad_request")]
        self.assertEqual([(m.value, str(m)) for m in PlanStatus], statuses)
        self.assertEqual([(m.value, str(m)) for m in Planner],
                         [(1, "rrt"), (2, "guided"), (3, "lattice"), (4, "sweep")])
        reasons = (
            "empty_path path_too_long non_finite missing_deadline unknown_code deadline_passed "
            "overloaded internal unsupported too_few_points start_blocked path_blocked "
            "no_passage out_of_range zero_length reserved_not_zero deadline_too_short"
        ).split()
        self.assertEqual([str(m) for m in ErrorReason], reasons)
        self.assertEqual([m.value for m in ErrorReason], list(range(1, 18)))

    def test_only_ok_and_fallback_are_usable(self):
        self.assertEqual([s for s in PlanStatus if s.usable], [PlanStatus.OK, PlanStatus.FALLBACK])

    def test_planner_preferences(self):
        names = ("auto", "rrt", "guided", "lattice", "sweep")
        self.assertEqual([check_planner(p) for p in names], [1, 2, 3, 4, 5])
        self.assertEqual(check_planner(Planner.SWEEP), 5)
        with self.assertRaises(InvalidRequest) as e:
            check_planner("rtt")
        self.assertEqual(e.exception.reason, ErrorReason.UNKNOWN_CODE)


GOOD = [(0.0, 0.0), (1.0, 0.0)]


class ClientSideChecks(unittest.TestCase):
    """The server's rules (client/types/src/deviation.rs), with the server's reasons."""

    def refused(self, theta0, path):
        with self.assertRaises(InvalidRequest) as e:
            check_deviation(theta0, path)
        return e.exception.reason

    def test_bad_deviations_get_the_servers_reasons(self):
        cases = [
            (0.0, [], ErrorReason.EMPTY_PATH),
            (0.0, [(0.0, 0.0)], ErrorReason.TOO_FEW_POINTS),
            (0.0, [(float(i), 0.0) for i in range(65)], ErrorReason.PATH_TOO_LONG),
            (math.nan, GOOD, ErrorReason.NON_FINITE),
            (0.0, [(0.0, 0.0), (math.inf, 0.0)], ErrorReason.NON_FINITE),
            (1e4 + 1, GOOD, ErrorReason.OUT_OF_RANGE),
            (0.0, [(-1.7e308, 0.0), (1.7e308, 0.0)], ErrorReason.OUT_OF_RANGE),
            (0.0, [(0.0, 0.0), (0.0, 1e5 + 1)], ErrorReason.OUT_OF_RANGE),
            (0.0, [(1.0, 1.0)] * 3, ErrorReason.ZERO_LENGTH),
            (0.0, [(0.0, 0.0), (5e-324, 0.0)], ErrorReason.ZERO_LENGTH),
        ]
        for theta0, path, reason in cases:
            with self.subTest(reason=str(reason), theta0=theta0, n=len(path)):
                self.assertEqual(self.refused(theta0, path), reason)

    def test_the_edges_of_the_ranges_pass(self):
        self.assertEqual(check_deviation(-9999.0, [(-1e5, 1e5), (-99_999.0, 1e5)])[0], -9999.0)
        self.assertEqual(len(check_deviation(0, [(float(i), 0) for i in range(64)])[1]), 64)


class ResponseValidation(unittest.TestCase):
    def response(self, **fields):
        raw = PlanResponse(
            request_id=7, status=PlanStatus.OK, planner=Planner.SWEEP, waypoint_len=2, vertex_len=2
        )
        raw.waypoints[1][0], raw.waypoints[1][1] = 2.0, 0.5
        for name, value in fields.items():
            setattr(raw, name, value)
        return raw

    def test_a_good_response_becomes_a_plan(self):
        plan = from_response(self.response(flags=FLAG_BELOW_MARGIN))
        self.assertTrue(plan.usable)
        self.assertEqual(plan.waypoints, [(0.0, 0.0), (2.0, 0.5)])
        self.assertEqual((plan.planner, plan.reason, plan.reach_s, plan.below_margin),
                         (Planner.SWEEP, None, None, True))
        infeasible = from_response(self.response(
            status=PlanStatus.INFEASIBLE, reason=13, reach_s=1.5, flags=FLAG_REACH_S,
            waypoint_len=0,
        ))
        self.assertEqual((infeasible.usable, infeasible.reason, infeasible.reach_s),
                         (False, ErrorReason.NO_PASSAGE, 1.5))

    def test_malformed_responses_are_refused(self):
        for fields in [{"status": 0}, {"status": 9}, {"planner": 9}, {"reason": 99},
                       {"waypoint_len": 257}, {"vertex_len": 65}, {"waypoint_len": 0},
                       {"time_ms": math.nan}]:
            with self.subTest(fields=str(fields)), self.assertRaises(BadResponse):
                from_response(self.response(**fields))


if __name__ == "__main__":
    unittest.main()
