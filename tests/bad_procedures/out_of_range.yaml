procedure: out_of_range
requires: [arm, force]
guards:
  - force_below: { max: 8 N }
tree:
  advance: { step: 1 mm, speed: 80 mm/s }
