# Femoral volunteer 1 with a scheduled fault: the leg sinks 15 mm away from the probe for 2 s: contact and image are lost.
scenario: femoral_probe_lifted
description: "the leg sinks 15 mm away from the probe for 2 s: contact and image are lost"
preset: femoral_leg_1
seed: 7
faults:
  - at: 10 s
    probe_lifted: { height: 15 mm, duration: 2 s }
