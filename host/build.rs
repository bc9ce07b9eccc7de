//! Names the build in `kerf --version`: the commit it was built from (with `-dirty` when the
//! working tree had changes) and that commit's date, from git when the source is a clone;
//! `unknown` otherwise (a source archive).

use std::process::Command;

fn git(args: &[&str]) -> Option<String> {
    let out = Command::new("git").args(args).output().ok()?;
    out.status
        .success()
        .then(|| String::from_utf8_lossy(&out.stdout).trim().to_string())
        .filter(|s| !s.is_empty())
}

fn main() {
    let commit = git(&["rev-parse", "--short=12", "HEAD"]);
    let dirty = git(&["status", "--porcelain", "--untracked-files=no"]).is_some();
    let date = git(&["log", "-1", "--format=%cs"]);
    let build = match (commit, date) {
        (Some(c), Some(d)) => format!("{c}{}, {d}", if dirty { "-dirty" } else { "" }),
        _ => "unknown".to_string(),
    };
    println!("cargo:rustc-env=KERF_BUILD={build}");
    // Rebuilt when the commit or the index changes.
    for path in ["../.git/HEAD", "../.git/refs", "../.git/index"] {
        println!("cargo:rerun-if-changed={path}");
    }
}
