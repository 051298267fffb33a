#!/usr/bin/env python3
"""Tables and scenario variants for the femoral studies (bench/femoral_*.sh).

  femoral_tables.py calibration REPORT...   the paper's table beside the simulation's
  femoral_tables.py physics ROWS.tsv        error against depth, speed, noise, motion
  femoral_tables.py legs REPORT...          one row per leg of the varied set
  femoral_tables.py legs-summary REPORT...  one row per leg, a column per tracker; counts per tracker
  femoral_tables.py variant KIND VALUE OUT  write a scenario variant of volunteer 1

Reports are `sonotree run --report` JSON. Standard library only.
"""

import json
import math
import os
import sys

# Seed 002 (IJCARS 2024), Table 2 and the force figure: mean +- std.
PAPER = {
    "doppler": {"mm": (1.05, 0.3), "px": (10.7, 3.1)},
    "template": {"mm": (1.36, 0.63), "px": (13.9, 6.4)},
}
PAPER_FORCE = (4.4, 0.7)
PAPER_FORCE_TARGET_N = 5.0
# Issue 10's acceptance: the simulated mean error within this factor of the paper's.
FACTOR = 1.5
# Issue 10's acceptance for the measured force's std within a scan, N.
FORCE_STD_BAND = (0.3, 1.0)


def mean_std(v):
    if not v:
        return None
    m = sum(v) / len(v)
    return m, math.sqrt(sum((x - m) ** 2 for x in v) / len(v))


def p95(v):
    """Nearest-rank 95th percentile (as src/metrics.rs)."""
    if not v:
        return None
    s = sorted(v)
    return s[min(len(s), max(1, math.ceil(0.95 * len(s)))) - 1]


def fmt(x, digits=2):
    return "-" if x is None else f"{x:.{digits}f}"


def pm(ms, digits=2):
    return "-" if ms is None else f"{ms[0]:.{digits}f} +- {ms[1]:.{digits}f}"


def load(paths):
    runs = []
    for p in paths:
        try:
            with open(p) as f:
                r = json.load(f)
        except (OSError, ValueError) as e:
            print(f"skipping {p}: {e}", file=sys.stderr)
            continue
        runs.append(r)
    return runs


def metric(runs, key):
    return [r["metrics"][key] for r in runs if isinstance(r.get("metrics", {}).get(key), (int, float))]


def frames(runs, column):
    """Every scored frame's error of every run (series: [along mm, error mm, error px])."""
    out = []
    for r in runs:
        for row in r.get("series", {}).get("tracking_error", []):
            if len(row) > column and isinstance(row[column], (int, float)):
                out.append(row[column])
    return out


def group(runs):
    g = {}
    for r in runs:
        g.setdefault(r.get("params", {}).get("tracker", "(none)"), []).append(r)
    return g


