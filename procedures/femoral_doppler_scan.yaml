# Automatic Doppler scan of the superficial femoral artery, after
# Automatic robotic Doppler sonography of leg arteries (IJCARS 2024, seed 002).
#
# The probe is coupled to the skin at 5 N by the compliant controller (eq. 7),
# calibrated with a small transverse move (eq. 1-6), then moved 20 cm along
# the leg while the artery is tracked in every frame (Doppler or template
# matching, Algorithm 1) and kept centred (e_thr = 50 px, stopping below
# e_thr,ad = 20 px), and finally lifted off, whatever happened.
procedure: femoral_doppler_scan
title: Automatic Doppler scan of the superficial femoral artery
version: 1
requires: [arm, probe, force]
scenario: femoral_volunteer_1

params:
  contact_force: 5 N          # f_d of eq. 7
  scan_length: 200 mm
  scan_speed: 6 mm/s          # the paper gives none; 20 cm in 37.2 s needs at least 5.4 mm/s
  tracker: fused              # fused: colour and B-mode lumen (issue 11); doppler | template: seed 002 as published
  min_confidence: 0.5         # a fix below this confidence does not count as seeing the artery
  max_jump: 50 px             # T_d of Algorithm 1
  center_threshold: 50 px     # e_thr: start a corrective move above this
  center_until: 20 px         # e_thr,ad: stop it below this (the paper's proposed hysteresis)
  vessel_lost_after: 2 s      # stop when the artery is not seen for longer: colour comes in
                              # systole only, so this spans a missed beat at 60 /min

limits:
  max_force: 8 N

guards:
  - force_below: { max: $max_force }
    name: contact force limit
    hazard: H-FORCE-01
    on_violation: { retract: { distance: 20 mm } }
  - frames_fresh: { max_gap: 150 ms }       # under four B-mode periods at 25 Hz
    name: fresh frames
    hazard: H-STALE-01
    on_violation: { retract: { distance: 20 mm } }
  - drivers_alive: {}
    name: drivers alive
    hazard: H-DRIVER-01
    on_violation: hold

tree:
  finally:
    do:
      parallel:
        success: 1                                 # the scan ending ends coupling
        children:
          - couple: { force: $contact_force }      # eq. 7: holds the force, carries out the moves below
          - sequence:
              - timeout:                           # wait until the skin pushes back with the contact force
                  after: 15 s
                  do:
                    repeat_until:                  # 90 % of whatever force is asked for (--set included)
                      condition: { check: { key: contact_force, at_least: 90 % of $contact_force } }
                      do: { wait: 20 ms }
              - guard:                             # the skin falling away from the probe (the patient moves
                  name: contact lost               # the leg): stop at once and lift off, rather than chase it
                  hazard: H-CONTACT-01
                  while: { in_contact: { min: 50 % of $contact_force } }
                  do:
                    parallel:
                      success: 1
                      children:
                        - repeat_until:                # track the artery in every new frame
                            condition: { check: { key: scanned, at_least: $scan_length } }
                            do: { track_vessel: { method: $tracker, max_jump: $max_jump } }
                        - sequence:
                            - wait: 1 s                # let the tracker lock on (the template is picked from Doppler)
                            - calibrate_probe: {}
                            - set: { key: scanned, value: 0 mm }
                            - set: { key: corrective_moves, value: 0 }
                            - guard:
                                name: artery lost
                                hazard: H-TRACK-01
                                while: { tracking_confident: { min: $min_confidence, for_at_most: $vessel_lost_after } }
                                do:
                                  repeat_until:
                                    condition: { check: { key: scanned, at_least: $scan_length } }
                                    do:
                                      reactive_sequence:
                                        - fallback:
                                            - vessel_centered: { tolerance: $center_threshold }
                                            - center_vessel: { until: $center_until }
                                        - advance: { step: 1 mm, speed: $scan_speed }
                                on_violation: { log: { message: artery lost; stopping the scan } }
                  on_violation: { log: { message: contact lost; stopping the scan } }
    cleanup:
      retract: { distance: 20 mm }
