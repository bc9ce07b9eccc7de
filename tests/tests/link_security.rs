//! Attacks on the kerf link against the real appliance process (`kerf_tests::cell`: the appliance
//! with the simulated robot and cart), over a raw TCP connection that writes whatever frames an
//! attacker could: a command signed with another key (a forged tag), a command without a tag, a
//! signed command replayed byte for byte, a stale counter, an oversized and a malformed handshake,
//! and a plan whose chunk was modified in flight. Each is refused with its code, each refusal is
//! in the event log, and none changes the appliance's state (it stays `Loaded`, nothing armed);
//! the modified plan is rejected whole by its digest.

use std::time::Duration;

use kerf_appliance::event_log::Entry;
use kerf_protocol::link::LinkKey;
use kerf_protocol::link::codes::ErrorCode;
use kerf_protocol::link::frame::MAX_FRAME_LEN;
use kerf_protocol::link::message::{
    ApplianceMessage, ApplianceState, EventKind, HostMessage, PlanHeader, PlanRef,
};
use kerf_protocol::link::toolpath::{ChunkEncoder, PlanDigest};
use kerf_tests::cell::{Cell, KEY_HEX};
use kerf_tests::raw_link::{RawLink, hello};

#[test]
fn forged_unsigned_replayed_stale_oversized_malformed_and_modified_are_refused_and_logged() {
    let mut cell = Cell::start();
    cell.load_circle();
    cell.client.close();
    let key = LinkKey::from_hex(KEY_HEX).unwrap();
    let other_key = LinkKey::from_hex(&"17".repeat(32)).unwrap();
    let mut raw = RawLink::connect(&cell.address);
    raw.send(&hello(), None);
    let counter = raw
        .answers(Duration::from_millis(300))
        .into_iter()
        .find_map(|m| match m {
            ApplianceMessage::Welcome(w) => Some(w.last_auth_counter),
            _ => None,
        })
        .unwrap_or_else(|| panic!("no welcome"));
    let arm = HostMessage::Arm { plan_id: 1 };
    // The session is the host's once a signed frame proves the key (an unauthenticated
    // connection is closed after the handshake timeout).
    let (seq, _) = raw.send(
        &HostMessage::Heartbeat { host_time_ms: 0 },
        Some((&key, counter + 1)),
    );
    assert_eq!(raw.refusal(seq), None, "authenticated");
    let counter = counter + 1;

    // Signed with another key: a forged tag.
    let (seq, _) = raw.send(&arm, Some((&other_key, counter + 1)));
    assert_eq!(raw.refusal(seq), Some(ErrorCode::AuthInvalid), "forged tag");
    assert_eq!(raw.state(), ApplianceState::Loaded);
    // No tag at all.
    let (seq, _) = raw.send(&arm, None);
    assert_eq!(raw.refusal(seq), Some(ErrorCode::AuthMissing), "unsigned");
    assert_eq!(raw.state(), ApplianceState::Loaded);
    // A genuine signed command (a reset, refused in this state but authenticated), then its
    // exact bytes again: the replay is refused by its counter.
    let (seq, bytes) = raw.send(&HostMessage::Reset, Some((&key, counter + 1)));
    assert_eq!(raw.refusal(seq), Some(ErrorCode::WrongState), "genuine");
    raw.write(&bytes);
    assert_eq!(raw.refusal(seq), Some(ErrorCode::AuthReplay), "replayed");
    assert_eq!(raw.state(), ApplianceState::Loaded);
    // Signed with the key but an old counter.
    let (seq, _) = raw.send(&arm, Some((&key, counter)));
    assert_eq!(
        raw.refusal(seq),
        Some(ErrorCode::AuthReplay),
        "stale counter"
    );
    assert_eq!(raw.state(), ApplianceState::Loaded);
    // A handshake longer than any frame, and one that is not a frame.
    raw.write(&[0x42; 4 * MAX_FRAME_LEN]);
    raw.write(&[0]);
    assert_eq!(raw.refusal(0), Some(ErrorCode::FrameTooLong), "oversized");
    raw.write(&[0x05, 0x13, 0x37, 0xff, 0x01, 0x00]);
    let malformed = raw.refusal(0);
    assert!(
        matches!(
            malformed,
            Some(ErrorCode::FrameEncoding | ErrorCode::FrameCrc | ErrorCode::FrameMalformed)
        ),
        "malformed: {malformed:?}"
    );
    assert_eq!(raw.state(), ApplianceState::Loaded, "nothing armed");

    // A plan whose chunk a man in the middle changed (chunks are not signed; the signed commit
    // names the digest of the plan the host meant).
    let points = kerf_sim::plans::circle(5.0, 0.0, None);
    let parameters = kerf_sim::plans::parameters(4.0);
    let digest = PlanDigest::of_plan(2, &parameters, &points);
    let mut modified = points.clone();
    modified[40].position[2] -= 500;
    raw.send(
        &HostMessage::PlanHeader(PlanHeader {
            plan_id: 2,
            point_count: points.len() as u32,
            parameters,
            digest,
        }),
        Some((&key, counter + 2)),
    );
    for chunk in ChunkEncoder::new(2, &modified, 512) {
        raw.send(&HostMessage::Chunk(chunk), None);
    }
    raw.send(
        &HostMessage::Commit(PlanRef { plan_id: 2, digest }),
        Some((&key, counter + 3)),
    );
    let verdict = raw
        .answers(Duration::from_secs(2))
        .into_iter()
        .find_map(|m| match m {
            ApplianceMessage::Verdict(v) => Some(v),
            _ => None,
        })
        .unwrap_or_else(|| panic!("no verdict"));
    assert_eq!(
        verdict.rejection.map(|r| r.code),
        Some(ErrorCode::DigestMismatch),
        "{verdict:?}"
    );
    assert_ne!(
        raw.state(),
        ApplianceState::Loaded,
        "the modified plan is not loaded"
    );

    // Every refusal is on record.
    let log = cell.events();
    for code in [
        ErrorCode::AuthInvalid,
        ErrorCode::AuthMissing,
        ErrorCode::AuthReplay,
        ErrorCode::FrameTooLong,
        ErrorCode::WrongState,
    ] {
        assert!(
            log.iter()
                .any(|l| matches!(l.event, Entry::Refused { code: c, .. } if c == code)),
            "{code:?} not logged"
        );
    }
    assert!(
        log.iter()
            .any(|l| matches!(l.core_event(), Some(EventKind::PlanRejected { .. }))),
        "the rejected plan is logged"
    );
}
