#!/usr/bin/env bash
# Issue 10's physics tables: the femoral scan's tracking error against artery
# depth (10-45 mm), probe speed (3-20 mm/s), electronic noise and speckle
# grain, and with and without patient motion, for both trackers, on variants
# of volunteer 1 written into a temporary directory
# (bench/femoral_tables.py variant), with the release binary, two runs at a
# time. A variant the binary rejects (say, `motion:` before the simulator
# has it) is a row that says why, not the end of the script.
# Usage: bench/femoral_physics.sh [OUT_DIR]   (default out/femoral_physics)
# Seeds: SEEDS="1 2 3" (default 1). Rows: ROWS="depth speed noise speckle motion".
set -euo pipefail
cd "$(dirname "$0")/.."
out=${1:-out/femoral_physics}
seeds=${SEEDS:-1}
rows=${ROWS:-depth speed noise speckle motion}
trackers=${TRACKERS:-doppler template}
mkdir -p "$out"
cargo build --release -q
bin=${CARGO_TARGET_DIR:-target}/release/sonotree
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
tables=bench/femoral_tables.py
# One job per line: variable, value, scenario file, --set, tracker, seed.
jobs=()
add() { # variable value kind kind_value set
  local file="$tmp/$3_$4.yaml"
  [ -f "$file" ] || python3 "$tables" variant "$3" "$4" "$file"
  for tracker in $trackers; do
    for seed in $seeds; do
      jobs+=("$1|$2|$file|$5|$tracker|$seed")
    done
  done
}
for row in $rows; do
  case $row in
    depth) for d in 10 15 20 30 45; do add depth "$d mm" depth "$d" ""; done ;;
    speed) for s in 3 6 10 15 20; do add speed "$s mm/s" base 0 "scan_speed=${s}mm/s"; done ;;
    noise) for n in 3 6 12 24; do add "noise (grey levels)" "$n" noise "$n" ""; done ;;
    speckle) for k in 0.5 1 2; do add "speckle grain (x 0.3, 0.15, 0.6 mm)" "$k" speckle "$k" ""; done ;;
    motion)
      add "patient motion" still motion "0 mm" ""
      add "patient motion" "drift 1 mm (the preset)" base 0 ""
      add "patient motion" "drift 3 mm" motion "3 mm" "" ;;
    *) echo "unknown row '$row' (depth, speed, noise, speckle, motion)" >&2; exit 2 ;;
  esac
done
: >"$out/rows.tsv"
run() {
  IFS='|' read -r variable value file set tracker seed <<<"$1"
  local name report code=0
  name=$(printf '%s_%s_%s_s%s' "$variable" "$value" "$tracker" "$seed" | tr -c 'A-Za-z0-9_.\n-' '_')
  report="$out/$name.json"
  rm -f "$report"
  local args=(run procedures/femoral_doppler_scan.yaml -q --scenario "$file" --set "tracker=$tracker" --seed "$seed"
    --report "$report")
  [ -n "$set" ] && args+=(--set "$set")
  "$bin" "${args[@]}" 2>"$out/$name.log" || code=$?
  local note=""
  if [ ! -f "$report" ]; then
    # No report: the scenario or the arguments were refused; say why.
    note="not run: $(grep -m1 -v '^\s*$' "$out/$name.log" | sed "s#$tmp/##g" | tr '\t|' '  ' | cut -c1-160)"
    report="-"
  elif [ "$code" != 0 ]; then
    note="exit $code"
  fi
  printf '%s\t%s\t%s\t%s\t%s\n' "$variable" "$value" "$tracker" "$report" "$note" >>"$out/rows.tsv"
}
# Two runs at a time: one render thread each.
export RAYON_NUM_THREADS=${RAYON_NUM_THREADS:-1}
export -f run; export bin out tmp
printf '%s\n' "${jobs[@]}" | xargs -P 2 -I{} bash -c 'run "{}"'
# Rows in the order the jobs were listed, whichever finished first.
sorted="$tmp/rows.tsv"
for j in "${jobs[@]}"; do
  IFS='|' read -r variable value _ _ tracker _ <<<"$j"
  awk -F'\t' -v a="$variable" -v b="$value" -v c="$tracker" '$1 == a && $2 == b && $3 == c' "$out/rows.tsv"
done | awk '!seen[$0]++' >"$sorted"
python3 "$tables" physics "$sorted" | tee "$out/physics.md"
