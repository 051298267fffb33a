# Femoral volunteer 1 with a scheduled fault: the arm driver stops answering at 7 s and never comes back: the run must abort.
scenario: femoral_arm_silent
description: "the arm driver stops answering at 7 s and never comes back: the run must abort"
preset: femoral_leg_1
seed: 7
faults:
  - at: 7 s
    silent: { device: arm, duration: forever }
