procedure: loop_without_bound
tree:
  repeat:
    do: { wait: { duration: 1 s } }
