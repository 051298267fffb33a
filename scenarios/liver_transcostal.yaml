# The liver seen through the chest wall: skin, fat and intercostal muscle over
# the liver, two ribs crossing the image 12 mm under the skin with their
# acoustic shadows, a hepatic vein and breathing (15 mm cranio-caudal at 15
# breaths per minute). For the gallery and for the hepatic procedure's
# transcutaneous variant (issue 14).
description: liver through the ribs, breathing
preset: hepatic_branched
phantom:
  tissue: { skin: 1.5 mm, fat: 5 mm, fat_variation: 1 mm, fascia: 0.6 mm, striation: 0.4, intermuscular: 0 }
  bones:
    - { name: rib_upper, centerline: ["-60, 9, 13 mm", "60, 9, 13 mm"], radius: 5 mm }
    - { name: rib_lower, centerline: ["-60, -13, 14 mm", "60, -13, 14 mm"], radius: 5 mm }
motion: { breathing: 15 mm, breathing_rate: 0.25 Hz }
