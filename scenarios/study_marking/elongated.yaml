# Issue 16, a tumour seed 004 did not scan: an elongated 22 x 12 mm tumour, turned 40 deg.
# Written by bench/marking_phantoms.py.
scenario: marking_elongated
preset: liver_tumor_peak
seed: 4109
phantom:
  inclusions:
    - { center: [0 mm, 0 mm, 13 mm], semi_axes: [11 mm, 6 mm, 6 mm], rpy: [0 deg, 0 deg, 40 deg], echogenicity: 0.4 }
arm:
  start: { x: 4.46 mm, y: 19.52 mm, above: 4 mm, heading: -10.0 deg }
