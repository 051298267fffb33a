procedure: malformed_hazard
requires: [arm, probe, force]
guards:
  - force_below: { max: 8 N }
    hazards: H-FORCE-01
  - frames_fresh: { max_gap: 200 ms }
    hazard: 1
  - drivers_alive: {}
    hazard: []
tree:
  sequence:
    - guard:
        hazzard: H-CONTACT-01
        while: { in_contact: { min: 0.5 N } }
        do: { advance: { step: 1 mm } }
    - guard:
        hazard: { id: H-CONTACT-01 }
        while: { in_contact: { min: 0.5 N } }
        do: { wait: 1 s }
    - guard:
        hazard: [H-CONTACT-01, H-CONTACT-01, contact lost]
        while: { in_contact: { min: 0.5 N } }
        do: { wait: 1 s }
