//! Tumour margin marking (seed 004) end to end: with no flags the procedure
//! co-registers the arms, scans the tumour three times, plans the margin and
//! marks it, within the paper's spread of its figures on the simulator's
//! ground truth;
//! an ESU that never shows contact, a silent camera and a tool IMU that
//! reads NaN end in named failures with the ESU off and both arms lifted (a
//! tool arm that reads NaN with the tool held where it was); a margin past
//! the organ's edge is refused by the plan, before the tool moves, and a
//! tool walking off the edge stops at the camera's surface; a probe
//! arm homed degrees off still plans on the tumour, its registration to the
//! camera's landmark frame absorbing the error it shares with its scan; a
//! skidding tip has the ESU off until it is back on its track;
//! the lint refuses marking without its energy guard.

mod common;
use common::{run_report, sonotree};

const PROCEDURE: &str = "procedures/tumor_margin_marking.yaml";

fn number(m: &serde_json::Value, name: &str) -> f64 {
    m[name].as_f64().unwrap_or_else(|| panic!("metric {name} missing: {m}"))
}

fn logs(r: &serde_json::Value) -> Vec<String> {
    let events = r["events"].as_array().expect("events");
    events.iter().filter_map(|e| e["text"].as_str().map(String::from)).collect()
}

/// The marking run on tests/marking/`scenario`.yaml, which must fail (exit
/// 1): its report and its stderr.
fn failing_run(scenario: &str) -> (serde_json::Value, String) {
    let file = format!("tests/marking/{scenario}.yaml");
    let (code, r, err) = run_report(PROCEDURE, &format!("marking_{scenario}"), &["--scenario", &file]);
    assert_eq!(code, Some(1), "{err}");
    (r, err)
}

/// One run is one of seed 004's 15 scans, not their mean (the study,
/// bench/marking_study.sh, is that): each figure lands within seed 004's
/// own spread of its mean or better.
#[test]
fn with_no_flags_the_margin_is_planned_and_marked_within_seed_004s_spread() {
    let (code, r, err) = run_report(PROCEDURE, "marking_default", &[]);
    assert_eq!(code, Some(0), "{err}");
    let plan = &r["metrics"]["marking"];
    // Seed 004, CPP: TPR 0.907 +- 0.036, FDR 0.148 +- 0.060; the plan covers the tumour.
    assert_eq!(plan["projection"], "cpp");
    assert!(number(plan, "tpr") > 0.907 - 0.036, "{plan}");
    assert!(number(plan, "fdr") < 0.148 + 0.060, "{plan}");
    assert!(number(plan, "tumor_covered") > 0.99, "{plan}");
    // The centroids 3.2 +- 1.4 mm apart.
    assert!(number(plan, "projected_centroid_shift_mm") < 3.2 + 1.4, "{plan}");
    // The plan's centroid is off by what the fused probe pose alone moves
    // the tumour's centre (the segmentation adds little to it).
    let (centroid, pose) = (number(plan, "centroid_error_mm"), number(plan, "scan_pose_shift_mm"));
    assert!(pose > 0.0 && (centroid - pose).abs() < 1.0, "{plan}");
    let marked = &plan["marked"];
    // The controller: 0.54 +- 0.30 mm and 0.7 +- 0.53 deg against the fused pose.
    assert!(number(&marked["tracking_vs_fused_mm"], "mean") < 0.54, "{marked}");
    assert!(number(&marked["tracking_vs_fused_deg"], "mean") < 0.7, "{marked}");
    // The fused tool on the organ against the truth: seed 004's IR-tracked
    // and IMU-inferred trajectories were 3.4 +- 0.7 mm apart.
    assert!(number(&marked["fused_vs_true_mm"], "mean") < 3.4 + 0.7, "{marked}");
    // The executed marking as seed 004 scored it: the outline through the
    // true contact points against the one through the fused, TPR 0.875 +-
    // 0.035 and FDR 0.135 +- 0.058, the points 3.4 +- 0.7 mm apart.
    let executed = &marked["executed_vs_inferred"];
    assert!(number(executed, "tpr") > 0.875 - 0.035, "{executed}");
    assert!(number(executed, "fdr") < 0.135 + 0.058, "{executed}");
    assert!(number(&executed["apart_mm"], "mean") < 3.4 + 0.7, "{executed}");
    assert!(number(executed, "contacts") >= 20.0, "{executed}");
    // The burnt track against the true margin (wider than that outline by
    // the ball's contact).
    assert!(number(marked, "tpr") > 0.875 - 0.035, "{marked}");
    assert!(number(marked, "fdr") < 0.25, "{marked}");
    // The saw-tooth: a contact about every 3 mm of the trajectory.
    let (length, contacts) = (number(marked, "marked_length_mm"), number(marked, "contacts"));
    let expected = length / 3.0;
    assert!((contacts - expected).abs() <= 0.25 * expected + 2.0, "{contacts} contacts over {length} mm");
    // The co-registration: seed 004's FRE is 0.65 +- 0.21 mm.
    assert!(number(marked, "coregistration_fre_mm") < 0.86, "{marked}");
    // Both arms lifted at the end.
    assert_eq!(r["metrics"]["end_lifted_off"], true);
    assert!(number(marked, "tool_clearance_end_mm") > 5.0, "{marked}");
    let logs = logs(&r);
    assert!(logs.iter().any(|l| l.contains("coregister_arms: FRE")), "{logs:?}");
    assert!(logs.iter().any(|l| l.contains("mark: trajectory done")), "{logs:?}");
}

