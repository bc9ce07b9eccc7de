//! The link session in front of the core: frames in, replies out. Each refusal is a nack with its
//! code and leaves the machine's state as it was.

mod support;

use kerf_appliance::core::session::Session;
use kerf_protocol::link::codes::ErrorCode;
use kerf_protocol::link::frame::{FrameReader, encode_host};
use kerf_protocol::link::message::{
    ApplianceMessage, ApplianceState as S, Hello, HostMessage, Identity, Interlocks, PlanHeader,
    PlanRef,
};
use kerf_protocol::link::toolpath::{ChunkEncoder, PlanDigest, QuantizedPoint};
use kerf_protocol::link::{LinkKey, PROTOCOL_VERSION, SCHEMA_HASH};
use support::{Rig, circle, parameters};

fn identity() -> Identity {
    Identity {
        model: "kerf-test".try_into().unwrap(),
        serial: "0".try_into().unwrap(),
        version: "0".try_into().unwrap(),
    }
}

fn key() -> LinkKey {
    LinkKey::from_hex(&"ab".repeat(32)).unwrap()
}

/// The host side: encodes frames, optionally signed with its own counter.
struct Host {
    key: LinkKey,
    seq: u32,
    counter: u64,
}

impl Host {
    fn frame(&mut self, message: &HostMessage, sign: bool) -> Vec<u8> {
        self.seq += 1;
        let mut out = vec![0u8; 2048];
        let auth = if sign && message.requires_auth() {
            self.counter += 1;
            Some((&self.key, self.counter))
        } else {
            None
        };
        let n = encode_host(self.seq, message, auth, &mut out).unwrap();
        out.truncate(n);
        out
    }
}

impl Host {
    /// A frame signed whatever its message.
    fn signed(&mut self, message: &HostMessage) -> Vec<u8> {
        self.seq += 1;
        self.counter += 1;
        let mut out = vec![0u8; 2048];
        let n = encode_host(self.seq, message, Some((&self.key, self.counter)), &mut out).unwrap();
        out.truncate(n);
        out
    }
}

/// Feeds a frame's bytes through a reader into the session; the replies.
fn deliver(session: &mut Session, rig: &mut Rig, bytes: &[u8]) -> Vec<ApplianceMessage> {
    let mut reader: FrameReader = FrameReader::new();
    let mut replies = Vec::new();
    for &b in bytes {
        if let Some(frame) = reader.push(b) {
            replies.extend(session.receive(frame, &mut rig.machine, &rig.inputs, rig.now_ms));
        }
    }
    replies
}

fn hello() -> HostMessage {
    HostMessage::Hello(Hello {
        protocol_version: PROTOCOL_VERSION,
        schema_hash: SCHEMA_HASH,
        host: identity(),
    })
}

fn nack_code(replies: &[ApplianceMessage]) -> Option<ErrorCode> {
    replies.iter().find_map(|r| match r {
        ApplianceMessage::Nack { code, .. } => Some(*code),
        _ => None,
    })
}

fn setup() -> (Session, Rig, Host) {
    let rig = Rig::new();
    let session = Session::new(key(), 0, identity());
    let host = Host {
        key: key(),
        seq: 0,
        counter: 100,
    };
    (session, rig, host)
}

#[test]
fn saf_auth_1_commands_before_the_handshake_are_refused() {
    let (mut s, mut rig, mut host) = setup();
    let f = host.frame(&HostMessage::Reset, true);
    assert_eq!(
        nack_code(&deliver(&mut s, &mut rig, &f)),
        Some(ErrorCode::NoHandshake)
    );
    assert_eq!(rig.state(), S::Fault);
    let f = host.frame(&hello(), false);
    let r = deliver(&mut s, &mut rig, &f);
    assert!(
        matches!(&r[..], [ApplianceMessage::Welcome(w)] if w.capabilities.max_points == 16_384)
    );
}

