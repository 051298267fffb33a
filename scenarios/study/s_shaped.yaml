# An S-shaped course: 14 mm to one side, then 14 mm to the other.
description: S-shaped artery
preset: femoral_leg_7
target: femoral_artery
arm:
  start: { x: 2.5 mm, y: 100 mm, above: 5 mm }   # over this file's artery
phantom:
  vessels:
    - name: femoral_artery
      centerline: ["0, 110, 21 mm", "10, 70, 23 mm", "14, 40, 24 mm", "0, 0, 25 mm", "-14, -40, 26 mm", "-10, -70, 27 mm", "0, -110, 28 mm"]
      radius: 3.5 mm
    - { name: profunda_femoris, remove: true }   # the preset's branches from its own artery
