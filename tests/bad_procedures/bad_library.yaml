# A library file: its subtrees are checked on their own, with their declared parameters.
subtrees:
  nudge:
    params:
      step: 2 N
      speed: required
    tree:
      advance: { step: $step, speed: $speed }
  pause_then_log:
    params:
      pause: 100 ms
    tree:
      sequence:
        - wait: { duration: $pause }
        - log: { mesage: paused }
        - chek: { key: x, at_least: 1 }
