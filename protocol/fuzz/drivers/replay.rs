//! Replays a fuzz target's kept inputs through its driver, for the stable test runs
//! (`protocol/tests/fuzz_corpus.rs`, `host/tests/fuzz_corpus.rs`).

use std::path::Path;

/// Fewest inputs a corpus must hold: fewer means it was not checked out.
const SMALLEST_CORPUS: usize = 10;

/// Runs every file of `fuzz_dir/corpus/target` and `fuzz_dir/regressions/target` through `drive`;
/// panics naming the first file whose input panics the driver.
pub fn replay(fuzz_dir: &Path, target: &str, drive: fn(&[u8])) {
    let mut files = Vec::new();
    for kind in ["corpus", "regressions"] {
        let dir = fuzz_dir.join(kind).join(target);
        if let Ok(entries) = std::fs::read_dir(&dir) {
            files.extend(entries.filter_map(Result::ok).map(|e| e.path()));
        }
    }
    files.sort();
    assert!(
        files.len() >= SMALLEST_CORPUS,
        "{target}: only {} inputs under {}; the corpus is part of the repository",
        files.len(),
        fuzz_dir.display()
    );
    for file in &files {
        let bytes = std::fs::read(file).unwrap_or_else(|e| panic!("{}: {e}", file.display()));
        if std::panic::catch_unwind(|| drive(&bytes)).is_err() {
            panic!("{target}: the input {} fails its driver", file.display());
        }
    }
    println!("{target}: {} inputs replayed", files.len());
}
