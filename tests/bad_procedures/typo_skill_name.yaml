procedure: typo_skill_name
requires: [arm, force]
guards:
  - force_below: { max: 8 N }
tree:
  sequence:
    - advanse: { step: 1 mm }
    - retract: {}
