procedure: unknown_parameter_reference
params:
  pause: 1 s
tree:
  wait: { duration: $pasue }
