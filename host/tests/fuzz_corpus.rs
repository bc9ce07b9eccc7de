//! The mesh loaders' fuzz corpus replayed on stable Rust in every test run: each input the
//! fuzzer kept for its coverage (`host/fuzz/corpus/mesh_file`) and each regression input
//! (`host/fuzz/regressions/mesh_file`, named after the bug it guards against), through the fuzz target's own
//! driver.

#[path = "../fuzz/drivers/mesh_file.rs"]
mod mesh_file;
#[path = "../../protocol/fuzz/drivers/replay.rs"]
mod replay;

#[test]
fn the_mesh_file_corpus_replays_through_the_mesh_loaders() {
    let fuzz_dir = std::path::Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/fuzz"));
    replay::replay(fuzz_dir, "mesh_file", mesh_file::drive);
}
