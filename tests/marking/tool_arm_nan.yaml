# The tool arm's readings (joints and its force estimate) turn NaN once the
# marking has begun.
scenario: marking_tool_arm_nan
preset: liver_tumor_peak
faults:
  - at: 70 s
    nan: { device: tool_arm, duration: 5 s }
