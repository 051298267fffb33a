# The catheter sticks to the wall from the start: the magnet cannot move it.
scenario: tcar_stuck_catheter
preset: tcar_carotid
faults:
  - at: 0 s
    catheter_stuck: { duration: forever }
