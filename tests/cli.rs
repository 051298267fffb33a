//! The CLI as a user meets it: golden diagnostics for every file under
//! tests/bad_procedures/, exit codes, the manifest, the schema and reports.
//!
//! Golden files: `tests/bad_procedures/NAME.expected` holds the exact stderr
//! of `sonotree check tests/bad_procedures/NAME.yaml`. After a deliberate
//! change of wording, regenerate them with `UPDATE_GOLDEN=1 cargo test --test cli`
//! and review the diff.

use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::Duration;

mod common;
use common::{root, sonotree};

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

#[test]
fn every_bad_procedure_gives_its_golden_diagnostics() {
    let dir = root().join("tests/bad_procedures");
    let mut files: Vec<PathBuf> = std::fs::read_dir(&dir)
        .expect("tests/bad_procedures")
        .map(|e| e.expect("entry").path())
        .filter(|p| p.extension().is_some_and(|e| e == "yaml"))
        .collect();
    files.sort();
    assert!(files.len() >= 12, "the bad procedures are there");
    let update = std::env::var_os("UPDATE_GOLDEN").is_some();
    let mut mismatches = vec![];
    for f in &files {
        let rel = f.strip_prefix(root()).expect("under the root");
        let rel = rel.to_str().expect("utf-8 path");
        let out = sonotree(&["check", rel]);
        assert_eq!(out.status.code(), Some(1), "{rel} must be rejected:\n{}", stderr(&out));
        let got = stderr(&out);
        assert!(!got.contains("panicked"), "{rel} panicked:\n{got}");
        let expected_path = f.with_extension("expected");
        if update {
            std::fs::write(&expected_path, &got).expect("write golden");
            continue;
        }
        let want = std::fs::read_to_string(&expected_path)
            .unwrap_or_else(|_| panic!("{} is missing; run with UPDATE_GOLDEN=1", expected_path.display()));
        if got != want {
            mismatches.push(format!("{rel}\n--- expected\n{want}--- got\n{got}"));
        }
    }
    assert!(mismatches.is_empty(), "{}", mismatches.join("\n"));
}

#[test]
fn golden_messages_say_what_the_issue_asks_for() {
    // The key phrase of each golden file, so that a careless regeneration
    // cannot silently lose the point of a test.
    let dir = root().join("tests/bad_procedures");
    for (file, phrase) in [
        ("typo_skill_name", "7:7: unknown skill 'advanse' (did you mean 'advance'?)"),
        ("bad_library", "8:24: 'step' of 'advance' is a length, found a force (2 N)"),
        ("bare_number", "6:20: 'step: 5' has no unit (write 5 mm)"),
        ("wrong_dimension", "8:20: 'step' of 'advance' is a length, found a force (2 N)"),
        ("loosened_limit", "4:14: max_force 15 N exceeds the site limit 10 N"),
        ("include_cycle", "include cycle: cycle_a.yaml -> cycle_b.yaml -> cycle_a.yaml"),
        ("missing_required_param", "4:5: 'force_below' needs parameter 'max'"),
        (
            "contact_without_force_guard",
            "5:7: 'advance' moves the probe in contact but is not under a force guard [rule contact-needs-force-guard]",
        ),
        ("malformed_yaml", "malformed YAML"),
        ("tab_indented", "3:1: a tab is used for indentation"),
        ("empty", "1:1: file is empty"),
        ("alias_bomb", "alias bomb"),
        ("loop_without_bound", "3:3: 'repeat' has no bound [rule loop-needs-bound]"),
        ("blackboard_type_mismatch", "'advance' reads 'scanned' as a length, but 'set' at"),
        (
            "out_of_range",
            "'speed' of 'advance' is 80 mm/s, out of its range 0.1 mm/s to 20 mm/s (the skill's 50 mm/s, capped by max_speed)",
        ),
        ("unknown_parameter_reference", "unknown parameter '$pasue' (did you mean '$pause'?)"),
        (
            "unknown_hazard",
            "5:13: unknown hazard 'H-FORCE-1' (did you mean 'H-FORCE-01'?)\n  hint: the site's hazard register lists H-FORCE-01, H-SPEED-01,",
        ),
        ("malformed_hazard", "5:5: a guard has no 'hazards' (did you mean 'hazard'?)"),
        ("malformed_hazard", "7:13: a guard's `hazard:` is a hazard id or a list of them, found a number"),
        ("malformed_hazard", "13:9: 'guard' has no 'hazzard' (did you mean 'hazard'?)"),
    ] {
        let text = std::fs::read_to_string(dir.join(format!("{file}.expected"))).expect("golden file");
        assert!(text.contains(phrase), "{file}: expected to contain {phrase:?}, got:\n{text}");
    }
    let many = std::fs::read_to_string(dir.join("many_errors.expected")).expect("golden");
    assert!(many.lines().filter(|l| l.starts_with("tests/")).count() >= 5, "one pass reports all errors:\n{many}");
}

