//! Kerf-link framing and authentication: golden vectors in `tests/vectors/`, decode -> re-encode
//! identity, every single-bit flip and truncation detected, and each authentication failure refused.

mod support;

use kerf_protocol::link::auth::{KeyError, TAG_LEN};
use kerf_protocol::link::toolpath::{ChunkEncoder, PlanDigest, QuantizedPoint};
use kerf_protocol::link::*;
use proptest::prelude::*;
use std::path::PathBuf;

const TEST_KEY_HEX: &str = "000102030405060708090a0b0c0d0e0f101112131415161718191a1b1c1d1e1f";

fn key() -> LinkKey {
    LinkKey::from_hex(TEST_KEY_HEX).unwrap()
}

fn host_frame_bytes(seq: u32, m: &HostMessage, auth: Option<(&LinkKey, u64)>) -> Vec<u8> {
    let mut buf = [0u8; MAX_FRAME_LEN + 1];
    let n = encode_host(seq, m, auth, &mut buf).unwrap();
    buf[..n].to_vec()
}

fn appliance_frame_bytes(seq: u32, m: &ApplianceMessage) -> Vec<u8> {
    let mut buf = [0u8; MAX_FRAME_LEN + 1];
    let n = encode_appliance(seq, m, &mut buf).unwrap();
    buf[..n].to_vec()
}

/// Feeds bytes to a fresh reader; returns each frame's outcome (body bytes or error).
fn read_frames(bytes: &[u8]) -> Vec<Result<Vec<u8>, FrameError>> {
    let mut reader = FrameReader::<MAX_FRAME_LEN>::new();
    bytes
        .iter()
        .filter_map(|&b| reader.push(b).map(|r| r.map(<[u8]>::to_vec)))
        .collect()
}

fn single_body(bytes: &[u8]) -> Vec<u8> {
    let frames = read_frames(bytes);
    assert_eq!(frames.len(), 1, "one frame");
    frames.into_iter().next().unwrap().expect("frame accepted")
}

// ---------- independent reference pieces (bit-by-bit CRC-32C, textbook COBS) ----------

fn crc32c_reference(data: &[u8]) -> u32 {
    let mut crc = !0u32;
    for &b in data {
        crc ^= u32::from(b);
        for _ in 0..8 {
            crc = if crc & 1 != 0 {
                (crc >> 1) ^ 0x82f6_3b78
            } else {
                crc >> 1
            };
        }
    }
    !crc
}

fn cobs_reference(data: &[u8]) -> Vec<u8> {
    let mut out = vec![0];
    let mut code_at = 0;
    let mut code = 1u8;
    for &b in data {
        if b == 0 {
            out[code_at] = code;
            code_at = out.len();
            out.push(0);
            code = 1;
        } else {
            out.push(b);
            code += 1;
            if code == 0xff {
                out[code_at] = code;
                code_at = out.len();
                out.push(0);
                code = 1;
            }
        }
    }
    out[code_at] = code;
    out
}

#[test]
fn heartbeat_frame_matches_the_layout_built_by_hand() {
    // postcard: seq varint 1, variant 11 (Heartbeat), u64 varint 1000 = e8 07, auth None = 00.
    let body = [0x01, 0x0b, 0xe8, 0x07, 0x00];
    let mut sealed = body.to_vec();
    sealed.extend_from_slice(&crc32c_reference(&body).to_le_bytes());
    let mut expected = cobs_reference(&sealed);
    expected.push(0);
    assert_eq!(
        host_frame_bytes(1, &HostMessage::Heartbeat { host_time_ms: 1000 }, None),
        expected
    );
}

#[test]
fn authentication_tag_matches_an_independent_hmac_sha256() {
    // Tag computed outside the project (Python hmac/hashlib) over "kerf-link-v1" || body-before-tag.
    let commit = HostMessage::Commit(PlanRef {
        plan_id: 7,
        digest: [0xab; 32],
    });
    let bytes = host_frame_bytes(5, &commit, Some((&key(), 1_000_000)));
    let body = single_body(&bytes);
    let signed =
        hex("050307abababababababababababababababababababababababababababababababab01c0843d");
    assert_eq!(&body[..body.len() - TAG_LEN], &signed[..]);
    assert_eq!(
        &body[body.len() - TAG_LEN..],
        &hex("f03994eeec404ae358bf7c3d5b8b3606")[..]
    );
}

