# Weak flow (25 cm/s peak): the colour is faint and often under the wall filter.
description: weak flow, 250 mm/s peak
preset: femoral_leg_5
target: femoral_artery
phantom:
  vessels:
    - name: femoral_artery
      peak_velocity: 250 mm/s
