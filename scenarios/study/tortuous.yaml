# A tortuous artery: four bends of +-10 mm over the scan.
description: tortuous artery, +-10 mm bends every 5 cm
preset: femoral_leg_2
target: femoral_artery
arm:
  start: { x: 3.2 mm, y: 100 mm, above: 5 mm }   # over this file's artery
phantom:
  vessels:
    - name: femoral_artery
      centerline: ["0, 110, 20 mm", "8, 85, 21 mm", "-6, 60, 22 mm", "9, 35, 23 mm", "-8, 10, 24 mm", "7, -15, 25 mm", "-9, -40, 25 mm", "6, -65, 26 mm", "-5, -90, 26 mm", "0, -110, 27 mm"]
      radius: 3.4 mm
    - { name: profunda_femoris, remove: true }   # the preset's branches from its own artery