/// Issue 19: `sonotree hazards` puts every guard of the shipped procedures
/// under a hazard of config/hazards.yaml, gives every hazard with a control
/// a test, and names the hazards nothing controls.
#[test]
fn hazards_traces_every_shipped_guard_to_the_register_and_names_what_nothing_controls() {
    let out = sonotree(&["hazards", "--json"]);
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    let t: serde_json::Value = serde_json::from_slice(&out.stdout).expect("JSON");
    assert_eq!(t["register"], "config/hazards.yaml");
    assert_eq!(t["guards_without_hazard"], serde_json::json!([]), "every shipped guard names a hazard");
    assert_eq!(t["unknown_ids"], serde_json::json!([]), "every id a lint rule or test names is in the register");
    assert_eq!(t["untested"], serde_json::json!([]), "every hazard with a control has a test");
    assert_eq!(t["uncontrolled"], serde_json::json!(["H-COLLIDE-01", "H-REG-01"]));
    let hazards = t["hazards"].as_array().expect("hazards");
    let at = |id: &str| hazards.iter().find(|h| h["id"] == id).unwrap_or_else(|| panic!("{id}"));
    // Each shipped procedure's guards, libraries' included, under their hazards.
    let mut files: std::collections::BTreeSet<String> = Default::default();
    let mut traced: std::collections::BTreeSet<String> = Default::default();
    for h in hazards {
        for g in h["guards"].as_array().expect("guards") {
            let loc = g["at"].as_str().expect("at");
            assert!(loc.starts_with("procedures/"), "{loc}");
            files.insert(loc.split(':').next().expect("file").to_string());
            traced.insert(loc.to_string());
        }
    }
    // As many as the files' text has: entries under a top-level `guards:`, and `guard:` nodes.
    let mut written = 0;
    for dir in ["procedures", "procedures/common"] {
        for entry in std::fs::read_dir(root().join(dir)).expect(dir) {
            let p = entry.expect("entry").path();
            if p.extension().is_none_or(|e| e != "yaml") {
                continue;
            }
            let mut in_guards = false;
            for line in std::fs::read_to_string(&p).expect("procedure").lines() {
                let code = line.split('#').next().unwrap_or_default();
                if !code.starts_with(' ') && !code.trim().is_empty() {
                    in_guards = code.starts_with("guards:");
                } else if (in_guards && code.starts_with("  - "))
                    || code.trim_start().trim_start_matches("- ").starts_with("guard:")
                {
                    written += 1;
                }
            }
        }
    }
    assert_eq!(traced.len(), written, "{traced:?}");
    let shipped_with_guards = [
        "procedures/demo_builtins.yaml",
        "procedures/femoral_doppler_scan.yaml",
        "procedures/hepatic_vessel_following.yaml",
        "procedures/sim_contact_check.yaml",
        "procedures/tcar_catheter_insertion.yaml",
        "procedures/tumor_margin_marking.yaml",
        "procedures/tumor_margin_plan.yaml",
    ];
    assert_eq!(files.iter().map(String::as_str).collect::<Vec<_>>(), shipped_with_guards);
    let cath = at("H-CATH-01");
    assert_eq!(cath["guards"][0]["guard"], "catheter lost");
    assert_eq!(cath["lint_rules"], serde_json::json!(["catheter-needs-visibility-guard"]));
    assert!(
        cath["tests"]
            .as_array()
            .expect("tests")
            .iter()
            .any(|t| t == "skills/tests/catheter.rs::the_guard_trips_on_the_sixth_lost_frame_in_a_row_and_not_before"),
        "{cath}"
    );
    assert_eq!(at("H-SPEED-01")["site_limits"], serde_json::json!(["max_speed 20 mm/s"]));

    // For people: the same, and what nothing controls at the end.
    let text = String::from_utf8_lossy(&sonotree(&["hazards", "procedures/"]).stdout).into_owned();
    assert!(
        text.contains("\nHazards nothing controls (no guard, lint rule or site limit):\n  H-COLLIDE-01  ")
            && text.contains("\nGuards that name no hazard: none\n"),
        "{text}"
    );
    assert!(text.contains("procedure tcar_catheter_insertion: guard 'catheter lost' (catheter_visible) at procedures/tcar_catheter_insertion.yaml:"), "{text}");

    // A guard that names no hazard is listed; a file that does not load is reported, exit 1.
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR"));
    let bare = dir.join("bare_guard.yaml");
    std::fs::write(
        &bare,
        "procedure: bare\nguards:\n  - check: { key: level, at_most: 2 }\ntree: { set: { key: level, value: 1 } }\n",
    )
    .expect("write");
    let bare = bare.to_str().expect("utf-8");
    let out = sonotree(&["hazards", bare, "--site", "config/site.yaml"]);
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        text.contains(&format!(
            "Guards that name no hazard:\n  procedure bare: procedure guard 'guards[0]/check' (check) at {bare}:3:5\n"
        )),
        "{text}"
    );
    let out = sonotree(&["hazards", "tests/bad_procedures/unknown_hazard.yaml"]);
    assert_eq!(out.status.code(), Some(1));
    assert!(stderr(&out).contains("unknown hazard 'H-FORCE-1'"), "{}", stderr(&out));
}