def calibration(paths):
    groups = group(load(paths))
    trackers = [t for t in ("doppler", "template") if t in groups] + sorted(
        t for t in groups if t not in ("doppler", "template")
    )
    if not trackers:
        sys.exit("no readable reports")
    head = "| |" + "".join(f" paper, {t} | simulation, {t} |" for t in trackers)
    lines = [head, "|---|" + "---|---|" * len(trackers)]

    def row(name, paper, sim):
        lines.append(f"| {name} |" + "".join(f" {paper(t)} | {sim(groups[t])} |" for t in trackers))

    paper_err = lambda unit: lambda t: pm(PAPER[t][unit]) if t in PAPER else ""
    row("runs succeeded", lambda t: "", lambda g: f"{sum(r.get('outcome') == 'success' for r in g)} of {len(g)}")
    row("tracking availability (frames with a seen estimate)", lambda t: "", lambda g: fmt(mean_std(metric(g, "tracking_availability"))[0]) if metric(g, "tracking_availability") else "-")
    for unit in ("mm", "px"):
        row(f"tracking error, all frames pooled, mean +- std ({unit})", paper_err(unit), lambda g, u=unit: pm(mean_std(frames(g, 1 if u == "mm" else 2))))
        row(f"tracking error, per-scan mean, mean +- std over scans ({unit})", lambda t: "", lambda g, u=unit: pm(mean_std(metric(g, f"tracking_error_mean_{u}"))))
    row("tracking error, within-scan std, mean over scans (mm)", lambda t: "", lambda g: fmt((mean_std(metric(g, "tracking_error_std_mm")) or [None])[0]))
    row("tracking error, p95 of all frames (mm)", lambda t: "", lambda g: fmt(p95(frames(g, 1))))
    row("tracking error, worst frame (mm)", lambda t: "", lambda g: fmt(max(frames(g, 1), default=None)))
    force_note = f"{pm(PAPER_FORCE, 1)} (target {PAPER_FORCE_TARGET_N:g})"
    row("contact force measured, per-scan mean, mean +- std over scans (N)", lambda t: force_note, lambda g: pm(mean_std(metric(g, "contact_force_mean_n"))))
    row("contact force measured, within-scan std, mean over scans (N)", lambda t: "", lambda g: fmt((mean_std(metric(g, "contact_force_std_n")) or [None])[0]))
    row("contact force true, per-scan mean (N)", lambda t: "", lambda g: pm(mean_std(metric(g, "true_contact_force_mean_n"))))
    row("scan length (mm)", lambda t: "", lambda g: pm(mean_std(metric(g, "scan_length_mm")), 1))
    row("scan time (s)", lambda t: "", lambda g: pm(mean_std(metric(g, "scan_time_s")), 1))
    print("\n".join(lines))
    print()
    # The acceptance of issue 10, checked on the pooled frames.
    for t in trackers:
        if t not in PAPER:
            continue
        m = mean_std(frames(groups[t], 1))
        lo, hi = PAPER[t]["mm"][0] / FACTOR, PAPER[t]["mm"][0] * FACTOR
        verdict = "-" if m is None else ("yes" if lo <= m[0] <= hi else "no")
        print(f"- {t}: mean error {fmt(m and m[0])} mm; within a factor {FACTOR:g} of the paper ({lo:.2f}-{hi:.2f} mm): {verdict}")
    stds = metric([r for g in groups.values() for r in g], "contact_force_std_n")
    s = mean_std(stds)
    band = "-" if s is None else ("yes" if FORCE_STD_BAND[0] <= s[0] <= FORCE_STD_BAND[1] else "no")
    print(f"- measured force std within a scan {fmt(s and s[0])} N; in {FORCE_STD_BAND[0]:g}-{FORCE_STD_BAND[1]:g} N: {band}")


