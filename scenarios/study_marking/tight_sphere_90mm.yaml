# Issue 16, a tumour seed 004 did not scan: a strongly curved organ (R = 90 mm).
# Written by bench/marking_phantoms.py.
scenario: marking_tight_sphere_90mm
preset: liver_tumor_peak
seed: 4107
phantom:
  surface: { sphere: 90 mm }
  inclusions:
    - { center: [15 mm, 10 mm, 14 mm], semi_axes: [7 mm, 6.4 mm, 6.6 mm], rpy: [0 deg, 0 deg, 0 deg], echogenicity: 0.4 }
arm:
  start: { x: 19.46 mm, y: 29.52 mm, above: 4 mm, heading: -10.0 deg }