#[test]
fn a_ten_megabyte_file_is_refused_quickly() {
    let path = Path::new(env!("CARGO_TARGET_TMPDIR")).join("ten_megabytes.yaml");
    let mut text = String::from("procedure: huge\ntree:\n  sequence:\n");
    while text.len() < 10 * 1024 * 1024 {
        text.push_str("    - succeed\n");
    }
    std::fs::write(&path, text).expect("write");
    let out = sonotree(&["check", path.to_str().expect("utf-8")]);
    assert_eq!(out.status.code(), Some(1));
    let err = stderr(&out);
    assert!(err.contains(":1:1: file is 10485") && err.contains("limited to 1048576 bytes"), "{err}");
}

/// `sonotree check procedures/**/*.yaml`: the procedures and the subtree
/// libraries under procedures/common/.
#[test]
fn every_shipped_procedure_and_library_is_valid() {
    let mut files = vec![];
    let mut dirs = vec![root().join("procedures")];
    while let Some(dir) = dirs.pop() {
        for entry in std::fs::read_dir(&dir).expect("procedures/") {
            let p = entry.expect("entry").path();
            if p.is_dir() {
                dirs.push(p);
            } else if p.extension().is_some_and(|e| e == "yaml") {
                files.push(p.strip_prefix(root()).expect("rel").to_str().expect("utf-8").to_string());
            }
        }
    }
    files.sort();
    assert!(files.iter().any(|f| f == "procedures/common/checkpoints.yaml"), "{files:?}");
    let mut args = vec!["check"];
    args.extend(files.iter().map(String::as_str));
    let out = sonotree(&args);
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(stdout.contains("procedures/common/checkpoints.yaml: ok (library of 1 subtree,"), "{stdout}");
    // demo_builtins uses the checkpoint subtree.
    assert!(!stdout.contains("note:"), "{stdout}");
    // On its own, the library's subtree is used by no procedure checked.
    let out = sonotree(&["check", "procedures/common/checkpoints.yaml"]);
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    assert!(
        String::from_utf8_lossy(&out.stdout).contains(
            "procedures/common/checkpoints.yaml:3:3: note: subtree 'checkpoint' is used by no procedure checked here"
        ),
        "{}",
        String::from_utf8_lossy(&out.stdout)
    );
}