def physics(rows_path):
    """ROWS.tsv: variable, value, tracker, report path (or `-`), note."""
    rows = {}
    order = []
    with open(rows_path) as f:
        for line in f:
            parts = line.rstrip("\n").split("\t")
            if len(parts) != 5:
                continue
            key = tuple(parts[:3])
            if key not in rows:
                rows[key] = ([], [])
                order.append(key)
            if parts[3] != "-":
                rows[key][0].append(parts[3])
            if parts[4]:
                rows[key][1].append(parts[4])
    print(
        "| variable | value | tracker | runs | succeeded | availability | error mean +- std, all frames (mm) "
        "| error p95 (mm) | error mean (px) | force measured, mean (N) | force std within a scan (N) |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for key in order:
        paths, notes = rows[key]
        runs = load(paths)
        if not runs:
            note = "; ".join(sorted(set(notes))) or "no report"
            print(f"| {key[0]} | {key[1]} | {key[2]} | 0 | - | {note} | | | | | |")
            continue
        ok = sum(r.get("outcome") == "success" for r in runs)
        avail = mean_std(metric(runs, "tracking_availability"))
        print(
            f"| {key[0]} | {key[1]} | {key[2]} | {len(runs)} | {ok} | {fmt(avail and avail[0])} | "
            f"{pm(mean_std(frames(runs, 1)))} | {fmt(p95(frames(runs, 1)))} | {fmt(mean_std(frames(runs, 2)) and mean_std(frames(runs, 2))[0], 1)} | "
            f"{fmt((mean_std(metric(runs, 'contact_force_mean_n')) or [None])[0])} | "
            f"{fmt((mean_std(metric(runs, 'contact_force_std_n')) or [None])[0])} |"
        )


# The artery of volunteer 1 for the depth rows: its lateral sway (6 mm, 0.6
# periods over the 22 cm leg, as the preset), at one depth; the vein 7.5 mm
# beyond the artery's wall, 3 mm deeper. Blood flows from a vessel's first
# point to its last: the artery's run from the groin (y = 110 mm) down, the
# vein's up.
def depth_variant(depth_mm):
    radius, sway, periods, n = 3.1, 6.0, 0.6, 23
    art, vein = [], []
    for k in range(n):
        f = k / (n - 1)
        y = 110.0 - 220.0 * f
        x = sway * math.sin(2 * math.pi * periods * (1.0 - f))
        art.append(f'"{x:.2f}, {y:.2f}, {depth_mm:.2f} mm"')
        vein.append(f'"{x + radius + 7.5:.2f}, {y:.2f}, {depth_mm + 3.0:.2f} mm"')
    vein.reverse()
    start_x = sway * math.sin(2 * math.pi * periods * (210.0 / 220.0))
    return (
        "phantom:\n  vessels:\n"
        f"    - name: femoral_artery\n      centerline: [{', '.join(art)}]\n"
        f"    - name: femoral_vein\n      centerline: [{', '.join(vein)}]\n"
        # The preset's profunda branches from its own artery: without it the
        # rows measure depth alone.
        "    - { name: profunda_femoris, remove: true }\n"
        f"arm:\n  start: {{ x: {start_x:.2f} mm, y: 100 mm, above: 5 mm }}\n"
    )


def variant(kind, value, out):
    body = {
        "base": lambda v: "",
        "depth": lambda v: depth_variant(float(v)),
        # Electronic noise, grey levels (the preset: 6).
        "noise": lambda v: f"probe:\n  noise_grey: {v}\n",
        # Speckle grain scaled from the preset's (0.3, 0.15, 0.6 mm).
        "speckle": lambda v: "probe:\n  speckle_cell: [{:.3f} mm, {:.3f} mm, {:.3f} mm]\n".format(
            *(c * float(v) for c in (0.3, 0.15, 0.6))
        ),
        # Patient motion (issue 10, item 6): smooth lateral drift of this
        # amplitude (the preset's 0.5 deg rotational drift kept, except when still).
        "motion": lambda v: f"motion: {{ drift: {v} }}\n" if float(v.split()[0]) > 0 else "motion: { drift: 0 mm, drift_rotation: 0 deg }\n",
    }.get(kind)
    if body is None:
        sys.exit(f"unknown variant kind {kind}")
    with open(out, "w") as f:
        f.write(f"description: femoral volunteer 1, {kind} {value}\npreset: femoral_leg_1\n")
        f.write("devices: [arm, probe, force, fsr, imu]\ntarget: femoral_artery\n")
        f.write(body(value))


def legs(paths):
    """One row per leg and tracker: how the run ended and how well it tracked."""
    runs = load(paths)

    def guard_of(e):
        k = e.get("kind")
        return e.get("guard") or (k.get("guard") if isinstance(k, dict) else None) or ""

    def described(scenario):
        """The leg's name and the `description:` of its file."""
        name = os.path.splitext(os.path.basename(scenario or ""))[0]
        try:
            with open(scenario) as f:
                for line in f:
                    if line.startswith("description:"):
                        return name, line.split(":", 1)[1].strip()
        except OSError:
            pass
        return name, ""

    print(
        "| leg | what is hard | tracker | outcome | events | availability | error mean (mm) "
        "| error p95 (mm) | error max (mm) | scanned (mm) |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|")
    for r in sorted(runs, key=lambda r: (r.get("scenario") or "", r.get("params", {}).get("tracker", ""))):
        m = r.get("metrics", {})
        events = "; ".join(sorted({guard_of(e) for e in r.get("guard_events", [])} - {""}))
        name, description = described(r.get("scenario"))
        g = lambda k, d=2: fmt(m.get(k), d) if isinstance(m.get(k), (int, float)) else "-"
        print(
            f"| {name} | {description} "
            f"| {r.get('params', {}).get('tracker', '')} | {r.get('outcome', '')} | {events or '-'} "
            f"| {g('tracking_availability')} | {g('tracking_error_mean_mm')} | {g('tracking_error_p95_mm')} "
            f"| {g('tracking_error_max_mm')} | {g('scan_length_mm', 0)} |"
        )


# A wrong success, by the campaign's rule (src/campaign/outcome.rs, `Judge`):
# a success whose tracked centre was off the named artery (outside its lumen,
# or the artery out of the plane) for longer than 2 s, or on more than 10 %
# of the frames. (This table used seed 002's centring tolerance e_thr, 50 px,
# on over 5 % of the frames, until 2026-12-18: on a narrow artery a tracked
# centre outside the lumen on a third of the frames stayed inside it.)
OFF_TARGET_S = 2.0
OFF_TARGET_FRACTION = 0.10


def verdict(r):
    """One run in a few characters: `ok 0.13` (success, mean error mm),
    `lost 87` (stopped by a guard after 87 mm), `WRONG 22.8` (a success off
    the artery)."""
    m = r.get("metrics", {})
    err = m.get("tracking_error_mean_mm")
    if r.get("outcome") == "success":
        off_s = m.get("longest_off_target_s") or 0.0
        off_fraction = m.get("tracking_off_target_fraction") or 0.0
        if off_s > OFF_TARGET_S or off_fraction > OFF_TARGET_FRACTION:
            return f"WRONG {fmt(err, 1)}"
        return f"ok {fmt(err, 2)}"
    return f"lost {fmt(m.get('scan_length_mm', 0.0), 0)}"


def legs_summary(paths):
    """One row per leg, one column per tracker, one verdict per seed; then
    per tracker the counts and the mean error over the successes."""
    runs = load(paths)
    trackers = sorted({r.get("params", {}).get("tracker", "") for r in runs}, key=lambda t: (t != "fused", t))
    cells = {}
    for r in runs:
        leg = os.path.splitext(os.path.basename(r.get("scenario") or ""))[0]
        cells.setdefault(leg, {}).setdefault(r.get("params", {}).get("tracker", ""), []).append(
            (r.get("seed"), verdict(r))
        )
    print("| leg | " + " | ".join(trackers) + " |")
    print("|---|" + "---|" * len(trackers))
    for leg in sorted(cells):
        row = [", ".join(v for _, v in sorted(cells[leg].get(t, []))) or "-" for t in trackers]
        print(f"| {leg} | " + " | ".join(row) + " |")
    print()
    print("| tracker | runs | success | stopped by a guard | wrong success | mean error of the successes (mm) |")
    print("|---|---|---|---|---|---|")
    for t in trackers:
        mine = [r for r in runs if r.get("params", {}).get("tracker", "") == t]
        v = [verdict(r) for r in mine]
        ok = [r["metrics"]["tracking_error_mean_mm"] for r, x in zip(mine, v) if x.startswith("ok")]
        mean = fmt(sum(ok) / len(ok), 2) if ok else "-"
        print(
            f"| {t} | {len(mine)} | {sum(x.startswith('ok') for x in v)} | {sum(x.startswith('lost') for x in v)} "
            f"| {sum(x.startswith('WRONG') for x in v)} | {mean} |"
        )


def main(argv):
    if len(argv) >= 2 and argv[1] == "calibration":
        calibration(argv[2:])
    elif len(argv) >= 2 and argv[1] == "legs":
        legs(argv[2:])
    elif len(argv) >= 2 and argv[1] == "legs-summary":
        legs_summary(argv[2:])
    elif len(argv) == 3 and argv[1] == "physics":
        physics(argv[2])
    elif len(argv) == 5 and argv[1] == "variant":
        variant(argv[2], argv[3], argv[4])
    else:
        sys.exit(__doc__)


if __name__ == "__main__":
    main(sys.argv)
