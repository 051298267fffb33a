# Femoral volunteer 1 with a scheduled fault: the scanner delivers no frame for 40 B-mode periods (1.6 s): frame freshness checks must notice.
scenario: femoral_dropped_frames
description: "the scanner delivers no frame for 40 B-mode periods (1.6 s): frame freshness checks must notice"
preset: femoral_leg_1
seed: 7
faults:
  - at: 16 s
    drop_frames: { periods: 40 }
