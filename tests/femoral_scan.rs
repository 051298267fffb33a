//! The femoral Doppler scan of seed 002, end to end through the CLI against
//! the simulated volunteers: success with every tracker (or, for the
//! paper's template method, a stop on the named guard), the force guard on
//! a knock, the stop on dropped frames, and the lint without a force guard.

use std::path::Path;
mod common;
use common::{root, run_report, sonotree};

const PROCEDURE: &str = "procedures/femoral_doppler_scan.yaml";

/// Run the scan; returns the exit code and the report.
fn scan(name: &str, extra: &[&str]) -> (Option<i32>, serde_json::Value, String) {
    run_report(PROCEDURE, &format!("femoral_{name}"), extra)
}

/// The scan on each (scenario, tracker), two at a time (the machine has
/// two cores): (scenario, tracker, exit code, report, stderr) in order.
fn scan_each(runs: Vec<(String, &'static str)>) -> Vec<(String, &'static str, Option<i32>, serde_json::Value, String)> {
    let mut out = Vec::new();
    for pair in runs.chunks(2) {
        let handles: Vec<_> = pair
            .iter()
            .cloned()
            .map(|(scenario, tracker)| {
                std::thread::spawn(move || {
                    let stem = Path::new(&scenario).file_stem().map(|s| s.to_string_lossy().into_owned());
                    let name = format!("{}_{tracker}", stem.unwrap_or_default());
                    let set = format!("tracker={tracker}");
                    let (code, r, err) = scan(&name, &["--scenario", &scenario, "--set", &set]);
                    (scenario, tracker, code, r, err)
                })
            })
            .collect();
        out.extend(handles.into_iter().map(|h| h.join().expect("run thread")));
    }
    out
}

fn metric(r: &serde_json::Value, name: &str) -> f64 {
    r["metrics"][name].as_f64().unwrap_or_else(|| panic!("metric {name} missing: {}", r["metrics"]))
}

#[test]
fn every_tracker_scans_every_volunteer_or_stops_on_its_named_guard() {
    let mut errors: std::collections::BTreeMap<&str, Vec<f64>> = Default::default();
    let runs =
        (1..=7).flat_map(|v| ["fused", "doppler", "template"].map(|t| (format!("femoral_volunteer_{v}"), t))).collect();
    for (v, tracker, code, r, err) in scan_each(runs) {
        errors.entry(tracker).or_default().push(metric(&r, "tracking_error_mean_mm"));
        // The paper's template method cannot tell when it slid off the
        // artery; its confidence (is the estimate in a dark lumen?) lets
        // the scan stop on the named guard instead of a wrong success.
        if tracker == "template" && code == Some(1) {
            assert!(err.contains("guard 'artery lost' tripped"), "{v}, {tracker}: {err}");
            continue;
        }
        assert_eq!(code, Some(0), "{v}, {tracker}: {err}\n{}", r["events"]);
        assert!(metric(&r, "scan_length_mm") >= 200.0, "{v}, {tracker}");
        let mean = metric(&r, "tracking_error_mean_mm");
        // A known defect of the paper's template method as published: on
        // volunteer 1 it slides off the artery (76 % of the frames) while its
        // lumen-contrast confidence flickers above the threshold often
        // enough that the 2 s loss guard never trips, and the run ends in a
        // wrong success (issue 11's note). Its report then says so: the
        // coverage, the tracker's own word, is far below a real scan's.
        // The shipped fused tracker and the Doppler method are held to no
        // wrong success.
        if tracker == "template" && mean >= 3.0 {
            let coverage = metric(&r, "tracking_coverage");
            assert!(coverage < 0.5, "{v}, {tracker}: a success {mean:.2} mm off the artery with coverage {coverage}");
            continue;
        }
        assert!(mean < 3.0, "{v}, {tracker}: a success {mean:.2} mm off the artery on average");
        let f = metric(&r, "contact_force_mean_n");
        assert!((f - 5.0).abs() < 0.5, "{v}, {tracker}: force {f}");
        assert!(r["guard_events"].as_array().is_some_and(|g| g.is_empty()), "{v}, {tracker}");
    }
    // The simulator is calibrated (issue 10): the paper's methods land near
    // seed 002's mean errors, 1.05 mm (Doppler) and 1.36 mm (template). The
    // median over the seven legs within a factor 2 here
    // (bench/femoral_calibration.sh measures the pooled mean over 3 seeds),
    // so neither a too easy simulator nor trackers that lose most legs pass.
    // A median, because the paper's template method loses the artery on
    // some legs and seeds.
    for (tracker, paper) in [("doppler", 1.05), ("template", 1.36)] {
        let mut e = errors[tracker].clone();
        e.sort_by(f64::total_cmp);
        let median = e[e.len() / 2];
        assert!(median > paper / 2.0 && median < paper * 2.0, "{tracker}: median error {median:.2} mm over {e:?}");
    }
    // The fused method (issue 11) beats both of the paper's figures.
    let fused = &errors["fused"];
    let mean = fused.iter().sum::<f64>() / fused.len() as f64;
    assert!(mean < 1.05, "fused: mean error {mean:.2} mm over {fused:?}");
}

/// hazard: H-FORCE-01
#[test]
fn a_knock_on_the_probe_fires_the_force_guard_and_the_probe_retracts() {
    let (code, r, err) = scan("knock", &["--scenario", "femoral_force_spike"]);
    assert_eq!(code, Some(3), "{err}");
    assert_eq!(r["guard_events"][0]["guard"], "contact force limit");
    assert!(r["guard_events"][0]["measured_si"].as_f64().is_some_and(|f| f > 8.0));
    let events = r["events"].as_array().expect("events");
    assert!(
        events.iter().any(|e| e["text"].as_str() == Some("reaction of guard contact force limit ended: Success")),
        "the retract reaction completed: {events:?}"
    );
}

fn logs(r: &serde_json::Value) -> Vec<&str> {
    r["events"].as_array().expect("events").iter().filter_map(|e| e["text"].as_str()).collect()
}

/// An arm whose encoders glitch for 300 ms: the scan stops on the liveness
/// guard, and the lift waits for the arm rather than giving up at once and
/// leaving the probe pressed on the leg.
///
/// hazard: H-DRIVER-01
#[test]
fn an_arm_that_glitches_for_a_moment_stops_the_scan_and_the_probe_is_lifted_when_it_answers() {
    let (code, r, err) = scan("arm_glitch", &["--scenario", "femoral_arm_glitch"]);
    assert_eq!(code, Some(3), "{err}");
    assert_eq!(r["guard_events"][0]["guard"], "drivers alive");
    let logs = logs(&r);
    assert!(logs.iter().any(|l| l.starts_with("retract: the arm answers again after 0.30")), "{logs:?}");
    assert_eq!(r["metrics"]["end_lifted_off"], true, "{logs:?}");
}

/// An arm that never answers again: the lift gives up after its wait and
/// says the probe is not lifted.
///
/// hazard: H-DRIVER-01
#[test]
fn an_arm_that_never_answers_again_ends_the_run_saying_the_probe_is_not_lifted() {
    let (code, r, err) = scan("arm_silent", &["--scenario", "femoral_arm_silent"]);
    assert_eq!(code, Some(3), "{err}");
    assert_eq!(r["guard_events"][0]["guard"], "drivers alive");
    let logs = logs(&r);
    assert!(
        logs.iter().any(|l| l.contains("the arm did not answer for 2.0 s") && l.ends_with("the probe is not lifted")),
        "{logs:?}"
    );
    assert_eq!(r["metrics"]["end_lifted_off"], false);
}

/// hazard: H-STALE-01
#[test]
fn frames_dropped_beyond_the_bound_stop_the_scan() {
    let (code, r, err) = scan("dropped", &["--scenario", "femoral_dropped_frames"]);
    assert_eq!(code, Some(3), "{err}");
    assert_eq!(r["guard_events"][0]["guard"], "fresh frames");
    assert!(metric(&r, "scan_length_mm") < 200.0, "the scan stopped early");
}

/// hazard: H-FORCE-01
#[test]
fn without_its_force_guard_the_procedure_is_rejected_at_load() {
    let text = std::fs::read_to_string(root().join(PROCEDURE)).expect("procedure");
    let start = text.find("  - force_below:").expect("the force guard");
    let end = text[start..].find("  - frames_fresh:").expect("the next guard") + start;
    let unguarded = format!("{}{}", &text[..start], &text[end..]);
    let path = Path::new(env!("CARGO_TARGET_TMPDIR")).join("femoral_unguarded.yaml");
    std::fs::write(&path, unguarded).expect("write");
    let out = sonotree(&["check", path.to_str().expect("utf-8"), "--site", "config/site.yaml"]);
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    for skill in ["couple", "calibrate_probe", "center_vessel", "advance"] {
        assert!(
            err.contains(&format!(
                "'{skill}' moves the probe in contact but is not under a force guard [rule contact-needs-force-guard]"
            )),
            "{skill}: {err}"
        );
    }
}

/// A copy of the procedure, edited, where tests may write it.
fn edited(name: &str, from: &str, to: &str) -> String {
    let text = std::fs::read_to_string(root().join(PROCEDURE)).expect("procedure");
    assert!(text.contains(from), "{from}");
    let path = Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("femoral_{name}.yaml"));
    std::fs::write(&path, text.replace(from, to)).expect("write");
    path.to_str().expect("utf-8").to_string()
}

