#!/usr/bin/env bash
# Issue 14's study, after seed 003's evaluation: procedures/hepatic_vessel_following.yaml
# on the branched phantom, 10 scans controlled by IMU-fused kinematics and 10
# by encoder kinematics alone. Like the paper's, each scan starts over the
# branch's straight end, above the surface, with the image normal turned off
# the centre line, to one side in half of the scans and to the other in the
# rest (6-15 deg), and a millimetre or two to the side; seed k also draws the
# sensor noise. Every run reports both reconstructions (fused and raw) of
# its own scan against the true centre line, as the paper compares them.
# Usage: bench/hepatic_study.sh [OUT_DIR]   (default out/hepatic_study)
# SEED_OFFSET=100 runs seeds 101..110 instead (the development set): other
# noise, other sideways offsets, and the same 6-15 deg headings dealt to
# the runs in another order, so each lands on the other side in half of them.
# SEGMENTATION=models/vessel_unet.onnx segments with that ONNX model instead of
# the classical method (issue 18), through `--set segmentation_model=...`;
# COUPLING=models/coupling_dcnet.onnx classifies the coupling with that model
# (seed 003's DC-Net) through `--set coupling_model=...`.
set -euo pipefail
cd "$(dirname "$0")/.."
out=${1:-out/hepatic_study}
mkdir -p "$out"
cargo build --release -q
bin=${CARGO_TARGET_DIR:-target}/release/sonotree
jobs=()
offset=${SEED_OFFSET:-0}
stride=$(( offset == 0 ? 1 : 7 ))
for j in 1 2 3 4 5 6 7 8 9 10; do
  k=$(( offset + j ))
  sign=$(( k % 2 == 1 ? 1 : -1 ))
  heading=$(( sign * (6 + (j - 1) * stride % 10) ))
  # x of the preset's start (-3.6 mm) moved by up to 2 mm either way.
  x=$(python3 -c "print(round(-3.6 + 0.4 * ((3 * $k) % 11 - 5), 1))")
  scen="$out/start_$k.yaml"
  sed -e "s|^seed: 300|seed: $((300 + k))|" \
      -e "s|^arm:|arm:\n  start: { x: $x mm, y: 45.7 mm, above: 5 mm, heading: $heading deg }|" \
      scenarios/hepatic_branched.yaml > "$scen"
  for kin in fused raw; do jobs+=("$scen $kin $k"); done
done
run() {
  set -- $1
  local name="$2_$3" code=0
  rm -f "$out/$name.json"
  "$bin" run procedures/hepatic_vessel_following.yaml -q --scenario "$1" --set "kinematics=$2" --seed "$3" \
    --set "segmentation_model=${SEGMENTATION:-}" --set "coupling_model=${COUPLING:-}" \
    --report "$out/$name.json" 2>"$out/$name.log" || code=$?
  [ "$code" = 0 ] || echo "$name: exit $code" >&2
}
export RAYON_NUM_THREADS=${RAYON_NUM_THREADS:-1}
export -f run; export bin out SEGMENTATION COUPLING
printf '%s\n' "${jobs[@]}" | xargs -P 2 -I{} bash -c 'run "{}"'
python3 bench/hepatic_table.py "$out"/fused_*.json "$out"/raw_*.json | tee "$out/study.md"
