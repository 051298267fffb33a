# A low bifurcation: the profunda femoris runs beside the artery, 2-4 mm
# from its wall, for 6 cm before it dives away: two red vessels that the
# cluster merging (T_cl = 50 px) joins, and a second dark lumen beside the
# template's.
description: profunda beside the artery for 6 cm
preset: femoral_leg_1
target: femoral_artery
phantom:
  vessels:
    - name: profunda_femoris
      centerline: ["3, 104, 18 mm", "8, 80, 19 mm", "9, 60, 20 mm", "10, 44, 21 mm", "14, 30, 26 mm", "18, 10, 32 mm", "20, -20, 36 mm"]
      radius: 2.6 mm
