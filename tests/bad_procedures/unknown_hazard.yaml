procedure: unknown_hazard
requires: [arm, probe, force]
guards:
  - force_below: { max: 8 N }
    hazard: H-FORCE-1
  - frames_fresh: { max_gap: 200 ms }
    hazard: [H-STALE-01, H-FROZEN-01]
tree:
  guard:
    name: contact lost
    hazard: H-CONTACT-02
    while: { in_contact: { min: 0.5 N } }
    do: { advance: { step: 1 mm } }
