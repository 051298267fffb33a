# A 65 % diameter stenosis 11 cm into the scan: a jet that aliases, weak
# flow beyond, a lumen narrowed to 2.2 mm.
description: 65 % stenosis at 110 mm
preset: femoral_leg_1
target: femoral_artery
phantom:
  vessels:
    - name: femoral_artery
      stenosis: { at: 120 mm, degree: 65 %, length: 20 mm }
