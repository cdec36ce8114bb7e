#!/usr/bin/env bash
# Plain RRT at the exact model against OMPL's RRT (the shared C++ harness), same cases, same
# run: for every real map in ../shared/maps, N deviations (the paper's protocol, seed 0),
# seeds 1-3 each, 1 s budget, 1 mm margin and a 2 m range for Tandem (OMPL's default range
# here is 2-2.8 m). Prints one line per map: cases solved and the median time and checks per
# solve of each planner, and their ratio. Every Tandem plan is checked by the reference checker.
#
#   scripts/rrt-vs-ompl.sh [N=60]
#
# Needs a release build (cargo build --release --bin tandem) and what
# ../shared/peers/ompl/run.sh installs on first use (libompl-dev, g++: needs root).
set -euo pipefail
cd "$(dirname "$0")/.."
n=${1:-60}
tandem=${TANDEM:-target/release/tandem}
[ -x "$tandem" ] || { echo "$tandem not found: cargo build --release --bin tandem" >&2; exit 2; }
out=$(mktemp -d)
trap 'rm -rf "$out"' EXIT
for map in ../shared/maps/intel_lab/intel.yaml ../shared/maps/ut_aces/aces.yaml \
  ../shared/maps/utexas_gdc/{1,2,3,4}.yaml ../shared/maps/willow_garage/willow-full-0.05.yaml; do
  name=$(basename "$(dirname "$map")")-$(basename "$map" .yaml)
  "$tandem" cases --map "$map" --n "$n" --seed 0 --out "$out/$name-cases.json" 2>/dev/null
  ompl=$(../shared/peers/ompl/run.sh "$map" "$out/$name-cases.json" "$out/$name-ompl.json" | tail -1)
  for seed in 1 2 3; do
    "$tandem" plan --map "$map" --cases "$out/$name-cases.json" --planner rrt --margin 0.001 --rrt-step 2 \
      --seed "$seed" --budget-ms 1000 --jobs 1 --out "$out/$name-rrt-$seed.json" 2>/dev/null
    cargo run --release -q -p tandem-tests --bin validate -- "$out/$name-rrt-$seed.json" --map "$map" >/dev/null \
      || { echo "$name seed $seed: invalid plans" >&2; exit 1; }
  done
  python3 - "$name" "$out" "$ompl" <<'PY'
import json, statistics, sys
name, out, ompl = sys.argv[1:4]
def runs(paths, ok=("ok", "fallback")):
    t, c, solved, total = [], [], set(), 0
    for path in paths:
        for i, p in enumerate(json.load(open(path))["cases"]):
            total += 1
            case = p.get("case", i)
            if p["status"] in ok:
                solved.add(case); t.append(p["stats"]["time_ms"]); c.append(p["stats"]["collision_checks"])
    return len(solved), total, statistics.median(t), statistics.median(c)
ts, tn, tt, tc = runs([f"{out}/{name}-rrt-{s}.json" for s in (1, 2, 3)])
os_, on, ot, oc = runs([f"{out}/{name}-ompl.json"], ok=("ok",))
print(f"{name}: tandem {ts} solved, median {tt:.3f} ms, {tc:.0f} checks | ompl {os_} solved, median {ot:.3f} ms, "
      f"{oc:.0f} checks | tandem/ompl {tt / ot:.2f}")
PY
done
