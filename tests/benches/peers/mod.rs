//! What the benchmarks share: where the peer harness keeps its phantoms and logs, the settings
//! read from the environment, medians, the documented tables' rows.

use std::path::PathBuf;

/// `$PEERS_DIR`, or `~/kerf-peers` (the peer harness's default).
pub fn peers_dir() -> PathBuf {
    std::env::var_os("PEERS_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| {
            PathBuf::from(std::env::var_os("HOME").unwrap_or_default()).join("kerf-peers")
        })
}

/// A number from the environment, or `default`.
pub fn env_number<T: std::str::FromStr>(name: &str, default: T) -> T {
    std::env::var(name)
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(default)
}

/// The cases named in `KERF_BENCH_CASES` (comma-separated), or `default`.
pub fn cases(default: &str) -> Vec<String> {
    std::env::var("KERF_BENCH_CASES")
        .unwrap_or_else(|_| default.into())
        .split(',')
        .map(str::to_owned)
        .collect()
}

/// The median (NaN when empty).
pub fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    if v.is_empty() {
        f64::NAN
    } else {
        v[v.len() / 2]
    }
}

/// Prints a row of a documented Markdown table: `label`, then `cells`, each in bold for Kerf's own
/// row (`own`), as the documents show it.
pub fn print_row(label: &str, cells: &[String], own: bool) {
    let cells: Vec<String> = cells
        .iter()
        .map(|c| if own { format!("**{c}**") } else { c.clone() })
        .collect();
    println!("| {label} | {} |", cells.join(" | "));
}
