//! The simulator in its own process over iceoryx2 (issue 6): the same
//! procedure, scenario and seed make the same decisions as in-process, and
//! killing either side ends in the documented safe state.

use std::fs::File;
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

mod common;
use common::{root, sonotree, sonotree_within};
use sonotree_record::mcapfile;
use sonotree_record::recording::topic;

fn tmp(name: &str) -> PathBuf {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join("ipc");
    std::fs::create_dir_all(&dir).expect("tmp dir");
    dir.join(name)
}

fn text(o: &Output) -> String {
    format!("{}{}", String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr))
}

/// One driver-and-engine pair at a time: both spin while they wait for each
/// other, and several pairs on a 2-core machine could starve one past its
/// 100 ms reply bound.
fn one_pair_at_a_time() -> std::sync::MutexGuard<'static, ()> {
    static PAIRS: std::sync::Mutex<()> = std::sync::Mutex::new(());
    PAIRS.lock().unwrap_or_else(|poisoned| poisoned.into_inner())
}

/// A rig name no other test (or earlier run) uses.
fn rig(test: &str) -> String {
    let nanos = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.subsec_nanos());
    format!("{test}-{}-{nanos}", std::process::id())
}

/// A child process that is killed when the test ends, however it ends.
struct Child {
    child: std::process::Child,
    stderr: PathBuf,
}

impl Child {
    fn start(args: &[&str], stderr: PathBuf) -> Child {
        let child = Command::new(env!("CARGO_BIN_EXE_sonotree"))
            .args(args)
            .current_dir(root())
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(File::create(&stderr).expect("stderr file"))
            .spawn()
            .expect("the sonotree binary starts");
        Child { child, stderr }
    }

    fn stderr(&self) -> String {
        std::fs::read_to_string(&self.stderr).unwrap_or_default()
    }

