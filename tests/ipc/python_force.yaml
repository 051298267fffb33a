# A rig of two driver processes: the simulator serves the arm (free-running,
# `sonotree driver sim --devices arm --free-running`) and a foreign driver
# serves the force sensor (tests/interop/force_driver.py, Python). The tree
# lifts the probe slowly (a velocity command every tick) while the force
# guard watches the Python driver's reading; once it trips, the engine holds
# the arm and the run ends with exit 3. Run by tests/ipc_python.rs.
procedure: python_force
title: A foreign force sensor's reading trips the force guard
version: 1
requires: [arm, force]
limits:
  max_force: 8 N
guards:
  - force_below: { max: $max_force }
    name: contact force limit
    hazard: H-FORCE-01
    on_violation: hold
tree:
  retract: { distance: 5 mm, speed: 0.5 mm/s }   # 10 s of servo_twist commands
