# Site and robot limits, owned by the engineers of this site.
# A procedure may tighten these under `limits:`, never loosen them:
# `max_*` may only be lowered, `min_*` only raised.
site: default
limits:
  max_force: 10 N          # contact force on the patient
  max_speed: 20 mm/s       # probe speed in contact
