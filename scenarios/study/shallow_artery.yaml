# A thin thigh with the artery 9-11 mm under the skin, close to the fat.
description: shallow artery, 9 to 11 mm
preset: femoral_leg_5
target: femoral_artery
arm:
  start: { x: 0.4 mm, y: 100 mm, above: 5 mm }   # over this file's artery
phantom:
  tissue: { fat: 3 mm }
  vessels:
    - name: femoral_artery
      centerline: ["0, 110, 9 mm", "3, 30, 10 mm", "-2, -50, 10 mm", "0, -110, 11 mm"]
      radius: 3.0 mm
    - name: femoral_vein
      centerline: ["1, -110, 18 mm", "0, -50, 17 mm", "9, 30, 13 mm", "9, 110, 12 mm"]
      radius: 3.8 mm
    - { name: profunda_femoris, remove: true }   # the preset's branches from its own artery
