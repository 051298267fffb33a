# Poor imaging: heavy electronic noise and attenuation.
description: noise 18 grey levels, 1.2 dB/cm
preset: femoral_leg_7
target: femoral_artery
phantom:
  attenuation_db_per_cm: 1.2
probe:
  noise_grey: 18
