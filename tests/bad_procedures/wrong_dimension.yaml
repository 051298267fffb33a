procedure: wrong_dimension
requires: [arm, force]
params:
  scan_step: 2 N
guards:
  - force_below: { max: 8 N }
tree:
  advance: { step: $scan_step }
