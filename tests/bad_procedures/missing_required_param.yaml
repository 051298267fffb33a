procedure: missing_required_param
requires: [arm, force]
guards:
  - force_below: {}
    on_violation: retract
tree:
  advance: { step: 1 mm }
