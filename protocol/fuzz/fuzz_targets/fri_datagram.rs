//! Fuzzes the FRI decoders: arbitrary datagrams in both framings as both message types; whatever
//! decodes must re-encode and decode to the same message.
#![no_main]

use kerf_protocol::fri::{self, CommandMessage, FriVersion, MonitoringMessage};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let mut buf = [0u8; fri::MAX_DATAGRAM_LEN];
    for version in [FriVersion::V1, FriVersion::V2] {
        let _ = fri::peek_header(version, data);
        if let Ok(m) = fri::decode::<MonitoringMessage>(version, data) {
            if let Ok(n) = fri::encode(version, &m, &mut buf) {
                assert_eq!(fri::decode::<MonitoringMessage>(version, &buf[..n]).ok(), Some(m));
            }
        }
        if let Ok(m) = fri::decode::<CommandMessage>(version, data) {
            if let Ok(n) = fri::encode(version, &m, &mut buf) {
                assert_eq!(fri::decode::<CommandMessage>(version, &buf[..n]).ok(), Some(m));
            }
        }
    }
});
