# Issue 16, a tumour seed 004 did not scan: near the mould's other edge.
# Written by bench/marking_phantoms.py.
scenario: marking_edge_y-33
preset: liver_tumor_peak
seed: 4105
phantom:
  inclusions:
    - { center: [0 mm, -33 mm, 14 mm], semi_axes: [7 mm, 6.4 mm, 6.6 mm], rpy: [0 deg, 0 deg, 45 deg], echogenicity: 0.4 }
arm:
  start: { x: 4.46 mm, y: -13.48 mm, above: 4 mm, heading: -10.0 deg }
