#!/usr/bin/env bash
# How much faster than real time the whole femoral procedure runs against the
# built-in simulator (issue 10's speed target): each tracker, on 1 and on all
# render threads, the best of ROUNDS runs (default 3), on an idle machine.
#
#   bench/femoral_speed.sh            # prints a markdown table
#   ROUNDS=5 bench/femoral_speed.sh
set -euo pipefail
cd "$(dirname "$0")/.."
cargo build --release --quiet
bin=target/release/sonotree
rounds=${ROUNDS:-3}
cores=$(nproc)
out=$(mktemp -d)
trap 'rm -rf "$out"' EXIT

echo "| tracker | render threads | simulated s | wall s (best of $rounds) | x real time |"
echo "|---|---|---|---|---|"
for tracker in fused doppler template; do
    for threads in 1 "$cores"; do
        best=""
        for _ in $(seq "$rounds"); do
            start=$(date +%s.%N)
            RAYON_NUM_THREADS=$threads "$bin" run procedures/femoral_doppler_scan.yaml -q \
                --set tracker="$tracker" --report "$out/r.json" > /dev/null 2>&1 || true
            end=$(date +%s.%N)
            best=$(python3 -c "import sys; w=float(sys.argv[2])-float(sys.argv[1]); b=sys.argv[3]; print(min(w, float(b)) if b else w)" "$start" "$end" "$best")
        done
        sim=$(python3 -c "import json,sys; print(json.load(open(sys.argv[1]))['sim_time_s'])" "$out/r.json")
        python3 -c "import sys; s,w=float(sys.argv[3]),float(sys.argv[4]); print(f'| {sys.argv[1]} | {sys.argv[2]} | {s:.1f} | {w:.2f} | {s/w:.1f}x |')" \
            "$tracker" "$threads" "$sim" "$best"
    done
done