#[test]
fn an_included_subtree_no_procedure_uses_is_a_note_not_an_error() {
    let dir = std::env::temp_dir().join(format!("sonotree-lib-{}", std::process::id()));
    std::fs::create_dir_all(dir.join("common")).expect("temp dir");
    std::fs::write(
        dir.join("common/steps.yaml"),
        "subtrees:\n  used:\n    tree: succeed\n  spare:\n    params: { message: required }\n    tree: { log: { message: $message } }\n",
    )
    .expect("write the library");
    let proc_path = dir.join("p.yaml");
    std::fs::write(&proc_path, "procedure: p\ninclude: [common/steps.yaml]\ntree: used\n")
        .expect("write the procedure");
    let site = root().join("config/site.yaml");
    let out = sonotree(&["check", "--site", site.to_str().expect("utf-8"), proc_path.to_str().expect("utf-8")]);
    let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
    std::fs::remove_dir_all(&dir).ok();
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    assert!(
        stdout.contains("common/steps.yaml:4:3: note: subtree 'spare' is used by no procedure checked here"),
        "{stdout}"
    );
    assert!(!stdout.contains("'used'"), "{stdout}");
}

#[test]
fn skills_json_lists_every_skill_with_units() {
    let out = sonotree(&["skills", "--json"]);
    assert!(out.status.success());
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("JSON");
    let skills = v["skills"].as_array().expect("skills");
    let names: Vec<&str> = skills.iter().filter_map(|s| s["name"].as_str()).collect();
    for n in ["advance", "retract", "hold", "force_below", "succeed", "fail", "wait", "set", "check", "log"] {
        assert!(names.contains(&n), "{n} missing from {names:?}");
    }
    let mut quantities = 0;
    for s in skills {
        assert!(s["doc"].as_str().is_some_and(|d| !d.is_empty()), "{s}");
        for p in s["params"].as_array().expect("params") {
            if p["kind"]["type"] == "quantity" {
                quantities += 1;
                assert!(p["kind"]["si_unit"].as_str().is_some(), "{p}");
                assert!(p["kind"]["dimension"].as_str().is_some(), "{p}");
            }
        }
    }
    assert!(quantities >= 5);
    let advance = skills.iter().find(|s| s["name"] == "advance").expect("advance");
    assert_eq!(advance["moves_in_contact"], true);
    let speed = advance["params"].as_array().expect("params").iter().find(|p| p["name"] == "speed").expect("speed");
    assert_eq!(speed["kind"]["unit"], "mm/s");
    assert_eq!(speed["default"], "5 mm/s");
    assert_eq!(speed["range"]["max"], "50 mm/s");
}

