# A deep superficial femoral artery (36-42 mm), the vein beside and behind it:
# the colour fades with depth and the lumen hazes over.
description: deep artery, 36 to 42 mm
preset: femoral_leg_4
target: femoral_artery
arm:
  start: { x: 0.6 mm, y: 100 mm, above: 5 mm }   # over this file's artery
phantom:
  vessels:
    - name: femoral_artery
      centerline: ["0, 110, 36 mm", "4, 40, 38 mm", "-3, -30, 40 mm", "0, -110, 42 mm"]
      radius: 3.6 mm
    - name: femoral_vein
      centerline: ["2, -110, 50 mm", "-1, -30, 48 mm", "12, 40, 42 mm", "13, 110, 40 mm"]
      radius: 4.5 mm
    - { name: profunda_femoris, remove: true }   # the preset's branches from its own artery
