# The liver seen between two ribs: skin, fat and intercostal muscle over the
# liver, the ribs running across the array's ends 10 mm under the skin with
# their acoustic shadows, the main hepatic vessel in the window between them,
# and breathing (15 mm cranio-caudal at 15 breaths per minute). For the
# gallery and for a transcutaneous variant of the hepatic procedure (issue 14).
description: liver between the ribs, breathing
preset: hepatic_branched
phantom:
  tissue: { skin: 1.5 mm, fat: 5 mm, fat_variation: 1 mm, fascia: 0.6 mm, striation: 0.4, intermuscular: 0 }
  bones:
    - { name: rib_left, centerline: ["-25, -60, 12 mm", "-25, 60, 12 mm"], radius: 5 mm }
    - { name: rib_right, centerline: ["1, -60, 12 mm", "1, 60, 12 mm"], radius: 5 mm }
arm:
  start: { x: -12 mm, y: 10 mm, above: 5 mm }
motion: { breathing: 15 mm, breathing_rate: 0.25 Hz }
