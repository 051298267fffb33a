# The site's hazard register, owned by the engineers of this site, like the
# limits in site.yaml next to it. Each hazard: what can go wrong, the harm it
# can do to the patient, its severity, its probability without its control,
# and the control. Guards name the hazards they control (`hazard: H-FORCE-01`)
# and so do the safety lint's rules; `limits:` names the site limits that
# control one. `sonotree hazards` traces every hazard to the guards, lint
# rules, site limits and tests (`/// hazard: ID` above a #[test]) that control
# it, and names the hazards nothing controls.
#
# Severity and probability are ranks on the scales below (1 is the first
# word), in the manner of ISO 14971; probability is that of the hazardous
# situation with the control absent, judged for this robot and its
# simulator's faults, not measured.
scale:
  severity: [negligible, minor, serious, critical, catastrophic]
  probability: [improbable, remote, occasional, probable, frequent]

hazards:
  - id: H-FORCE-01
    hazard: Contact force on the patient above the limit
    harm: >
      Pain and bruising; a vessel pressed shut under the probe; on the neck,
      pressure on the carotid bulb (bradycardia) or on its plaque.
    severity: 4
    probability: 3
    risk_control: >
      Every motion in contact runs under a force guard (force_below, or
      fsr_below on an FSR rig) that retracts or holds on violation; a skill's
      target force is capped by max_force, which a procedure may only lower.
    limits: [max_force]

  - id: H-SPEED-01
    hazard: The probe moved too fast while it touches the patient
    harm: Skin dragged or abraded under the probe; a force transient faster than the force guard's reaction.
    severity: 2
    probability: 2
    risk_control: >
      Every speed a skill takes is capped by max_speed at load. No guard
      measures the probe's speed while it moves.
    limits: [max_speed]

  - id: H-STALE-01
    hazard: The robot acts on images that stopped arriving
    harm: >
      The probe keeps moving, or a catheter keeps advancing, on an old image:
      off the vessel, toward the wall, with the scan reported as done.
    severity: 3
    probability: 3
    risk_control: A frames_fresh guard on every imaging procedure stops the run when no new frame came within its gap.

  - id: H-DRIVER-01
    hazard: A driver dead, silent or returning garbage (arm, force sensor, FSR, IMU)
    harm: Force or motion controlled on no data (an arm that no longer answers, a NaN force reading), pressing or moving without limit.
    severity: 4
    probability: 3
    risk_control: >
      A drivers_alive guard on every procedure with devices; a non-finite or
      missing reading is a violation of any guard reading it; a driver in
      another process may not declare its readings fresh for longer than the
      site's max_*_silence.
    limits: [max_arm_silence, max_probe_silence, max_force_silence, max_fsr_silence, max_imu_silence,
             max_tool_arm_silence, max_tool_imu_silence, max_esu_silence]

  - id: H-CONTACT-01
    hazard: The patient moves away from the probe (contact lost mid-scan)
    harm: The robot follows the skin and presses into the patient when they come back; the scan goes on without an image.
    severity: 3
    probability: 3
    risk_control: A guard on in_contact around the scan stops it, and the probe is lifted off, as soon as the contact force falls below the guard's minimum.

  - id: H-TRACK-01
    hazard: The scan follows the wrong vessel, or one it lost
    harm: >
      A scan reported complete with the probe off the artery (a missed
      stenosis or occlusion); the probe driven along the vein or a septum.
    severity: 3
    probability: 4
    risk_control: >
      A guard on tracking_confident (femoral scan) or vessel_visible (hepatic
      scan) stops the scan once no confident fix, or no vessel, was seen for
      its bound.

  - id: H-CATH-01
    hazard: The catheter advanced while its tip is not seen
    harm: Perforation or dissection of the carotid; a clot or plaque sent to the brain (stroke).
    severity: 5
    probability: 3
    risk_control: >
      Every catheter advance runs under a catheter_visible guard; after n
      frames without the tip the probe and magnet go back to the last pose
      where it was seen, with a bounded number of retries.

  - id: H-ENERGY-01
    hazard: Electrosurgical energy delivered inside the margin volume
    harm: A burn into the tumour's margin (a positive resection margin, tumour cells spread), or into tissue that was not to be marked.
    severity: 4
    probability: 2
    risk_control: >
      Every energy delivery runs under a tool_outside_margin guard that
      switches the ESU off and lifts the tool once its tip reaches into the
      margin volume.

  - id: H-LOOP-01
    hazard: A step that runs on without end, or past its planned extent
    harm: Repeated contacts, insertions or burns on the patient; a procedure, and the patient's time under it, that never ends.
    severity: 3
    probability: 2
    risk_control: >
      Every retry and repeat states its bound (a guard that retries its
      max_retries); a guard may bound a step's extent (demo_builtins' guard
      on progress).

  - id: H-GUARD-01
    hazard: A safety guard that never decides
    harm: The hazard that guard watches goes unwatched (an action as its condition keeps it Running, neither holding nor violated).
    severity: 4
    probability: 2
    risk_control: Every guard's condition must be a condition (condition skills, check, and sequences, fallbacks and inversions of those).

  - id: H-NOISE-01
    hazard: A target held within the sensor's noise of its guard's limit
    harm: >
      Noise alone trips the guard and aborts the procedure mid-step (the
      probe retracted from a scan or an insertion), to be repeated: longer
      exposure of the patient.
    severity: 2
    probability: 4
    risk_control: The loader warns when a target is within three standard deviations of the site's noise (or a tenth) of its guard's limit.

  - id: H-COLLIDE-01
    hazard: The arm, probe or tool collides with the patient, staff or the other arm away from the contact
    harm: Bruising or injury from a moving link; a tool arm striking the probe arm over the open organ.
    severity: 3
    probability: 2
    risk_control: >
      None traced: nothing checks the workspace or the distance between the
      arms; the force guards read the probe's contact force only, and moves
      between poses (move_to, retract, retract_tool) are watched by no guard
      of their own.

  - id: H-REG-01
    hazard: The plan registered to the patient in the wrong place
    harm: The catheter driven, or the margin burnt, where the model puts the target and the patient does not (a patient that moved after registration).
    severity: 4
    probability: 2
    risk_control: >
      None traced: coregister_arms refuses a fiducial registration error
      above its max_fre (a check inside a skill, not a guard); nothing checks
      the TCAR registration's residual, or the patient moving after it.
