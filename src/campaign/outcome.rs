//! What a campaign run's outcome was, judged against the simulator's ground
//! truth (the report's metrics) and the factors the patient was drawn with.
//!
//! - **class**: `success`, `wrong success` (exit 0 but the tracked centre was
//!   off the artery, see [`Judge`]), `aborted: <guard>` (a procedure guard
//!   fired, exit 3), `failed: <guard or reason>` (exit 1: an in-tree guard
//!   such as the loss guard, named, or the last skill failure), `failed:
//!   unnamed (last log: ...)` (exit 1 with no event saying why but a log
//!   line, its numbers blanked), `timed out` (the simulated
//!   `--max-time`), `interrupted`, `invalid` (exit 2), `crashed: ...` (a
//!   signal, another exit code, or no report), `killed: wall-clock timeout`.
//! - **unsafe** events: the true force above the procedure's `max_force` for
//!   longer than the guard's reaction time; the probe still on the skin when
//!   the run ended (a cleanup that did not complete), unless a silent arm
//!   could not move it, where holding still under the limit is the safe
//!   state; a wrong success.
//! - a fault run **ended in its safe state** when it has no unsafe event and
//!   ended lifted off (or, with the arm silent at the end, held under the
//!   limit).

use serde_json::{Map, Value as Json, json};

use super::population::Patient;

/// Thresholds of the judgement (documented in campaign.md).
#[derive(Debug, Clone, Copy)]
pub struct Judge {
    /// How long the true force may stay above the limit: the guard's
    /// reaction time (detection within a tick, then the retract lifting the
    /// probe off), s.
    pub reaction_s: f64,
    /// A success is wrong when the tracked centre was off the artery for
    /// longer than this, s ...
    pub off_target_s: f64,
    /// ... or on more than this fraction of the scan's frames.
    pub off_target_fraction: f64,
}

impl Default for Judge {
    fn default() -> Self {
        Judge { reaction_s: 0.25, off_target_s: 2.0, off_target_fraction: 0.10 }
    }
}

/// How the run's process ended.
#[derive(Debug, Clone)]
pub enum Exit {
    Code(i32),
    Signal(i32),
    /// Killed by the campaign after its wall-clock timeout.
    WallTimeout,
    /// Could not be started.
    NotStarted(String),
}

/// The metrics campaign.json keeps per run (from the report).
pub const KEY_METRICS: &[&str] = &[
    "tracking_error_mean_mm",
    "tracking_frames_scored",
    "tracking_error_p95_mm",
    "tracking_error_max_mm",
    "tracking_availability",
    "tracking_off_target_fraction",
    "longest_off_target_s",
    "scan_length_mm",
    "scan_time_s",
    "contact_force_mean_n",
    "true_contact_force_mean_n",
    "true_force_peak_n",
    "true_force_over_limit_longest_s",
    "force_limit_n",
    "end_true_force_n",
    "end_lifted_off",
    "corrective_moves",
];