#[test]
fn an_esu_that_never_shows_contact_fails_by_name_with_the_tool_lifted_and_nothing_burnt() {
    let (r, err) = failing_run("esu_no_contact");
    assert!(err.contains("the ESU showed no contact"), "{err}");
    let marked = &r["metrics"]["marking"]["marked"];
    assert!(number(marked, "tool_clearance_end_mm") > 5.0, "{marked}");
    assert_eq!(number(marked, "contacts"), 0.0, "{marked}");
    assert_eq!(r["metrics"]["end_lifted_off"], true);
}

/// The tip skids mid-trace (tests/marking/tool_slip.yaml): a 10 N push along the surface,
/// which the fused pose sees only in part, but the tool arm's own joint-torque estimate of the
/// force on its tip does: `mark` has the ESU off from the push until the tool has been back on
/// its track for a while, then marks on, and the burn scores as the same run's without the skid
/// (both TPR 0.872, FDR 0.20).
#[test]
fn a_skidding_tool_has_the_esu_off_until_it_is_back_on_its_track() {
    let (code, r, err) = run_report(PROCEDURE, "marking_slip", &["--scenario", "tests/marking/tool_slip.yaml"]);
    assert_eq!(code, Some(0), "{err}");
    let logs = logs(&r);
    let off = logs.iter().filter(|l| l.contains("; ESU off until it is back")).count();
    let back = logs.iter().filter(|l| l.contains("); ESU on")).count();
    assert!(off >= 1 && back == off, "{logs:?}");
    let marked = &r["metrics"]["marking"]["marked"];
    // The push cut it out: the arm felt more than `max_tool_force` (4 N).
    let felt = |l: &String| l.rsplit_once("deg and ")?.1.strip_suffix(" N); ESU off until it is back")?.parse().ok();
    let pushed: Option<f64> = logs.iter().filter_map(felt).next();
    assert!(pushed.is_some_and(|f| f > 4.0), "{logs:?}");
    // The burn stayed on the track: it scores as the run without the skid
    // (the same scenario and seed).
    let (code, clean, err) = run_report(PROCEDURE, "marking_slip_clean", &["--scenario", "liver_tumor_peak"]);
    assert_eq!(code, Some(0), "{err}");
    let unskidded = &clean["metrics"]["marking"]["marked"];
    for k in ["tpr", "fdr"] {
        assert!((number(marked, k) - number(unskidded, k)).abs() < 0.02, "{k}: {marked} against {unskidded}");
    }
}

#[test]
fn a_tool_walking_off_the_organs_edge_stops_where_the_camera_saw_no_surface_below() {
    let (r, err) = failing_run("tool_off_the_edge");
    assert!(err.contains("mark: the ESU showed no contact down to 3.0 mm below the surface the camera saw"), "{err}");
    let marked = &r["metrics"]["marking"]["marked"];
    // It stopped within a few re-contacts of leaving the edge (the whole
    // trajectory is about 100 mm), ESU off and the tool lifted.
    assert!(number(marked, "marked_length_mm") < 30.0, "{marked}");
    assert!(number(marked, "tool_clearance_end_mm") > 5.0, "{marked}");
    assert_eq!(r["metrics"]["end_lifted_off"], true);
}

#[test]
fn a_margin_past_the_organs_edge_is_refused_by_the_plan_with_nothing_burnt() {
    let (r, err) = failing_run("margin_off_organ");
    assert!(err.contains("plan_margin: the margin runs off the organ"), "{err}");
    assert!(err.contains("past the edge of the surface the camera saw"), "{err}");
    let marked = &r["metrics"]["marking"]["marked"];
    assert_eq!(marked["burnt_points"], 0, "nothing burnt: {marked}");
    assert!(marked["contacts"].is_null(), "the tool never went down: {marked}");
    assert_eq!(r["metrics"]["end_lifted_off"], true);
}

