#!/usr/bin/env bash
# Reproduces the shipped GuidanceNet (models/default) from generated floor plans only:
# 16 generated buildings (seeds 101-116), the last four held apart for validation.
# Labels: RRT plans with 64 shortcut attempts (measured to guide the search better than the
# lattice's least-rotation plans; see README).
# Usage: scripts/train-default-model.sh [WORK_DIR]   (default target/default-model)
# Then: cp WORK_DIR/model/model.{json,safetensors} models/default/ && cargo build --release
set -euo pipefail
cd "$(dirname "$0")/.."
work=${1:-target/default-model}
cargo build --release -q --bin tandem
bin=target/release/tandem
$bin dataset --out "$work/data" --generated 16 --first-map-seed 101 --windows 25 --starts 25 --paths 4 --seed 1 --labels rrt
$bin train --data "$work/data" --out "$work/model" --epochs 8 --seed 1
