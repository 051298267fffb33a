# The liver-like tumour phantom of seed 004: a 95 x 95 mm convex (spherical,
# R = 150 mm) surface over two hypoechoic tumours of 15 and 18 mm diameter whose
# tops lie 6 and 9 mm below it. dVRK PSM (no force/torque sensor); no Doppler.
scenario: liver_tumor
description: seed 004 liver phantom with two tumours
preset: liver_tumor
seed: 400
devices: [arm, probe, fsr, imu]
