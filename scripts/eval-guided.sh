#!/usr/bin/env bash
# Plain vs guided RRT (the paper's Fig. 2) on buildings the network never saw:
#  1. trained on ../shared/maps buildings (aces, gdc floors 1-4, willow 0.05), validated on
#     generated floor plans, tested on the Intel lab (LABELS=lattice|rrt, default rrt);
#  2. the shipped model (generated floor plans only) on every real building.
# Usage: scripts/eval-guided.sh [OUT_DIR]   (default target/eval-guided)
set -euo pipefail
cd "$(dirname "$0")/.."
out=${1:-target/eval-guided}
maps=${MAPS:-../shared/maps}
labels=${LABELS:-rrt}
mkdir -p "$out"
cargo build --release -q --bin tandem
bin=target/release/tandem
train_maps=("$maps/ut_aces/aces.yaml" "$maps"/utexas_gdc/{1,2,3,4}.yaml "$maps/willow_garage/willow-full-0.05.yaml")
model="$out/model-real-$labels"
if [ ! -f "$model/model.json" ]; then
  $bin dataset --out "$out/data-real-$labels" --maps "${train_maps[@]}" --windows 30 --starts 25 --paths 4 --seed 1 --labels "$labels"
  $bin dataset --out "$out/data-val-$labels" --generated 2 --first-map-seed 201 --windows 30 --starts 25 --paths 4 --seed 2 --labels "$labels"
  $bin train --data "$out/data-real-$labels" --val-data "$out/data-val-$labels" --out "$model" --epochs 8 --seed 1
fi
$bin eval --model "$model" --test-maps "$maps/intel_lab/intel.yaml" --n 600 --seeds 5 --budget-ms 100 \
  --out "$out/real-$labels-on-intel.json" --plot "$out/real-$labels-on-intel.svg"
$bin eval --test-maps "$maps"/*/*.yaml --n 300 --seeds 5 --budget-ms 100 \
  --out "$out/default-on-real.json" --plot "$out/default-on-real.svg"