fn hex(s: &str) -> Vec<u8> {
    (0..s.len())
        .step_by(2)
        .map(|i| u8::from_str_radix(&s[i..i + 2], 16).unwrap())
        .collect()
}

fn to_hex(b: &[u8]) -> String {
    b.iter().map(|x| format!("{x:02x}")).collect()
}

// ---------- golden vectors ----------

fn identity(model: &str, serial: &str, version: &str) -> Identity {
    Identity {
        model: model.try_into().unwrap(),
        serial: serial.try_into().unwrap(),
        version: version.try_into().unwrap(),
    }
}

/// A message of either direction.
#[derive(Debug, Clone)]
enum Msg {
    Host(Box<HostMessage>),
    Appliance(Box<ApplianceMessage>),
}

/// One golden vector: name, frame sequence number, authentication counter, message.
struct Case {
    name: &'static str,
    seq: u32,
    counter: Option<u64>,
    message: Msg,
}

fn host(m: HostMessage) -> Msg {
    Msg::Host(Box::new(m))
}

fn appliance(m: ApplianceMessage) -> Msg {
    Msg::Appliance(Box::new(m))
}

fn case(name: &'static str, seq: u32, counter: Option<u64>, message: Msg) -> Case {
    Case {
        name,
        seq,
        counter,
        message,
    }
}

