# Autonomous marking of a tumour's resection margin on a convex organ, after
# An Ultrasound-guided System for Autonomous Marking of Tumor Boundaries
# during Robot-assisted Surgery (seed 004).
#
# Two dVRK PSMs: one holds the ultrasound probe with an IMU (no force/torque
# sensor, an FSR under the holder), the other an electrosurgical pick-up tool
# with its own IMU, driven by an ESU whose output is read live. The arms are
# co-registered on a landmark frame (eq. 8). A stereo camera takes the organ's
# surface; the probe crosses the tumour three times (0, 30 and 60 deg); the
# tumour's convex hull grown by the margin (eq. 11-14) is projected onto the
# surface (DPP or CPP) and its outer edge is the trajectory. The probe is
# lifted away, and the tool follows the trajectory under PI pose control on
# its IMU-fused pose (eq. 15), finding contact by the ESU's power ratio
# (eq. 10) and re-making it every 3 mm: a saw-tooth burnt mark. The tool
# never enters the margin volume (the energy guard). Whatever happens, the
# ESU is switched off and both arms are lifted.
procedure: tumor_margin_marking
title: Tumour margin marking with two co-registered dVRK PSMs
version: 1
requires: [arm, probe, fsr, imu, camera, tool_arm, tool_imu, esu, landmarks]
scenario: liver_tumor_peak
include: [common/tumor_scan.yaml]

params:
  margin: 7.5 mm              # the resection margin d_m around the tumour
  projection: cpp             # cpp: closest point projection; dpp: direct point projection
  kinematics: fused           # the probe's: fused (encoders + IMU gravity) or raw
  scan_speed: 2 mm/s
  mark_speed: 2 mm/s          # the tool along the trajectory
  recontact_every: 3 mm       # seed 004: 3 mm on the phantom, 10 mm ex vivo
  lift_force: 2 N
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
  - tool_outside_margin: { tolerance: 1 mm }
    name: tool outside the margin volume
    hazard: H-ENERGY-01
    on_violation: { retract_tool: { distance: 15 mm } }

tree:
  finally:
    do:
      sequence:
        - coregister_arms: {}              # both tips on the landmark frame (eq. 8)
        - zero_fsr: {}                     # the probe starts off the tissue: the FSR's offset
        - known_calibration: {}            # image to probe, calibrated offline
        - capture_surface: {}              # the organ's surface, from the stereo camera
        - tumor_scan:
            kinematics: $kinematics
            scan_speed: $scan_speed
            lift_force: $lift_force
            segmentation_model: $segmentation_model
        - plan_margin: { margin: $margin, projection: $projection }
        - retract: { distance: 25 mm }     # the probe out of the tool's way
        - parallel:
            success: 1
            children:
              - fuse_tool_imu: {}
              - mark: { speed: $mark_speed, recontact_every: $recontact_every }
    cleanup:
      sequence:
        - retract_tool: { distance: 15 mm }
        - retract: { distance: 15 mm }
