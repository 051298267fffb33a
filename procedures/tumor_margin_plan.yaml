# Tumour scan and margin plan on a convex organ, after An Ultrasound-guided
# System for Autonomous Marking of Tumor Boundaries during Robot-assisted
# Surgery (seed 004, §III.D-§III.G).
#
# The probe arm touches the landmark frame the camera's ArUco markers are on
# (eq. 8), which brings the camera's cloud of the organ's surface into its
# base frame. The probe, with an IMU (no force/torque sensor, an FSR under
# the holder), crosses the tumour three times along the image normal, at 0,
# 30 and 60 deg, centring it, while a coupling loop keeps it on the surface.
# The tumour's boundary, mapped into the base frame with IMU-fused
# kinematics, gives its convex hull; the hull grown by the margin (eq. 11-14) is projected onto the
# surface (DPP or CPP) and its outer edge is the trajectory a marking tool
# would follow (procedures/tumor_margin_marking.yaml marks it with a second
# arm). Whatever happens, the probe is lifted off.
procedure: tumor_margin_plan
title: Tumour scan and margin plan with IMU-fused kinematics on a dVRK PSM
version: 1
requires: [arm, probe, fsr, imu, camera, landmarks]
scenario: liver_tumor_peak
include: [common/tumor_scan.yaml]

params:
  kinematics: fused           # fused: encoders + IMU gravity (eq. 1-7); raw: encoders only
  wrist_backlash: 4 deg       # the instrument's play, from its calibration
  lift_force: 2 N             # lift off above this FSR force
  lift_speed: 6 mm/s
  scan_speed: 2 mm/s          # along the image normal
  turn: 30 deg                # between passes (seed 004: 0, 30 and 60 deg)
  margin: 7.5 mm              # the resection margin d_m around the tumour
  projection: cpp             # cpp: closest point projection; dpp: direct point projection
  segmentation_model: ""      # "": the classical tumour segmentation; or an ONNX model (relative to
                              # this file), e.g. ../models/tumor_unet.onnx (as seed 004's U-Net)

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
  - drivers_alive: {}
    name: drivers alive
    hazard: H-DRIVER-01
    on_violation: { retract: { distance: 15 mm } }

tree:
  finally:
    do:
      sequence:
        - register_probe_arm: {}           # its tip on the landmark frame (eq. 8): the camera's reference
        - zero_fsr: {}                     # the probe starts off the tissue: the FSR's offset
        - known_calibration: {}            # image to probe, calibrated offline
        - capture_surface: {}              # the organ's surface, from the stereo camera
        - tumor_scan:                      # three passes across the tumour
            kinematics: $kinematics
            wrist_backlash: $wrist_backlash
            lift_force: $lift_force
            lift_speed: $lift_speed
            scan_speed: $scan_speed
            turn: $turn
            segmentation_model: $segmentation_model
        - plan_margin: { margin: $margin, projection: $projection }
    cleanup:
      retract: { distance: 15 mm }
