# Femoral volunteer 7 (seed 002): superficial femoral artery 21 -> 28 mm deep
# over 22 cm, radius 3.6 mm, lateral sway +-7 mm, the femoral vein medial to it;
# thigh radius 100 mm; KUKA iiwa 14 with a linear probe (38 x 50 mm,
# 0.098 mm/px, 25 Hz B-mode, 10 Hz Doppler). The probe starts transverse over
# the artery at y = -90 mm, 5 mm above the skin.
scenario: femoral_volunteer_7
description: "thigh of volunteer 7, artery 21-28 mm deep, radius 3.6 mm"
preset: femoral_leg_7
seed: 106
devices: [arm, probe, force, fsr, imu]
target: femoral_artery              # the vessel the report scores tracking against
