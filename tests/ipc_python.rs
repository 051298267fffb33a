//! A driver written outside Rust (issue 6, item 4): tests/interop/force_driver.py,
//! on PyPI iceoryx2 0.10 and tests/interop/sonotree_ipc.py alone, serves a
//! rig's force sensor next to the simulator's arm (`sonotree driver sim
//! --devices arm --free-running`). The engine's force guard trips on the
//! Python driver's reading and the Python driver sees the engine's HOLD.
//!
//! Skipped (with a notice) when python3 cannot import iceoryx2, unless
//! SONOTREE_REQUIRE_PYTHON_ICEORYX2=1 (as in CI), which makes that a failure.

use std::collections::HashMap;
use std::fs::File;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

use serde_json::Value;
use sonotree_ipc::messages::*;

mod common;
use common::{root, sonotree};

const REQUIRE: &str = "SONOTREE_REQUIRE_PYTHON_ICEORYX2";

fn required() -> bool {
    std::env::var(REQUIRE).is_ok_and(|v| v == "1")
}

/// Whether `python3 -c CODE` succeeds.
fn python_can(code: &str) -> bool {
    Command::new("python3")
        .args(["-c", code])
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success())
}

/// False (with a printed notice) when the test is to be skipped for want of `what`.
fn available(code: &str, what: &str, install: &str) -> bool {
    if python_can(code) {
        return true;
    }
    assert!(!required(), "{REQUIRE}=1 but {what} is not available ({install})");
    // Straight to stderr: the test harness shows captured output only for failures.
    let notice = format!("skipped: {what} is not available ({install}; set {REQUIRE}=1 to fail instead)\n");
    let _ = std::io::stderr().write_all(notice.as_bytes());
    false
}

fn tmp_dir(test: &str) -> PathBuf {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join("ipc_python").join(test);
    std::fs::create_dir_all(&dir).expect("tmp dir");
    dir
}

/// A child process with its output in files; killed when dropped, however the test ends.
struct Proc {
    name: &'static str,
    child: std::process::Child,
    stdout: PathBuf,
    stderr: PathBuf,
    status: Option<ExitStatus>,
}

impl Proc {
    fn start(name: &'static str, program: &str, args: &[&str], dir: &Path) -> Proc {
        let (stdout, stderr) = (dir.join(format!("{name}.stdout")), dir.join(format!("{name}.stderr")));
        let child = Command::new(program)
            .args(args)
            .current_dir(root())
            .stdin(Stdio::null())
            .stdout(File::create(&stdout).expect("stdout file"))
            .stderr(File::create(&stderr).expect("stderr file"))
            .spawn()
            .unwrap_or_else(|e| panic!("{name} ({program}) does not start: {e}"));
        Proc { name, child, stdout, stderr, status: None }
    }

    /// Its exit status, waiting at most `limit`; None when it is still running then.
    fn wait(&mut self, limit: Duration) -> Option<ExitStatus> {
        let deadline = Instant::now() + limit;
        while self.status.is_none() {
            self.status = self.child.try_wait().expect("try_wait");
            if self.status.is_none() {
                if Instant::now() >= deadline {
                    return None;
                }
                std::thread::sleep(Duration::from_millis(10));
            }
        }
        self.status
    }

    fn stdout(&self) -> String {
        std::fs::read_to_string(&self.stdout).unwrap_or_default()
    }

    fn stderr(&self) -> String {
        std::fs::read_to_string(&self.stderr).unwrap_or_default()
    }

