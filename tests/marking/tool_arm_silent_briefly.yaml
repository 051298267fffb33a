# The tool arm stops answering for 0.7 s while it marks (a dropped link),
# then answers again: the marking stops, and the tool is lifted off the
# organ once the arm answers, not left on it.
scenario: marking_tool_arm_silent_briefly
preset: liver_tumor_peak
faults:
  - at: 73.8 s
    silent: { device: tool_arm, duration: 700 ms }
