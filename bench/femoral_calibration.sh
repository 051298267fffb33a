#!/usr/bin/env bash
# Seed 002's volunteer study in simulation, the calibration of issue 10: the 7
# volunteer legs (scenarios/femoral_volunteer_N.yaml) x 2 trackers (doppler,
# template) x 3 seeds of procedures/femoral_doppler_scan.yaml at its defaults
# (the paper's parameters: T_d = 50 px, e_thr = 50 px, 5 N), with the release
# binary, two runs at a time. Writes one report per run and calibration.md:
# the paper's figures beside the simulation's (bench/femoral_tables.py), and
# plots volunteer 1, seed 1, both trackers.
# Usage: bench/femoral_calibration.sh [OUT_DIR]   (default out/femoral_calibration)
# A smaller study for a quick check: LEGS="1" SEEDS="1" bench/femoral_calibration.sh
set -euo pipefail
cd "$(dirname "$0")/.."
out=${1:-out/femoral_calibration}
legs=${LEGS:-1 2 3 4 5 6 7}
trackers=${TRACKERS:-doppler template}
seeds=${SEEDS:-1 2 3}
mkdir -p "$out"
cargo build --release -q
bin=${CARGO_TARGET_DIR:-target}/release/sonotree
jobs=()
for v in $legs; do
  for tracker in $trackers; do
    for seed in $seeds; do
      jobs+=("$v $tracker $seed")
    done
  done
done
run() {
  set -- $1
  local code=0
  rm -f "$out/v$1_$2_s$3.json"
  "$bin" run procedures/femoral_doppler_scan.yaml -q --scenario "femoral_volunteer_$1" --set "tracker=$2" \
    --seed "$3" --report "$out/v$1_$2_s$3.json" 2>"$out/v$1_$2_s$3.log" || code=$?
  [ "$code" = 0 ] || echo "volunteer $1, $2, seed $3: exit $code (see $out/v$1_$2_s$3.log)" >&2
}
# Two runs at a time: one render thread each.
export RAYON_NUM_THREADS=${RAYON_NUM_THREADS:-1}
export -f run; export bin out
printf '%s\n' "${jobs[@]}" | xargs -P 2 -I{} bash -c 'run "{}"'
reports=()
for j in "${jobs[@]}"; do
  set -- $j
  [ -f "$out/v$1_$2_s$3.json" ] && reports+=("$out/v$1_$2_s$3.json")
done
python3 bench/femoral_tables.py calibration "${reports[@]}" | tee "$out/calibration.md"
if [ -f "$out/v1_doppler_s1.json" ] && [ -f "$out/v1_template_s1.json" ]; then
  "$bin" plot "$out/v1_doppler_s1.json" "$out/v1_template_s1.json" -o "$out/femoral_v1.svg"
fi