/// The messages the vectors pin: every variant of both directions.
fn vector_cases() -> Vec<Case> {
    let points: Vec<QuantizedPoint> = support::defect_contour(40, 0.2, 20.0)
        .iter()
        .map(|p| p.quantize().unwrap())
        .collect();
    let digest = PlanDigest::of_plan(42, &support::sample_parameters(), &points);
    let chunk = ChunkEncoder::new(42, &points, 1024).next().unwrap();
    let plan = PlanRef {
        plan_id: 42,
        digest,
    };
    let status = Status {
        time_ms: 123_456,
        state: ApplianceState::Cutting,
        interlocks: Interlocks::all(),
        spindle: SpindleStatus {
            commanded_rpm: 30_000,
            actual_rpm: 29_950,
            at_speed: true,
        },
        progress: Progress {
            plan_id: 42,
            point_index: 17,
            point_count: 40,
        },
        tcp: TcpPose {
            position_mm: [600.5, -150.25, 249.0],
            axis: [0.0, 0.342, 0.94],
        },
        active_fault: None,
    };
    vec![
        case(
            "hello",
            1,
            None,
            host(HostMessage::Hello(Hello {
                protocol_version: PROTOCOL_VERSION,
                schema_hash: SCHEMA_HASH,
                host: identity("kerf", "planning-laptop", "0.1.0"),
            })),
        ),
        case(
            "plan_header",
            2,
            Some(1),
            host(HostMessage::PlanHeader(PlanHeader {
                plan_id: 42,
                point_count: 40,
                parameters: support::sample_parameters(),
                digest,
            })),
        ),
        case("chunk", 3, None, host(HostMessage::Chunk(chunk))),
        case(
            "commit_signed",
            4,
            Some(1_700_000_000_000_001),
            host(HostMessage::Commit(plan)),
        ),
        case("check", 5, None, host(HostMessage::Check(plan))),
        case(
            "arm_signed",
            6,
            Some(1_700_000_000_000_002),
            host(HostMessage::Arm { plan_id: 42 }),
        ),
        case(
            "start_signed",
            7,
            Some(1_700_000_000_000_003),
            host(HostMessage::Start { plan_id: 42 }),
        ),
        case("hold", 8, None, host(HostMessage::Hold)),
        case(
            "resume_signed",
            9,
            Some(1_700_000_000_000_004),
            host(HostMessage::Resume),
        ),
        case("abort", 10, Some(9), host(HostMessage::Abort)),
        case(
            "reset_signed",
            11,
            Some(1_700_000_000_000_005),
            host(HostMessage::Reset),
        ),
        case(
            "heartbeat",
            12,
            None,
            host(HostMessage::Heartbeat {
                host_time_ms: 987_654_321,
            }),
        ),
        case("get_status", 13, None, host(HostMessage::GetStatus)),
        case(
            "welcome",
            1,
            None,
            appliance(ApplianceMessage::Welcome(Welcome {
                protocol_version: PROTOCOL_VERSION,
                schema_hash: SCHEMA_HASH,
                device: identity("kerf-appliance", "CART-0001", "0.1.0"),
                capabilities: Capabilities {
                    max_points: 16_384,
                    max_frame_len: MAX_FRAME_LEN as u16,
                    envelope: WorkEnvelope {
                        min_mm: [300.0, -400.0, 0.0],
                        max_mm: [900.0, 400.0, 600.0],
                    },
                    max_feed_mm_s: 20.0,
                    spindle_rpm: [5_000, 60_000],
                    max_tilt_deg: 45.0,
                    max_depth_mm: 10.0,
                    cutter_radius_mm: 1.5,
                    max_segment_mm: 2.0,
                    tool: ToolSpec {
                        id: 7,
                        tip_mm: [0.25, -0.5, 162.5],
                    },
                    tool_tip_tolerance_mm: 0.5,
                },
                last_auth_counter: 1_700_000_000_000_000,
            })),
        ),
        case("ack", 2, None, appliance(ApplianceMessage::Ack { seq: 3 })),
        case(
            "nack_chunk_out_of_order",
            3,
            None,
            appliance(ApplianceMessage::Nack {
                seq: 4,
                code: ErrorCode::ChunkOutOfOrder,
                detail: 120,
            }),
        ),
        case(
            "status",
            4,
            None,
            appliance(ApplianceMessage::Status(status.clone())),
        ),
        case(
            "status_faulted",
            5,
            None,
            appliance(ApplianceMessage::Status(Status {
                state: ApplianceState::EStop,
                interlocks: Interlocks::all() - Interlocks::ESTOP_CHAIN,
                active_fault: Some(FaultCode::EStop),
                ..status
            })),
        ),
        case(
            "event_state",
            6,
            None,
            appliance(ApplianceMessage::Event(Event {
                number: 9,
                time_ms: 5_000,
                kind: EventKind::StateChanged {
                    from: ApplianceState::Armed,
                    to: ApplianceState::SpindleRamp,
                },
            })),
        ),
        case(
            "event_rejected",
            7,
            None,
            appliance(ApplianceMessage::Event(Event {
                number: 10,
                time_ms: 5_001,
                kind: EventKind::PlanRejected {
                    plan,
                    rejection: Rejection {
                        code: ErrorCode::OutsideEnvelope,
                        point_index: Some(17),
                    },
                },
            })),
        ),
        case(
            "verdict_accepted",
            8,
            None,
            appliance(ApplianceMessage::Verdict(PlanVerdict {
                plan,
                check_only: false,
                rejection: None,
                needs: Some(PlanNeeds {
                    length_mm: 1204.5,
                    duration_s: 323.25,
                    peak_joint_speed: 0.34,
                    joint_margin_deg: 13.5,
                }),
            })),
        ),
        case(
            "verdict_rejected",
            9,
            None,
            appliance(ApplianceMessage::Verdict(PlanVerdict {
                plan,
                check_only: true,
                rejection: Some(Rejection {
                    code: ErrorCode::JointLimit,
                    point_index: Some(3),
                }),
                needs: None,
            })),
        ),
    ]
}

fn vectors_path() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/vectors/kerf_link_v2.jsonl")
}

fn encode_case(seq: u32, counter: Option<u64>, m: &Msg) -> Vec<u8> {
    let key = key();
    match m {
        Msg::Host(h) => host_frame_bytes(seq, h, counter.map(|c| (&key, c))),
        Msg::Appliance(a) => appliance_frame_bytes(seq, a),
    }
}

fn case_json(name: &str, seq: u32, counter: Option<u64>, m: &Msg) -> serde_json::Value {
    let (direction, message) = match m {
        Msg::Host(h) => ("host", serde_json::to_value(h).unwrap()),
        Msg::Appliance(a) => ("appliance", serde_json::to_value(a).unwrap()),
    };
    serde_json::json!({
        "name": name,
        "direction": direction,
        "seq": seq,
        "auth_counter": counter,
        "message": message,
        "frame_hex": to_hex(&encode_case(seq, counter, m)),
    })
}

