# Shared subtrees, included with `include: [common/checkpoints.yaml]`.
subtrees:
  checkpoint:
    doc: Pause, then note in the run log that a step is done.
    params:
      pause: 100 ms
      message: required
    tree:
      sequence:
        - wait: { duration: $pause }
        - log: { message: $message }
