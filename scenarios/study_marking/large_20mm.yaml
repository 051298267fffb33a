# Issue 16, a tumour seed 004 did not scan: a 20 mm tumour 6 mm deep.
# Written by bench/marking_phantoms.py.
scenario: marking_large_20mm
preset: liver_tumor_peak
seed: 4101
phantom:
  inclusions:
    - { center: [-5 mm, 0 mm, 16 mm], semi_axes: [10 mm, 9.2 mm, 9.5 mm], rpy: [0 deg, 0 deg, 0 deg], echogenicity: 0.4 }
arm:
  start: { x: -0.54 mm, y: 19.52 mm, above: 4 mm, heading: -10.0 deg }