    /// Its exit code, waiting at most `limit`.
    fn wait(&mut self, limit: Duration) -> Option<i32> {
        let deadline = Instant::now() + limit;
        while Instant::now() < deadline {
            if let Ok(Some(status)) = self.child.try_wait() {
                return status.code();
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        None
    }

    /// Wait until its stderr contains `what`; false after `limit`.
    fn says(&self, what: &str, limit: Duration) -> bool {
        let deadline = Instant::now() + limit;
        while Instant::now() < deadline {
            if self.stderr().contains(what) {
                return true;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        false
    }

    fn kill(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl Drop for Child {
    fn drop(&mut self) {
        self.kill();
    }
}

fn driver(rig: &str, name: &str) -> Child {
    Child::start(
        &["driver", "sim", "--scenario", "femoral_volunteer_1", "--rig", rig],
        tmp(&format!("{name}.driver.log")),
    )
}

const SCAN: &str = "procedures/femoral_doppler_scan.yaml";

/// The messages on topic `t`; on the blackboard without `tracking_time`,
/// the tracker's compute time on the wall clock (the one entry that is not
/// a decision and differs from run to run).
fn messages<'a>(c: &'a mcapfile::Contents, t: &'a str) -> Vec<&'a [u8]> {
    c.on(t)
        .map(|m| m.data.as_slice())
        .filter(|d| t != topic::BLACKBOARD || !String::from_utf8_lossy(d).contains(r#""key":"tracking_time""#))
        .collect()
}

fn read(path: &Path) -> mcapfile::Contents {
    mcapfile::read(&std::fs::read(path).expect("recording")).expect("a readable recording")
}

/// The recordings `local` (in-process) and `remote` (over IPC) hold the same
/// messages on each of `topics`, and some.
fn assert_same_messages(local: &Path, remote: &Path, topics: &[&str]) {
    let (a, b) = (read(local), read(remote));
    for &t in topics {
        let (ma, mb) = (messages(&a, t), messages(&b, t));
        assert!(!ma.is_empty(), "{t}: nothing recorded");
        assert_eq!(ma.len(), mb.len(), "{t}: message count");
        if let Some(i) = (0..ma.len()).find(|&i| ma[i] != mb[i]) {
            panic!(
                "{t}: message {i} differs:\nin-process: {}\nover IPC:   {}",
                String::from_utf8_lossy(&ma[i][..ma[i].len().min(400)]),
                String::from_utf8_lossy(&mb[i][..mb[i].len().min(400)])
            );
        }
    }
}

/// The femoral scan, 20 mm of it, recorded to `record` (report beside it), with `extra` arguments.
fn scan_20mm(record: &Path, extra: &[&str]) -> Output {
    let file = record.to_str().expect("utf-8 path");
    let report = format!("{file}.json");
    // The template tracker reads both image streams (B-mode, and colour while
    // it selects the start cross-section), so both are compared.
    let mut args = vec![
        "run",
        SCAN,
        "-q",
        "--set",
        "scan_length=20mm",
        "--set",
        "tracker=template",
        "--record",
        file,
        "--report",
        &report,
    ];
    args.extend_from_slice(extra);
    sonotree(&args)
}

/// The femoral scan (20 mm of it) against the simulator in another process
/// records exactly what it records in-process: every node status change,
/// every driver call with its reply, every command, every frame.
#[test]
fn a_run_over_ipc_makes_the_same_decisions_as_in_process() {
    let _pair = one_pair_at_a_time();
    let (local, remote) = (tmp("in_process.mcap"), tmp("over_ipc.mcap"));
    let o = scan_20mm(&local, &[]);
    assert_eq!(o.status.code(), Some(0), "{}", text(&o));

    let rig = rig("same");
    let mut d = driver(&rig, "same");
    // This test compares decisions, not liveness: a generous reply bound,
    // so a loaded machine that slows the driver's frame synthesis cannot
    // turn it into a dead link.
    let o = scan_20mm(&remote, &["--drivers", "ipc", "--rig", &rig, "--reply-timeout", "2s"]);
    assert_eq!(o.status.code(), Some(0), "{}\ndriver: {}", text(&o), d.stderr());
    assert!(text(&o).contains("in lockstep"), "{}", text(&o));
    assert_eq!(d.wait(Duration::from_secs(10)), Some(0), "the driver exits when the engine finishes: {}", d.stderr());

    let topics = [
        topic::STATUS,
        topic::CALLS,
        topic::COMMANDS,
        topic::BLACKBOARD,
        topic::EVENTS,
        topic::BMODE,
        topic::DOPPLER,
        topic::ARM,
        topic::WRENCH,
    ];
    assert_same_messages(&local, &remote, &topics);
}

/// Seed 004's marking (coregistration, the three-pass tumour scan, the plan
/// and the marking, about 125 s simulated) against the simulator in
/// another process: the tool arm, its IMU, the ESU, the landmark frame and
/// the camera over iceoryx2 make the same decisions as in-process, every
/// status change, driver call and command, and the same metrics, the
/// burnt track's TPR and the tool's tracking against its true pose among them.
#[test]
fn the_marking_over_ipc_makes_the_same_decisions_and_metrics_as_in_process() {
    let _pair = one_pair_at_a_time();
    let (local, remote) = (tmp("marking_in_process.mcap"), tmp("marking_over_ipc.mcap"));
    let run = |record: &Path, extra: &[&str]| {
        let file = record.to_str().expect("utf-8 path");
        let report = format!("{file}.json");
        let args =
            [&["run", "procedures/tumor_margin_marking.yaml", "-q", "--record", file, "--report", &report], extra]
                .concat();
        // A whole marking recorded (frames too): some 40 s in-process on a test build.
        let o = sonotree_within(&args, Duration::from_secs(300));
        let rep: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&report).unwrap_or_default())
            .unwrap_or(serde_json::Value::Null);
        (o, rep["metrics"].clone())
    };
    let (o, local_metrics) = run(&local, &[]);
    assert_eq!(o.status.code(), Some(0), "{}", text(&o));
    let rig = rig("marking");
    // Decisions, not liveness: the plan keeps the engine of a test build
    // longer than the default watchdog's 50 ms between two ticks, which
    // would rightly hold both arms and switch the ESU off.
    let mut d = Child::start(
        &["driver", "sim", "--scenario", "liver_tumor_peak", "--rig", &rig, "--watchdog", "10 s"],
        tmp("marking.driver.log"),
    );
    let (o, remote_metrics) = run(&remote, &["--drivers", "ipc", "--rig", &rig, "--reply-timeout", "2s"]);
    assert_eq!(o.status.code(), Some(0), "{}\ndriver: {}", text(&o), d.stderr());
    assert!(text(&o).contains("tool_arm, tool_imu, esu, landmarks, camera"), "{}", text(&o));
    assert_eq!(d.wait(Duration::from_secs(10)), Some(0), "{}", d.stderr());
    assert_same_messages(
        &local,
        &remote,
        &[topic::STATUS, topic::CALLS, topic::COMMANDS, topic::BLACKBOARD, topic::EVENTS],
    );
    let marked = &local_metrics["marking"]["marked"];
    assert!(marked["tpr"].as_f64().is_some_and(|t| t > 0.8), "the marking is scored: {marked}");
    assert!(marked["tracking_vs_true_mm"]["mean"].is_number(), "{marked}");
    assert_eq!(local_metrics, remote_metrics, "the metrics, to the bit");
}

/// The report's `metrics` of a run (exit 0) with `args`, written to `report`.
fn metrics_of(args: &[&str], report: &Path, driver: Option<&Child>) -> serde_json::Map<String, serde_json::Value> {
    let _ = std::fs::remove_file(report);
    let r = report.to_str().expect("utf-8 path");
    let o = sonotree(&[args, &["--report", r]].concat());
    let driver = driver.map(Child::stderr).unwrap_or_default();
    assert_eq!(o.status.code(), Some(0), "{}\ndriver: {driver}", text(&o));
    let rep: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(report).expect("report")).expect("a JSON report");
    match rep.get("metrics") {
        Some(serde_json::Value::Object(m)) => m.clone(),
        other => panic!("no metrics object in the report: {other:?}"),
    }
}

/// The same scan (20 mm, the shipped fused tracker) in-process and against
/// the simulator in another process reports the same metrics, to the bit:
/// the driver publishes its ground truth on `truth/*`, which the CLI's
/// metrics mirror, and in lockstep the world instants are the same. The one
/// metric left out is `tracking_ms_per_frame`, the tracker's compute time
/// on the wall clock, which differs between any two runs.
#[test]
fn a_run_over_ipc_reports_the_same_metrics_as_in_process() {
    let _pair = one_pair_at_a_time();
    let scan = ["run", SCAN, "-q", "--set", "scan_length=20mm"];
    let mut local = metrics_of(&scan, &tmp("metrics_in_process.json"), None);
    let rig = rig("metrics");
    let mut d = driver(&rig, "metrics");
    let ipc = [&scan[..], &["--drivers", "ipc", "--rig", &rig, "--reply-timeout", "2s"]].concat();
    let mut remote = metrics_of(&ipc, &tmp("metrics_over_ipc.json"), Some(&d));
    assert_eq!(d.wait(Duration::from_secs(10)), Some(0), "{}", d.stderr());
    for m in [&mut local, &mut remote] {
        assert!(m.remove("tracking_ms_per_frame").is_some(), "the tracker's compute time is there: {m:?}");
    }
    for key in
        ["tracking_error_mean_mm", "true_force_peak_n", "end_true_force_n", "end_coupled_fraction", "scan_length_mm"]
    {
        assert!(local.contains_key(key), "in-process: no {key} in {local:?}");
    }
    if local != remote {
        let keys: std::collections::BTreeSet<&String> = local.keys().chain(remote.keys()).collect();
        let diff: Vec<String> = keys
            .into_iter()
            .filter(|k| local.get(*k) != remote.get(*k))
            .map(|k| format!("{k}: in-process {:?}, over IPC {:?}", local.get(k), remote.get(k)))
            .collect();
        panic!("the metrics differ:\n{}", diff.join("\n"));
    }
}

/// A rig that publishes no ground truth (a real rig, a foreign driver; here
/// the simulator told to hide it): the run works, its report has no
/// metrics, and stderr says why, once.
#[test]
fn a_rig_without_ground_truth_runs_with_empty_metrics() {
    let _pair = one_pair_at_a_time();
    let rig = rig("notruth");
    let mut d = Child::start(
        &["driver", "sim", "--scenario", "femoral_volunteer_1", "--rig", &rig, "--no-truth"],
        tmp("notruth.driver.log"),
    );
    let report = tmp("notruth.json");
    let _ = std::fs::remove_file(&report);
    let r = report.to_str().expect("utf-8 path");
    let run = ["run", CONTACT, "-q", "--set", "hold_for=1s", "--drivers", "ipc", "--rig", &rig];
    let o = sonotree(&[&run[..], &["--reply-timeout", "1 s", "--report", r]].concat());
    assert_eq!(o.status.code(), Some(0), "{}\ndriver: {}", text(&o), d.stderr());
    assert_eq!(d.wait(Duration::from_secs(10)), Some(0), "{}", d.stderr());
    let said = text(&o).matches("publishes no ground truth").count();
    assert_eq!(said, 1, "one line says the rig has no truth: {}", text(&o));
    let rep: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&report).expect("report")).expect("a JSON report");
    assert_eq!(rep["metrics"], serde_json::json!({}), "{}", rep["metrics"]);
}

/// SIGKILL the driver mid-scan: the engine notices within its reply
/// timeout, the guards abort the run (exit 3) with a clear message, and the
/// recording is complete and replays to the same decisions.
/// hazard: H-DRIVER-01
#[test]
fn killing_the_driver_mid_run_ends_in_a_safe_stop() {
    let _pair = one_pair_at_a_time();
    let rig = rig("killdriver");
    let mut d = driver(&rig, "killdriver");
    let file = tmp("killed_driver.mcap");
    let f = file.to_str().expect("utf-8");
    let mut engine = Child::start(
        &["run", SCAN, "-q", "--drivers", "ipc", "--rig", &rig, "--record", f, "--report", &format!("{f}.json")],
        tmp("killdriver.engine.log"),
    );
    assert!(engine.says("connected", Duration::from_secs(20)), "{}", engine.stderr());
    std::thread::sleep(Duration::from_millis(1500));
    d.kill();
    let code = engine.wait(Duration::from_secs(60));
    let err = engine.stderr();
    assert_eq!(code, Some(3), "a guard stops the run: {err}");
    // Whichever the engine was waiting for when the driver died: a step or an acknowledgement.
    assert!(err.contains("did not answer tick") || err.contains("did not acknowledge command"), "{err}");
    assert!(err.contains("taken as dead"), "{err}");
    assert!(err.contains("ipc: driver link lost"), "the run ends saying why: {err}");
    assert!(err.contains("guard event"), "{err}");
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(format!("{f}.json")).expect("report")).expect("json");
    assert_eq!(report["outcome"], "aborted", "{report}");

    let c = read(&file);
    assert!(c.has_footer && c.damage.is_none(), "the recording is complete: {:?}", c.damage);
    assert_eq!(c.on(topic::REPORT).count(), 1);
    let o = sonotree(&["replay", f]);
    assert_eq!(o.status.code(), Some(0), "the recording replays identically: {}", text(&o));
}

/// SIGKILL the engine mid-scan: the driver's watchdog holds the arm.
#[test]
fn killing_the_engine_mid_run_makes_the_driver_hold_the_arm() {
    let _pair = one_pair_at_a_time();
    let rig = rig("killengine");
    let d = driver(&rig, "killengine");
    let mut engine =
        Child::start(&["run", SCAN, "-q", "--drivers", "ipc", "--rig", &rig], tmp("killengine.engine.log"));
    assert!(engine.says("connected", Duration::from_secs(20)), "{}", engine.stderr());
    std::thread::sleep(Duration::from_millis(1000));
    engine.kill();
    assert!(
        d.says("no engine tick for 50 ms: the arm holds its position", Duration::from_secs(10)),
        "driver: {}",
        d.stderr()
    );
}

/// A rig nobody serves: a clear error naming what to start, exit 2.
#[test]
fn a_rig_without_drivers_is_a_clear_error() {
    let o = sonotree(&["run", SCAN, "-q", "--drivers", "ipc", "--rig", &rig("nobody")]);
    // The engine waits its connect timeout (10 s) for the drivers first.
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    let err = text(&o);
    assert!(err.contains("no driver serves arm, probe, force"), "{err}");
    assert!(err.contains("sonotree driver sim --rig"), "{err}");
}

/// One engine per rig: a second one is refused while the first runs.
#[test]
fn a_second_engine_on_the_same_rig_is_refused() {
    let _pair = one_pair_at_a_time();
    let rig = rig("twoengines");
    let _d = driver(&rig, "twoengines");
    let first = Child::start(&["run", SCAN, "-q", "--drivers", "ipc", "--rig", &rig], tmp("twoengines.first.log"));
    assert!(first.says("connected", Duration::from_secs(20)), "{}", first.stderr());
    let o = sonotree(&["run", SCAN, "-q", "--drivers", "ipc", "--rig", &rig]);
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    assert!(text(&o).contains("another engine is already running on rig"), "{}", text(&o));
}

fn sim_serving(rig: &str, name: &str, devices: &str, free_running: bool) -> Child {
    let mut args = vec!["driver", "sim", "--scenario", "femoral_volunteer_1", "--rig", rig, "--devices", devices];
    if free_running {
        // 50 periods of freshness (the arm: 200 ms, allowed by `LAX_SITE`): on
        // a loaded 2-core machine the simulator's loop has gaps of tens of ms.
        args.extend(["--free-running", "--silent-after", "50"]);
    }
    Child::start(&args, tmp(&format!("{name}.{devices}.driver.log")))
}

const FORCE_PROCEDURE: &str = "tests/ipc/python_force.yaml";

/// A site that lets free-running simulators on a busy test machine declare
/// 200 ms of freshness.
const LAX_SITE: &str =
    "site: test\nlimits:\n  max_force: 10 N\n  max_arm_silence: 250 ms\n  max_force_silence: 250 ms\n";

/// A stepped arm beside a free-running force sensor: their stamps are on
/// two clocks, so the engine refuses the rig at connect (it used to run on
/// simulated time and take every monotonic force stamp as fresh, even after
/// the force driver went silent).
#[test]
fn a_rig_mixing_stepped_and_free_running_drivers_is_refused_at_connect() {
    let _pair = one_pair_at_a_time();
    let rig = rig("mixed");
    let _arm = sim_serving(&rig, "mixed", "arm", false);
    let _force = sim_serving(&rig, "mixed", "force", true);
    let o = sonotree(&["run", FORCE_PROCEDURE, "-q", "--drivers", "ipc", "--rig", &rig]);
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    assert!(
        text(&o).contains("arm advance on the engine's ticks (stepped) but force on the machine's clock"),
        "{}",
        text(&o)
    );
}

/// All free-running, one clock: the force driver dying mid-run makes its
/// stream silent within its freshness bound and the force guard aborts.
/// hazard: H-DRIVER-01
#[test]
fn a_force_driver_falling_silent_on_a_free_running_rig_ends_in_a_guard_abort() {
    let _pair = one_pair_at_a_time();
    let rig = rig("silentforce");
    let _arm = sim_serving(&rig, "silentforce", "arm", true);
    let mut force = sim_serving(&rig, "silentforce", "force", true);
    let report = tmp("silentforce.json");
    let _ = std::fs::remove_file(&report);
    let r = report.to_str().expect("utf-8");
    let site = tmp("lax_site.yaml");
    std::fs::write(&site, LAX_SITE).expect("site file");
    let s = site.to_str().expect("utf-8");
    let mut engine = Child::start(
        &["run", FORCE_PROCEDURE, "-q", "--drivers", "ipc", "--rig", &rig, "--report", r, "--site", s],
        tmp("silentforce.engine.log"),
    );
    assert!(engine.says("connected", Duration::from_secs(20)), "{}", engine.stderr());
    std::thread::sleep(Duration::from_millis(1000));
    force.kill();
    let code = engine.wait(Duration::from_secs(20));
    let err = engine.stderr();
    assert_eq!(code, Some(3), "the force guard stops the run: {err}");
    let rep: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&report).expect("report")).expect("json");
    assert_eq!((&rep["outcome"], &rep["guard"]), (&"aborted".into(), &"contact force limit".into()), "{err}");
    let why = rep["events"].as_array().and_then(|v| v.iter().find(|e| e["kind"] == "log")).map(|e| &e["text"]);
    assert!(why.is_some_and(|t| t.as_str().is_some_and(|t| t.contains("force: no new data"))), "{why:?}");
    // The report says what each driver sent and how much was rejected.
    let devices: Vec<&str> = rep["driver_messages"]
        .as_array()
        .map(|v| v.iter().filter_map(|m| m["device"].as_str()).collect())
        .unwrap_or_default();
    assert_eq!(devices, ["arm", "force"], "{}", rep["driver_messages"]);
    assert!(rep["driver_messages"][1]["received"].as_u64().is_some_and(|n| n > 0), "{}", rep["driver_messages"]);
}

