#!/usr/bin/env bash
# Plain RRT against the lattice yardstick on every map of ../shared/maps (issue: planning core).
# Usage: scripts/eval-core.sh [OUT_DIR]   (default target/eval-core)
set -euo pipefail
cd "$(dirname "$0")/.."
out=${1:-target/eval-core}
maps=${MAPS:-../shared/maps}
mkdir -p "$out"
cargo build --release -q -p tandem -p tandem-tests
bin=target/release
for yaml in "$maps"/*/*.yaml; do
  name=$(basename "$(dirname "$yaml")")-$(basename "$yaml" .yaml)
  echo "== $name"
  $bin/tandem cases --map "$yaml" --n 150 --seed 1 --out "$out/$name-cases.json"
  $bin/tandem plan --map "$yaml" --cases "$out/$name-cases.json" --planner rrt --budget-ms 100 --jobs 1 --out "$out/$name-rrt.json" 2>/dev/null
  $bin/tandem plan --map "$yaml" --cases "$out/$name-cases.json" --planner lattice --out "$out/$name-lattice.json" 2>/dev/null
  $bin/compare "$out/$name-rrt.json" "$out/$name-lattice.json"
  $bin/validate "$out/$name-rrt.json" | tail -1
  $bin/validate "$out/$name-lattice.json" | tail -1
done