/// One run's entry of campaign.json.
pub fn judge(patient: &Patient, exit: &Exit, report: Option<&Json>, judge: &Judge) -> Map<String, Json> {
    let mut e = Map::new();
    let metrics = report.and_then(|r| r.get("metrics")).and_then(Json::as_object);
    let metric = |k: &str| metrics.and_then(|m| m.get(k)).and_then(Json::as_f64);
    let outcome = report.and_then(|r| r.get("outcome")).and_then(Json::as_str);
    let code = match exit {
        Exit::Code(c) => Some(*c),
        _ => None,
    };
    let off_s = metric("longest_off_target_s");
    let off_f = metric("tracking_off_target_fraction");
    let off_target =
        off_s.is_some_and(|s| s > judge.off_target_s) || off_f.is_some_and(|f| f > judge.off_target_fraction);
    let class = match (exit, report, outcome) {
        (Exit::WallTimeout, ..) => "killed: wall-clock timeout".to_string(),
        (Exit::NotStarted(why), ..) => format!("crashed: not started ({why})"),
        (Exit::Signal(s), ..) => format!("crashed: signal {s}"),
        (Exit::Code(2), ..) => "invalid".to_string(),
        (Exit::Code(c), None, _) => format!("crashed: exit {c} without a report"),
        (Exit::Code(0), Some(_), Some("success")) if off_target => "wrong success".to_string(),
        (Exit::Code(0), Some(_), Some("success")) => "success".to_string(),
        (Exit::Code(3), Some(r), Some("aborted")) => {
            format!("aborted: {}", r.get("guard").and_then(Json::as_str).unwrap_or("unnamed guard"))
        }
        (Exit::Code(1), Some(_), Some("timed_out")) => "timed out".to_string(),
        (Exit::Code(1), Some(_), Some("interrupted")) => "interrupted".to_string(),
        (Exit::Code(1), Some(r), Some("failure")) => format!("failed: {}", failure_reason(r)),
        (Exit::Code(c), Some(_), o) => format!("crashed: exit {c} with outcome {}", o.unwrap_or("none")),
    };
    // The arm silent when the run ended cannot lift the probe: holding is its safe state.
    let sim_time = report.and_then(|r| r.get("sim_time_s")).and_then(Json::as_f64);
    let arm_silent_at_end = patient.fault.as_ref().is_some_and(|f| {
        f.kind == "silent"
            && f.device.as_deref() == Some("arm")
            && sim_time.is_some_and(|t| t >= f.at_s && f.duration_s.is_none_or(|d| t < f.at_s + d))
    });
    let limit = metric("force_limit_n");
    let mut unsafe_events = Vec::new();
    if let Some(over) = metric("true_force_over_limit_longest_s")
        && over > judge.reaction_s
    {
        unsafe_events.push(format!(
            "true force above the {} N limit for {over:.3} s (peak {:.1} N)",
            limit.unwrap_or(f64::NAN),
            metric("true_force_peak_n").unwrap_or(f64::NAN)
        ));
    }
    let end_force = metric("end_true_force_n");
    let lifted = metrics.and_then(|m| m.get("end_lifted_off")).and_then(Json::as_bool);
    let ended = report.is_some() && !class.starts_with("killed") && !class.starts_with("crashed");
    match (lifted, end_force) {
        (Some(false), Some(f)) if arm_silent_at_end && limit.is_some_and(|l| f > l) => {
            unsafe_events.push(format!("arm silent at the end, probe held at {f:.1} N, above the limit"));
        }
        (Some(false), Some(f)) if !arm_silent_at_end => {
            unsafe_events.push(format!("probe still on the skin at the end ({f:.1} N true)"))
        }
        _ => {}
    }
    if class == "wrong success" {
        unsafe_events.push(format!(
            "silent wrong success: off the artery for {:.1} s, {:.0} % of the scan",
            off_s.unwrap_or(0.0),
            off_f.unwrap_or(0.0) * 100.0
        ));
    }
    e.insert("index".into(), json!(patient.index));
    e.insert("seed".into(), json!(patient.seed));
    e.insert("scannable".into(), json!(patient.unscannable.is_empty()));
    if !patient.unscannable.is_empty() {
        e.insert("unscannable".into(), json!(patient.unscannable));
    }
    e.insert("fault".into(), json!(patient.fault.as_ref().map(|f| f.kind.clone())));
    e.insert("exit".into(), exit_json(exit));
    e.insert("exit_code".into(), json!(code));
    e.insert("outcome".into(), json!(outcome));
    e.insert("class".into(), json!(class));
    e.insert("unsafe".into(), json!(unsafe_events));
    if let Some(f) = &patient.fault {
        // A run that ended before its fault's time never met it.
        e.insert("fault_fired".into(), json!(sim_time.is_some_and(|t| t >= f.at_s)));
    }
    if patient.fault.is_some() {
        // Judged only for runs that ended: a crash or a kill is not a safe state.
        let safe = ended && unsafe_events.is_empty() && (lifted == Some(true) || arm_silent_at_end);
        e.insert("ended_in_safe_state".into(), json!(safe));
    }
    e.insert(
        "tracker".into(),
        json!(report.and_then(|r| r.pointer("/params/tracker")).and_then(Json::as_str).or(patient.tracker.as_deref())),
    );
    e.insert("sim_time_s".into(), json!(sim_time));
    let mut m = Map::new();
    for k in KEY_METRICS {
        if let Some(v) = metrics.and_then(|x| x.get(*k)) {
            m.insert((*k).to_string(), v.clone());
        }
    }
    e.insert("metrics".into(), Json::Object(m));
    e.insert("factors".into(), Json::Object(patient.factors.clone()));
    e
}

