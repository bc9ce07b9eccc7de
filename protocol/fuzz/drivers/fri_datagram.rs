//! The `fri_datagram` fuzz target's body, shared with the corpus replay test
//! (`protocol/tests/fuzz_corpus.rs`): arbitrary datagrams in both FRI framings as both message
//! types; whatever decodes must re-encode and decode to the same message.

use kerf_protocol::fri::{self, CommandMessage, FriMessage, FriVersion, MonitoringMessage};

/// Drives `data` through the decoders; panics where an invariant breaks.
pub fn drive(data: &[u8]) {
    for version in [FriVersion::V1, FriVersion::V2] {
        let _ = fri::peek_header(version, data);
        round_trip::<MonitoringMessage>(version, data);
        round_trip::<CommandMessage>(version, data);
    }
}

/// Decodes `data` as an `M`; what decodes must encode and decode back to itself.
fn round_trip<M: FriMessage + PartialEq + core::fmt::Debug>(version: FriVersion, data: &[u8]) {
    let mut buf = [0u8; fri::MAX_DATAGRAM_LEN];
    if let Ok(m) = fri::decode::<M>(version, data)
        && let Ok(n) = fri::encode(version, &m, &mut buf)
    {
        assert_eq!(fri::decode::<M>(version, &buf[..n]).ok(), Some(m));
    }
}
