# A narrow artery (radius 2.4 mm).
description: narrow artery, radius 2.4 mm
preset: femoral_leg_6
target: femoral_artery
phantom:
  vessels:
    - name: femoral_artery
      radius: 2.4 mm
