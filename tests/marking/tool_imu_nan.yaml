# The tool's IMU reads NaN once the marking has begun.
scenario: marking_tool_imu_nan
preset: liver_tumor_peak
faults:
  - at: 70 s
    nan: { device: tool_imu, duration: 5 s }
