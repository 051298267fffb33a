procedure: loosened_limit
requires: [arm, force]
limits:
  max_force: 15 N
guards:
  - force_below: { max: $max_force }
tree:
  advance: { step: 1 mm }
