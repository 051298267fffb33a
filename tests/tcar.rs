//! TCAR (seed 000) end to end: with no flags the procedure sweeps, plans,
//! registers the moved patient and drives the catheter to the stenosis,
//! beating each of the paper's figures on the simulator's ground truth; a
//! catheter stuck to the wall ends in a named failure with the probe back
//! at its last safe pose and lifted off.

mod common;
use common::{run_report, sonotree};

const PROCEDURE: &str = "procedures/tcar_catheter_insertion.yaml";

fn tcar(r: &serde_json::Value, name: &str) -> f64 {
    let m = &r["metrics"]["tcar"];
    m[name].as_f64().unwrap_or_else(|| panic!("metric {name} missing: {m}"))
}

fn logs(r: &serde_json::Value) -> Vec<String> {
    let events = r["events"].as_array().expect("events");
    events.iter().filter_map(|e| e["text"].as_str().map(String::from)).collect()
}

#[test]
fn with_no_flags_the_catheter_reaches_the_stenosis_and_every_figure_beats_seed_000() {
    let (code, r, err) = run_report(PROCEDURE, "tcar_default", &[]);
    assert_eq!(code, Some(0), "{err}");
    let m = &r["metrics"]["tcar"];
    // Seed 000: reconstruction median 0.95 mm, IQR 1.04 mm.
    assert!(tcar(&r, "reconstruction_error_median_mm") < 0.95, "{m}");
    assert!(tcar(&r, "reconstruction_error_iqr_mm") < 1.04, "{m}");
    // Registration: 0.82 deg, 0.31 mm.
    assert!(tcar(&r, "registration_axis_error_deg") < 0.82, "{m}");
    assert!(tcar(&r, "registration_radius_error_mm") < 0.31, "{m}");
    // The tracker on this run's frames (98 % in seed 000).
    assert!(tcar(&r, "tracker_sensitivity") > 0.98, "{m}");
    // Tip to target: 3.3 mm, in the target vessel; against the plan's
    // target (what the insertion aims at) and the true stenosis entrance.
    assert_eq!(m["tip_in_target_vessel"], true, "{m}");
    assert!(tcar(&r, "tip_to_planned_target_mm") < 3.3, "{m}");
    assert!(tcar(&r, "tip_to_target_mm") < 3.3, "{m}");
    assert_eq!(r["metrics"]["end_lifted_off"], true);
    let logs = logs(&r);
    assert!(logs.iter().any(|l| l.contains("register_to_model: the insertion point moved")), "{logs:?}");
    assert!(logs.iter().any(|l| l.contains("the tip is seen")), "{logs:?}");
}

#[test]
fn the_tip_is_dragged_down_an_ica_that_descends_away_from_the_magnet() {
    // With the probe upright the pull toward the magnet holds the tip 8-9
    // mm short of the target here (max_lean: 0 deg fails as stuck);
    // follow_trajectory leans the probe to carry the magnet ahead.
    let (code, r, err) = run_report(PROCEDURE, "tcar_descends", &["--scenario", "tests/tcar/ica_descends.yaml"]);
    assert_eq!(code, Some(0), "{err}");
    let m = &r["metrics"]["tcar"];
    assert_eq!(m["tip_in_target_vessel"], true, "{m}");
    assert!(tcar(&r, "tip_to_target_mm") < 3.3, "{m}");
    assert!(tcar(&r, "tip_to_planned_target_mm") < 3.3, "{m}");
}

#[test]
fn a_stuck_catheter_fails_by_name_with_the_probe_back_at_its_safe_pose_and_lifted() {
    let (code, r, err) = run_report(PROCEDURE, "tcar_stuck", &["--scenario", "tests/tcar/stuck_catheter.yaml"]);
    assert_eq!(code, Some(1), "{err}");
    let logs = logs(&r);
    let stuck = logs.iter().position(|l| l.contains("stopped following the magnet (stuck?)"));
    let stuck = stuck.unwrap_or_else(|| panic!("no stuck failure in {logs:?}"));
    // The cleanup went back to the last safe pose, then lifted off.
    assert!(logs[stuck..].iter().any(|l| l.contains("to the last safe pose")), "{logs:?}");
    assert_eq!(r["metrics"]["end_lifted_off"], true);
    assert_ne!(r["metrics"]["tcar"]["tip_in_target_vessel"], true);
    assert!(err.contains("stuck"), "{err}");
}

/// hazard: H-CATH-01
#[test]
fn the_lint_rejects_an_insertion_without_the_visibility_guard() {
    let out = sonotree(&["check", "tests/bad_procedures/catheter_without_visibility_guard.yaml"]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(err.contains("catheter-needs-visibility-guard"), "{err}");
    assert!(err.contains("'follow_trajectory' advances the catheter"), "{err}");
}
