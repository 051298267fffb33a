# Femoral volunteer 2 (seed 002): superficial femoral artery 20 -> 27 mm deep
# over 22 cm, radius 3.5 mm, lateral sway +-9 mm, the femoral vein medial to it;
# thigh radius 95 mm; KUKA iiwa 14 with a linear probe (38 x 50 mm,
# 0.098 mm/px, 25 Hz B-mode, 10 Hz Doppler). The probe starts transverse over
# the artery at y = -90 mm, 5 mm above the skin.
scenario: femoral_volunteer_2
description: "thigh of volunteer 2, artery 20-27 mm deep, radius 3.5 mm"
preset: femoral_leg_2
seed: 101
devices: [arm, probe, force, fsr, imu]
target: femoral_artery              # the vessel the report scores tracking against