/// Issue 11: the contact wait is `90 % of $contact_force`, so a lower
/// force than the paper's 5 N scans too (the constant 4.5 N timed out).
#[test]
fn a_3_n_contact_force_scans_to_success() {
    let (code, r, err) = scan("3N", &["--set", "contact_force=3N"]);
    assert_eq!(code, Some(0), "{err}\n{}", r["events"]);
    assert!(metric(&r, "scan_length_mm") >= 200.0, "{}", r["metrics"]);
    let f = metric(&r, "contact_force_mean_n");
    assert!((f - 3.0).abs() < 0.5, "force {f}");
    assert!(!err.contains("warning:"), "3 N is well under the 8 N guard: {err}");
    assert!(err.contains("procedure succeeded after"), "{err}");
}

#[test]
fn the_contact_wait_that_times_out_says_what_it_waited_for() {
    let file = edited("short_wait", "after: 15 s", "after: 300 ms");
    let report = Path::new(env!("CARGO_TARGET_TMPDIR")).join("femoral_short_wait.json");
    let out = sonotree(&[
        "run",
        &file,
        "--site",
        "config/site.yaml",
        "--scenario",
        "scenarios/femoral_volunteer_1.yaml",
        "-q",
        "--report",
        report.to_str().expect("utf-8"),
    ]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    let r: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&report).expect("report")).expect("JSON");
    let timeout = r["events"].as_array().and_then(|e| e.iter().find(|e| e["kind"] == "timeout")).expect("a timeout");
    let waited = timeout["waited_for"].as_str().expect("what it waited for");
    assert!(waited.starts_with("contact_force stayed below 4.5 N for 0.3 s (last "), "{waited}");
    let last = err.lines().last().unwrap_or_default();
    assert!(
        last.starts_with("procedure failed after") && last.contains(&format!("timed out at 0.3 s: {waited}")),
        "{err}"
    );
}