/// The vector file is what this build encodes; `KERF_BLESS=1` rewrites it after a deliberate change.
#[test]
fn golden_vectors_match_the_files() {
    let cases = vector_cases();
    let expected: Vec<String> = cases
        .iter()
        .map(|c| case_json(c.name, c.seq, c.counter, &c.message).to_string())
        .collect();
    if std::env::var_os("KERF_BLESS").is_some() {
        std::fs::write(vectors_path(), expected.join("\n") + "\n").unwrap();
    }
    let file = std::fs::read_to_string(vectors_path()).expect("tests/vectors/kerf_link_v2.jsonl");
    let lines: Vec<&str> = file.lines().collect();
    assert_eq!(lines.len(), expected.len(), "vector count");
    for (line, want) in lines.iter().zip(&expected) {
        let got: serde_json::Value = serde_json::from_str(line).unwrap();
        let want: serde_json::Value = serde_json::from_str(want).unwrap();
        assert_eq!(got, want, "vector {}", want["name"]);
    }
}

/// Each vector's frame decodes to the message given beside it, and re-encodes to the same bytes.
#[test]
fn golden_vectors_decode_and_reencode_identically() {
    let file = std::fs::read_to_string(vectors_path()).unwrap();
    for line in file.lines() {
        let v: serde_json::Value = serde_json::from_str(line).unwrap();
        let name = v["name"].as_str().unwrap();
        let frame = hex(v["frame_hex"].as_str().unwrap());
        let body = single_body(&frame);
        let seq = v["seq"].as_u64().unwrap() as u32;
        if v["direction"] == "host" {
            let decoded: HostFrame = decode_body(&body).unwrap();
            let expected: HostMessage = serde_json::from_value(v["message"].clone()).unwrap();
            assert_eq!(decoded.message, expected, "{name}");
            assert_eq!(decoded.seq, seq);
            assert_eq!(
                decoded.auth.map(|a| a.counter),
                v["auth_counter"].as_u64(),
                "{name}"
            );
            let k = key();
            let again = host_frame_bytes(
                decoded.seq,
                &decoded.message,
                decoded.auth.map(|a| (&k, a.counter)),
            );
            assert_eq!(again, frame, "{name}: re-encoding");
            let mut guard = ReplayGuard::default();
            assert_eq!(
                authenticate(&key(), &mut guard, &body, &decoded),
                Ok(()),
                "{name}"
            );
        } else {
            let decoded: ApplianceFrame = decode_body(&body).unwrap();
            let expected: ApplianceMessage = serde_json::from_value(v["message"].clone()).unwrap();
            assert_eq!(decoded.message, expected, "{name}");
            assert_eq!(
                appliance_frame_bytes(decoded.seq, &decoded.message),
                frame,
                "{name}: re-encoding"
            );
        }
    }
}

/// Flipping any single bit of any vector's frame, or cutting it short anywhere, never yields a frame.
#[test]
fn every_single_bit_flip_and_truncation_is_detected() {
    for Case {
        name,
        seq,
        counter,
        message,
    } in vector_cases()
    {
        let frame = encode_case(seq, counter, &message);
        for byte in 0..frame.len() {
            for bit in 0..8 {
                let mut bad = frame.clone();
                bad[byte] ^= 1 << bit;
                bad.push(0); // a flipped delimiter must not merge into a later frame either
                let accepted = read_frames(&bad).into_iter().filter(|r| r.is_ok()).count();
                assert_eq!(
                    accepted, 0,
                    "{name}: flip of byte {byte} bit {bit} accepted"
                );
            }
        }
        for len in 0..frame.len() - 1 {
            let mut cut = frame[..len].to_vec();
            cut.push(0);
            let accepted = read_frames(&cut).into_iter().filter(|r| r.is_ok()).count();
            assert_eq!(accepted, 0, "{name}: truncation to {len} accepted");
        }
    }
}

// ---------- framing behaviour ----------

#[test]
fn oversized_frame_is_refused_before_decoding_and_the_reader_resynchronizes() {
    let mut stream = vec![0x55u8; MAX_FRAME_LEN + 10];
    stream.push(0);
    stream.extend(host_frame_bytes(1, &HostMessage::Hold, None));
    let frames = read_frames(&stream);
    assert_eq!(frames.len(), 2);
    assert_eq!(frames[0], Err(FrameError::TooLong));
    let hold: HostFrame = decode_body(frames[1].as_ref().unwrap()).unwrap();
    assert_eq!(hold.message, HostMessage::Hold);
}

