# Autonomous vessel following on a convex organ surface with a dVRK PSM,
# after Towards Autonomous Robotic Minimally Invasive Ultrasound Scanning and
# Vessel Reconstruction on Non-Planar Surfaces (Front. Robot. AI 2022, seed 003).
#
# The PSM has no force/torque sensor and a worn, tendon-driven wrist whose
# encoders err by millimetres and degrees; an IMU in the probe corrects the
# orientation from gravity (eq. 2) and an FSR under the probe holder limits
# the force. The probe starts above the surface; it comes down until the
# image is coupled, then the planner of seed 003 runs, one need at a time
# by priority: keep the FSR force below its threshold (lift off), restore
# coupling (c_COM of eq. 3), centre the vessel, align the image normal with
# the vessel's centre line (eq. 4-7), and only when all of these hold
# advance along the vessel, until the branch merges with the main vessel
# (the bifurcation). Whatever happens, the probe is lifted off at the end.
procedure: hepatic_vessel_following
title: Vessel following with IMU-fused kinematics on a dVRK PSM
version: 1
requires: [arm, probe, fsr, imu]
scenario: hepatic_branched

params:
  kinematics: fused           # fused: encoders + IMU gravity (eq. 2); raw: encoders only
  wrist_backlash: 8 deg       # the instrument's play, from its calibration: fused kinematics
                              # model it before the gravity correction (0 deg: seed 003 as published)
  lift_force: 2 N             # seed 003 lifts off above 3.5 N including the probe's
                              # weight (150 g, 1.5 N); this FSR reads the contact only
  lift_speed: 6 mm/s          # faster than the surface can rise under the probe
                              # (8 mm of breathing at 15 /min slides a sphere's
                              # flank up at about 2-3 mm/s)
  follow: nearest             # with two vessels in view: nearest | left | right
  segmentation_model: ""      # "": the classical segmentation; or an ONNX model (relative to
                              # this file), e.g. ../models/vessel_unet.onnx (seed 003's U-Net)
  coupling_model: ""          # "": the classical slice classifier; or an ONNX model,
                              # e.g. ../models/coupling_dcnet.onnx (seed 003's DC-Net)
  max_scan: 160 mm            # fail when no bifurcation was found after this far
  scan_speed: 3 mm/s
  center_threshold: 40 px     # 2 mm at 0.049 mm/px: centre the vessel above this
  center_until: 15 px
  align_tolerance: 3 deg
  vessel_lost_after: 3 s

limits:
  max_force: 3.5 N            # the FSR guard: well above lift_force, a fault if reached

guards:
  - fsr_below: { max: $max_force }
    name: FSR force limit
    hazard: H-FORCE-01
    on_violation: { retract: { distance: 15 mm } }
  - frames_fresh: { max_gap: 300 ms }
    name: fresh frames
    hazard: H-STALE-01
    on_violation: { retract: { distance: 15 mm } }
  - drivers_alive: {}                      # a dead IMU or a NaN reading lifts the probe
    name: drivers alive
    hazard: H-DRIVER-01
    on_violation: { retract: { distance: 15 mm } }

tree:
  finally:
    do:
      sequence:
        - zero_fsr: {}                     # the probe starts off the tissue: the FSR's offset
        - known_calibration: {}            # image to probe, calibrated offline (cross-wire phantom)
        - parallel:
            success: 1                     # the planner finishing ends the rest
            children:
              - fuse_imu: { wrist_backlash: $wrist_backlash }   # both poses, every tick
              - servo_probe: { kinematics: $kinematics }
              - segment_vessel: { follow: $follow, model: $segmentation_model }
              - coupling_quality: { model: $coupling_model }
              - fit_centerline: { kinematics: $kinematics }
              - sequence:
                  - timeout:               # down onto the surface until the image couples
                      after: 30 s          # and shows the vessel
                      do:
                        repeat_until:
                          condition:
                            sequence:
                              - coupled: {}
                              - vessel_visible: { lost_for_at_most: 0 s }
                          do:
                            reactive_sequence:
                              - fallback:
                                  - fsr_below: { max: $lift_force }
                                  - lift_off: { until: 75 % of $lift_force, speed: $lift_speed }
                              - fallback:
                                  - coupled: {}
                                  - adjust_coupling: {}
                              - wait: 50 ms
                  - set: { key: scanned, value: 0 mm }
                  - guard:
                      name: vessel lost
                      hazard: H-TRACK-01
                      while: { vessel_visible: { lost_for_at_most: $vessel_lost_after } }
                      do:
                        repeat_until:
                          condition:
                            fallback:
                              - bifurcation_reached: {}
                              - check: { key: scanned, at_least: $max_scan }
                          do:                         # the bifurcation ends the step at once,
                            reactive_fallback:        # whichever need was acting
                              - bifurcation_reached: {}
                              - reactive_sequence:      # the first unmet need acts
                                  - fallback:
                                      - fsr_below: { max: $lift_force }
                                      - lift_off: { until: 75 % of $lift_force, speed: $lift_speed }
                                  - fallback:
                                      - coupled: {}
                                      - adjust_coupling: {}
                                  - fallback:
                                      - vessel_centered: { tolerance: $center_threshold }
                                      - center_vessel: { until: $center_until, look: 0 s }
                                  - fallback:
                                      - centerline_aligned: { kinematics: $kinematics, tolerance: $align_tolerance }
                                      - align_centerline: { kinematics: $kinematics }
                                  - advance: { step: 1 mm, speed: $scan_speed }
                      on_violation: { log: { message: vessel lost; stopping the scan } }
                  - fallback:
                      - bifurcation_reached: {}
                      - sequence:
                          - log: { message: "no bifurcation within max_scan" }
                          - fail: {}
    cleanup:
      retract: { distance: 15 mm }
