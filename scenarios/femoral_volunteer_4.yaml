# Femoral volunteer 4 (seed 002): superficial femoral artery 24 -> 30 mm deep
# over 22 cm, radius 3.8 mm, lateral sway +-8 mm, the femoral vein medial to it;
# thigh radius 110 mm; KUKA iiwa 14 with a linear probe (38 x 50 mm,
# 0.098 mm/px, 25 Hz B-mode, 10 Hz Doppler). The probe starts transverse over
# the artery at y = -90 mm, 5 mm above the skin.
scenario: femoral_volunteer_4
description: "thigh of volunteer 4, artery 24-30 mm deep, radius 3.8 mm"
preset: femoral_leg_4
seed: 103
devices: [arm, probe, force, fsr, imu]
target: femoral_artery              # the vessel the report scores tracking against
