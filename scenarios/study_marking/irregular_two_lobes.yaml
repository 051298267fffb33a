# Issue 16, a tumour seed 004 did not scan: two overlapping lobes.
# Written by bench/marking_phantoms.py.
scenario: marking_irregular_two_lobes
preset: liver_tumor_peak
seed: 4110
phantom:
  inclusions:
    - { center: [-3 mm, 0 mm, 13 mm], semi_axes: [6 mm, 5.5 mm, 5.5 mm], rpy: [0 deg, 0 deg, 0 deg], echogenicity: 0.4 }
    - { center: [4 mm, 2 mm, 15 mm], semi_axes: [5 mm, 4.5 mm, 4.8 mm], rpy: [0 deg, 0 deg, 0 deg], echogenicity: 0.4 }
arm:
  start: { x: -1.99 mm, y: 20.87 mm, above: 4 mm, heading: 10.0 deg }
