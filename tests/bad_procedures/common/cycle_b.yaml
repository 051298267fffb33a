include: [cycle_a.yaml]
subtrees:
  step_b:
    tree: succeed
