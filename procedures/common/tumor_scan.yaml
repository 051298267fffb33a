# The tumour scan of seed 004 (§III.F), shared by the margin plan and the
# marking procedures. Included with `include: [common/tumor_scan.yaml]`.
subtrees:
  tumor_scan:
    doc: >
      Bring the probe down until the image couples, then cross the tumour three
      times along the image normal (0, turn, 2 x turn), centring it, while a
      coupling loop keeps the probe on the surface and the FSR lifts it off
      above lift_force. The tumour's boundary points go to tumor_points.
    params:
      kinematics: fused         # fused: encoders + IMU gravity; raw: encoders only
      wrist_backlash: 4 deg     # the instrument's play, from its calibration
      lift_force: 2 N           # lift off above this FSR force
      lift_speed: 6 mm/s
      scan_speed: 2 mm/s        # along the image normal
      turn: 30 deg              # between passes (seed 004: 0, 30 and 60 deg)
      segmentation_model: ""    # "": the classical tumour segmentation; or an ONNX model
    tree:
      parallel:
        success: 1                       # the scan finishing ends the rest
        children:
          - fuse_imu: { wrist_backlash: $wrist_backlash }
          - servo_probe: { kinematics: $kinematics }
          - coupling_quality: {}
          - segment_tumor: { kinematics: $kinematics, model: $segmentation_model }
          - sequence:
              - timeout:                 # down onto the surface until the image couples
                  after: 30 s
                  do:
                    repeat_until:
                      condition: { coupled: {} }
                      do:
                        reactive_sequence:
                          - fallback:
                              - fsr_below: { max: $lift_force }
                              - lift_off: { until: 75 % of $lift_force, speed: $lift_speed }
                          - fallback:
                              - coupled: {}
                              - adjust_coupling: {}
                          - wait: 50 ms
              - parallel:
                  success: 1
                  children:
                    - scan_tumor: { speed: $scan_speed, turn: $turn, kinematics: $kinematics }
                    - repeat_until:      # the coupling loop, for as long as the scan runs
                        condition: { fail: {} }
                        do:
                          reactive_sequence:
                            - fallback:
                                - fsr_below: { max: $lift_force }
                                - lift_off: { until: 75 % of $lift_force, speed: $lift_speed }
                            - fallback:
                                - coupled: {}
                                - adjust_coupling: {}
                            - wait: 50 ms
