# A soft thigh: 400 N/m, so 5 N presses the probe in by about a centimetre.
description: soft tissue, 400 N/m
preset: femoral_leg_2
target: femoral_artery
contact: { stiffness: 400 N/m, stiffening: 15 mm }
