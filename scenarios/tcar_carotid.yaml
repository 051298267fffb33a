# The carotid phantom of seed 000: the common carotid artery (radius 3.5 mm,
# 20 mm deep) splitting into the external and internal carotid arteries, with a
# 60 % diameter stenosis of the ICA 15 mm past the bifurcation. Box phantom
# (plane top), seed 000's Mitsubishi RV-3SB carrying probe and magnet. The
# probe starts transverse over the CCA.
scenario: tcar_carotid
description: seed 000 carotid bifurcation with a 60 % ICA stenosis
preset: tcar_carotid
seed: 0
devices: [arm, probe, force, fsr, imu]
probe:
  width: 38 mm
  depth: 50 mm
  spacing: 0.098 mm
  bmode_rate: 25 Hz
  doppler_rate: 10 Hz
