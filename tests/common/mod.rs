//! Running the `sonotree` binary from integration tests.

#![allow(dead_code)]

use std::path::PathBuf;
use std::process::{Command, Output, Stdio};
use std::time::Duration;

pub fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// Run the CLI from the repository root; a run longer than 60 s is a hang.
/// Its output is read while it runs (a child whose output fills the pipe
/// would otherwise wait for a reader forever: `sonotree schema` writes
/// more than a pipe holds).
pub fn sonotree(args: &[&str]) -> Output {
    sonotree_within(args, Duration::from_secs(60))
}

/// [`sonotree`] for a run that takes longer: a hang after `limit`.
pub fn sonotree_within(args: &[&str], limit: Duration) -> Output {
    let child = Command::new(env!("CARGO_BIN_EXE_sonotree"))
        .args(args)
        .current_dir(root())
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("the sonotree binary starts");
    let pid = child.id();
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        let _ = tx.send(child.wait_with_output());
    });
    match rx.recv_timeout(limit) {
        Ok(out) => out.expect("output"),
        Err(_) => {
            // The waiting thread owns the child: end it by its pid.
            let _ = Command::new("kill").arg("-9").arg(pid.to_string()).status();
            panic!("sonotree {args:?} hung");
        }
    }
}

/// `sonotree run PROCEDURE -q` with `extra` arguments, its report written
/// to the test's temporary directory as NAME.json: the exit code, the
/// report and stderr.
pub fn run_report(procedure: &str, name: &str, extra: &[&str]) -> (Option<i32>, serde_json::Value, String) {
    let report = std::path::Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("{name}.json"));
    let mut args = vec!["run", procedure, "-q", "--report", report.to_str().expect("utf-8")];
    args.extend_from_slice(extra);
    let out = sonotree(&args);
    let err = String::from_utf8_lossy(&out.stderr).into_owned();
    let text = std::fs::read_to_string(&report).unwrap_or_else(|_| panic!("no report for {name}: {err}"));
    (out.status.code(), serde_json::from_str(&text).expect("JSON report"), err)
}

pub mod studio;