#[test]
fn line_noise_between_frames_is_skipped() {
    let mut stream = vec![0, 0, 0x13, 0x37, 0];
    stream.extend(host_frame_bytes(3, &HostMessage::GetStatus, None));
    stream.extend([0, 0]);
    stream.extend(host_frame_bytes(4, &HostMessage::Abort, None));
    let frames = read_frames(&stream);
    let ok: Vec<HostFrame> = frames
        .iter()
        .filter_map(|f| f.as_ref().ok())
        .map(|b| decode_body(b).unwrap())
        .collect();
    assert_eq!(ok.iter().map(|f| f.seq).collect::<Vec<_>>(), [3, 4]);
    assert_eq!(
        frames.iter().filter(|f| f.is_err()).count(),
        1,
        "the noise is one refused frame"
    );
}

#[test]
fn trailing_bytes_after_a_message_are_malformed() {
    let body = [0x01, 0x07, 0x00, 0x99];
    assert_eq!(decode_body::<HostFrame>(&body), Err(FrameError::Malformed));
    assert_eq!(
        decode_body::<HostFrame>(&body[..3]).map(|f| f.message),
        Ok(HostMessage::Hold)
    );
}

#[test]
fn the_largest_chunk_fits_the_maximum_frame() {
    let chunk = ToolpathChunk {
        plan_id: u32::MAX,
        first_index: u32::MAX,
        point_count: u16::MAX,
        data: heapless::Vec::from_slice(&[0xff; CHUNK_DATA_MAX]).unwrap(),
    };
    let bytes = host_frame_bytes(
        u32::MAX,
        &HostMessage::Chunk(chunk.clone()),
        Some((&key(), u64::MAX)),
    );
    assert!(bytes.len() <= MAX_FRAME_LEN + 1);
    let decoded: HostFrame = decode_body(&single_body(&bytes)).unwrap();
    assert_eq!(decoded.message, HostMessage::Chunk(chunk));
}

// ---------- handshake ----------

#[test]
fn handshake_prefix_reads_version_and_schema_of_any_peer() {
    let hello = HostMessage::Hello(Hello {
        protocol_version: 9,
        schema_hash: [7; 8],
        host: identity("a", "b", "c"),
    });
    let body = single_body(&host_frame_bytes(1, &hello, None));
    assert_eq!(peek_handshake(&body), Some((9, [7; 8])));
    let body = single_body(&host_frame_bytes(1, &HostMessage::Hold, None));
    assert_eq!(peek_handshake(&body), None, "not a handshake");
    assert_ne!(SCHEMA_HASH, [0; 8]);
}

// ---------- authentication ----------

fn signed_body(seq: u32, m: &HostMessage, key: &LinkKey, counter: u64) -> Vec<u8> {
    single_body(&host_frame_bytes(seq, m, Some((key, counter))))
}

fn check(guard: &mut ReplayGuard, body: &[u8]) -> Result<(), ErrorCode> {
    let frame: HostFrame = decode_body(body).unwrap();
    authenticate(&key(), guard, body, &frame)
}

#[test]
fn auth_accepts_increasing_counters_and_rejects_replay_and_stale() {
    let mut guard = ReplayGuard::new(100);
    let arm = HostMessage::Arm { plan_id: 1 };
    let first = signed_body(1, &arm, &key(), 101);
    assert_eq!(check(&mut guard, &first), Ok(()));
    assert_eq!(
        check(&mut guard, &first),
        Err(ErrorCode::AuthReplay),
        "replayed"
    );
    assert_eq!(
        check(&mut guard, &signed_body(2, &arm, &key(), 50)),
        Err(ErrorCode::AuthReplay),
        "stale"
    );
    assert_eq!(
        check(&mut guard, &signed_body(3, &arm, &key(), 102)),
        Ok(())
    );
    assert_eq!(guard.last_accepted(), 102);
}