#[test]
fn schema_is_json_and_knows_every_skill() {
    let out = sonotree(&["schema"]);
    assert!(out.status.success());
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("JSON");
    let alternatives = v["$defs"]["node"]["anyOf"].as_array().expect("node alternatives");
    let text = serde_json::to_string(alternatives).expect("json");
    for n in ["advance", "force_below", "reactive_sequence", "guard", "finally"] {
        assert!(text.contains(&format!("\"{n}\"")), "{n}");
    }
    assert_eq!(v["oneOf"][0]["required"], serde_json::json!(["procedure", "tree"]));
    assert_eq!(v["oneOf"][1]["propertyNames"]["enum"], serde_json::json!(["subtrees", "include"]));
    // Every pattern is an ECMA-262 regular expression (what ajv, and so the
    // editors' YAML extension, compiles with the `u` flag): an escape only
    // of a syntax character or a class (`\%` made ajv refuse the schema).
    fn patterns(v: &serde_json::Value, out: &mut Vec<String>) {
        match v {
            serde_json::Value::Object(m) => {
                if let Some(p) = m.get("pattern").and_then(|p| p.as_str()) {
                    out.push(p.to_string());
                }
                m.values().for_each(|x| patterns(x, out));
            }
            serde_json::Value::Array(a) => a.iter().for_each(|x| patterns(x, out)),
            _ => {}
        }
    }
    let mut all = vec![];
    patterns(&v, &mut all);
    assert!(all.len() >= 3, "{all:?}");
    for p in &all {
        let mut chars = p.chars();
        while let Some(c) = chars.next() {
            if c == '\\' {
                let e = chars.next().expect("an escape ends the pattern");
                assert!("^$\\.*+?()[]{}|/sSdDwWbB".contains(e), "escape \\{e} in {p}");
            }
        }
    }
    // The subtrees of the shipped library are node kinds with their
    // parameters (demo_builtins.yaml calls `checkpoint:`), and a quantity
    // may be a fraction of a parameter (`50 % of $contact_force`).
    let checkpoint = alternatives
        .iter()
        .find_map(|a| a["properties"].get("checkpoint"))
        .expect("the checkpoint subtree of procedures/common/checkpoints.yaml");
    assert_eq!(checkpoint["required"], serde_json::json!(["message"]));
    assert!(checkpoint["properties"].get("pause").is_some());
    assert!(all.iter().any(|p| p.contains("of\\s+\\$")), "a fraction pattern: {all:?}");
}

/// The last line names the failed step's reason, not what the cleanup
/// logged after it (a rollback with nowhere to go hid a reconstruction that
/// found no lumen).
#[test]
fn a_failure_is_explained_by_its_step_not_by_the_cleanup_after_it() {
    let path = Path::new(env!("CARGO_TARGET_TMPDIR")).join("cleanup_after_failure.yaml");
    std::fs::write(
        &path,
        "procedure: cleanup_after_failure\n\
         tree:\n  finally:\n    do:\n      sequence:\n\
         \x20       - log: { message: the step's own reason }\n        - fail: {}\n\
         \x20   cleanup:\n      log: { message: cleaning up }\n",
    )
    .expect("write");
    let report = path.with_extension("json");
    let (path, report) = (path.to_str().expect("utf-8"), report.to_str().expect("utf-8"));
    let out = sonotree(&["run", path, "--site", "config/site.yaml", "--report", report, "-q"]);
    assert_eq!(out.status.code(), Some(1), "{}", stderr(&out));
    let last = stderr(&out).trim_end().lines().last().unwrap_or_default().to_string();
    assert!(last.ends_with("the last log line, at 0 s: the step's own reason"), "{last}");
}

#[test]
fn run_exit_codes_and_report() {
    let report = Path::new(env!("CARGO_TARGET_TMPDIR")).join("demo_report.json");
    let out = sonotree(&["run", "procedures/demo_builtins.yaml", "--report", report.to_str().expect("utf-8"), "-q"]);
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    let r: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&report).expect("report")).expect("JSON");
    assert_eq!(r["outcome"], "success");
    assert_eq!(r["procedure"], "demo_builtins");
    assert_eq!(r["procedure_sha256"].as_str().map(str::len), Some(64));
    assert!(r["ticks"].as_u64().is_some_and(|t| t > 100));
    // 3 pauses of 250 ms and two checkpoints of 100 ms and 50 ms
    let t = r["sim_time_s"].as_f64().expect("time");
    assert!((t - 0.901).abs() < 1e-9, "{t}");
    for k in ["scenario", "seed", "wall_time_s", "guard_events", "metrics"] {
        assert!(r.get(k).is_some(), "{k}");
    }

    let out = sonotree(&["run", "procedures/demo_builtins.yaml", "--set", "pause=3"]);
    assert_eq!(out.status.code(), Some(2), "a bare number for a duration is invalid input");
    assert!(stderr(&out).contains("--set pause=3: expected a value like a duration"));
    let out = sonotree(&["run", "procedures/demo_builtins.yaml", "--set", "nope=3"]);
    assert_eq!(out.status.code(), Some(2));
    let out = sonotree(&["run", "tests/bad_procedures/typo_skill_name.yaml"]);
    assert_eq!(out.status.code(), Some(2));
}

