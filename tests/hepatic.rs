//! Hepatic vessel following (seed 003) end to end: the procedure reaches the
//! bifurcation with no flags, a tilted (partly decoupled) start is coupled
//! again, the FSR threshold lifts the probe off, a dead or NaN IMU aborts
//! with the probe lifted, and the lint rejects the procedure without its
//! force guard; plus the IMU fusion against the simulated worn wrist.

use std::path::Path;
mod common;
use common::{root, run_report, sonotree};

use nalgebra::Vector3;
use sonotree_drivers::sim::{SimWorld, presets};
use sonotree_drivers::{Drivers, GroundTruth};
use sonotree_skills::kinematics::fused_pose;

const PROCEDURE: &str = "procedures/hepatic_vessel_following.yaml";

/// Run the procedure; returns the exit code, the report and stderr.
fn follow(name: &str, extra: &[&str]) -> (Option<i32>, serde_json::Value, String) {
    run_report(PROCEDURE, &format!("hepatic_{name}"), extra)
}

fn hepatic(r: &serde_json::Value, name: &str) -> f64 {
    let m = &r["metrics"]["hepatic"];
    m[name].as_f64().unwrap_or_else(|| panic!("metric {name} missing: {m}"))
}

/// `follow: right` takes the right one of two vessels: a dark region with
/// next to no lumen beside the followed one is not a vessel. Before, it
/// took a fading band's speck (48 px^2 of lumen beside 6,400), whose growth
/// at the image's edge then read as the merge, and the run succeeded
/// 10.9 mm before the bifurcation.
#[test]
fn following_the_right_vessel_does_not_take_a_speck_for_one_and_reaches_the_bifurcation() {
    let (code, r, err) = follow("right", &["--set", "follow=right"]);
    assert_eq!(code, Some(0), "{err}");
    assert_eq!(r["metrics"]["hepatic"]["bifurcation_reached"], true, "{}", r["metrics"]["hepatic"]);
}

#[test]
fn with_no_flags_the_scan_follows_the_branch_to_the_bifurcation() {
    let (code, r, err) = follow("default", &[]);
    assert_eq!(code, Some(0), "{err}");
    assert_eq!(r["metrics"]["hepatic"]["target"], "branch");
    assert_eq!(r["metrics"]["hepatic"]["bifurcation_reached"], true, "{}", r["metrics"]["hepatic"]);
    // Seed 003 with IMU-fused kinematics: 2.58 mm and 2.60 deg. Every run
    // reconstructs its scan with the raw encoders too, which err as the
    // paper's did (7.19 mm there).
    assert!(hepatic(&r, "path_error_fused_mean_mm") < 2.58, "{}", r["metrics"]["hepatic"]);
    assert!(hepatic(&r, "path_error_raw_mean_mm") > 2.0 * hepatic(&r, "path_error_fused_mean_mm"));
    assert!(hepatic(&r, "availability") > 0.95);
    assert_eq!(r["metrics"]["end_lifted_off"], true);
    assert!(
        r["events"]
            .as_array()
            .expect("events")
            .iter()
            .any(|e| e["text"].as_str().is_some_and(|t| t.contains("bifurcation"))),
        "the run says where it found the bifurcation"
    );
}

#[test]
fn a_tilted_start_is_coupled_again_and_the_fsr_threshold_lifts_off() {
    // Tilted 12 deg in its image plane, the face meets the surface with one
    // side first: adjust_coupling tilts it back before the scan goes on.
    let (code, r, err) = follow("tilted", &["--scenario", "tests/hepatic/tilted_start.yaml"]);
    assert_eq!(code, Some(0), "{err}");
    assert!(hepatic(&r, "coupling_corrections") >= 1.0);
    assert_eq!(r["metrics"]["hepatic"]["bifurcation_reached"], true);

    // A lift-off threshold of 1 N (2 N by default): the probe backs off
    // whenever the FSR reads more, so the force stays near it, well below
    // the 3.5 N guard and below what the default threshold allows, and the
    // scan still gets there.
    let (code, light, err) = follow("light", &["--set", "lift_force=1N"]);
    assert_eq!(code, Some(0), "{err}");
    let lifts = light["events"]
        .as_array()
        .expect("events")
        .iter()
        .filter(|e| e["text"].as_str().is_some_and(|t| t.starts_with("lift_off: the FSR reads")))
        .count();
    assert!(lifts >= 1, "the probe lifted off");
    assert!(hepatic(&light, "fsr_force_max_n") < 2.0, "{}", light["metrics"]["hepatic"]);
    assert!(hepatic(&light, "true_normal_force_mean_n") < 0.8 * hepatic(&r, "true_normal_force_mean_n"));
    assert_eq!(light["metrics"]["hepatic"]["bifurcation_reached"], true);
}

