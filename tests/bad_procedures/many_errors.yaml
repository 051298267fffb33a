# One pass reports every problem, not only the first.
procedure: many_errors
requires: [arm]
tree:
  sequence:
    - advance: { step: 5, sped: 2 mm/s }
    - centre_vessel: {}
    - wait: { duration: 3 mm }
    - retry: { do: fail }
