#!/usr/bin/env bash
# Issue 10's varied legs: every scenario under scenarios/study/ (deep, shallow,
# tortuous, S-shaped, stenosis, near-occlusion, occlusion, a profunda branch,
# soft, stiff, weak flow, slow heart, a restless patient, noisy, wide, narrow,
# thick fat, a slender thigh) x both trackers x SEEDS (default 1) of
# procedures/femoral_doppler_scan.yaml at its defaults, with the release
# binary, two runs at a time; a table of outcome, guard events and tracking
# error against the named target on every frame (legs.md).
# Usage: bench/femoral_legs.sh [OUT_DIR]   (default out/femoral_legs)
set -euo pipefail
cd "$(dirname "$0")/.."
out=${1:-out/femoral_legs}
seeds=${SEEDS:-1}
trackers=${TRACKERS:-fused doppler template}
mkdir -p "$out"
cargo build --release -q
bin=${CARGO_TARGET_DIR:-target}/release/sonotree
jobs=()
for f in scenarios/study/*.yaml; do
  for tracker in $trackers; do
    for seed in $seeds; do
      jobs+=("$f $tracker $seed")
    done
  done
done
run() {
  set -- $1
  local name code=0
  name="$(basename "$1" .yaml)_$2_s$3"
  rm -f "$out/$name.json"
  "$bin" run procedures/femoral_doppler_scan.yaml -q --scenario "$1" --set "tracker=$2" --seed "$3" \
    --report "$out/$name.json" 2>"$out/$name.log" || code=$?
  [ "$code" = 0 ] || echo "$name: exit $code" >&2
}
# Two runs at a time: one render thread each.
export RAYON_NUM_THREADS=${RAYON_NUM_THREADS:-1}
export -f run; export bin out
printf '%s\n' "${jobs[@]}" | xargs -P 2 -I{} bash -c 'run "{}"'
python3 bench/femoral_tables.py legs "$out"/*.json | tee "$out/legs.md"
python3 bench/femoral_tables.py legs-summary "$out"/*.json | tee "$out/summary.md"