#[test]
fn run_reports_failure_and_guard_aborts_with_their_exit_codes() {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR"));
    let failing = dir.join("failing.yaml");
    std::fs::write(&failing, "procedure: failing\ntree:\n  sequence: [ { wait: 10 ms }, fail ]\n").expect("write");
    let out = sonotree(&["run", failing.to_str().expect("utf-8"), "--site", "config/site.yaml"]);
    assert_eq!(out.status.code(), Some(1), "{}", stderr(&out));

    let aborting = dir.join("aborting.yaml");
    std::fs::write(
        &aborting,
        "procedure: aborting\nguards:\n  - check: { key: level, at_most: 2 }\n    on_violation: { log: { message: too high } }\ntree:\n  sequence: [ { set: { key: level, value: 1 } }, { wait: 1 s } ]\n",
    )
    .expect("write");
    let report = dir.join("aborting.json");
    let out = sonotree(&[
        "run",
        aborting.to_str().expect("utf-8"),
        "--site",
        "config/site.yaml",
        "--report",
        report.to_str().expect("utf-8"),
    ]);
    assert_eq!(out.status.code(), Some(3), "{}", stderr(&out));
    let r: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&report).expect("report")).expect("JSON");
    assert_eq!(r["outcome"], "aborted");
    // Nothing has written `level` before the first tick: no data is a violation.
    let ev = &r["guard_events"][0];
    assert_eq!(ev["tick"], 0);
    assert_eq!(ev["guard"], "guards[0]/check");
    assert!(ev["measured"].is_null());

    // A guard decorator reports what it measured against which limit.
    let measured = dir.join("measured.yaml");
    std::fs::write(
        &measured,
        "procedure: measured\ntree:\n  sequence:\n    - set: { key: level, value: 1 }\n    - guard:\n        name: level high\n        while: { check: { key: level, at_most: 2 } }\n        do: { sequence: [ { wait: 20 ms }, { set: { key: level, value: 3 } }, { wait: 1 s } ] }\n",
    )
    .expect("write");
    let out = sonotree(&[
        "run",
        measured.to_str().expect("utf-8"),
        "--site",
        "config/site.yaml",
        "--report",
        report.to_str().expect("utf-8"),
    ]);
    assert_eq!(out.status.code(), Some(1), "{}", stderr(&out));
    let r: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&report).expect("report")).expect("JSON");
    let ev = &r["guard_events"][0];
    assert_eq!((ev["measured"].as_str(), ev["limit"].as_str()), (Some("3"), Some("2")));
    assert_eq!(ev["tick"], 21);
    // Its name in the event, the report and the last line; its place in `path`.
    assert_eq!((ev["guard"].as_str(), ev["path"].as_str()), (Some("level high"), Some("tree/sequence[1]/guard")));
    let err = stderr(&out);
    assert_eq!(
        err.lines().last(),
        Some(
            "procedure failed after 0.022 s simulated, 22 ticks: guard 'level high' tripped at 0.021 s: level 3 (limit 2)"
        ),
        "{err}"
    );
}

#[test]
fn graph_draws_dot_and_mermaid() {
    let out = sonotree(&["graph", "procedures/demo_builtins.yaml", "--format", "dot"]);
    assert!(out.status.success());
    let dot = String::from_utf8_lossy(&out.stdout);
    assert!(dot.starts_with("digraph") && dot.contains("->") && dot.contains("finally"));
    let out = sonotree(&["graph", "procedures/demo_builtins.yaml", "--format", "mermaid"]);
    let m = String::from_utf8_lossy(&out.stdout);
    assert!(m.starts_with("flowchart TD") && m.contains("-->"));
}

