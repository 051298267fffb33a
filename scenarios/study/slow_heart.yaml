# A slow heart: 48 beats per minute, colour only in systole, 1.25 s apart.
description: heart rate 48 /min
preset: femoral_leg_6
target: femoral_artery
phantom:
  heart_rate: 0.8 Hz
