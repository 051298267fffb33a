#!/usr/bin/env python3
"""Issue 16's study after seed 004 §IV.A: the three margin phantoms (tumour
near the peak, low left, low right) x 5 scans each. Like the paper's, each
scan starts "at a random location around the tumour with the image normal
pointing towards it": seed k draws the start (15-25 mm from the tumour,
heading within 20 deg, up to 3 mm to the side) and all of the simulator's
noise. Each scan is planned with DPP and with CPP, as the paper computed both
projections from each of its 15 scans.

Writes one scenario file per scan and prints "<scenario file> <projection>"
per run; bench/marking_study.sh runs them.
Usage: bench/marking_study.py OUT_DIR [--kinematics fused|raw]"""
import math
import random
import sys

# (preset, tumour x, y in mm): as drivers/src/sim/presets.rs places them.
PHANTOMS = [("liver_tumor_peak", 4.0, -3.0), ("liver_tumor_left", -25.0, 12.0), ("liver_tumor_right", 22.0, -18.0)]


def main():
    out = sys.argv[1]
    for name, tx, ty in PHANTOMS:
        for k in range(1, 6):
            rng = random.Random(f"{name}-{k}")
            d = rng.uniform(15.0, 25.0)
            h = math.radians(rng.uniform(-20.0, 20.0))
            lateral = rng.uniform(-3.0, 3.0)
            # The probe's image normal (its y) is phantom -y turned by the heading.
            nx, ny = math.sin(h), -math.cos(h)
            ax, ay = math.cos(h), math.sin(h)
            x, y = tx - d * nx + lateral * ax, ty - d * ny + lateral * ay
            path = f"{out}/{name}_{k}.yaml"
            with open(path, "w") as f:
                f.write(
                    f"# {name}, scan {k}: start {d:.1f} mm from the tumour, heading "
                    f"{math.degrees(h):.1f} deg, {lateral:.1f} mm aside\n"
                    f"scenario: {name}_{k}\npreset: {name}\nseed: {4000 + 10 * PHANTOMS.index((name, tx, ty)) + k}\n"
                    f"arm:\n  start: {{ x: {x:.2f} mm, y: {y:.2f} mm, above: 4 mm, heading: {math.degrees(h):.2f} deg }}\n"
                )
            for projection in ("dpp", "cpp"):
                print(path, projection)


if __name__ == "__main__":
    main()
