#!/usr/bin/env python3
"""Rewrites the plans of a plans file as a network's sequence would give them, for `validate`.

How tolerant are labels to a prediction a few degrees off, and what does a plan lose when
taken at the path's vertices only? (README, "Leave one building out".)

  scripts/resample-plans.py PLANS.json OUT.json [--turn-deg SIGMA] [--every STEP] [--seed S]
  cargo run --release -p tandem-tests --bin validate -- OUT.json --map M.yaml

Each usable plan becomes a plan linear between θ taken at the path's vertices (the default)
or every STEP metres of s (`--every`); `--turn-deg` adds Gaussian noise (seeded) to every
vertex but the first, then clamps each step to the turn-rate bound. PLANS.json is a plans
file (`tandem plan --out`, a list or `{"cases": [...]}`) or `tandem eval`'s results.json (its
sweep plans). Needs only the Python standard library.
"""
import argparse
import bisect
import json
import math
import random


def plans_of(data):
    if isinstance(data, list):
        return data
    if "plans" in data:  # tandem eval's results: the sweep's plans
        return [p for p in data["plans"] if p.get("planner") == "sweep"]
    return data["cases"]


def theta_at(waypoints, s):
    ss = [w[0] for w in waypoints]
    i = bisect.bisect_right(ss, s) - 1
    if i >= len(ss) - 1:
        return waypoints[-1][1]
    (s0, t0), (s1, t1) = waypoints[i], waypoints[i + 1]
    return t0 + (t1 - t0) * (s - s0) / (s1 - s0)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("plans")
    ap.add_argument("out")
    ap.add_argument("--turn-deg", type=float, default=0.0, help="Gaussian noise per vertex (degrees)")
    ap.add_argument("--every", type=float, help="sample every STEP m of s instead of at the vertices")
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args()
    rng = random.Random(args.seed)
    out = []
    for plan in plans_of(json.load(open(args.plans))):
        if plan["status"] not in ("ok", "fallback"):
            continue
        w = plan["waypoints"]
        length = w[-1][0]
        if args.every:
            n = max(1, round(length / args.every))
            s = [length * k / n for k in range(n + 1)]
        else:
            path = plan["human_path"]
            s = [0.0]
            for a, b in zip(path, path[1:]):
                s.append(s[-1] + math.dist(a, b))
            s[-1] = length
        theta = [theta_at(w, x) for x in s]
        sigma = math.radians(args.turn_deg)
        theta = [theta[0]] + [t + rng.gauss(0.0, sigma) if sigma else t for t in theta[1:]]
        k = plan["system"]["max_turn_rate"]
        for i in range(1, len(theta)):
            bound = k * (s[i] - s[i - 1]) * (1 - 1e-9)
            theta[i] = theta[i - 1] + max(-bound, min(bound, theta[i] - theta[i - 1]))
        out.append(dict(plan, waypoints=[[a, b] for a, b in zip(s, theta)], robot_path=[[0.0, 0.0]] * len(s)))
    json.dump(out, open(args.out, "w"))
    print(f"{len(out)} plans written to {args.out}")


if __name__ == "__main__":
    main()