#[test]
fn auth_rejects_missing_forged_wrong_key_and_modified_frames() {
    let mut guard = ReplayGuard::default();
    for m in [
        HostMessage::Commit(PlanRef {
            plan_id: 1,
            digest: [1; 32],
        }),
        HostMessage::Arm { plan_id: 1 },
        HostMessage::Start { plan_id: 1 },
        HostMessage::Resume,
        HostMessage::Reset,
        HostMessage::Abort,
        HostMessage::PlanHeader(PlanHeader {
            plan_id: 1,
            point_count: 1,
            parameters: support::sample_parameters(),
            digest: [2; 32],
        }),
    ] {
        assert!(m.requires_auth());
        let unsigned = single_body(&host_frame_bytes(1, &m, None));
        assert_eq!(
            check(&mut guard, &unsigned),
            Err(ErrorCode::AuthMissing),
            "{m:?} unsigned"
        );
        let wrong_key = LinkKey::from_bytes([0x42; 32]);
        assert_eq!(
            check(&mut guard, &signed_body(1, &m, &wrong_key, 10)),
            Err(ErrorCode::AuthInvalid),
            "{m:?} wrong key"
        );
        let mut forged = signed_body(1, &m, &key(), 10);
        let last = forged.len() - 1;
        forged[last] ^= 1;
        assert_eq!(
            check(&mut guard, &forged),
            Err(ErrorCode::AuthInvalid),
            "{m:?} forged tag"
        );
        // Modified in flight with a recomputed CRC: the seq byte changes, the tag no longer verifies.
        let mut modified = signed_body(1, &m, &key(), 10);
        modified[0] = 2;
        assert_eq!(
            check(&mut guard, &modified),
            Err(ErrorCode::AuthInvalid),
            "{m:?} modified"
        );
        // A higher counter from a forger does not advance the guard.
        assert_eq!(guard.last_accepted(), 0);
    }
    for m in [
        HostMessage::Hold,
        HostMessage::Heartbeat { host_time_ms: 1 },
        HostMessage::GetStatus,
    ] {
        assert!(!m.requires_auth(), "{m:?} must never need a key");
        assert_eq!(
            check(&mut guard, &single_body(&host_frame_bytes(1, &m, None))),
            Ok(())
        );
    }
}

#[test]
fn link_key_never_appears_in_debug_output_and_bad_key_text_is_refused() {
    let k = key();
    let shown = format!("{k:?}");
    assert!(
        !shown.contains("0102") && !shown.contains("[0, 1"),
        "{shown}"
    );
    assert_eq!(
        LinkKey::from_hex("abcd").unwrap_err(),
        KeyError::BadLength { found: 4 }
    );
    let mut bad = TEST_KEY_HEX.to_owned();
    bad.replace_range(10..11, "g");
    assert_eq!(
        LinkKey::from_hex(&bad).unwrap_err(),
        KeyError::NotHex { position: 10 }
    );
    assert!(LinkKey::from_hex(&format!("  {TEST_KEY_HEX}\n")).is_ok());
}

// ---------- bounded fuzz smoke ----------

proptest! {
    #![proptest_config(ProptestConfig::with_cases(512))]

    /// Random bytes never panic the reader or the decoders, and never exceed the frame bound.
    #[test]
    fn random_streams_never_panic(stream in prop::collection::vec(any::<u8>(), 0..4096)) {
        let mut reader = FrameReader::<MAX_FRAME_LEN>::new();
        for b in stream {
            if let Some(Ok(body)) = reader.push(b) {
                prop_assert!(body.len() <= MAX_FRAME_LEN);
                let _ = decode_body::<HostFrame>(body);
                let _ = decode_body::<ApplianceFrame>(body);
                let _ = peek_handshake(body);
            }
        }
    }

    /// Random bodies sealed with a valid CRC still decode or fail cleanly.
    #[test]
    fn random_bodies_decode_or_fail_cleanly(body in prop::collection::vec(any::<u8>(), 0..1200)) {
        let _ = decode_body::<HostFrame>(&body);
        let _ = decode_body::<ApplianceFrame>(&body);
    }

    /// Heartbeats of any value and sequence survive the round trip.
    #[test]
    fn heartbeat_roundtrip(seq in any::<u32>(), t in any::<u64>()) {
        let m = HostMessage::Heartbeat { host_time_ms: t };
        let f: HostFrame = decode_body(&single_body(&host_frame_bytes(seq, &m, None))).unwrap();
        prop_assert_eq!(f, HostFrame { seq, message: m, auth: None });
    }
}