#[test]
fn saf_auth_2_unsigned_forged_and_replayed_commands_are_refused_and_change_nothing() {
    let (mut s, mut rig, mut host) = setup();
    let f = host.frame(&hello(), false);
    deliver(&mut s, &mut rig, &f);
    rig.run_ms(20);
    // Unsigned reset.
    let f = host.frame(&HostMessage::Reset, false);
    assert_eq!(
        nack_code(&deliver(&mut s, &mut rig, &f)),
        Some(ErrorCode::AuthMissing)
    );
    assert_eq!(rig.state(), S::Fault);
    // Signed with another key.
    let mut forger = Host {
        key: LinkKey::from_hex(&"cd".repeat(32)).unwrap(),
        seq: 50,
        counter: 500,
    };
    let f = forger.frame(&HostMessage::Reset, true);
    assert_eq!(
        nack_code(&deliver(&mut s, &mut rig, &f)),
        Some(ErrorCode::AuthInvalid)
    );
    assert_eq!(rig.state(), S::Fault);
    // A genuine reset, then the same bytes again.
    let f = host.frame(&HostMessage::Reset, true);
    assert_eq!(nack_code(&deliver(&mut s, &mut rig, &f)), None);
    assert_eq!(rig.state(), S::Idle);
    assert_eq!(
        nack_code(&deliver(&mut s, &mut rig, &f)),
        Some(ErrorCode::AuthReplay)
    );
    // A stale counter after a restart of the appliance (its guard restored from storage).
    let mut restarted = Session::new(key(), s.last_counter(), identity());
    let f = host.frame(&hello(), false);
    deliver(&mut restarted, &mut rig, &f);
    let mut stale = Host {
        key: key(),
        seq: 90,
        counter: 100,
    };
    let f = stale.frame(&HostMessage::Reset, true);
    assert_eq!(
        nack_code(&deliver(&mut restarted, &mut rig, &f)),
        Some(ErrorCode::AuthReplay)
    );
}

#[test]
fn saf_auth_3_a_frame_corrupted_on_the_line_or_from_another_schema_is_refused() {
    let (mut s, mut rig, mut host) = setup();
    let mut f = host.frame(&hello(), false);
    f[5] ^= 0x10;
    assert_eq!(
        nack_code(&deliver(&mut s, &mut rig, &f)),
        Some(ErrorCode::FrameCrc)
    );
    let other = HostMessage::Hello(Hello {
        protocol_version: PROTOCOL_VERSION,
        schema_hash: [0; 8],
        host: identity(),
    });
    let f = host.frame(&other, false);
    assert_eq!(
        nack_code(&deliver(&mut s, &mut rig, &f)),
        Some(ErrorCode::SchemaMismatch)
    );
    assert!(!s.is_open());
}

#[test]
fn a_plan_streamed_through_the_session_is_validated_and_loaded() {
    let (mut s, mut rig, mut host) = setup();
    for m in [hello(), HostMessage::Reset] {
        let f = host.frame(&m, true);
        deliver(&mut s, &mut rig, &f);
        rig.run_ms(20);
    }
    assert_eq!(rig.state(), S::Idle);
    let points = circle(5.0);
    let digest = PlanDigest::of_plan(9, &parameters(), &points);
    let header = HostMessage::PlanHeader(PlanHeader {
        plan_id: 9,
        point_count: points.len() as u32,
        parameters: parameters(),
        digest,
    });
    let f = host.frame(&header, true);
    assert_eq!(nack_code(&deliver(&mut s, &mut rig, &f)), None);
    for chunk in ChunkEncoder::new(9, &points, 256) {
        let f = host.frame(&HostMessage::Chunk(chunk), true);
        assert_eq!(nack_code(&deliver(&mut s, &mut rig, &f)), None);
    }
    let f = host.frame(&HostMessage::Commit(PlanRef { plan_id: 9, digest }), true);
    let r = deliver(&mut s, &mut rig, &f);
    assert_eq!(nack_code(&r), None);
    assert_eq!(rig.state(), S::Validating);
    // The validation runs a slice per cycle; its verdict is the session's to send, once.
    let mut verdict = None;
    while verdict.is_none() {
        rig.cycle();
        verdict = s.unsolicited(&mut rig.machine);
    }
    assert!(
        matches!(&verdict, Some(ApplianceMessage::Verdict(v)) if v.rejection.is_none() && !v.check_only),
        "{verdict:?}"
    );
    assert_eq!(s.unsolicited(&mut rig.machine), None);
    assert_eq!(rig.state(), S::Loaded);
    let f = host.frame(&HostMessage::GetStatus, true);
    let r = deliver(&mut s, &mut rig, &f);
    assert!(r.iter().any(|m| matches!(m, ApplianceMessage::Status(st) if st.progress.point_count == points.len() as u32)));
}

/// A session opened and authenticated by its host, the machine reset, and a 5 mm circle loaded
/// as plan 7 through the rig; the plan's points.
fn loaded_through_session() -> (Session, Rig, Host, Vec<QuantizedPoint>) {
    let (mut s, mut rig, mut host) = setup();
    let f = host.frame(&hello(), false);
    deliver(&mut s, &mut rig, &f);
    let f = host.frame(&HostMessage::Reset, true);
    deliver(&mut s, &mut rig, &f);
    let points = circle(5.0);
    assert_eq!(rig.load(7, &points, &parameters()).rejection, None);
    (s, rig, host, points)
}

