//! Running the `sonotree` binary from integration tests.

#![allow(dead_code)]

use std::path::PathBuf;
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

pub fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// Run the CLI from the repository root; a run longer than 60 s is a hang.
pub fn sonotree(args: &[&str]) -> Output {
    let mut child = Command::new(env!("CARGO_BIN_EXE_sonotree"))
        .args(args)
        .current_dir(root())
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("the sonotree binary starts");
    let deadline = Instant::now() + Duration::from_secs(60);
    loop {
        if child.try_wait().expect("wait").is_some() {
            return child.wait_with_output().expect("output");
        }
        if Instant::now() > deadline {
            let _ = child.kill();
            panic!("sonotree {args:?} hung");
        }
        std::thread::sleep(Duration::from_millis(5));
    }
}
