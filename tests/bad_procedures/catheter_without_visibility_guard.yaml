procedure: catheter_without_visibility_guard
requires: [arm, probe, force]
guards:
  - force_below: { max: 6 N }
    on_violation: retract
tree:
  parallel:
    success: 1
    children:
      - detect_catheter: {}
      - follow_trajectory: {}
