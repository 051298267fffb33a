# Issue 16, a tumour seed 004 did not scan: a 14 mm tumour 4 mm deep.
# Written by bench/marking_phantoms.py.
scenario: marking_shallow_4mm
preset: liver_tumor_peak
seed: 4103
phantom:
  inclusions:
    - { center: [10 mm, -5 mm, 11 mm], semi_axes: [7 mm, 6.4 mm, 6.6 mm], rpy: [0 deg, 0 deg, 0 deg], echogenicity: 0.4 }
arm:
  start: { x: 14.46 mm, y: 14.52 mm, above: 4 mm, heading: -10.0 deg }
