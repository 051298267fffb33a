procedure: contact_without_force_guard
requires: [arm, force]
tree:
  sequence:
    - advance: { step: 10 mm, speed: 5 mm/s }
    - retract: {}
