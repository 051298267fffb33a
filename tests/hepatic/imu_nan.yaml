scenario: hepatic_imu_nan
description: "the IMU reads NaN for 300 ms at 15 s: a fault, not a gravity direction"
preset: hepatic_branched
seed: 323
faults:
  - at: 15 s
    nan: { device: imu, duration: 300 ms }
