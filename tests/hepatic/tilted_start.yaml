# The branched phantom with the probe starting tilted 12 deg in its image
# plane: one side of the face meets the surface long before the other, as in
# seed 003's "partly decoupled" starts. The planner must restore coupling.
scenario: hepatic_tilted_start
description: seed 003 phantom, probe tilted 12 deg in its image plane at the start
preset: hepatic_branched
seed: 321
arm:
  start: { x: -3.6 mm, y: 45.7 mm, above: 6 mm, heading: 8 deg, tilt: 12 deg }
