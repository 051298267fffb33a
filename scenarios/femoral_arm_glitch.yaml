# Femoral volunteer 1 with a scheduled fault: the arm's encoders read NaN for 300 ms mid-scan, then read again: the run must abort, and the probe must be lifted once the arm answers.
scenario: femoral_arm_glitch
description: "the arm's encoders read NaN for 300 ms mid-scan: the run aborts and lifts the probe once they read again"
preset: femoral_leg_1
seed: 7
faults:
  - at: 11 s
    nan: { device: arm, duration: 300 ms }
