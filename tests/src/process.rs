//! Running a workspace program as a process in a test: its input, its output, its exit.

use std::io::Write;
use std::process::{Child, Command, Output, Stdio};

/// What a command printed, standard output then standard error.
pub fn said(out: &Output) -> String {
    format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    )
}

/// Starts `cmd` with its standard input, output and error piped.
pub fn spawn_piped(cmd: &mut Command) -> Child {
    cmd.stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap_or_else(|e| panic!("{cmd:?}: {e}"))
}

/// Runs `cmd` with `input` on its standard input; its output.
pub fn run_with(cmd: &mut Command, input: &str) -> Output {
    let mut child = spawn_piped(cmd);
    if let Some(mut stdin) = child.stdin.take() {
        stdin
            .write_all(input.as_bytes())
            .unwrap_or_else(|e| panic!("{e}"));
    }
    child.wait_with_output().unwrap_or_else(|e| panic!("{e}"))
}

/// Runs `cmd`, which must succeed; what it printed.
pub fn succeed(cmd: &mut Command) -> String {
    let out = run_with(cmd, "");
    assert!(out.status.success(), "{cmd:?}: {}", said(&out));
    said(&out)
}
