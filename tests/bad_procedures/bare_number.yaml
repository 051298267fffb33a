procedure: bare_number
requires: [arm, force]
guards:
  - force_below: { max: 8 N }
tree:
  advance: { step: 5 }
