//! The `link_frame` fuzz target's body, shared with the corpus replay test
//! (`protocol/tests/fuzz_corpus.rs`): arbitrary bytes through the kerf-link frame reader, every
//! accepted body through both frame decoders, the handshake peek, authentication and the toolpath
//! chunk decoder.

use kerf_protocol::link::toolpath::ChunkDecoder;
use kerf_protocol::link::*;

/// Drives `data` through the decoders; panics where an invariant breaks.
pub fn drive(data: &[u8]) {
    let key = LinkKey::from_bytes([0x5a; 32]);
    let mut guard = ReplayGuard::default();
    let mut reader = FrameReader::<MAX_FRAME_LEN>::new();
    // The input as one body too, so that the decoders see content that passed no CRC.
    let _ = decode_body::<ApplianceFrame>(data);
    let _ = decode_body::<HostFrame>(data);
    let _ = peek_handshake(data);
    for &b in data.iter().chain(&[0]) {
        if let Some(Ok(body)) = reader.push(b) {
            let _ = decode_body::<ApplianceFrame>(body);
            let _ = peek_handshake(body);
            if let Ok(frame) = decode_body::<HostFrame>(body) {
                let _ = authenticate(&key, &mut guard, body, &frame);
                if let HostMessage::Chunk(chunk) = &frame.message {
                    assert!(ChunkDecoder::new(chunk).count() <= usize::from(chunk.point_count) + 1);
                }
            }
        }
    }
}
