# Issue 16, a tumour seed 004 did not scan: a 10 mm tumour 5 mm deep.
# Written by bench/marking_phantoms.py.
scenario: marking_small_10mm
preset: liver_tumor_peak
seed: 4100
phantom:
  inclusions:
    - { center: [5 mm, 5 mm, 10 mm], semi_axes: [5 mm, 4.6 mm, 4.8 mm], rpy: [0 deg, 0 deg, 20 deg], echogenicity: 0.4 }
arm:
  start: { x: 2.51 mm, y: 24.87 mm, above: 4 mm, heading: 10.0 deg }