/// Issue 11: 8 N under the 8 N force guard was accepted, then noise (the
/// sensor's 0.3 N) tripped the guard within 1.4 s.
/// hazard: H-NOISE-01
#[test]
fn an_8_n_target_under_the_8_n_force_guard_is_warned_about_and_5_n_is_not() {
    use sonotree_engine::LoadOptions;
    let warnings = |f: &str| {
        let opts = LoadOptions { site: None, overrides: vec![("contact_force".into(), f.into())] };
        let p = sonotree_engine::load_file(&root().join(PROCEDURE), &sonotree_skills::registry(), &opts)
            .unwrap_or_else(|d| panic!("{d}"));
        p.warnings.iter().map(ToString::to_string).collect::<Vec<_>>()
    };
    assert!(warnings("5N").is_empty(), "{:?}", warnings("5N"));
    let w = warnings("8N");
    assert_eq!(w.len(), 1, "{w:?}");
    assert!(w[0].contains(": warning: 'force' of 'couple' is 8 N, within 0.9 N of the guard limit 8 N"), "{w:?}");
    assert!(w[0].contains("the sensor's noise (0.3 N, one standard deviation) alone can trip the guard"), "{w:?}");
    assert!(w[0].contains("hint: set contact_force to at most 7.1 N or raise max_force"), "{w:?}");
    // Printed when a run starts, and by `check` (which still passes).
    let out = sonotree(&["run", PROCEDURE, "--set", "contact_force=8N", "--max-time", "10ms", "-q"]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.starts_with("procedures/femoral_doppler_scan.yaml:"), "{err}");
    assert!(err.contains("set contact_force to at most 7.1 N or raise max_force"), "{err}");
    let file = edited("8N", "contact_force: 5 N", "contact_force: 8 N");
    let out = sonotree(&["check", &file, "--site", "config/site.yaml"]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(0), "a warning, not an error: {err}");
    assert!(
        err.contains("warning: 'force' of 'couple' is 8 N") && err.contains("[rule target-within-noise-of-guard]"),
        "{err}"
    );
}

