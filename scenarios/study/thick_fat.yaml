# A thick subcutaneous fat layer (14 +- 4 mm) over a 28-32 mm deep artery.
description: thick fat, 14 mm
preset: femoral_leg_4
target: femoral_artery
phantom:
  tissue: { fat: 14 mm, fat_variation: 4 mm }
