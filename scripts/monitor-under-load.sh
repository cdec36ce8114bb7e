#!/usr/bin/env bash
# How late `tandem monitor` fires when every core is busy: N deviations with a DEADLINE_MS
# deadline each, none answered, while `stress-ng --cpu $(nproc)` saturates the machine; once
# with the monitor under SCHED_FIFO (its default) and once with --no-realtime. Prints one JSON
# line per run: how the deadline thread was scheduled and the lateness quantiles (µs). Where
# cyclictest (Debian: rt-tests) is installed, a last line gives the platform's own wake-up
# latency at the monitor's priority under the same load, 60 s at 1 kHz: no program can fire
# sooner after its deadline than the kernel (and, in a VM, the hypervisor) wakes it.
#
#   scripts/monitor-under-load.sh [N=200] [DEADLINE_MS=50]
#
# Needs stress-ng (Debian: apt-get install stress-ng) and a release build
# (cargo build --release --bin tandem).
set -euo pipefail
cd "$(dirname "$0")/.."
n=${1:-200}
deadline_ms=${2:-50}
tandem=${TANDEM:-target/release/tandem}
command -v stress-ng >/dev/null || { echo "stress-ng is not installed (apt-get install stress-ng)" >&2; exit 2; }
[ -x "$tandem" ] || { echo "$tandem not found: cargo build --release --bin tandem" >&2; exit 2; }

stress-ng --cpu "$(nproc)" --timeout $((n * (deadline_ms + 20) / 1000 * 2 + 100))s --quiet &
hog=$!
trap 'kill $hog 2>/dev/null || true' EXIT
sleep 2

for mode in realtime normal; do
  flag=""
  [ "$mode" = normal ] && flag="--no-realtime"
  # One deviation every DEADLINE_MS + 20 ms, so that each fires alone.
  for i in $(seq 1 "$n"); do
    echo "watch $i $deadline_ms"
    sleep "$(awk "BEGIN { print ($deadline_ms + 20) / 1000 }")"
  done | "$tandem" monitor --service "monitor-load-$$" $flag 2>/dev/null | python3 -c '
import json, sys
mode, n = sys.argv[1], int(sys.argv[2])
late, started = [], {}
for line in sys.stdin:
    e = json.loads(line)
    if e["event"] == "started":
        started = e
    elif e["event"] == "stop" and e["reason"] == "deadline_missed":
        late.append(e["late_us"])
late.sort()
q = lambda p: late[min(len(late) - 1, int(p * len(late)))] if late else None
print(json.dumps({"mode": mode, "scheduling": started.get("scheduling"), "warning": started.get("warning"),
                  "deviations": n, "fired": len(late), "over_1ms": sum(1 for x in late if x > 1000), "late_us": {"p50": q(0.5), "p99": q(0.99), "max": q(1.0)}}))
' "$mode" "$n"
done

if command -v cyclictest >/dev/null; then
  cyclictest -q -m -p 80 -t 1 -i 1000 -l 60000 -h 100000 | python3 -c '
import json, sys
late = []
for line in sys.stdin:
    if line[:1].isdigit():
        us, count = (int(x) for x in line.split()[:2])
        late += [us] * count
late.sort()
q = lambda p: late[min(len(late) - 1, int(p * len(late)))] if late else None
print(json.dumps({"mode": "cyclictest", "scheduling": "real_time", "wakeups": len(late),
                  "over_1ms": sum(1 for x in late if x > 1000), "late_us": {"p50": q(0.5), "p99": q(0.99), "max": q(1.0)}}))
'
fi
