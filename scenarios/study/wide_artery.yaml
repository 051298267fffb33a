# A wide artery (radius 4.6 mm, 9.2 mm across), wider than the 96 px template.
description: wide artery, radius 4.6 mm
preset: femoral_leg_2
target: femoral_artery
phantom:
  vessels:
    - name: femoral_artery
      radius: 4.6 mm