/// Arms and starts plan 7 through the session; the rig runs until it cuts.
fn start_cutting(s: &mut Session, rig: &mut Rig, host: &mut Host) {
    for m in [
        HostMessage::Arm { plan_id: 7 },
        HostMessage::Start { plan_id: 7 },
    ] {
        let f = host.frame(&m, true);
        assert_eq!(nack_code(&deliver(s, rig, &f)), None);
    }
    assert!(rig.run_until(|r| r.state() == S::Cutting, 10_000));
}

#[test]
fn saf_link_1_only_an_authenticated_session_keeps_the_dead_man_alive() {
    let (mut s, mut rig, mut host, _) = loaded_through_session();
    start_cutting(&mut s, &mut rig, &mut host);
    // The host's connection is gone; a stranger opens a session and sends unsigned heartbeats.
    rig.host_alive = false;
    s.close();
    let mut stranger = Host {
        key: LinkKey::from_hex(&"cd".repeat(32)).unwrap(),
        seq: 0,
        counter: 0,
    };
    let f = stranger.frame(&hello(), false);
    deliver(&mut s, &mut rig, &f);
    for _ in 0..20 {
        let f = stranger.frame(&HostMessage::Heartbeat { host_time_ms: 0 }, false);
        assert_eq!(
            nack_code(&deliver(&mut s, &mut rig, &f)),
            None,
            "acked, not believed"
        );
        rig.run_ms(100);
    }
    assert!(
        matches!(rig.state(), S::Holding | S::Held),
        "the dead-man held: {:?}",
        rig.state()
    );
    assert!(!s.is_authenticated());
    // A signed frame with the wrong key does not authenticate either.
    let f = stranger.signed(&HostMessage::Heartbeat { host_time_ms: 0 });
    assert_eq!(
        nack_code(&deliver(&mut s, &mut rig, &f)),
        Some(ErrorCode::AuthInvalid)
    );
    assert!(!s.is_authenticated());
    // The host comes back: its first signed frame authenticates the session, and from then on
    // its unsigned heartbeats are signs of life.
    s.close();
    let f = host.frame(&hello(), false);
    deliver(&mut s, &mut rig, &f);
    let f = host.signed(&HostMessage::Heartbeat { host_time_ms: 0 });
    assert_eq!(nack_code(&deliver(&mut s, &mut rig, &f)), None);
    assert!(s.is_authenticated());
    for _ in 0..20 {
        let f = host.frame(&HostMessage::Heartbeat { host_time_ms: 0 }, false);
        deliver(&mut s, &mut rig, &f);
        rig.run_ms(100);
    }
    assert!(
        rig.machine
            .interlocks()
            .contains(Interlocks::HOST_HEARTBEAT)
    );
}

#[test]
fn saf_link_2_an_unsigned_abort_only_holds_and_nothing_unsigned_discards_a_plan() {
    let (mut s, mut rig, mut host, points) = loaded_through_session();
    // An unsigned plan header would discard the loaded plan: refused.
    let digest = PlanDigest::of_plan(8, &parameters(), &points);
    let header = HostMessage::PlanHeader(PlanHeader {
        plan_id: 8,
        point_count: points.len() as u32,
        parameters: parameters(),
        digest,
    });
    let f = host.frame(&header, false);
    assert_eq!(
        nack_code(&deliver(&mut s, &mut rig, &f)),
        Some(ErrorCode::AuthMissing)
    );
    // An unsigned abort with nothing to stop: refused, the plan stays.
    let f = host.frame(&HostMessage::Abort, false);
    assert_eq!(
        nack_code(&deliver(&mut s, &mut rig, &f)),
        Some(ErrorCode::AuthMissing)
    );
    assert_eq!(rig.state(), S::Loaded);
    // While cutting, an unsigned abort stops the cut as a hold: retracted, plan kept.
    start_cutting(&mut s, &mut rig, &mut host);
    let f = host.frame(&HostMessage::Abort, false);
    assert_eq!(nack_code(&deliver(&mut s, &mut rig, &f)), None);
    assert!(rig.run_until(|r| r.state() == S::Held, 10_000));
    assert_eq!(rig.machine.loaded().map(|l| l.plan.plan_id), Some(7));
    // A signed abort unloads it.
    let f = host.frame(&HostMessage::Abort, true);
    assert_eq!(nack_code(&deliver(&mut s, &mut rig, &f)), None);
    assert_eq!(rig.state(), S::Idle);
    assert!(rig.machine.loaded().is_none());
}