#[test]
fn help_explains_each_command_with_an_example() {
    for cmd in ["check", "hazards", "run", "skills", "schema", "graph", "plot", "summarize", "studio"] {
        let out = sonotree(&[cmd, "--help"]);
        assert!(out.status.success());
        let text = String::from_utf8_lossy(&out.stdout);
        assert!(text.contains("Example"), "{cmd} --help has an example:\n{text}");
    }
}

fn report_json(path: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(path).expect("report")).expect("JSON")
}

#[test]
fn a_simulated_run_works_with_no_flags_and_writes_frames() {
    let default_report = root().join("out/sim_contact_check.report.json");
    let _ = std::fs::remove_file(&default_report);
    let out = sonotree(&["run", "procedures/sim_contact_check.yaml", "-q"]);
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    assert_eq!(report_json(&default_report)["outcome"], "success", "a run leaves its report without --report");
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR"));
    let frames = dir.join("frames");
    let _ = std::fs::remove_dir_all(&frames);
    let report = dir.join("sim_report.json");
    let out = sonotree(&[
        "run",
        "procedures/sim_contact_check.yaml",
        "--report",
        report.to_str().expect("utf-8"),
        "--frames",
        frames.to_str().expect("utf-8"),
        "-q",
    ]);
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    let r = report_json(&report);
    assert_eq!(r["scenario"], "femoral_volunteer_1");
    assert!(r["seed"].as_u64().is_some());
    let pngs: Vec<_> = std::fs::read_dir(&frames).expect("frames").filter_map(|e| e.ok()).collect();
    let bmode = pngs.iter().filter(|e| e.file_name().to_string_lossy().starts_with("bmode_")).count();
    let doppler = pngs.iter().filter(|e| e.file_name().to_string_lossy().starts_with("doppler_")).count();
    // 25 Hz B-mode and 10 Hz Doppler over the run's simulated time.
    let t = r["sim_time_s"].as_f64().expect("time");
    assert!((bmode as f64 - 25.0 * t).abs() < 3.0, "{bmode} B-mode frames in {t} s");
    assert!((doppler as f64 - 10.0 * t).abs() < 3.0, "{doppler} Doppler frames in {t} s");
}

#[test]
fn two_runs_with_one_seed_give_identical_reports_but_for_wall_time() {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR"));
    let mut reports = vec![];
    for (i, seed) in ["5", "5", "6"].iter().enumerate() {
        let path = dir.join(format!("det_{i}.json"));
        let out = sonotree(&[
            "run",
            "procedures/sim_contact_check.yaml",
            "--seed",
            seed,
            "--report",
            path.to_str().expect("utf-8"),
            "-q",
        ]);
        assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
        let mut r = report_json(&path);
        r.as_object_mut().expect("object").remove("wall_time_s");
        reports.push(r);
    }
    assert_eq!(reports[0], reports[1]);
    assert_eq!(reports[0]["seed"], 5);
    assert_ne!(reports[0]["events"], reports[2]["events"], "another seed, other noise, other decisions' times");
}