/// hazard: H-DRIVER-01
#[test]
fn a_dead_or_nan_imu_aborts_the_run_with_the_probe_lifted() {
    for fault in ["imu_silent", "imu_nan"] {
        let scenario = format!("tests/hepatic/{fault}.yaml");
        let (code, r, err) = follow(fault, &["--scenario", &scenario]);
        assert_eq!(code, Some(3), "{fault}: {err}");
        assert_eq!(r["guard_events"][0]["guard"], "drivers alive", "{fault}");
        assert_eq!(r["metrics"]["end_lifted_off"], true, "{fault}: the reaction and the cleanup lift the probe");
    }
}

/// hazard: H-FORCE-01
#[test]
fn without_its_force_guard_the_procedure_is_rejected_at_load() {
    let text = std::fs::read_to_string(root().join(PROCEDURE)).expect("procedure");
    let start = text.find("  - fsr_below:").expect("the FSR guard");
    let end = text[start..].find("  - frames_fresh:").expect("the next guard") + start;
    let unguarded = format!("{}{}", &text[..start], &text[end..]);
    let path = Path::new(env!("CARGO_TARGET_TMPDIR")).join("hepatic_unguarded.yaml");
    std::fs::write(&path, unguarded).expect("write");
    let out = sonotree(&["check", path.to_str().expect("utf-8"), "--site", "config/site.yaml"]);
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    for skill in ["servo_probe", "adjust_coupling", "center_vessel", "align_centerline", "advance"] {
        assert!(
            err.contains(&format!(
                "'{skill}' moves the probe in contact but is not under a force guard [rule contact-needs-force-guard]"
            )),
            "{skill}: {err}"
        );
    }
}

/// The tilt error (beam axis against the true one) and the error of the
/// image normal, rad, of a pose against the truth.
fn errors(pose: &nalgebra::Isometry3<f64>, truth: &nalgebra::Isometry3<f64>) -> (f64, f64) {
    let angle = |axis: Vector3<f64>| (pose.rotation * axis).angle(&(truth.rotation * axis));
    (angle(Vector3::z()), angle(Vector3::y()))
}

#[test]
fn the_fusion_recovers_the_tilt_the_worn_wrist_hides() {
    let mut world = SimWorld::new(presets::hepatic_branched()).expect("preset");
    world.step(0.1);
    let (mut raw_tilt, mut fused_tilt, mut n) = (0.0, 0.0, 0.0);
    // Swing the wrist joints back and forth, so that their backlash takes
    // up its play in each direction, with the probe's weight and its cable
    // on the compliant wrist.
    for k in 0..12 {
        let sign = if k % 2 == 0 { 1.0 } else { -1.0 };
        let mut qd = vec![0.0; 6];
        qd[3] = 0.05 * sign;
        qd[4] = 0.15 * sign;
        qd[5] = -0.1 * sign;
        world.arm().expect("arm").servo_joint_velocities(&qd).expect("within limits");
        world.step(0.4);
        world.arm().expect("arm").hold().expect("hold");
        world.step(0.1);
        let truth = world.t_base_probe_true();
        let arm = world.arm().expect("arm");
        let (t_base_flange, t_flange_probe) = (arm.t_base_flange().expect("encoders"), arm.t_flange_probe());
        let g = world.imu().expect("IMU").reading().expect("gravity").gravity_probe;
        let fused = fused_pose(&t_base_flange, &t_flange_probe, &g).expect("gravity read");
        raw_tilt += errors(&(t_base_flange * t_flange_probe), &truth).0;
        fused_tilt += errors(&fused, &truth).0;
        n += 1.0;
    }
    let (raw_deg, fused_deg) = ((raw_tilt / n).to_degrees(), (fused_tilt / n).to_degrees());
    // The encoders miss the tilt by degrees; the fusion is left with the
    // IMU's own 0.8 deg and its noise.
    assert!(raw_deg > 3.0, "raw tilt error {raw_deg:.2} deg");
    assert!(fused_deg < 1.2, "fused tilt error {fused_deg:.2} deg (raw {raw_deg:.2})");
}
