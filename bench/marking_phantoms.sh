#!/usr/bin/env bash
# Issue 16 on tumours other than seed 004's: every scenario under
# scenarios/study_marking/ (written by bench/marking_phantoms.py) x DPP and
# CPP, procedures/tumor_margin_marking.yaml at its defaults, two runs at a
# time; the table of outcome, plan and marking (phantoms.md).
# Usage: bench/marking_phantoms.sh [OUT_DIR]   (default out/marking_phantoms)
set -euo pipefail
cd "$(dirname "$0")/.."
out=${1:-out/marking_phantoms}
mkdir -p "$out"
cargo build --release -q
bin=${CARGO_TARGET_DIR:-target}/release/sonotree
run() {
  set -- $1
  local name code=0
  name="$(basename "$1" .yaml)_$2"
  rm -f "$out/$name.json"
  "$bin" run procedures/tumor_margin_marking.yaml -q --scenario "$1" --set "projection=$2" \
    --report "$out/$name.json" 2>"$out/$name.log" || code=$?
  [ "$code" = 0 ] || echo "$name: exit $code: $(tail -1 "$out/$name.log")" >&2
}
export RAYON_NUM_THREADS=${RAYON_NUM_THREADS:-1}
export -f run; export bin out
for f in scenarios/study_marking/*.yaml; do for p in dpp cpp; do echo "$f $p"; done; done | xargs -P 2 -I{} bash -c 'run "{}"'
python3 bench/marking_table.py "$out"/*.json | tee "$out/phantoms.md"
