procedure: malformed_yaml
tree:
  sequence: [ succeed, fail
    - wait: { duration: 1 s }