/// SIGTERM (and SIGHUP) to `driver sim`, as Ctrl-C: it stops serving, holds
/// the arm, says so and exits 0.
#[test]
fn sigterm_to_the_driver_holds_the_arm_and_exits_cleanly() {
    let _pair = one_pair_at_a_time();
    for signal in ["TERM", "HUP"] {
        let rig = rig(&format!("sig{signal}"));
        let mut d = driver(&rig, &format!("sig{signal}"));
        assert!(d.says("ready, waiting for an engine", Duration::from_secs(20)), "{}", d.stderr());
        let sent = Command::new("kill").args([&format!("-{signal}"), &d.child.id().to_string()]).status();
        assert!(sent.expect("kill runs").success());
        assert_eq!(d.wait(Duration::from_secs(10)), Some(0), "SIG{signal}: {}", d.stderr());
        assert!(d.stderr().contains("stopped: the arm holds its position"), "SIG{signal}: {}", d.stderr());
    }
}

fn signal(child: &Child, signal: &str) {
    let sent = Command::new("kill").args([&format!("-{signal}"), &child.child.id().to_string()]).status();
    assert!(sent.expect("kill runs").success(), "kill -{signal}");
}

const CONTACT: &str = "procedures/sim_contact_check.yaml";

/// Five rounds on one rig, each: an idle driver stopped (SIGKILL, then
/// SIGTERM, in turn), a fresh driver, an engine killed mid-run with
/// SIGKILL, and a second engine that runs to the end against the same
/// driver. Every run after a kill works: what dead nodes leave behind is
/// removed before anything is opened, and the driver follows the new engine.
#[test]
fn killing_and_restarting_either_side_five_times_on_one_rig_leaves_every_run_working() {
    let _pair = one_pair_at_a_time();
    let rig = rig("restart");
    // A generous reply bound: what is tested is the restarts, not a loaded machine's latency.
    let run =
        ["run", CONTACT, "-q", "--set", "hold_for=1s", "--drivers", "ipc", "--rig", &rig, "--reply-timeout", "1 s"];
    for round in 0..5 {
        let how = if round % 2 == 0 { "KILL" } else { "TERM" };
        let idle = driver(&rig, &format!("restart{round}.idle"));
        assert!(idle.says("ready, waiting for an engine", Duration::from_secs(20)), "{}", idle.stderr());
        signal(&idle, how);
        drop(idle);
        let mut d = driver(&rig, &format!("restart{round}"));
        let killed = Child::start(&run, tmp(&format!("restart{round}.killed.log")));
        assert!(killed.says("connected", Duration::from_secs(20)), "round {round}: {}", killed.stderr());
        std::thread::sleep(Duration::from_millis(300));
        signal(&killed, "KILL");
        assert!(d.says("no engine tick for 50 ms", Duration::from_secs(10)), "round {round}: {}", d.stderr());
        let o = sonotree(&run);
        assert_eq!(
            o.status.code(),
            Some(0),
            "round {round} (idle driver: SIG{how}): {}\ndriver: {}",
            text(&o),
            d.stderr()
        );
        assert_eq!(d.wait(Duration::from_secs(10)), Some(0), "round {round}: {}", d.stderr());
    }
}

