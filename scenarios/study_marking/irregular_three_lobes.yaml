# Issue 16, a tumour seed 004 did not scan: three lobes.
# Written by bench/marking_phantoms.py.
scenario: marking_irregular_three_lobes
preset: liver_tumor_peak
seed: 4111
phantom:
  inclusions:
    - { center: [0 mm, 0 mm, 14 mm], semi_axes: [5.5 mm, 5 mm, 5 mm], rpy: [0 deg, 0 deg, 0 deg], echogenicity: 0.4 }
    - { center: [5 mm, 3 mm, 13 mm], semi_axes: [4 mm, 4 mm, 4 mm], rpy: [0 deg, 0 deg, 0 deg], echogenicity: 0.4 }
    - { center: [-2 mm, 6 mm, 15 mm], semi_axes: [4.5 mm, 4 mm, 4 mm], rpy: [0 deg, 0 deg, 0 deg], echogenicity: 0.4 }
arm:
  start: { x: 5.46 mm, y: 22.52 mm, above: 4 mm, heading: -10.0 deg }