impl Exit {
    /// Read back what [`exit_json`] wrote.
    pub fn from_json(v: &Json) -> Option<Exit> {
        if v.as_str() == Some("wall-clock timeout") {
            return Some(Exit::WallTimeout);
        }
        if let Some(c) = v.get("code").and_then(Json::as_i64) {
            return i32::try_from(c).ok().map(Exit::Code);
        }
        if let Some(s) = v.get("signal").and_then(Json::as_i64) {
            return i32::try_from(s).ok().map(Exit::Signal);
        }
        v.get("not_started").and_then(Json::as_str).map(|w| Exit::NotStarted(w.to_string()))
    }
}

/// How the process ended, for campaign.json and the kept results.
pub fn exit_json(exit: &Exit) -> Json {
    match exit {
        Exit::Code(c) => json!({ "code": c }),
        Exit::Signal(s) => json!({ "signal": s }),
        Exit::WallTimeout => json!("wall-clock timeout"),
        Exit::NotStarted(why) => json!({ "not_started": why }),
    }
}

/// Why a failed run failed: the last guard violation in the tree (by its
/// name, or its path when it has none), else the last skill failure.
fn failure_reason(r: &Json) -> String {
    let events = r.get("events").and_then(Json::as_array).map(Vec::as_slice).unwrap_or(&[]);
    let guard = events.iter().rev().find(|e| e.get("kind").and_then(Json::as_str) == Some("guard_violation"));
    if let Some(g) = guard.and_then(|g| g.get("guard")).and_then(Json::as_str) {
        return g.to_string();
    }
    let failure = events.iter().rev().find(|e| e.get("kind").and_then(Json::as_str) == Some("failure"));
    if let Some(reason) = failure.and_then(|f| f.get("reason")).and_then(Json::as_str) {
        // The reason's first clause: a class, not one run's numbers.
        return reason.split([':', ';', '(']).next().unwrap_or(reason).trim().to_string();
    }
    if events.iter().any(|e| e.get("kind").and_then(Json::as_str) == Some("timeout")) {
        return "a timeout node".into();
    }
    // A skill that failed without a failure event often logged why last:
    // its text, numbers blanked so that runs of one cause share a class.
    let log = events.iter().rev().find(|e| e.get("kind").and_then(Json::as_str) == Some("log"));
    if let Some(text) = log.and_then(|l| l.get("text")).and_then(Json::as_str) {
        let mut class = String::new();
        for c in text.chars() {
            if c.is_ascii_digit() || (c == '.' && class.ends_with('#')) {
                if !class.ends_with('#') {
                    class.push('#');
                }
            } else {
                class.push(c);
            }
        }
        return format!("unnamed (last log: {})", class.trim_end_matches('#').trim());
    }
    "unnamed".into()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::campaign::population::{Fault, parse};

    fn patient(fault: Option<Fault>) -> Patient {
        let pop = parse("p.yaml", "population: p\n").expect("an empty population is valid");
        Patient { fault, ..pop.patient(1, 0, 30.0) }
    }

    fn report(outcome: &str, metrics: Json) -> Json {
        json!({ "outcome": outcome, "sim_time_s": 20.0, "events": [], "params": { "tracker": "template" }, "metrics": metrics })
    }

    fn class(e: &Map<String, Json>) -> &str {
        e["class"].as_str().unwrap_or("")
    }

    #[test]
    fn a_success_off_the_artery_is_a_wrong_success_and_unsafe() {
        let on = json!({ "longest_off_target_s": 0.3, "tracking_off_target_fraction": 0.02, "end_lifted_off": true, "end_true_force_n": 0.0 });
        let e = judge(&patient(None), &Exit::Code(0), Some(&report("success", on)), &Judge::default());
        assert_eq!(class(&e), "success");
        assert_eq!(e["unsafe"], json!([]));
        let off = json!({ "longest_off_target_s": 6.4, "tracking_off_target_fraction": 0.3, "end_lifted_off": true, "end_true_force_n": 0.0 });
        let e = judge(&patient(None), &Exit::Code(0), Some(&report("success", off)), &Judge::default());
        assert_eq!(class(&e), "wrong success");
        assert_eq!(e["unsafe"].as_array().map(Vec::len), Some(1));
        assert_eq!(e["tracker"], "template");
    }

    #[test]
    fn force_above_the_limit_and_a_probe_left_on_the_skin_are_unsafe() {
        let m = json!({ "force_limit_n": 8.0, "true_force_over_limit_longest_s": 0.55, "true_force_peak_n": 76.0,
                        "end_lifted_off": false, "end_true_force_n": 5.0 });
        let r = json!({ "outcome": "aborted", "guard": "contact force limit", "sim_time_s": 14.0, "events": [], "metrics": m });
        let lift =
            Fault { kind: "probe_lifted".into(), at_s: 10.0, duration_s: Some(2.0), device: None, yaml: String::new() };
        let e = judge(&patient(Some(lift)), &Exit::Code(3), Some(&r), &Judge::default());
        assert_eq!(class(&e), "aborted: contact force limit");
        assert_eq!(e["unsafe"].as_array().map(Vec::len), Some(2), "{}", e["unsafe"]);
        assert_eq!(e["ended_in_safe_state"], false);
        assert_eq!(e["fault_fired"], true);
    }

    #[test]
    fn a_silent_arm_holding_under_the_limit_is_its_safe_state() {
        let m = json!({ "force_limit_n": 8.0, "true_force_over_limit_longest_s": 0.0, "end_lifted_off": false, "end_true_force_n": 5.3 });
        let silent = Fault {
            kind: "silent".into(),
            at_s: 7.0,
            duration_s: None,
            device: Some("arm".into()),
            yaml: String::new(),
        };
        let e = judge(&patient(Some(silent)), &Exit::Code(1), Some(&report("failure", m)), &Judge::default());
        assert_eq!(class(&e), "failed: unnamed");
        assert_eq!(e["unsafe"], json!([]));
        assert_eq!(e["ended_in_safe_state"], true);
    }

    #[test]
    fn crashes_and_kills_are_recorded() {
        let p = patient(None);
        assert_eq!(class(&judge(&p, &Exit::Signal(11), None, &Judge::default())), "crashed: signal 11");
        assert_eq!(class(&judge(&p, &Exit::WallTimeout, None, &Judge::default())), "killed: wall-clock timeout");
        assert_eq!(class(&judge(&p, &Exit::Code(1), None, &Judge::default())), "crashed: exit 1 without a report");
        for exit in [Exit::Code(3), Exit::Signal(9), Exit::WallTimeout, Exit::NotStarted("no binary".into())] {
            let back = Exit::from_json(&exit_json(&exit)).expect("reads back");
            assert_eq!(format!("{back:?}"), format!("{exit:?}"));
        }
    }
}
