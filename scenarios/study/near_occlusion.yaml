# A 90 % stenosis: the lumen all but gone over 3 cm, the flow throttled to a
# trickle through the whole vessel.
description: near-occlusion (90 %) at 120 mm
preset: femoral_leg_3
target: femoral_artery
phantom:
  vessels:
    - name: femoral_artery
      stenosis: { at: 130 mm, degree: 90 %, length: 30 mm }
