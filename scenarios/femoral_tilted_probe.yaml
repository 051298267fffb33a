# Volunteer 1 with the probe held tilted by 12 deg about its elevation axis:
# one end of the array touches the skin first, the other stays lifted, so
# the uncoupled columns of the image fall into acoustic shadow (seed 003's
# coupling problem). Look at it with:
#   sonotree run procedures/sim_contact_check.yaml --scenario femoral_tilted_probe --frames out/tilted
scenario: femoral_tilted_probe
preset: femoral_leg_1
arm:
  start: { xyz: [0 mm, -100 mm, 8 mm], rpy: [180 deg, 12 deg, 0 deg] }
