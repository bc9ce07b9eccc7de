//! The documents' produced tables keep their producers' format. A table a test produces is
//! checked by that test (`cut_faults`, `study`); a bench's table is checked here against the
//! columns the bench prints; the fuzz campaign's table against the fuzz targets; every marked
//! table names the command that regenerates it, and every headline figure of the README and
//! every measured registration figure a command that runs something that is there.

use kerf_tests::documented::{
    CURVATURE_PEERS, LINK_CODEC, LOCALIZATION_BY_SCAN, PLANNING_STAGES, RANDOM_STARTS,
    REGISTRATION_PEERS, SEED_COMPARISON, SEED_LOCALIZATION, documented, labels,
};

#[test]
fn the_six_specimen_comparison_in_the_docs_has_the_benchs_columns_and_rows() {
    let table = documented("simulators.md", "seed-comparison");
    assert_eq!(table[0], SEED_COMPARISON);
    assert_eq!(labels(&table), ["1", "2", "3", "4", "5", "6", "mean"]);
    assert!(table.iter().all(|row| row.len() == SEED_COMPARISON.len()));
}

#[test]
fn the_localizations_in_the_docs_are_the_ones_the_benches_compare() {
    let table = documented("simulators.md", "seed-localization");
    assert_eq!(
        table[0],
        ["localization", "clearance", "top mean", "seated"]
    );
    assert_eq!(labels(&table), SEED_LOCALIZATION);
    let errors = documented("simulators.md", "localization-error");
    assert_eq!(
        errors[0],
        ["localization", "mean", "worst draw", "predicted", "draws"]
    );
    let measured: Vec<&str> = SEED_LOCALIZATION
        .iter()
        .chain(&LOCALIZATION_BY_SCAN)
        .copied()
        .collect();
    assert_eq!(labels(&errors), measured);
}

#[test]
fn the_planning_stages_in_the_docs_are_the_ones_the_bench_times() {
    let table = documented("planning.md", "planning-stages");
    assert_eq!(table[0], ["stage", "median"]);
    assert_eq!(labels(&table), PLANNING_STAGES);
}

#[test]
fn the_link_figures_in_the_docs_are_the_ones_the_codec_bench_prints() {
    let table = documented("link.md", "link-codec");
    assert_eq!(table[0], ["figure", "value"]);
    assert_eq!(labels(&table), LINK_CODEC);
}

#[test]
fn the_peer_tables_in_the_docs_are_the_ones_the_registration_and_curvature_benches_print() {
    let table = documented("registration.md", "registration-peers");
    assert_eq!(
        table[0],
        [
            "tool",
            "total time (prep + ICP)",
            "rotation error",
            "worst error at the defect edge"
        ]
    );
    assert_eq!(labels(&table), REGISTRATION_PEERS);
    let starts = documented("registration.md", "random-starts");
    assert_eq!(starts[0], RANDOM_STARTS);
    assert_eq!(labels(&starts), ["3 deg / 3 mm", "5 deg / 5 mm"]);
    let curvature = documented("registration.md", "curvature-peers");
    assert_eq!(
        curvature[0],
        [
            "method",
            "time",
            "median relative error",
            "p95 relative error"
        ]
    );
    assert_eq!(labels(&curvature), CURVATURE_PEERS);
}

#[test]
fn every_produced_table_in_the_docs_names_its_command_and_follows_its_marker() {
    let docs = workspace_file("docs");
    let mut marked = 0;
    for entry in std::fs::read_dir(&docs).unwrap_or_else(|e| panic!("docs/: {e}")) {
        let path = entry.unwrap_or_else(|e| panic!("{e}")).path();
        if path.extension().is_none_or(|e| e != "md") {
            continue;
        }
        let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{e}"));
        let name = path.file_name().map(|n| n.to_string_lossy().into_owned());
        let name = name.as_deref().unwrap_or("?");
        for marker in text.lines().filter(|l| l.starts_with("<!-- table: ")) {
            let inner = marker
                .strip_prefix("<!-- table: ")
                .and_then(|m| m.strip_suffix(" -->"))
                .unwrap_or_else(|| {
                    panic!("docs/{name}: `{marker}` is not `<!-- table: NAME (COMMAND) -->`")
                });
            let (table, command) = inner
                .split_once(" (")
                .unwrap_or_else(|| panic!("docs/{name}: `{marker}` names no command"));
            assert!(
                command.ends_with(')') && command.len() > 5,
                "docs/{name}: `{marker}`: the command"
            );
            let cells = documented(name, table);
            assert!(cells.len() >= 2, "docs/{name}: `{table}` has no rows");
            marked += 1;
        }
    }
    assert!(marked >= 4, "{marked} produced tables marked in docs/");
}

/// The workspace's file at `path` (relative to its root).
fn workspace_file(path: &str) -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("..")
        .join(path)
}

