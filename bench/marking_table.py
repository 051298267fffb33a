#!/usr/bin/env python3
"""The margin study's table (issue 16) from run reports: per projection, the
plan's TPR, FDR and FNR as mean +- SD beside seed 004's Table I, the
projected centroid shift and the scan's error (over every run that made a
plan), how many runs succeeded and how many succeeded with a plan or a mark
that misses the truth (TPR < 0.8: a wrong success); then the marking itself, over the runs that marked their
whole trajectory: the controller's error against the fused tool pose, the
fused tool against the true one on the organ, the outline through the true
contact points against the one through the fused (seed 004's executed
marking), and the burnt track's TPR and FDR.
Usage: bench/marking_table.py REPORT.json..."""
import json
import statistics
import sys

PAPER = {"dpp": (0.879, 0.059, 0.151, 0.088, 0.121, 0.059), "cpp": (0.907, 0.036, 0.148, 0.060, 0.093, 0.036)}


def ms(values):
    if not values:
        return "-"
    sd = statistics.stdev(values) if len(values) > 1 else 0.0
    return f"{statistics.mean(values):.3f} ± {sd:.3f}"


def main():
    runs = {"dpp": [], "cpp": []}
    for path in sys.argv[1:]:
        with open(path) as f:
            r = json.load(f)
        m = r.get("metrics", {}).get("marking", {})
        projection = m.get("projection") or ("dpp" if path.endswith("_dpp.json") else "cpp")
        runs[projection].append((r.get("outcome"), m, path))
    # The plan is scored on every run that made one, whether or not the
    # marking then succeeded.
    print("| projection | runs | planned | succeeded | TPR | FDR | FNR | projected centroid shift mm | scan RMS mm | wrong successes |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for projection, rs in runs.items():
        planned = [m for _, m, _ in rs if "tpr" in m]
        ok = [m for outcome, m, _ in rs if outcome == "success" and "tpr" in m]
        wrong = sum(1 for m in ok if m["tpr"] < 0.8 or m.get("marked", {}).get("tpr", 1.0) < 0.8)
        col = lambda k: [m[k] for m in planned if k in m]
        p = PAPER[projection]
        print(
            f"| {projection.upper()} | {len(rs)} | {len(planned)} | {len(ok)} | {ms(col('tpr'))} | {ms(col('fdr'))} | {ms(col('fnr'))} "
            f"| {ms(col('projected_centroid_shift_mm'))} | {ms(col('scan_rms_mm'))} | {wrong} |"
        )
        print(
            f"| {projection.upper()}, seed 004 | 15 | 15 | 15 | {p[0]:.3f} ± {p[1]:.3f} | {p[2]:.3f} ± {p[3]:.3f} "
            f"| {p[4]:.3f} ± {p[5]:.3f} | 3.2 ± 1.4 (both) | - | - |"
        )
    print()
    # The marking, on the runs that marked the whole trajectory.
    print("| projection | controller vs fused: mm, deg | fused tool vs true, on the organ: mm | executed vs inferred contacts: TPR, FDR, apart mm | burnt TPR | burnt FDR | contacts per 10 mm |")
    print("|---|---|---|---|---|---|---|")
    for projection, rs in runs.items():
        ok = [m.get("marked", {}) for outcome, m, _ in rs if outcome == "success"]
        sub = lambda k, j: [x[k][j] for x in ok if k in x]
        flat = lambda k: [x[k] for x in ok if k in x]
        per10 = [10 * x["contacts"] / x["marked_length_mm"] for x in ok if x.get("marked_length_mm")]
        ex = lambda k: [x["executed_vs_inferred"][k] for x in ok if "executed_vs_inferred" in x]
        apart = [x["executed_vs_inferred"]["apart_mm"]["mean"] for x in ok if "executed_vs_inferred" in x]
        print(
            f"| {projection.upper()} | {ms(sub('tracking_vs_fused_mm', 'mean'))}, {ms(sub('tracking_vs_fused_deg', 'mean'))} "
            f"| {ms(sub('fused_vs_true_mm', 'mean'))} | {ms(ex('tpr'))}, {ms(ex('fdr'))}, {ms(apart)} "
            f"| {ms(flat('tpr'))} | {ms(flat('fdr'))} | {ms(per10)} |"
        )
    print("| seed 004 (CPP, 15 runs) | 0.540 ± 0.300, 0.700 ± 0.530 | - | 0.875 ± 0.035, 0.135 ± 0.058, 3.4 ± 0.7 | - | - | ~3 |")
    print()
    print("| run | outcome | TPR | FDR | centroid shift mm | planned / true area mm² |")
    print("|---|---|---|---|---|---|")
    for projection, rs in runs.items():
        for outcome, m, path in sorted(rs, key=lambda x: x[2]):
            name = path.rsplit("/", 1)[-1].removesuffix(".json")
            f = lambda k, d=3: f"{m[k]:.{d}f}" if k in m else "-"
            print(
                f"| {name} | {outcome} | {f('tpr')} | {f('fdr')} | {f('projected_centroid_shift_mm', 2)} "
                f"| {f('area_planned_mm2', 0)} / {f('area_true_mm2', 0)} |"
            )


if __name__ == "__main__":
    main()