/// A rig on a private iceoryx2 config (its own root path and prefix), given
/// to both sides with --iceoryx2-config; a config that cannot be read is a
/// clear error.
#[test]
fn a_rig_runs_on_the_iceoryx2_config_given_to_both_sides() {
    let _pair = one_pair_at_a_time();
    let dir = tmp("iox2_private");
    std::fs::create_dir_all(&dir).expect("dir");
    let config = tmp("iox2_private.toml");
    let prefix = format!("st{}_", std::process::id());
    std::fs::write(&config, format!("[global]\nroot-path = \"{}/\"\nprefix = \"{prefix}\"\n", dir.display()))
        .expect("config");
    let c = config.to_str().expect("utf-8");
    let rig = rig("private");
    let mut d = Child::start(
        &["driver", "sim", "--scenario", "femoral_volunteer_1", "--rig", &rig, "--iceoryx2-config", c],
        tmp("private.driver.log"),
    );
    let run = ["run", CONTACT, "-q", "--set", "hold_for=1s", "--drivers", "ipc", "--rig", &rig];
    let o = sonotree(&[&run[..], &["--iceoryx2-config", c, "--reply-timeout", "1 s"]].concat());
    assert_eq!(o.status.code(), Some(0), "{}\ndriver: {}", text(&o), d.stderr());
    assert_eq!(d.wait(Duration::from_secs(10)), Some(0), "{}", d.stderr());
    let files = std::fs::read_dir(&dir).map(|r| r.count()).unwrap_or(0);
    assert!(files > 0, "iceoryx2 kept its files under the private root path {}", dir.display());

    let o = sonotree(&[&run[..], &["--iceoryx2-config", "tests/ipc/no_such_iceoryx2.toml"]].concat());
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    assert!(text(&o).contains("--iceoryx2-config tests/ipc/no_such_iceoryx2.toml: cannot be read"), "{}", text(&o));
}