/// The `[[bin]]` names of the Cargo manifest at `path`.
fn binaries(path: &str) -> Vec<String> {
    let text =
        std::fs::read_to_string(workspace_file(path)).unwrap_or_else(|e| panic!("{path}: {e}"));
    let lines: Vec<&str> = text.lines().map(str::trim).collect();
    lines
        .windows(2)
        .filter(|w| w[0] == "[[bin]]")
        .filter_map(|w| w[1].strip_prefix("name = "))
        .map(|n| n.trim_matches('"').to_string())
        .collect()
}

#[test]
fn the_fuzz_table_in_the_docs_has_a_row_for_each_fuzz_target() {
    let table = documented("reliability-and-security.md", "fuzz-campaign");
    assert_eq!(
        table[0],
        [
            "target",
            "what it drives",
            "executions",
            "crashes",
            "corpus kept"
        ]
    );
    let mut documented: Vec<String> = labels(&table)
        .iter()
        .map(|l| l.trim_matches('`').to_string())
        .collect();
    let mut targets = [
        binaries("protocol/fuzz/Cargo.toml"),
        binaries("host/fuzz/Cargo.toml"),
    ]
    .concat();
    documented.sort();
    targets.sort();
    assert_eq!(
        documented, targets,
        "the fuzz targets and the documented rows"
    );
}

/// Each package's folder, by its name in a `cargo -p` command.
const PACKAGES: [(&str, &str); 5] = [
    ("kerf-host", "host"),
    ("kerf-tests", "tests"),
    ("kerf-appliance", "appliance"),
    ("kerf-protocol", "protocol"),
    ("kerf-sim", "sim"),
];

/// Whether `command` (a table's command cell, in backticks) runs something that is there: its
/// bench or test target, its binary, the environment variable its long run reads.
fn runs_something_that_is_there(command: &str) -> Result<(), String> {
    let words: Vec<&str> = command.split_whitespace().collect();
    let after = |flag: &str| {
        words
            .iter()
            .position(|w| *w == flag)
            .and_then(|i| words.get(i + 1))
            .copied()
    };
    let package = after("-p").map(|p| {
        PACKAGES
            .iter()
            .find(|(name, _)| *name == p)
            .map(|(_, dir)| *dir)
            .ok_or(format!("no package {p}"))
    });
    let target = match (after("--bench"), after("--test")) {
        (Some(b), _) => Some(("benches", b)),
        (_, Some(t)) => Some(("tests", t)),
        _ => None,
    };
    if let Some((kind, name)) = target {
        let target = format!("{}/{kind}/{name}.rs", package.unwrap_or(Ok("tests"))?);
        let source = std::fs::read_to_string(workspace_file(&target))
            .map_err(|e| format!("{target}: {e}"))?;
        for variable in words
            .iter()
            .filter_map(|w| w.split_once('=').map(|(v, _)| v))
        {
            if !source.contains(variable) {
                return Err(format!("{target} does not read {variable}"));
            }
        }
        return Ok(());
    }
    let binary = words
        .iter()
        .find_map(|w| w.strip_prefix("./target/release/"))
        .ok_or(format!(
            "`{command}` is neither a bench, a test nor a binary"
        ))?;
    let all = [
        binaries("host/Cargo.toml"),
        binaries("appliance/Cargo.toml"),
        vec!["kerf-sim".to_string()],
    ]
    .concat();
    all.iter()
        .any(|b| b == binary)
        .then_some(())
        .ok_or(format!("no binary {binary}"))
}

/// The table of `file` whose first column is headed `first`, checked to have `header` and at
/// least `rows` rows, each of whose last cell (`command`) runs something that is there.
fn each_row_names_a_command_that_runs(file: &str, first: &str, header: &[&str], rows: usize) {
    let text =
        std::fs::read_to_string(workspace_file(file)).unwrap_or_else(|e| panic!("{file}: {e}"));
    let table = kerf_tests::documented::table_in(&text, first)
        .unwrap_or_else(|| panic!("{file} has no table headed `{first}`"));
    assert_eq!(table[0], header, "{file}: the `{first}` table's columns");
    assert!(table.len() > rows, "{file}: {} rows", table.len() - 1);
    for row in &table[1..] {
        let command = row.last().map_or("", |c| c.trim_matches('`'));
        if let Err(e) = runs_something_that_is_there(command) {
            panic!("{file}, `{}`: {e}", row[0]);
        }
    }
}

#[test]
fn every_measured_registration_figure_names_a_command_that_runs() {
    each_row_names_a_command_that_runs(
        "docs/registration.md",
        "situation",
        &["situation", "measured", "command"],
        4,
    );
    each_row_names_a_command_that_runs(
        "docs/registration.md",
        "model",
        &[
            "model",
            "rule",
            "inner table left",
            "outer table lost",
            "command",
        ],
        4,
    );
}

#[test]
fn every_headline_figure_in_the_readme_names_a_command_that_runs() {
    each_row_names_a_command_that_runs("README.md", "figure", &["figure", "value", "command"], 5);
    // The check itself catches a command that names nothing.
    assert!(runs_something_that_is_there("cargo bench -p kerf-tests --bench nothing").is_err());
    assert!(
        runs_something_that_is_there("KERF_NOTHING=1 cargo test -p kerf-tests --test soak")
            .is_err()
    );
}
