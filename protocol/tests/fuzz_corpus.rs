//! The fuzz corpora replayed on stable Rust in every test run: each input the fuzzer kept for its
//! coverage (`fuzz/corpus/TARGET`) and each regression input
//! (`fuzz/regressions/TARGET`, named after the bug it guards against), through the fuzz targets' own drivers.

#[path = "../fuzz/drivers/fri_datagram.rs"]
mod fri_datagram;
#[path = "../fuzz/drivers/link_frame.rs"]
mod link_frame;

#[path = "../fuzz/drivers/replay.rs"]
mod replay;

use std::path::Path;

/// The protocol's fuzz directory.
fn fuzz_dir() -> &'static Path {
    Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/fuzz"))
}

#[test]
fn the_link_frame_corpus_replays_through_the_link_decoders() {
    replay::replay(fuzz_dir(), "link_frame", link_frame::drive);
}

#[test]
fn the_fri_datagram_corpus_replays_through_the_fri_decoders() {
    replay::replay(fuzz_dir(), "fri_datagram", fri_datagram::drive);
}
