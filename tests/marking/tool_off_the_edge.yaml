# The marking study's liver_tumor_left scan 4 (bench/marking_study.py): its
# CPP margin runs 2 mm from the mould's edge (x = -47.5 mm), and the tool's
# own error (about 2 mm, its seat in the jaws) takes the ball over it. Each
# re-contact then finds the surface lower than the last; `mark` must stop
# once it would go more than max_depth below the camera's surface, not
# follow the block's side down.
scenario: marking_tool_off_the_edge
preset: liver_tumor_left
seed: 4014
arm:
  start: { x: -27.50 mm, y: 35.70 mm, above: 4 mm, heading: 4.44 deg }
