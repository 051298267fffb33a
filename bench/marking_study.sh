#!/usr/bin/env bash
# Issue 16's study (seed 004 §IV, Table I): procedures/tumor_margin_marking.yaml
# on the three margin phantoms x 5 scans (bench/marking_study.py draws the
# starts) x DPP and CPP, two runs at a time: each run plans the margin from its
# scan and marks it; then the table beside the paper's.
# Usage: bench/marking_study.sh [OUT_DIR] [fused|raw]   (default out/marking_study, fused)
# SEGMENTATION=models/tumor_unet.onnx segments the tumour with that ONNX model
# instead of the classical method (issue 18), through `--set segmentation_model=...`.
set -euo pipefail
cd "$(dirname "$0")/.."
out=${1:-out/marking_study}
kin=${2:-fused}
mkdir -p "$out"
cargo build --release -q
bin=${CARGO_TARGET_DIR:-target}/release/sonotree
run() {
  set -- $1
  local name code=0
  name="$(basename "$1" .yaml)_$2"
  rm -f "$out/$name.json"
  "$bin" run procedures/tumor_margin_marking.yaml -q --scenario "$1" --set "projection=$2" --set "kinematics=$kin" \
    --set "segmentation_model=${SEGMENTATION:-}" --report "$out/$name.json" 2>"$out/$name.log" || code=$?
  [ "$code" = 0 ] || echo "$name: exit $code" >&2
}
export RAYON_NUM_THREADS=${RAYON_NUM_THREADS:-1}
export -f run; export bin out kin SEGMENTATION
python3 bench/marking_study.py "$out" | xargs -P 2 -I{} bash -c 'run "{}"'
python3 bench/marking_table.py "$out"/*.json | tee "$out/table.md"
