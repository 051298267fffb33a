# An occluded segment (98 %) with collateral flow only: little colour anywhere.
description: occlusion (98 %) at 100 mm
preset: femoral_leg_6
target: femoral_artery
phantom:
  vessels:
    - name: femoral_artery
      stenosis: { at: 100 mm, degree: 98 %, length: 40 mm }
