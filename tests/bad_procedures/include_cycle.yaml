procedure: include_cycle
include: [common/cycle_a.yaml]
tree:
  succeed
