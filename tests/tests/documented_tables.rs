//! The documents' produced tables keep their producers' format. A table a test produces is
//! checked by that test (`cut_faults`, `study`); a bench's table is checked here against the
//! columns the bench prints; and every marked table names the command that regenerates it.

use kerf_tests::documented::{
    CURVATURE_PEERS, LINK_CODEC, PLANNING_STAGES, RANDOM_STARTS, REGISTRATION_PEERS,
    SEED_COMPARISON, SEED_LOCALIZATION, documented, labels,
};

#[test]
fn the_six_specimen_comparison_in_the_docs_has_the_benchs_columns_and_rows() {
    let table = documented("simulators.md", "seed-comparison");
    assert_eq!(table[0], SEED_COMPARISON);
    assert_eq!(labels(&table), ["1", "2", "3", "4", "5", "6", "mean"]);
    assert!(table.iter().all(|row| row.len() == SEED_COMPARISON.len()));
}

#[test]
fn the_localizations_in_the_docs_are_the_ones_the_six_specimen_bench_compares() {
    let table = documented("simulators.md", "seed-localization");
    assert_eq!(
        table[0],
        ["localization", "clearance", "top mean", "seated"]
    );
    assert_eq!(labels(&table), SEED_LOCALIZATION);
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
    let docs = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../docs");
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