    fn describe(&self) -> String {
        let status = self.status.map_or("still running".to_string(), |s| s.to_string());
        format!("--- {} ({status}) stdout:\n{}\n--- {} stderr:\n{}", self.name, self.stdout(), self.name, self.stderr())
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        if self.status.is_none() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

/// The last line of `text` that parses as a JSON object.
fn last_json_line(text: &str) -> Option<Value> {
    text.lines().rev().find_map(|l| serde_json::from_str::<Value>(l).ok().filter(Value::is_object))
}

#[test]
fn a_python_force_driver_trips_the_force_guard_and_sees_the_hold() {
    if !available("import iceoryx2", "python3 with the iceoryx2 package", "pip install iceoryx2==0.10.0") {
        return;
    }
    let dir = tmp_dir("force_guard");
    let rig = format!("py{}-force_guard", std::process::id());
    let report = dir.join("report.json");
    let _ = std::fs::remove_file(&report);

    let bin = env!("CARGO_BIN_EXE_sonotree");
    let mut sim = Proc::start(
        "sim",
        bin,
        &["driver", "sim", "--scenario", "femoral_volunteer_1", "--rig", &rig, "--free-running", "--devices", "arm"],
        &dir,
    );
    let mut python =
        Proc::start("force_driver.py", "python3", &["tests/interop/force_driver.py", &rig, "--seconds", "40"], &dir);
    // The engine waits up to 10 s for both drivers; the Python driver gives up
    // after 40 s and --max-time ends the engine before the helper's hang limit.
    let report_arg = report.display().to_string();
    let run = sonotree(&[
        "run",
        "tests/ipc/python_force.yaml",
        "--drivers",
        "ipc",
        "--rig",
        &rig,
        "-q",
        "--report",
        &report_arg,
        "--max-time",
        "45 s",
    ]);
    let engine_err = String::from_utf8_lossy(&run.stderr).into_owned();
    let py_status = python.wait(Duration::from_secs(20));
    sim.wait(Duration::from_secs(5));
    let context =
        format!("--- engine ({}) stderr:\n{engine_err}\n{}\n{}", run.status, python.describe(), sim.describe());

    assert_eq!(run.status.code(), Some(3), "the run must end with exit 3 (a guard aborted it)\n{context}");
    let rep: Value = serde_json::from_str(
        &std::fs::read_to_string(&report)
            .unwrap_or_else(|e| panic!("no report at {}: {e}\n{context}", report.display())),
    )
    .unwrap_or_else(|e| panic!("the report is not JSON: {e}\n{context}"));
    let events = rep["guard_events"].as_array().cloned().unwrap_or_default();
    let violation = events
        .iter()
        .find(|e| e["kind"] == "guard_violation")
        .unwrap_or_else(|| panic!("no guard violation among the report's guard events {events:?}\n{context}"));
    assert_eq!(violation["guard"], "contact force limit", "the force guard must be the one that fired\n{context}");
    let limit = violation["limit_si"].as_f64().unwrap_or_else(|| panic!("no limit in {violation}\n{context}"));
    assert_eq!(limit, 8.0, "the procedure's force limit\n{context}");
    let measured = violation["measured_si"].as_f64().unwrap_or_else(|| {
        panic!("the guard measured no force (a stale or missing reading, not the limit) in {violation}\n{context}")
    });
    assert!(measured > limit, "the guard fired at {measured} N, not above its {limit} N limit\n{context}");

    assert_eq!(
        py_status.and_then(|s| s.code()),
        Some(0),
        "the Python driver must exit 0 once it has seen the HOLD after the limit\n{context}"
    );
    let py =
        last_json_line(&python.stdout()).unwrap_or_else(|| panic!("the Python driver printed no JSON line\n{context}"));
    assert_eq!(py["hold_after_limit"], true, "the Python driver saw no HOLD after the limit\n{context}");
    assert_eq!(py["bad_commands"], 0, "the Python driver could not read some arm commands\n{context}");
    let holds = py["commands"]["hold"].as_u64().unwrap_or(0);
    assert!(holds >= 1, "no HOLD counted by the Python driver: {}\n{context}", py["commands"]);
    // Before the limit the tree only lifts (velocity commands): the HOLD is the guard's reaction.
    assert_eq!(py["holds_before_limit"], 0, "{}\n{context}", py["commands"]);
    let twists = py["commands"]["servo_twist"].as_u64().unwrap_or(0);
    assert!(twists >= 100, "the tree's velocity commands reached the Python driver: {}\n{context}", py["commands"]);
    assert!(py["wrench_sent"].as_u64().unwrap_or(0) > 0, "the Python driver sent no wrench\n{context}");
    assert_eq!(py["engine_finished"], true, "the Python driver did not hear the engine finish\n{context}");
    // The force the guard measured is one the Python driver published, bit for bit.
    let sent: Vec<f64> =
        py["forces_from_limit_n"].as_array().map(|v| v.iter().filter_map(Value::as_f64).collect()).unwrap_or_default();
    assert!(
        sent.contains(&measured),
        "the guard measured {measured} N, which the Python driver did not send from the limit on ({sent:?})\n{context}"
    );
    eprintln!(
        "python driver: {} wrench readings sent, arm commands received {}, engine ticks heard {} ({} after \
         the limit), longest gap between readings {} ms; the guard fired at {measured} N (limit {limit} N)",
        py["wrench_sent"], py["commands"], py["engine_ticks"], py["ticks_after_limit"], py["max_gap_ms"]
    );
}

/// Each message's (name, size, align, [(field, offset)]) in Rust.
macro_rules! layouts {
    ($($t:ident { $($f:ident),* $(,)? }),* $(,)?) => {
        vec![$((
            stringify!($t),
            size_of::<$t>(),
            align_of::<$t>(),
            vec![$((stringify!($f), std::mem::offset_of!($t, $f))),*],
        )),*]
    };
}

/// `#[type_name("...")]` of each `pub struct` in messages.rs.
fn type_names(source: &str) -> HashMap<String, String> {
    let mut out = HashMap::new();
    let mut pending = None;
    for line in source.lines().map(str::trim) {
        if let Some(rest) = line.strip_prefix("#[type_name(\"") {
            pending = rest.strip_suffix("\")]").map(str::to_string);
        } else if let Some(rest) = line.strip_prefix("pub struct ") {
            let name = rest.split(|c: char| !c.is_alphanumeric() && c != '_').next().unwrap_or_default();
            if let Some(t) = pending.take() {
                out.insert(name.to_string(), t);
            }
        }
    }
    out
}

#[test]
fn the_python_mirror_matches_the_rust_messages() {
    if !available("import ctypes", "python3", "install Python 3") {
        return;
    }
    let o = Command::new("python3")
        .args(["tests/interop/sonotree_ipc.py", "--json"])
        .current_dir(root())
        .stdin(Stdio::null())
        .output()
        .expect("python3 runs");
    let text = format!("{}{}", String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr));
    assert!(o.status.success(), "sonotree_ipc.py's self-check failed:\n{text}");
    let py = last_json_line(&String::from_utf8_lossy(&o.stdout))
        .unwrap_or_else(|| panic!("no JSON from sonotree_ipc.py:\n{text}"));
    let source = std::fs::read_to_string(root().join("ipc/src/messages.rs")).expect("ipc/src/messages.rs");
    let names = type_names(&source);
    let rust = layouts![
        ArmInfo {
            version,
            dof,
            q_min,
            q_max,
            qd_max,
            max_linear_speed,
            max_angular_speed,
            t_flange_probe,
            state_period_s,
            silent_after_s,
            stepped,
            _reserved
        },
        ArmState {
            version,
            dof,
            joints_seq,
            joints_stamp_s,
            q,
            t_base_flange,
            jacobian,
            wrench_seq,
            wrench_stamp_s,
            wrench_force,
            wrench_torque,
            joints_valid,
            wrench_valid
        },
        ArmCommand { version, kind, seq, run_id, t_base_probe, twist, qd, n_qd, _reserved },
        CommandAck { version, code, command_seq, run_id, joint, _reserved, silent_last_s, silent_for_s, detail },
        SensorInfo { version, stepped, rate_hz, silent_after_s },
        WrenchMsg { version, _reserved, seq, stamp_s, force_n, torque_nm },
        FsrMsg { version, _reserved, seq, stamp_s, force_n },
        ImuMsg { version, _reserved, seq, stamp_s, gravity_probe, angular_rate_probe },
        ProbeInfo {
            version,
            width_px,
            height_px,
            xplane,
            spacing_m,
            width_m,
            depth_m,
            bmode_rate_hz,
            doppler_rate_hz,
            silent_after_s,
            stepped,
            _reserved
        },
        FrameHeader { version, width_px, height_px, channels, seq, stamp_s, spacing_m },
        EngineTick { version, finished, tick, t_s, dt_s, run_id },
        StepDone { version, ready, tick, t_s, run_id },
        EsuMsg { version, active, seq, stamp_s, voltage_v, current_a, power_set_w },
        EsuCommand { version, on, seq, run_id },
        LandmarkInfo { version, count, design_m },
        LandmarkTouch { version, arm, seq, run_id, index, _reserved },
        LandmarkReply { ack, point_m },
        CameraInfo { version, stepped, max_points },
        CaptureRequest { version, _reserved, seq, run_id },
        ScanHeader { ack, seq, stamp_s, view_ref },
        SurfacePoint { p },
    ];
    assert_eq!(
        names.len(),
        rust.len(),
        "messages.rs declares {} type names ({names:?}); this test and sonotree_ipc.py cover {}",
        names.len(),
        rust.len()
    );
    let mirrored = py["layouts"].as_object().map_or(0, |m| m.len());
    assert_eq!(mirrored, rust.len(), "sonotree_ipc.py mirrors {mirrored} messages, Rust has {}", rust.len());
    for (name, size, align, fields) in rust {
        let p = &py["layouts"][name];
        assert!(p.is_object(), "sonotree_ipc.py has no {name}");
        let type_name = names.get(name).unwrap_or_else(|| panic!("{name} has no #[type_name] in messages.rs"));
        assert_eq!(p["type_name"], type_name.as_str(), "{name}: type name");
        assert_eq!(p["size"].as_u64(), Some(size as u64), "{name}: size");
        assert_eq!(p["align"].as_u64(), Some(align as u64), "{name}: alignment");
        let py_fields: Vec<(String, u64)> = p["fields"]
            .as_array()
            .map(|v| {
                v.iter()
                    .map(|f| (f[0].as_str().unwrap_or("?").to_string(), f[1].as_u64().unwrap_or(u64::MAX)))
                    .collect()
            })
            .unwrap_or_default();
        let rust_fields: Vec<(String, u64)> = fields.iter().map(|(f, o)| (f.to_string(), *o as u64)).collect();
        assert_eq!(py_fields, rust_fields, "{name}: fields (name, offset) in order");
    }
}
