# Issue 16, a tumour seed 004 did not scan: a surface curved one way only.
# Written by bench/marking_phantoms.py.
scenario: marking_cylinder_100mm
preset: liver_tumor_peak
seed: 4108
phantom:
  surface: { cylinder: 100 mm }
  inclusions:
    - { center: [12 mm, 0 mm, 14 mm], semi_axes: [7 mm, 6.4 mm, 6.6 mm], rpy: [0 deg, 0 deg, 0 deg], echogenicity: 0.4 }
arm:
  start: { x: 9.51 mm, y: 19.87 mm, above: 4 mm, heading: 10.0 deg }
