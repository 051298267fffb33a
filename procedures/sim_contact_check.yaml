# Contact check against the simulator: bring the probe onto the skin of the
# first femoral volunteer, hold it there while frames stream in, lift it off.
# Runs with no flags: `sonotree run procedures/sim_contact_check.yaml`.
procedure: sim_contact_check
title: Approach the skin, hold contact, retract
version: 1
requires: [arm, probe, force]
scenario: femoral_volunteer_1
params:
  contact_force: 3 N
  hold_for: 2 s
limits:
  max_force: 8 N
guards:
  - force_below: { max: $max_force }
    name: contact force limit
    hazard: H-FORCE-01
    on_violation: { retract: { distance: 15 mm } }
  - frames_fresh: { max_gap: 200 ms }
    name: fresh B-mode frames
    hazard: H-STALE-01
    on_violation: hold
  - drivers_alive: {}
    name: drivers alive
    hazard: H-DRIVER-01
    on_violation: hold
tree:
  finally:
    do:
      sequence:
        - log: { message: approaching the skin }
        - approach: { force: $contact_force, speed: 4 mm/s }
        - guard:
            name: contact lost
            hazard: H-CONTACT-01
            while: { in_contact: { min: 0.5 N } }
            do: { wait: $hold_for }
            on_violation: { log: { message: contact lost } }
        - log: { message: contact held }
    cleanup:
      retract: { distance: 15 mm }
