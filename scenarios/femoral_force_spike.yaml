# Femoral volunteer 1 with a scheduled fault: a 25 N knock on the probe for 200 ms mid-scan: a force guard must trip.
scenario: femoral_force_spike
description: "a 25 N knock on the probe for 200 ms mid-scan: a force guard must trip"
preset: femoral_leg_1
seed: 7
faults:
  - at: 5 s
    force_spike: { force: 25 N, duration: 200 ms }
