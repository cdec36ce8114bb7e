#!/usr/bin/env bash
# Reproduces the shipped GuidanceNet (models/default): the map-prepared `cspace` network,
# trained on the sweep's centred plans at the paper's scale. LABELS=sweep|rrt|lattice trains
# on other labels (README "Labels that guide" compares them).
#
# Data: 24 generated buildings (seeds 101-124) and the real floors in ../shared/maps (Intel
# lab, UT ACES, the four UT GDC floors, Willow Garage at 5 cm), 64 windows × 25 starts × 10
# paths each (the paper's protocol, SPEC §9): ~320 000 labelled samples. Generated buildings
# 121-124 are held apart for validation; training stops when their angular error has not
# improved for 4 epochs. Without ../shared/maps it uses the generated buildings only.
#
# Usage: [LABELS=centre] scripts/train-default-model.sh [WORK_DIR]   (default target/default-model)
# Then: cp WORK_DIR/model/model.{json,safetensors} models/default/ && cargo build --release
set -euo pipefail
cd "$(dirname "$0")/.."
work=${1:-target/default-model}
labels=${LABELS:-centre}
cargo build --release -q --bin tandem
bin=target/release/tandem
maps=()
for seed in $(seq 101 124); do maps+=("generated:seed=$seed"); done
shared=../shared/maps
for m in intel_lab/intel.yaml ut_aces/aces.yaml utexas_gdc/1.yaml utexas_gdc/2.yaml utexas_gdc/3.yaml \
    utexas_gdc/4.yaml willow_garage/willow-full-0.05.yaml; do
    if [[ -f "$shared/$m" ]]; then maps+=("$shared/$m"); else echo "note: $shared/$m missing, left out" >&2; fi
done
$bin dataset --out "$work/data" --maps "${maps[@]}" --windows 64 --starts 25 --paths 10 --labels "$labels" --seed 1
$bin train --data "$work/data" --out "$work/model" --arch cspace --epochs 100 --patience 4 --batch 64 --seed 1 \
    --val-maps generated:seed=121 generated:seed=122 generated:seed=123 generated:seed=124
