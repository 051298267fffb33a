include: [cycle_b.yaml]
subtrees:
  step_a:
    tree: succeed
