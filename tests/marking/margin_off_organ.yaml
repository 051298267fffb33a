# A tumour near the organ's edge (x = -47.5 mm): its 7.5 mm margin runs past
# the edge, where there is no tissue to mark. The plan must refuse it.
scenario: marking_margin_off_organ
preset: liver_tumor_peak
seed: 4171
phantom:
  inclusions:
    - { center: [-36 mm, 6 mm, 13 mm], semi_axes: [6.5 mm, 6 mm, 6.2 mm], rpy: [0 deg, 0 deg, 20 deg], echogenicity: 0.4 }
arm:
  start: { x: -38.5 mm, y: 25.9 mm, above: 4 mm, heading: 10.0 deg }
