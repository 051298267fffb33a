#!/usr/bin/env python3
"""Tumours seed 004 did not scan (issue 16): other sizes, depths and surface
positions, other surfaces, elongated and irregular tumours. Writes one
scenario file per phantom into scenarios/study_marking/; each starts from the
margin preset nearest in kind and replaces its tumour (and surface), with the
probe started 20 mm from the tumour, its image normal towards it, turned 10 deg
and 1 mm aside. bench/marking_phantoms.sh runs them.
Usage: bench/marking_phantoms.py [OUT_DIR]"""
import math
import sys

# name: (surface or None for the mould, [(x, y, depth of centre, semi-axes, rpy z deg)], note)
PHANTOMS = {
    "small_10mm": (None, [(5, 5, 10, (5, 4.6, 4.8), 20)], "a 10 mm tumour 5 mm deep"),
    "large_20mm": (None, [(-5, 0, 16, (10, 9.2, 9.5), 0)], "a 20 mm tumour 6 mm deep"),
    "deep_12mm": (None, [(0, 10, 19, (7, 6.4, 6.6), 30)], "a 14 mm tumour 12 mm deep"),
    "shallow_4mm": (None, [(10, -5, 11, (7, 6.4, 6.6), 0)], "a 14 mm tumour 4 mm deep"),
    "edge_x35": (None, [(35, 0, 14, (7, 6.4, 6.6), 0)], "near the mould's edge, where its slope is 13 deg"),
    "edge_y-33": (None, [(0, -33, 14, (7, 6.4, 6.6), 45)], "near the mould's other edge"),
    "flat": ("plane", [(5, 5, 14, (7.5, 6.9, 7.1), 0)], "a flat organ"),
    "tight_sphere_90mm": ({"sphere": 90}, [(15, 10, 14, (7, 6.4, 6.6), 0)], "a strongly curved organ (R = 90 mm)"),
    "cylinder_100mm": ({"cylinder": 100}, [(12, 0, 14, (7, 6.4, 6.6), 0)], "a surface curved one way only"),
    "elongated": (None, [(0, 0, 13, (11, 6, 6), 40)], "an elongated 22 x 12 mm tumour, turned 40 deg"),
    "irregular_two_lobes": (None, [(-3, 0, 13, (6, 5.5, 5.5), 0), (4, 2, 15, (5, 4.5, 4.8), 0)], "two overlapping lobes"),
    "irregular_three_lobes": (
        None,
        [(0, 0, 14, (5.5, 5, 5), 0), (5, 3, 13, (4, 4, 4), 0), (-2, 6, 15, (4.5, 4, 4), 0)],
        "three lobes",
    ),
}


def main():
    out = sys.argv[1] if len(sys.argv) > 1 else "scenarios/study_marking"
    for k, (name, (surface, parts, note)) in enumerate(PHANTOMS.items()):
        # The start: 20 mm before the lobes' centre along the probe's image
        # normal (phantom -y turned by the heading), 1 mm aside.
        tx = sum(p[0] for p in parts) / len(parts)
        ty = sum(p[1] for p in parts) / len(parts)
        h = math.radians(10.0 if k % 2 == 0 else -10.0)
        nx, ny = math.sin(h), -math.cos(h)
        ax, ay = math.cos(h), math.sin(h)
        x, y = tx - 20 * nx + 1.0 * ax, ty - 20 * ny + 1.0 * ay
        lines = [
            f"# Issue 16, a tumour seed 004 did not scan: {note}.",
            "# Written by bench/marking_phantoms.py.",
            f"scenario: marking_{name}",
            "preset: liver_tumor_peak",
            f"seed: {4100 + k}",
            "phantom:",
        ]
        if surface == "plane":
            lines.append("  surface: plane")
        elif surface:
            (kind, r), = surface.items()
            lines.append(f"  surface: {{ {kind}: {r} mm }}")
        lines.append("  inclusions:")
        for (px, py, depth, axes, yaw) in parts:
            lines.append(
                f"    - {{ center: [{px} mm, {py} mm, {depth} mm], semi_axes: [{axes[0]} mm, {axes[1]} mm, {axes[2]} mm], "
                f"rpy: [0 deg, 0 deg, {yaw} deg], echogenicity: 0.4 }}"
            )
        lines += ["arm:", f"  start: {{ x: {x:.2f} mm, y: {y:.2f} mm, above: 4 mm, heading: {math.degrees(h):.1f} deg }}"]
        with open(f"{out}/{name}.yaml", "w") as f:
            f.write("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
