#!/usr/bin/env bash
# Issue 13's tick table: every shipped procedure run in real time
# (`sonotree run --realtime`, 1 ms ticks on the monotonic clock, the
# simulator rendering its frames on a thread of its own and perception on
# workers), with the duration of the tick's work (p50, p99, max), how late
# ticks started after their deadline (the period's jitter) and the overruns.
# Run it on an idle machine: another process's load shows up as lateness.
# Each run takes its procedure's simulated time in wall time (about 2.5
# minutes for all).
# Usage: bench/realtime_ticks.sh [OUT_DIR]   (default out/realtime_ticks)
set -euo pipefail
cd "$(dirname "$0")/.."
out=${1:-out/realtime_ticks}
mkdir -p "$out"
cargo build --release -q
bin=${CARGO_TARGET_DIR:-target}/release/sonotree
for p in procedures/*.yaml; do
  name=$(basename "$p" .yaml)
  "$bin" run "$p" --realtime -q --report "$out/$name.json" 2>"$out/$name.log" || true
done
python3 - "$out" <<'EOF'
import glob, json, os, sys
print("| procedure | ticks | work p50 us | work p99 us | work max us | start late p99 us | start late max us | overruns (> 1 ms) | outcome |")
print("|---|---|---|---|---|---|---|---|---|")
for path in sorted(glob.glob(os.path.join(sys.argv[1], "*.json"))):
    r = json.load(open(path))
    t = r.get("tick_timing")
    if not t:
        continue
    us = lambda k: f"{t[k] * 1e6:.0f}"
    overruns = sum(1 for e in r["events"] if e["kind"] == "overrun")
    print(f"| {r['procedure']} | {t['ticks']} | {us('duration_p50_s')} | {us('duration_p99_s')} | {us('duration_max_s')} "
          f"| {us('late_p99_s')} | {us('late_max_s')} | {overruns} | {r['outcome']} |")
EOF
