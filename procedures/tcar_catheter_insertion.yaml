# Robotic ultrasound for transcarotid artery revascularisation (TCAR), after
# "Robotic Ultrasound-Guided Instrument Localization ... TCAR" (RA-L 2023,
# seed 000). The arm holds a linear probe and, behind it, a permanent magnet
# that steers a magnetic catheter in the carotid artery.
#
# Pre-operative: a transverse sweep over the common carotid and its
# bifurcation (eq. 1), the lumen segmented and stacked into a 3D model, its
# centre line, and the catheter's path from the insertion point on the
# common carotid to the stenosis (Algorithm 1). The probe is then lifted
# and the patient prepared (the neck may move).
#
# Intra-operative: a short sub-scan over the bifurcation registers the model
# to the patient (ICP) and gives the vessel's axis and radius (inertia
# tensor, eq. 2-7); the probe is set down along the vessel over the
# insertion point, and the magnet is carried along the path in steps of
# l = 0.25 mm, moving on only when the catheter tracker sees the tip. After
# more than n = 5 frames in a row without it the probe goes back to the
# last pose where it was seen (the guard below), and tries again.
procedure: tcar_catheter_insertion
title: Magnetic catheter insertion to the ICA stenosis under robotic ultrasound
version: 1
requires: [arm, probe, force]
scenario: tcar_carotid

params:
  contact_force: 2 N            # the probe on the neck (position control from there, as seed 000)
  sweep_length: 70 mm           # from 40 mm before the bifurcation to 30 mm past it
  sweep_step: 0.5 mm            # |Δ_i| of eq. 1
  subscan_length: 70 mm         # the intra-operative sub-scan, from the same start: over the stenosis,
                                # which fixes the registration along the vessel (shorter: 2-4 mm off)
  insertion: 25 mm              # the catheter enters the common carotid this far before the bifurcation
  step: 0.25 mm                 # l of Algorithm 1
  lost_frames: 5 frames         # n: frames without the tip before going back
  max_rollbacks: 20             # then the insertion fails ('catheter lost')
  target_tolerance: 1.5 mm      # the tip seen this close to the target, along the path, ends the insertion
  lift: 15 mm
  segmentation_model: ""        # "": the classical segmentation; or an ONNX model (relative to this
                                # file), e.g. ../models/carotid_unet.onnx (seed 000's VGG-UNet)

limits:
  max_force: 6 N                # the neck: well below the site's 10 N

guards:
  - force_below: { max: $max_force }
    name: contact force limit
    hazard: H-FORCE-01
    on_violation: { retract: { distance: 20 mm } }
  - frames_fresh: { max_gap: 200 ms }
    name: fresh frames
    hazard: H-STALE-01
    on_violation: hold
  - drivers_alive: {}
    name: drivers alive
    hazard: H-DRIVER-01
    on_violation: hold

tree:
  finally:
    do:
      sequence:
        # Pre-operative: the model and the plan.
        - sequence:
            - remember_pose: { ports: { pose: sweep_start } }   # where the sweep starts
            - approach: { force: $contact_force }
            - sweep: { length: $sweep_length, step: $sweep_step, ports: { scan: model_scan } }
            - retract: { distance: $lift }
            - reconstruct_volume: { model: $segmentation_model, ports: { scan: model_scan, volume: model_volume, surface: model_surface } }
            - extract_centerline: { ports: { volume: model_volume, centerline: model_centerline } }
            - plan_catheter_path:
                insertion_before_bifurcation: $insertion
                step: $step
                ports: { centerline: model_centerline, surface: model_surface }
            - wait: 3 s                                  # the patient is prepared for the operation
        # Intra-operative: the model registered to the patient.
        - sequence:
            - move_to: { ports: { pose: sweep_start } }
            - approach: { force: $contact_force }
            - sweep: { length: $subscan_length, step: $sweep_step, ports: { scan: subscan } }
            - retract: { distance: $lift }
            - reconstruct_volume: { model: $segmentation_model, ports: { scan: subscan, volume: subscan_volume, surface: subscan_surface } }
            - register_to_model:
                ports: { scan: subscan, volume: subscan_volume, surface: subscan_surface }
        # Intra-operative: the catheter driven to the target.
        - sequence:
            - move_to: { lift: $lift, ports: { pose: insertion_pose } }
            - approach: { force: $contact_force }
            - guard:
                name: catheter lost
                hazard: H-CATH-01
                while: { catheter_visible: { lost_for_at_most: $lost_frames } }
                do:
                  parallel:
                    success: 1                           # the insertion ending ends the tracker
                    children:
                      - detect_catheter: {}
                      - follow_trajectory: { step: $step, tolerance: $target_tolerance }
                on_violation: { rollback: { to: last_safe_pose } }
                then: retry
                max_retries: $max_rollbacks
    cleanup:
      sequence:                                          # whatever happened: back where the tip
        - force_success: { rollback: { to: last_safe_pose } }   # was last seen following, then off the neck
        - retract: { distance: 20 mm }
