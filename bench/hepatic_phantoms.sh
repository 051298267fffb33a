#!/usr/bin/env bash
# Issue 14 on phantoms other than seed 003's: every scenario under
# scenarios/study_hepatic/ (written by bench/hepatic_phantoms.py: branch
# angles 45-80 deg, turns of 18-45 mm, depths 11-28 mm, 4-7 mm vessels,
# flat and strongly curved surfaces, 3-8 mm breathing) x fused and raw
# kinematics, procedures/hepatic_vessel_following.yaml at its defaults, two
# runs at a time; the table of outcome, bifurcation and errors (phantoms.md).
# Usage: bench/hepatic_phantoms.sh [OUT_DIR]   (default out/hepatic_phantoms)
# PHANTOMS=scenarios/study_hepatic_held_out runs the held-out set instead
# (bench/hepatic_phantoms.py --held-out).
set -euo pipefail
cd "$(dirname "$0")/.."
out=${1:-out/hepatic_phantoms}
mkdir -p "$out"
cargo build --release -q
bin=${CARGO_TARGET_DIR:-target}/release/sonotree
jobs=()
for f in "${PHANTOMS:-scenarios/study_hepatic}"/*.yaml; do
  for kin in fused raw; do jobs+=("$f $kin"); done
done
run() {
  set -- $1
  local name code=0
  name="$(basename "$1" .yaml)_$2"
  rm -f "$out/$name.json"
  "$bin" run procedures/hepatic_vessel_following.yaml -q --scenario "$1" --set "kinematics=$2" \
    --report "$out/$name.json" 2>"$out/$name.log" || code=$?
  [ "$code" = 0 ] || echo "$name: exit $code" >&2
}
export RAYON_NUM_THREADS=${RAYON_NUM_THREADS:-1}
export -f run; export bin out
printf '%s\n' "${jobs[@]}" | xargs -P 2 -I{} bash -c 'run "{}"'
python3 bench/hepatic_table.py --runs-only "$out"/*.json | tee "$out/phantoms.md"
