# The probe arm homed far off: 1.5 deg on both remote-centre joints and 2 mm
# along the insertion (3 mm at the tumour), no wander. The scan reads the
# tumour through these errors and the landmark touches read the frame the
# camera's cloud is in through the same ones: most of it cancels (the
# remote-centre joints' part is not one rigid motion over the frame, and the
# IMU ties the fused scan to gravity, which the registration does not see).
scenario: marking_probe_arm_homed_off
preset: liver_tumor_peak
seed: 4172
arm:
  proximal_offset: [1.5 deg, -1.5 deg, 2 mm]
  homing_sd: [0 deg, 0 deg, 0 mm]
  grasp_sd: [0 mm, 0 deg]
