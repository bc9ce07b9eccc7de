//! `kerf review DIR`: the review page of a plan or demo folder, `report.html`.
//!
//! Prints what the folder holds (planned, or refused and why) and the page's path, and opens the
//! page in the desktop's browser where there is a desktop (`--no-open` not to). The page itself
//! is written by `kerf plan` (every plan, a refused one too) and by `kerf demo` (with the cut).

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

use super::Failure;

/// Arguments of `kerf review`.
#[derive(clap::Args)]
pub struct ReviewArgs {
    /// A plan folder (`kerf plan --out`) or a demo folder (`kerf demo --out`).
    dir: PathBuf,
    /// Print the page's path only; do not open a browser.
    #[arg(long)]
    no_open: bool,
}

/// The folder's report: `report.json` beside `report.html` (a plan folder), or in `plan/` (a
/// demo folder, whose page is at its top).
fn plan_report(dir: &Path) -> Option<PathBuf> {
    [dir.join("report.json"), dir.join("plan/report.json")]
        .into_iter()
        .find(|p| p.is_file())
}

/// Whether a desktop session is there to show a browser.
fn desktop() -> bool {
    cfg!(target_os = "macos")
        || ["DISPLAY", "WAYLAND_DISPLAY"]
            .iter()
            .any(|v| std::env::var_os(v).is_some_and(|s| !s.is_empty()))
}

/// Opens `page` in the desktop's browser, without waiting for it.
fn open(page: &Path) -> std::io::Result<()> {
    let opener = if cfg!(target_os = "macos") {
        "open"
    } else {
        "xdg-open"
    };
    Command::new(opener)
        .arg(page)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .map(drop)
}

/// Runs `kerf review`.
pub fn run(args: ReviewArgs) -> Result<(), Failure> {
    let page = args.dir.join("report.html");
    if !page.is_file() {
        return Err(Failure::Input(format!(
            "{}: no report.html here; give the folder `kerf plan --out` or `kerf demo --out` wrote",
            args.dir.display()
        )));
    }
    if let Some(path) = plan_report(&args.dir) {
        let text = std::fs::read_to_string(&path)
            .map_err(|e| Failure::Input(format!("{}: {e}", path.display())))?;
        let report: serde_json::Value = serde_json::from_str(&text)
            .map_err(|e| Failure::Input(format!("{}: not a plan report ({e})", path.display())))?;
        match report["refused"].as_str() {
            Some(reason) => println!("the plan was refused: {reason}"),
            None => println!("planned"),
        }
    }
    let page = std::path::absolute(&page).unwrap_or(page);
    println!("{}", page.display());
    if !args.no_open
        && desktop()
        && let Err(e) = open(&page)
    {
        eprintln!("warning: could not open a browser ({e}); open the page above by hand");
    }
    Ok(())
}
