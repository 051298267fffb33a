#!/usr/bin/env bash
# Issue 15's study, after seed 000's evaluation: procedures/tcar_catheter_insertion.yaml
# on the carotid phantom, one run per seed, each with its own patient shift
# between the pre-operative sweep and the operation, drawn at random
# (translation up to 5 mm each way in the horizontal plane, rotation about
# the vertical up to 12 deg either way and tilts up to 1.5 deg); seed k also
# draws the image and sensor noise and the catheter's sticky spots.
# Every figure is measured against the simulator's ground truth.
# Usage: bench/tcar_study.sh [RUNS] [OUT_DIR]   (default 12 runs, out/tcar_study)
# SEED_OFFSET=100 runs seeds 101.. instead of 1.. (the development set).
# SEGMENTATION=models/carotid_unet.onnx segments the sweeps with that ONNX model
# instead of the classical method (issue 18), through `--set segmentation_model=...`.
set -euo pipefail
cd "$(dirname "$0")/.."
runs=${1:-12}
out=${2:-out/tcar_study}
offset=${SEED_OFFSET:-0}
mkdir -p "$out"
cargo build --release -q
bin=${CARGO_TARGET_DIR:-target}/release/sonotree
for k in $(seq $((offset + 1)) $((offset + runs))); do
  python3 - "$k" "$out/shift_$k.yaml" <<'PY'
import random, sys
k, path = int(sys.argv[1]), sys.argv[2]
rng = random.Random(1000 + k)
x, y = rng.uniform(-5, 5), rng.uniform(-5, 5)
roll, pitch, yaw = rng.uniform(-1.5, 1.5), rng.uniform(-1.5, 1.5), rng.uniform(-12, 12)
with open(path, "w") as f:
    f.write(f"scenario: tcar_study_{k}\npreset: tcar_carotid\nseed: {k}\n")
    f.write(f'patient_shift: {{ translation: "{x:.2f}, {y:.2f}, 0 mm", rotation: "{roll:.2f}, {pitch:.2f}, {yaw:.2f} deg" }}\n')
PY
done
run() {
  local k=$1 code=0
  rm -f "$out/run_$k.json"
  "$bin" run procedures/tcar_catheter_insertion.yaml -q --scenario "$out/shift_$k.yaml" \
    --set "segmentation_model=${SEGMENTATION:-}" \
    --report "$out/run_$k.json" 2>"$out/run_$k.log" || code=$?
  [ "$code" = 0 ] || echo "run $k: exit $code" >&2
}
export RAYON_NUM_THREADS=${RAYON_NUM_THREADS:-1}
export -f run; export bin out SEGMENTATION
seq $((offset + 1)) $((offset + runs)) | xargs -P 2 -I{} bash -c 'run {}'
python3 bench/tcar_table.py "$out"/run_*.json | tee "$out/study.md"
