#!/usr/bin/env bash
# The service's answer margin when every core is busy: `tandem serve` on MAP answering
# `tandem load` (4 clients × 50 Hz, deadline DEADLINE_MS, for SECONDS) while
# `stress-ng --cpu $(nproc)` saturates the machine; once with the service's and the clients'
# threads under SCHED_FIFO (--realtime) and once without. Prints one JSON line per run: lost
# and late answers and the margin (deadline − arrival, ms) at p50, p1, p0.1 and the minimum.
# The service aims to answer 3 ms (its response margin) before the deadline.
#
#   scripts/service-under-load.sh [SECONDS=30] [DEADLINE_MS=8] [MAP=built-in floor plan]
#
# Needs stress-ng (Debian: apt-get install stress-ng) and a release build
# (cargo build --release --bin tandem).
set -euo pipefail
cd "$(dirname "$0")/.."
seconds=${1:-30}
deadline_ms=${2:-8}
map=${3:-}
tandem=${TANDEM:-target/release/tandem}
command -v stress-ng >/dev/null || { echo "stress-ng is not installed (apt-get install stress-ng)" >&2; exit 2; }
[ -x "$tandem" ] || { echo "$tandem not found: cargo build --release --bin tandem" >&2; exit 2; }
map_args=()
[ -n "$map" ] && map_args=(--map "$map")

stress-ng --cpu "$(nproc)" --timeout $((2 * seconds + 120))s --quiet &
hog=$!
serve=""
trap 'kill $hog $serve 2>/dev/null || true' EXIT
out=$(mktemp -d)
for mode in realtime normal; do
  flag=()
  [ "$mode" = realtime ] && flag=(--realtime)
  service="service-load-$$-$mode"
  RUST_LOG=error "$tandem" serve "${map_args[@]}" --service "$service" "${flag[@]}" &
  serve=$!
  "$tandem" load "${map_args[@]}" --service "$service" --clients 4 --rate 50 --seconds "$seconds" \
    --deadline-ms "$deadline_ms" "${flag[@]}" --out "$out/$mode.json" 2>/dev/null
  kill -INT "$serve"; wait "$serve" || true
  python3 -c '
import json, sys
s = json.load(open(sys.argv[2]))["summary"]
print(json.dumps({"mode": sys.argv[1], "sent": s["sent"], "lost": s["lost"], "late": s["deadline_missed"],
                  "margin_ms": s["margin_ms"], "latency_ms": s["latency_ms"], "statuses": s["statuses"], "errors": s["errors"]}))
' "$mode" "$out/$mode.json"
done
rm -rf "$out"
