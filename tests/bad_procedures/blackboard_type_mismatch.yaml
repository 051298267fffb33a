procedure: blackboard_type_mismatch
requires: [arm, force]
guards:
  - force_below: { max: 8 N }
tree:
  sequence:
    - set: { key: scanned, value: 5 N }
    - advance: { step: 1 mm }
