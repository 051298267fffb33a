# Marks the trajectory with the electrosurgical tool but nothing keeps the
# tool out of the tumour's margin volume.
procedure: mark_without_energy_guard
requires: [arm, probe, fsr, imu, camera, tool_arm, tool_imu, esu, landmarks]
include: [../../procedures/common/tumor_scan.yaml]
limits:
  max_force: 3.5 N
guards:
  - fsr_below: { max: $max_force }
    on_violation: { retract: { distance: 15 mm } }
tree:
  sequence:
    - coregister_arms: {}
    - known_calibration: {}
    - capture_surface: {}
    - tumor_scan: {}
    - plan_margin: {}
    - parallel:
        success: 1
        children:
          - fuse_tool_imu: {}
          - mark: {}
