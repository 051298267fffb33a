#!/usr/bin/env python3
"""Tables of bench/hepatic_study.sh: one row per run, and the study beside
seed 003's Table (PSM kinematics vs IMU-fused, 10 scans each).

Usage: bench/hepatic_table.py [--runs-only] REPORT.json...
(--runs-only: the per-run table and the counts, without the paper's columns)
"""
import json
import os
import statistics
import sys


def load(path):
    with open(path) as f:
        r = json.load(f)
    name = os.path.basename(path)[:-5]
    return name, r, r.get("metrics", {}).get("hepatic", {})


def fmt(x, nd=2):
    return "-" if x is None else f"{x:.{nd}f}"


def main(args):
    runs_only = "--runs-only" in args
    runs = [load(p) for p in args if p != "--runs-only"]
    print("| run | control | outcome | bifurcation reached | path error fused mm | path error raw mm | normal error fused deg | normal error raw deg | alignment deg | coupling corrections | FSR max N |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for name, r, m in runs:
        print(f"| {name} | {r['params'].get('kinematics', '?')} | {r['outcome']['status'] if isinstance(r['outcome'], dict) else r['outcome']} "
              f"| {'yes' if m.get('bifurcation_reached') else 'no'} "
              f"| {fmt(m.get('path_error_fused_mean_mm'))} | {fmt(m.get('path_error_raw_mean_mm'))} "
              f"| {fmt(m.get('orientation_error_fused_mean_deg'))} | {fmt(m.get('orientation_error_raw_mean_deg'))} "
              f"| {fmt(m.get('alignment_error_mean_deg'), 1)} | {fmt(m.get('coupling_corrections'), 0)} | {fmt(m.get('fsr_force_max_n'))} |")
    print()
    if runs_only:
        for c in ("fused", "raw"):
            mine = [(r, m) for _, r, m in runs if r["params"].get("kinematics") == c]
            ok = sum(1 for r, m in mine if outcome(r) == "success" and m.get("bifurcation_reached"))
            wrong = sum(1 for r, m in mine if outcome(r) == "success" and not m.get("bifurcation_reached"))
            reached = sum(1 for _, m in mine if m.get("bifurcation_reached"))
            print(f"{c}: {ok} of {len(mine)} succeed at the bifurcation, {reached} reach it, {wrong} wrong successes")
        return
    print("| | paper, PSM kinematics | study, raw | paper, IMU-fused | study, fused |")
    print("|---|---|---|---|---|")

    def agg(key, control, reduce="mean"):
        vals = [m[key] for _, r, m in runs if r["params"].get("kinematics") == control and key in m]
        return vals

    def pm(key_mean, key_std, key_max, control):
        means = agg(key_mean, control)
        stds = agg(key_std, control)
        maxes = agg(key_max, control)
        if not means:
            return "-"
        return f"{statistics.mean(means):.2f} +- {statistics.mean(stds):.2f} (max {max(maxes):.2f})"

    # Each run reconstructs its own scan with both poses; the table takes
    # the reconstruction of the kinematics that controlled it.
    print(f"| centerline error, mm | 7.19 +- 6.24 (max 15.45) | {pm('path_error_raw_mean_mm', 'path_error_raw_std_mm', 'path_error_raw_max_mm', 'raw')} "
          f"| 2.58 +- 1.70 (max 6.45) | {pm('path_error_fused_mean_mm', 'path_error_fused_std_mm', 'path_error_fused_max_mm', 'fused')} |")
    print(f"| orientation error of the image normal, deg | 5.48 +- 4.64 | {pm('orientation_error_raw_mean_deg', 'orientation_error_raw_std_deg', 'orientation_error_raw_max_deg', 'raw')} "
          f"| 2.60 +- 0.82 | {pm('orientation_error_fused_mean_deg', 'orientation_error_fused_std_deg', 'orientation_error_fused_max_deg', 'fused')} |")
    # Seed 003's own measure: each frame's centre through the kinematics
    # against the same centre through the true pose (its IR tracking),
    # pooled over the scans; its quartiles and maximum.
    def quartiles(recon, control):
        d = distances(runs, recon, control)
        if len(d) < 4:
            return "-"
        q1, q2, q3 = statistics.quantiles(d, n=4)
        return f"{q2:.2f} ({q1:.2f} - {q3:.2f}, max {max(d):.2f})"

    print(f"| distance to the true pose's reconstruction, mm: median (quartiles, max) | 6.76 (4.71 - 9.4, max 15.45) | {quartiles('raw_mm', 'raw')} "
          f"| 2.57 (1.98 - 3.1, max 6.45) | {quartiles('fused_mm', 'fused')} |")
    reached = {c: sum(1 for _, r, m in runs if r["params"].get("kinematics") == c and m.get("bifurcation_reached")) for c in ("raw", "fused")}
    n = {c: sum(1 for _, r, _ in runs if r["params"].get("kinematics") == c) for c in ("raw", "fused")}
    ok = {c: sum(1 for _, r, m in runs if r["params"].get("kinematics") == c and m.get("bifurcation_reached") and outcome(r) == "success") for c in ("raw", "fused")}
    wrong = {c: sum(1 for _, r, m in runs if r["params"].get("kinematics") == c and not m.get("bifurcation_reached") and outcome(r) == "success") for c in ("raw", "fused")}
    print(f"| scans reaching the bifurcation | 4 of 10 | {reached['raw']} of {n['raw']} | 10 of 10 | {reached['fused']} of {n['fused']} |")
    print(f"| runs that succeed and reached it (wrong successes) | | {ok['raw']} ({wrong['raw']}) | | {ok['fused']} ({wrong['fused']}) |")


def distances(runs, recon, control):
    """Per frame, the centre reconstructed with `recon` against the same
    centre through the true pose, mm, over the runs of `control`."""
    out = []
    for _, r, _ in runs:
        if r["params"].get("kinematics") != control:
            continue
        path = (r.get("series") or {}).get("vessel_path") or {}
        for p, t in zip(path.get(recon, []), path.get("true_pose_mm", [])):
            out.append(sum((a - b) ** 2 for a, b in zip(p, t)) ** 0.5)
    return out


def outcome(r):
    o = r["outcome"]
    return o.get("status") if isinstance(o, dict) else o


if __name__ == "__main__":
    main(sys.argv[1:])
