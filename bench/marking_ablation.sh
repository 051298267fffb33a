#!/usr/bin/env bash
# What misplaces the marking plan (README, "Tumour margin marking"): issue 16's
# 15 DPP scans (bench/marking_study.py's starts) with each of the probe arm's
# errors switched off in turn in its scenario, two runs at a time; prints the
# mean pose shift (scan_pose_shift_mm), centroid error, FDR and TPR per row.
# Usage: bench/marking_ablation.sh [OUT_DIR]   (default out/marking_ablation)
set -euo pipefail
cd "$(dirname "$0")/.."
out=${1:-out/marking_ablation}
cargo build --release -q
bin=${CARGO_TARGET_DIR:-target}/release/sonotree
export RAYON_NUM_THREADS=${RAYON_NUM_THREADS:-1} bin
rows=(
  "as shipped|"
  "no homing error|  homing_sd: [0 deg, 0 deg, 0 mm]\n  proximal_offset: [0 deg, 0 deg, 0 mm]\n"
  "no servo lag or deadband|  servo_lag: 0 ms\n  servo_deadband: [0 deg, 0 deg, 0 mm]\n"
  "no proximal compliance|  proximal_compliance: [0 rad/Nm, 0 rad/Nm, 0 mm/N]\n"
  "probe seated exactly|  grasp_sd: [0 mm, 0 deg]\n"
  "no wrist play or compliance|  backlash: 0 deg\n  compliance: 0 rad/Nm\n"
  "all of these off|  homing_sd: [0 deg, 0 deg, 0 mm]\n  proximal_offset: [0 deg, 0 deg, 0 mm]\n  servo_lag: 0 ms\n  servo_deadband: [0 deg, 0 deg, 0 mm]\n  proximal_compliance: [0 rad/Nm, 0 rad/Nm, 0 mm/N]\n  grasp_sd: [0 mm, 0 deg]\n  backlash: 0 deg\n  compliance: 0 rad/Nm\n"
)
echo "| probe arm | pose shift, mm | centroid error, mm | DPP FDR | DPP TPR |"
echo "|---|---|---|---|---|"
for i in "${!rows[@]}"; do
  label=${rows[$i]%%|*}; extra=${rows[$i]#*|}
  dir="$out/$i"; rm -rf "$dir"; mkdir -p "$dir"
  # The scan's scenario files end in their `arm:` block: the keys go under it.
  python3 bench/marking_study.py "$dir" | awk '$2 == "dpp" { print $1 }' > "$dir/list.txt"
  while read -r f; do printf "%b" "$extra" >> "$f"; done < "$dir/list.txt"
  xargs -P 2 -I{} bash -c 'f={}; "$bin" run procedures/tumor_margin_marking.yaml -q --scenario "$f" --set projection=dpp --report "${f%.yaml}.json" > /dev/null 2> "${f%.yaml}.log" || true' < "$dir/list.txt"
  python3 - "$dir" "$label" <<'PY'
import glob, json, statistics, sys
rows = []
for f in sorted(glob.glob(sys.argv[1] + "/*.json")):
    m = json.load(open(f))["metrics"].get("marking", {})
    if "fdr" in m:
        rows.append((m["scan_pose_shift_mm"], m["centroid_error_mm"], m["fdr"], m["tpr"]))
mean = [statistics.mean(r[i] for r in rows) for i in range(4)] if rows else [float("nan")] * 4
print(f"| {sys.argv[2]} ({len(rows)} plans) | {mean[0]:.2f} | {mean[1]:.2f} | {mean[2]:.3f} | {mean[3]:.3f} |")
PY
done
