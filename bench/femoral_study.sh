#!/usr/bin/env bash
# Seed 002's volunteer study in simulation: 7 volunteers x 2 trackers x 3
# seeds of procedures/femoral_doppler_scan.yaml, summarised per tracker and
# plotted (volunteer 1, seed 1, both trackers). Two runs at a time.
# Usage: bench/femoral_study.sh [OUT_DIR]   (default out/femoral_study)
set -euo pipefail
cd "$(dirname "$0")/.."
out=${1:-out/femoral_study}
mkdir -p "$out"
cargo build --release -q
bin=target/release/sonotree
jobs=()
for v in 1 2 3 4 5 6 7; do
  for tracker in doppler template; do
    for seed in 1 2 3; do
      jobs+=("$v $tracker $seed")
    done
  done
done
run() {
  set -- $1
  "$bin" run procedures/femoral_doppler_scan.yaml -q --scenario "femoral_volunteer_$1" --set "tracker=$2" \
    --seed "$3" --report "$out/v$1_$2_s$3.json" 2>/dev/null || echo "volunteer $1, $2, seed $3: exit $?" >&2
}
export -f run; export bin out
printf '%s\n' "${jobs[@]}" | xargs -P 2 -I{} bash -c 'run "{}"'
"$bin" summarize "$out"/v*.json --by tracker
"$bin" plot "$out/v1_doppler_s1.json" "$out/v1_template_s1.json" -o "$out/femoral_v1.svg"
