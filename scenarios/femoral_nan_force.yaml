# Femoral volunteer 1 with a scheduled fault: the force sensor reads NaN for 500 ms: the force guard must treat it as a fault, not as zero.
scenario: femoral_nan_force
description: "the force sensor reads NaN for 500 ms: the force guard must treat it as a fault, not as zero"
preset: femoral_leg_1
seed: 7
faults:
  - at: 6 s
    nan: { device: force, duration: 500 ms }