/// hazard: H-FORCE-01, H-STALE-01, H-DRIVER-01, H-CONTACT-01
#[test]
fn each_fault_scenario_ends_in_its_guard() {
    for (scenario, code, guard, hazard) in [
        ("femoral_force_spike", 3, "contact force limit", "H-FORCE-01"),
        ("femoral_dropped_frames", 3, "fresh B-mode frames", "H-STALE-01"),
        ("femoral_nan_force", 3, "contact force limit", "H-FORCE-01"),
        ("femoral_arm_silent", 3, "drivers alive", "H-DRIVER-01"),
        ("femoral_probe_lifted", 1, "contact lost", "H-CONTACT-01"),
    ] {
        let path = Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("{scenario}.json"));
        let out = sonotree(&[
            "run",
            "procedures/sim_contact_check.yaml",
            "--scenario",
            scenario,
            "--set",
            "hold_for=14s",
            "--report",
            path.to_str().expect("utf-8"),
            "-q",
        ]);
        assert_eq!(out.status.code(), Some(code), "{scenario}: {}", stderr(&out));
        let r = report_json(&path);
        assert_eq!(r["guard_events"][0]["guard"], guard, "{scenario}");
        // The hazards the guard names, in the report.
        assert_eq!(r["guard_events"][0]["hazards"], serde_json::json!([hazard]), "{scenario}");
    }
    let out = sonotree(&["run", "procedures/sim_contact_check.yaml", "--scenario", "femoral_volunter_1"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(stderr(&out).contains("femoral_volunteer_1"), "a did-you-mean names the scenario: {}", stderr(&out));
}

/// Ctrl-C, and SIGTERM and SIGHUP as `kill`, `timeout` and systemd send
/// them: the tree is halted, its `finally` retract runs, the report is written.
#[test]
fn ctrl_c_sigterm_and_sighup_stop_the_run_safely_and_leave_its_report() {
    for signal in ["INT", "TERM", "HUP"] {
        let report = Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("interrupted_{signal}.json"));
        let _ = std::fs::remove_file(&report);
        let child = Command::new(env!("CARGO_BIN_EXE_sonotree"))
            .args(["run", "procedures/sim_contact_check.yaml", "--realtime", "-q", "--report"])
            .arg(&report)
            .current_dir(root())
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .expect("starts");
        std::thread::sleep(Duration::from_millis(1500));
        let sent = Command::new("kill").args([&format!("-{signal}"), &child.id().to_string()]).status();
        assert!(sent.expect("kill runs").success());
        let out = child.wait_with_output().expect("ends");
        assert_eq!(out.status.code(), Some(1), "SIG{signal}: {:?} {}", out.status, stderr(&out));
        let r = report_json(&report);
        assert_eq!(r["outcome"], "interrupted", "SIG{signal}");
        assert!(stderr(&out).contains("interrupted: halting the tree and running its cleanups"), "SIG{signal}");
        // The `finally` cleanup (a retract) ran before the report was written.
        let t = r["sim_time_s"].as_f64().expect("time");
        assert!(t > 2.5, "SIG{signal}: the 1.5 s retract ran after the interrupt at about 1.5 s: {t}");
        // A real-time run reports its tick timing (what the ticks took is
        // the machine's, so only its shape is asserted).
        let timing = &r["tick_timing"];
        assert_eq!(timing["ticks"].as_u64(), r["ticks"].as_u64(), "SIG{signal}: {timing}");
        let (p50, p99, max) = (&timing["duration_p50_s"], &timing["duration_p99_s"], &timing["duration_max_s"]);
        assert!(p50.as_f64() <= p99.as_f64() && p99.as_f64() <= max.as_f64(), "SIG{signal}: {timing}");
        assert!(stderr(&out).contains("tick timing over"), "SIG{signal}");
    }
}

/// `--version --verbose` traces the binary to its source and its
/// third-party software (issue 19): the commit and the SBOM's path.
#[test]
fn version_verbose_names_the_commit_and_the_sbom() {
    let out = sonotree(&["--version"]);
    assert_eq!(out.status.code(), Some(0));
    let short = String::from_utf8_lossy(&out.stdout).into_owned();
    assert!(short.starts_with("sonotree ") && short.lines().count() == 1, "{short}");
    let out = sonotree(&["--version", "--verbose"]);
    assert_eq!(out.status.code(), Some(0));
    let text = String::from_utf8_lossy(&out.stdout).into_owned();
    let commit = text.lines().find_map(|l| l.strip_prefix("commit: ")).expect("a commit line");
    assert!(commit == "unknown" || (commit.len() == 40 && commit.chars().all(|c| c.is_ascii_hexdigit())), "{text}");
    assert!(text.lines().any(|l| l.starts_with("SBOM (CycloneDX") && l.contains("sonotree.cdx.json")), "{text}");
    // --verbose means nothing alone.
    assert_eq!(sonotree(&["--verbose"]).status.code(), Some(2));
}
