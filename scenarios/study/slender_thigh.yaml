# A slender, strongly curved thigh (radius 60 mm): the probe rocks on it.
description: slender thigh, radius 60 mm
preset: femoral_leg_5
target: femoral_artery
phantom:
  surface: { cylinder: 60 mm }
