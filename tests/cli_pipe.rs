//! The binary's output to a pipe that closes early (`parasdm simulate … | head -1`).

use std::io::Read;
use std::process::{Command, Stdio};

#[test]
fn a_closed_stdout_pipe_ends_quietly_without_a_panic() {
    let mut child = Command::new(env!("CARGO_BIN_EXE_parasdm"))
        .arg("simulate")
        .arg(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/models/coverage-moving.json"
        ))
        .arg("--quiet")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // read one byte, then close the pipe while the report (megabytes, far over a pipe
    // buffer) is written
    let mut stdout = child.stdout.take().unwrap();
    let mut first = [0u8; 1];
    stdout.read_exact(&mut first).unwrap();
    assert_eq!(&first, b"{");
    drop(stdout);
    let out = child.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!stderr.contains("panicked"), "{stderr}");
    assert_eq!(out.status.code(), Some(0), "{stderr}");
}
