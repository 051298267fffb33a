# Issue 16, a tumour seed 004 did not scan: a 14 mm tumour 12 mm deep.
# Written by bench/marking_phantoms.py.
scenario: marking_deep_12mm
preset: liver_tumor_peak
seed: 4102
phantom:
  inclusions:
    - { center: [0 mm, 10 mm, 19 mm], semi_axes: [7 mm, 6.4 mm, 6.6 mm], rpy: [0 deg, 0 deg, 30 deg], echogenicity: 0.4 }
arm:
  start: { x: -2.49 mm, y: 29.87 mm, above: 4 mm, heading: 10.0 deg }
