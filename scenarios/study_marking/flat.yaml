# Issue 16, a tumour seed 004 did not scan: a flat organ.
# Written by bench/marking_phantoms.py.
scenario: marking_flat
preset: liver_tumor_peak
seed: 4106
phantom:
  surface: plane
  inclusions:
    - { center: [5 mm, 5 mm, 14 mm], semi_axes: [7.5 mm, 6.9 mm, 7.1 mm], rpy: [0 deg, 0 deg, 0 deg], echogenicity: 0.4 }
arm:
  start: { x: 2.51 mm, y: 24.87 mm, above: 4 mm, heading: 10.0 deg }
