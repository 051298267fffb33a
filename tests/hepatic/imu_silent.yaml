scenario: hepatic_imu_silent
description: "the IMU stops answering at 15 s and never comes back: the run must abort with the probe lifted"
preset: hepatic_branched
seed: 322
faults:
  - at: 15 s
    silent: { device: imu, duration: forever }