#[test]
fn a_probe_arm_homed_degrees_off_still_plans_on_the_tumour_through_its_registration() {
    // The camera's cloud is in the landmark frame, and the probe arm's touches
    // of that frame read through the same homing error as its scan of the
    // tumour: 1.5 deg and 2 mm, about 3 mm at the tumour, mostly cancel.
    let (code, r, err) = run_report(
        "procedures/tumor_margin_plan.yaml",
        "marking_homed_off",
        &["--scenario", "tests/marking/probe_arm_homed_off.yaml"],
    );
    assert_eq!(code, Some(0), "{err}");
    let plan = &r["metrics"]["marking"];
    assert!(number(plan, "tpr") > 0.84, "{plan}");
    assert!(number(plan, "projected_centroid_shift_mm") < 4.5, "{plan}");
    assert!(number(plan, "tumor_covered") > 0.99, "{plan}");
    assert!(logs(&r).iter().any(|l| l.contains("register_probe_arm: FRE")), "{:?}", logs(&r));
}

#[test]
fn a_silent_camera_fails_before_anything_moves() {
    let (r, err) = failing_run("camera_silent");
    assert!(err.contains("capture_surface: no point cloud"), "{err}");
    assert!(r["metrics"]["marking"]["tpr"].is_null(), "no plan was made");
    assert_eq!(r["metrics"]["end_lifted_off"], true);
}

#[test]
fn a_tool_imu_reading_nan_stops_the_marking_with_the_esu_off_and_the_tool_lifted() {
    let (code, r, err) = run_report(PROCEDURE, "marking_tool_imu", &["--scenario", "tests/marking/tool_imu_nan.yaml"]);
    assert_ne!(code, Some(0), "{err}");
    assert!(err.contains("tool_imu"), "{err}");
    let marked = &r["metrics"]["marking"]["marked"];
    assert!(number(marked, "tool_clearance_end_mm") > 5.0, "{marked}");
    assert_eq!(r["metrics"]["end_lifted_off"], true);
}

/// The tool arm's joints (and so its pose and its force estimate) read NaN mid-marking: the
/// `drivers alive` guard trips on the tick it happens, naming the tool arm; no skill can tell
/// where the tool is, so nothing moves it; the marking stops with the ESU off (`mark`'s halt
/// and `retract_tool` switch it off first) and the tool held where it was, above the surface,
/// and the probe arm lifted.
#[test]
fn a_tool_arm_reading_nan_stops_the_marking_by_name_with_the_tool_held_above_the_surface() {
    let (code, r, err) = run_report(PROCEDURE, "marking_tool_arm", &["--scenario", "tests/marking/tool_arm_nan.yaml"]);
    assert_eq!(code, Some(3), "a guard abort: {err}");
    assert!(err.contains("guard 'drivers alive' tripped"), "{err}");
    assert!(
        logs(&r).iter().any(|l| l.contains("drivers_alive: tool_arm: joint positions is not a finite number")),
        "{:?}",
        logs(&r)
    );
    let marked = &r["metrics"]["marking"]["marked"];
    assert!(number(marked, "tool_clearance_end_mm") > 0.0, "{marked}");
    assert_eq!(r["metrics"]["end_lifted_off"], true);
}

/// The tool arm silent for 0.7 s while it marks: the marking stops on the
/// liveness guard, and the tool is lifted off the organ once the arm
/// answers again.
///
/// hazard: H-DRIVER-01
#[test]
fn a_tool_arm_silent_for_a_moment_stops_the_marking_and_the_tool_is_lifted_when_it_answers() {
    let (code, r, err) =
        run_report(PROCEDURE, "marking_tool_arm_brief", &["--scenario", "tests/marking/tool_arm_silent_briefly.yaml"]);
    assert_eq!(code, Some(3), "a guard abort: {err}");
    assert!(err.contains("guard 'drivers alive' tripped"), "{err}");
    let logs = logs(&r);
    assert!(logs.iter().any(|l| l.starts_with("retract_tool: the arm answers again after 0.70")), "{logs:?}");
    let marked = &r["metrics"]["marking"]["marked"];
    assert!(number(marked, "tool_clearance_end_mm") > 5.0, "{marked}");
    assert_eq!(r["metrics"]["end_lifted_off"], true);
}

/// hazard: H-ENERGY-01
#[test]
fn the_lint_rejects_marking_without_the_energy_guard() {
    let out = sonotree(&["check", "tests/bad_procedures/mark_without_energy_guard.yaml"]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(err.contains("energy-needs-margin-guard"), "{err}");
}