/// hazard: H-SPEED-01
#[test]
fn a_speed_outside_the_site_limit_is_refused_with_the_effective_range() {
    let out = sonotree(&["run", PROCEDURE, "--set", "scan_speed=0mm/s", "-q"]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(err.contains("'speed' of 'advance' is 0 mm/s, out of its range 0.1 mm/s to 20 mm/s"), "{err}");
    assert!(err.contains("($scan_speed is set at --set scan_speed=0mm/s)"), "{err}");
    assert!(err.contains("hint: use a value between 0.1 mm/s and 20 mm/s"), "{err}");
    // Above the site's max_speed, within the skill's own 50 mm/s: refused too.
    let out = sonotree(&["run", PROCEDURE, "--set", "scan_speed=25mm/s", "-q"]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(err.contains("'speed' of 'advance' is 25 mm/s, above the limit max_speed 20 mm/s"), "{err}");
}

/// Legs where the paper's methods went wrong (issue 11): a scan either
/// succeeds on the artery or stops on its named guard; it never reports
/// success with the probe off the artery.
#[test]
fn stenosed_and_occluded_legs_succeed_on_the_artery_or_stop_on_the_named_guard() {
    let legs = [
        ("stenosis_65", "fused"),
        ("stenosis_65", "template"),
        ("occlusion", "fused"),
        ("occlusion", "template"),
        ("near_occlusion", "fused"),
        ("weak_flow", "template"),
    ];
    let runs = legs.iter().map(|&(leg, tracker)| (format!("scenarios/study/{leg}.yaml"), tracker)).collect();
    for (leg, tracker, code, r, err) in scan_each(runs) {
        match code {
            Some(0) => {
                // On the artery: the tracked centre within the
                // procedure's centring tolerance e_thr (50 px) of the
                // artery on 95 % of the frames. The paper's fixed
                // template rides up to 4 mm beside a 65 % stenosis.
                let p95 = metric(&r, "tracking_error_p95_px");
                assert!(p95 < 50.0, "{leg}, {tracker}: success {p95:.0} px off the artery (p95)");
                assert!(metric(&r, "scan_length_mm") >= 200.0, "{leg}, {tracker}");
            }
            Some(1) => assert!(err.contains("guard 'artery lost' tripped"), "{leg}, {tracker}: {err}"),
            other => panic!("{leg}, {tracker}: exit {other:?}: {err}"),
        }
    }
}

/// At 48 beats/min colour fills the artery only in systole, 1.25 s apart:
/// the loss window spans it, and the fused method follows the lumen between
/// the bursts.
#[test]
fn a_slow_heart_is_scanned_by_the_doppler_and_the_fused_trackers() {
    let runs = ["doppler", "fused"].map(|t| ("scenarios/study/slow_heart.yaml".to_string(), t)).into();
    for (_, tracker, code, r, err) in scan_each(runs) {
        assert_eq!(code, Some(0), "{tracker}: {err}");
        assert!(metric(&r, "scan_length_mm") >= 200.0, "{tracker}");
        assert!(metric(&r, "tracking_error_p95_mm") < 3.0, "{tracker}: {}", r["metrics"]);
    }
}
