# Issue 16, a tumour seed 004 did not scan: near the mould's edge, where its slope is 13 deg.
# Written by bench/marking_phantoms.py.
scenario: marking_edge_x35
preset: liver_tumor_peak
seed: 4104
phantom:
  inclusions:
    - { center: [35 mm, 0 mm, 14 mm], semi_axes: [7 mm, 6.4 mm, 6.6 mm], rpy: [0 deg, 0 deg, 0 deg], echogenicity: 0.4 }
arm:
  start: { x: 32.51 mm, y: 19.87 mm, above: 4 mm, heading: 10.0 deg }
