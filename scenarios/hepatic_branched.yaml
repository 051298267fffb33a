# The branched vessel phantom of seed 003: a straight main vessel, a branch
# leaving about 45 mm down it at about 65 deg that curves back parallel and then
# bends down about 15 deg; 4-6 mm diameter; convex (spherical, R = 140 mm)
# surface. Scanned by a dVRK PSM whose worn wrist (8 deg backlash, 2 rad/Nm)
# makes encoder kinematics err by millimetres and degrees: the probe hangs
# 30 mm below the jaws, its cable pulls sideways and the wrist encoders are
# off their zero, calibrated to the errors seed 003 measured (their
# quartiles, not only their means). The probe's face slides on the wet
# block with Coulomb friction (mu 0.3), which bends the wrist too. The PSM has no
# force/torque sensor: an FSR under the probe holder and the arm's joint-torque
# estimate instead. The scanner has no colour Doppler.
scenario: hepatic_branched
description: seed 003 branched vessel phantom, dVRK PSM
preset: hepatic_branched
seed: 300
devices: [arm, probe, fsr, imu]
arm:
  backlash: 8 deg
  compliance: 2 rad/Nm
  probe_mass: 150 g
  flange_probe: { xyz: [0 mm, 20 mm, 30 mm], rpy: [0 deg, 0 deg, 0 deg] }
  cable_pull: [0 N, 0.5 N, 0 N]
  encoder_offset: [1 deg, 3 deg, -3 deg]
contact: { friction: 0.3 }
probe:
  width: 25 mm
  depth: 40 mm
  pixels: [512 px, 512 px]
  doppler_rate: 0 Hz
