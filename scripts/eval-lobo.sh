#!/usr/bin/env bash
# Leave-one-building-out on the real buildings of ../shared/maps (issue "GuidanceNet that
# earns its place"): for each building, a `cspace` GuidanceNet trained on the shipped
# model's data without that building (validated on generated buildings 121-124), then
# `tandem eval` (plain RRT, guided RRT, sweep; 5 seeds, 100 ms budget) on it.
# Needs the data of scripts/train-default-model.sh (WORK_DIR/data). TRAIN_ONLY=1 trains the
# missing folds and stops (e.g. two runs side by side, BUILDINGS="intel aces" and "gdc
# willow", then the evaluations alone).
# Usage: scripts/eval-lobo.sh [WORK_DIR] [OUT_DIR]   (defaults target/default-model, target/lobo)
# EPOCHS (default 40) and PATIENCE (default 4) bound each fold's training (until the
# validation error has not improved for PATIENCE epochs); N (default 150) deviations in all;
# MODELS (default OUT_DIR) holds the folds' models (trained there when missing); EVAL_ARGS go
# to every `tandem eval` (e.g. EVAL_ARGS=--no-project MODELS=target/lobo scripts/eval-lobo.sh
# target/default-model target/lobo-noproj: the same folds without the projection).
set -euo pipefail
cd "$(dirname "$0")/.."
work=${1:-target/default-model}
out=${2:-target/lobo}
epochs=${EPOCHS:-40}
patience=${PATIENCE:-4}
n=${N:-150}
m=../shared/maps
cargo build --release -q --bin tandem
bin=target/release/tandem
val=(generated:seed=121 generated:seed=122 generated:seed=123 generated:seed=124)
declare -A floors=(
  [intel]="$m/intel_lab/intel.yaml"
  [aces]="$m/ut_aces/aces.yaml"
  [gdc]="$m/utexas_gdc/1.yaml $m/utexas_gdc/2.yaml $m/utexas_gdc/3.yaml $m/utexas_gdc/4.yaml"
  [willow]="$m/willow_garage/willow-full-0.05.yaml"
)
for building in ${BUILDINGS:-intel aces gdc willow}; do
  read -r -a test_maps <<< "${floors[$building]}"
  model="${MODELS:-$out}/$building/model"
  if [ ! -f "$model/model.json" ]; then
    $bin train --data "$work/data" --exclude-maps "${test_maps[@]}" --val-maps "${val[@]}" --out "$model" \
      --arch cspace --epochs "$epochs" --patience "$patience" --batch 64 --seed 1
  fi
  [ -n "${TRAIN_ONLY:-}" ] && continue
  per_floor=$(( n / ${#test_maps[@]} ))
  mkdir -p "$out/$building"
  # shellcheck disable=SC2086 # EVAL_ARGS is a list of flags
  $bin eval --model "$model" --test-maps "${test_maps[@]}" --n "$per_floor" --seeds 5 --budget-ms 100 ${EVAL_ARGS:-} \
    --out "$out/$building/results.json" --plot "$out/$building/fig2.png" 2>&1 | tee "$out/$building/eval.log"
done
