# One of seed 004's three margin phantoms: the liver mould (95 x 95 mm,
# convex, R = 150 mm) with a single hypoechoic tumour
# low on the opposite side (15.5 mm, 8 mm deep). dVRK PSM
# with FSR and IMU, the stereo camera over the surface, and the second PSM
# with the electrosurgical tool, its IMU and ESU, and the landmark frame.
scenario: liver_tumor_right
description: seed 004 margin phantom, tumour low on the opposite side (15.5 mm, 8 mm deep)
preset: liver_tumor_right
seed: 403
devices: [arm, probe, fsr, imu, camera, tool_arm, tool_imu, esu, landmarks]
