//! The tables of the project's documents whose figures a test or a command produces: each one
//! follows a line `<!-- table: NAME (COMMAND) -->`, and its producer's test holds the documented
//! table's format (its header and its row labels) to what the producer writes, so that a
//! documented table cannot drift from the command that regenerates it.

use std::path::PathBuf;

/// The columns of the six-specimen comparison `cargo bench -p kerf-tests --bench
/// seed_comparison` prints (`docs/simulators.md`'s `seed-comparison` table; a bench cannot be
/// linked from a test, so the bench and the test share this).
pub const SEED_COMPARISON: [&str; 12] = [
    "specimen",
    "shape",
    "manual",
    "optical tracking",
    "seed's 3-D scanning",
    "**Kerf**",
    "Kerf max",
    "Kerf bottom face",
    "clearance",
    "seat",
    "too large at",
    "deepest interference",
];

/// The stages `cargo bench -p kerf-tests --bench planning` times, its rows (`docs/planning.md`'s
/// `planning-stages` table, under `| stage | median |`).
pub const PLANNING_STAGES: [&str; 7] = [
    "registration (outer table + ICP)",
    "contour",
    "curve (GCV over every order up to a sixth of the points)",
    "projection onto the implant",
    "toolpath (tool axes, wall clearance, lean limits, inset)",
    "gap prediction",
    "**total**",
];

/// The figures `cargo bench -p kerf-tests --bench link_codec` prints, its rows (`docs/link.md`'s
/// `link-codec` table, under `| figure | value |`).
pub const LINK_CODEC: [&str; 6] = [
    "wire bytes per point, chunk frames only",
    "wire bytes per point, whole plan (header + chunks + signed commit)",
    "2,000-point plan at 115200 baud 8N1",
    "encode: quantize + chunk + frame + sign",
    "decode: deframe + CRC + postcard + points",
    "FRI 2.7 monitoring datagram, the SDK capture's first",
];

/// The localizations the six-specimen bench compares, its `| localization | clearance | top mean
/// | seated |` rows (`docs/simulators.md`'s `seed-localization` table; the cell's own in bold).
pub const SEED_LOCALIZATION: [&str; 3] = [
    "four fiducials, touched once",
    "**four fiducials, touched three times each**",
    "eight fiducials, touched once",
];

/// The localizations by a scan that `tests/benches/localization.rs` measures after the fiducial
/// options of [`SEED_LOCALIZATION`]: the last rows of its `| localization | mean | worst draw |
/// predicted | draws |` table (`docs/simulators.md`'s `localization-error` table).
pub const LOCALIZATION_BY_SCAN: [&str; 2] = [
    "a robot-held scan registered by ICP, the scanner's calibration exact",
    "a robot-held scan registered by ICP, the scanner's calibration off by 0.4 mm",
];

/// The phantoms `tests/tests/contour.rs` extracts the contour of, its rows (`docs/planning.md`'s
/// `contour-accuracy` table): the six outlines in `DefectShape::ALL`'s order, then the first
/// without the dura.
pub const CONTOUR_ACCURACY: [&str; 7] = [
    "irregular outline",
    "round",
    "oval",
    "peanut (concave, star-shaped)",
    "hooked (concave, not star-shaped)",
    "beside a brow ridge (4 mm high, 6 mm wide, 5 mm away)",
    "irregular outline, dura not seen",
];

/// The registrations `cargo bench -p kerf-tests --bench registration` sets side by side on the
/// 1M-face peer phantom, its rows (`docs/registration.md`'s `registration-peers` table).
pub const REGISTRATION_PEERS: [&str; 6] = [
    "**Kerf** (outer table + prep + ICP)",
    "Kerf, seed outer-table rule",
    "Open3D point-to-plane",
    "small_gicp GICP",
    "small_gicp VGICP",
    "MeshLab ICP (the seed's tool)",
];

/// The columns of the same bench's random-starts table (`docs/registration.md`'s
/// `random-starts`, with `KERF_BENCH_SWEEP=10`).
pub const RANDOM_STARTS: [&str; 6] = [
    "start",
    "Kerf p100k",
    "Kerf p1m",
    "Open3D p2l (p100k)",
    "small_gicp VGICP (p100k)",
    "small_gicp GICP (p100k)",
];

/// The curvature estimators `cargo bench -p kerf-tests --bench curvature` sets side by side on
/// the peer harness's irregular 1M-face phantom, its rows (`docs/registration.md`'s
/// `curvature-peers` table).
pub const CURVATURE_PEERS: [&str; 5] = [
    "**Kerf quadric**",
    "Kerf cotangent (Meyer 2003)",
    "libigl `principal_curvature` (radius 5)",
    "libigl cotangent / MeshLab",
    "VTK `vtkCurvatures` mean (PyVista)",
];

/// A Markdown table's cells, row by row: the header first, the separator line dropped.
pub type Table = Vec<Vec<String>>;

/// The cells of the first Markdown table in `text` whose header's first cell is `first`.
pub fn table_in(text: &str, first: &str) -> Option<Table> {
    let lines: Vec<&str> = text.lines().collect();
    let start = lines
        .iter()
        .position(|l| l.starts_with('|') && cells(l).first().is_some_and(|c| c == first))?;
    Some(rows(&lines[start..]))
}

/// The table named `name` in `docs/DOC` (the first one after its `<!-- table: name ... -->` line).
pub fn documented(doc: &str, name: &str) -> Table {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../docs")
        .join(doc);
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let marker = format!("<!-- table: {name} ");
    let (_, after) = text
        .split_once(&marker)
        .unwrap_or_else(|| panic!("docs/{doc} has no `{marker}...-->` line"));
    let lines: Vec<&str> = after.lines().skip_while(|l| !l.starts_with('|')).collect();
    let table = rows(&lines);
    assert!(!table.is_empty(), "docs/{doc}: no table after `{marker}`");
    table
}

/// The cells of the table whose lines start `lines`, up to its last line.
fn rows(lines: &[&str]) -> Table {
    lines
        .iter()
        .take_while(|l| l.starts_with('|'))
        .filter(|l| !l.starts_with("|---"))
        .map(|l| cells(l))
        .collect()
}

/// The first cell of each row but the header.
pub fn labels(table: &Table) -> Vec<&str> {
    table
        .iter()
        .skip(1)
        .filter_map(|r| r.first())
        .map(String::as_str)
        .collect()
}

/// A Markdown table line's cells, trimmed.
fn cells(line: &str) -> Vec<String> {
    let inner = line.trim().trim_start_matches('|').trim_end_matches('|');
    inner.split('|').map(|c| c.trim().to_string()).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_table_is_found_by_its_first_header_cell_and_read_without_its_separator() {
        let text = "intro\n\n| a | b |\n|---|---|\n| one | 1 |\n| two | 2 |\n\nafter\n| x |\n";
        let t = table_in(text, "a").unwrap();
        assert_eq!(t, [["a", "b"], ["one", "1"], ["two", "2"]]);
        assert_eq!(labels(&t), ["one", "two"]);
        assert!(table_in(text, "b").is_none());
    }
}
