//! Support for cross-process tests: building and locating the workspace's binaries, the
//! simulated cell as processes ([`cell`]), the link through a noisy line ([`noisy_link`]), a
//! connection that sends hand-made frames ([`raw_link`]), a program run as a process with
//! its input and output ([`process`]), a plan streamed into the appliance's core in this process
//! ([`core_plan`]), and the documents' produced tables ([`documented`]).

pub mod cell;
pub mod core_plan;
pub mod documented;
pub mod noisy_link;
pub mod process;
pub mod raw_link;

use std::path::PathBuf;
use std::process::Command;
use std::sync::OnceLock;

/// The workspace's programs under test.
pub const PROGRAMS: [(&str, &str); 3] = [
    ("kerf-host", "kerf"),
    ("kerf-appliance", "kerf-appliance"),
    ("kerf-sim", "kerf-sim"),
];

/// Path of a workspace binary, built once per test run with the same profile as the tests.
pub fn binary(name: &str) -> PathBuf {
    static BUILT: OnceLock<Result<PathBuf, String>> = OnceLock::new();
    let dir = BUILT
        .get_or_init(build_all)
        .as_ref()
        .unwrap_or_else(|e| panic!("{e}"));
    dir.join(format!("{name}{}", std::env::consts::EXE_SUFFIX))
}

/// Regression (a `--release` test run must not use stale binaries): the binaries are built with the
/// profile whose directory holds this test executable (`target/<profile>/deps`), and found there.
fn build_all() -> Result<PathBuf, String> {
    let exe = std::env::current_exe().map_err(|e| e.to_string())?;
    let dir = exe
        .parent()
        .and_then(|deps| deps.parent())
        .map(PathBuf::from)
        .ok_or_else(|| format!("unexpected test executable location {}", exe.display()))?;
    // `target/debug` holds the `test` profile's output too: build the binaries optimized like the
    // tests (the appliance's real-time loop must keep the robot's 10 ms cycle while it validates
    // a plan, which an unoptimized build does not).
    let profile = match dir.file_name().and_then(|n| n.to_str()) {
        Some("debug") | None => "test".to_string(),
        Some(name) => name.to_string(),
    };
    let cargo = std::env::var_os("CARGO").unwrap_or_else(|| "cargo".into());
    let mut cmd = Command::new(cargo);
    cmd.args(["build", "--quiet", "--bins", "--profile", &profile]);
    for (package, _) in PROGRAMS {
        cmd.args(["-p", package]);
    }
    let status = cmd.status().map_err(|e| format!("cannot run cargo: {e}"))?;
    if !status.success() {
        return Err(format!("building the workspace binaries failed: {status}"));
    }
    Ok(dir)
}
