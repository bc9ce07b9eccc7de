//! Golden-vector conformance of the FRI codec against datagrams captured from KUKA's FRI Client SDK
//! (`shared/data/fri/`), plus the negative cases: each malformed datagram is its own error.

use kerf_protocol::fri::{
    self, COMMAND_MESSAGE_ID, CommandMessage, FriError, FriVersion, JointValues, MAX_DATAGRAM_LEN,
    MONITORING_MESSAGE_ID, MonitoringMessage, SessionState,
};
use std::path::PathBuf;

struct Datagram {
    cycle: u64,
    from_controller: bool,
    state: String,
    bytes: Vec<u8>,
}

fn shared_dir() -> PathBuf {
    std::env::var_os("KERF_SHARED_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../shared"))
}

fn hex(s: &str) -> Vec<u8> {
    (0..s.len())
        .step_by(2)
        .map(|i| u8::from_str_radix(&s[i..i + 2], 16).expect("hex"))
        .collect()
}

fn capture(name: &str) -> Vec<Datagram> {
    let path = shared_dir().join("data/fri").join(name);
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| {
        panic!(
            "cannot read FRI capture {}: {e}; set KERF_SHARED_DIR to the shared/ folder",
            path.display()
        )
    });
    text.lines()
        .map(|line| {
            let v: serde_json::Value = serde_json::from_str(line).expect("capture line is JSON");
            Datagram {
                cycle: v["cycle"].as_u64().expect("cycle"),
                from_controller: v["dir"] == "ctrl->client",
                state: v["state"].as_str().expect("state").to_owned(),
                bytes: hex(v["hex"].as_str().expect("hex")),
            }
        })
        .collect()
}

fn state_name(s: SessionState) -> &'static str {
    match s {
        SessionState::Idle => "IDLE",
        SessionState::MonitoringWait => "MONITORING_WAIT",
        SessionState::MonitoringReady => "MONITORING_READY",
        SessionState::CommandingWait => "COMMANDING_WAIT",
        SessionState::CommandingActive => "COMMANDING_ACTIVE",
    }
}

/// Every datagram decodes, re-encodes to the identical bytes, carries the right identifier; every
/// client reply reflects the controller's counter; the session states read back as listed.
fn check_capture(name: &str, version: FriVersion, expected_count: usize) {
    let datagrams = capture(name);
    assert_eq!(datagrams.len(), expected_count, "{name}: datagram count");
    let mut last_controller_seq = None;
    let mut states_seen = Vec::new();
    let mut buf = [0u8; MAX_DATAGRAM_LEN];
    for d in &datagrams {
        let ctx = format!("{name} cycle {} ({})", d.cycle, d.state);
        if d.from_controller {
            let m: MonitoringMessage =
                fri::decode(version, &d.bytes).unwrap_or_else(|e| panic!("{ctx}: {e}"));
            assert_eq!(m.header.message_identifier, MONITORING_MESSAGE_ID);
            let state = m.connection_info.expect("connection info").session_state;
            assert_eq!(state_name(state), d.state, "{ctx}: session state");
            if states_seen.last() != Some(&state) {
                states_seen.push(state);
            }
            let n = fri::encode(version, &m, &mut buf).unwrap();
            assert_eq!(&buf[..n], &d.bytes[..], "{ctx}: re-encoding differs");
            last_controller_seq = Some(m.header.sequence_counter);
        } else {
            let m: CommandMessage =
                fri::decode(version, &d.bytes).unwrap_or_else(|e| panic!("{ctx}: {e}"));
            assert_eq!(m.header.message_identifier, COMMAND_MESSAGE_ID);
            assert_eq!(
                Some(m.header.reflected_sequence_counter),
                last_controller_seq,
                "{ctx}: reply must reflect the controller's sequence counter"
            );
            let n = fri::encode(version, &m, &mut buf).unwrap();
            assert_eq!(&buf[..n], &d.bytes[..], "{ctx}: re-encoding differs");
        }
    }
    use SessionState::*;
    assert_eq!(
        states_seen,
        [
            MonitoringWait,
            MonitoringReady,
            CommandingWait,
            CommandingActive,
            MonitoringReady,
            Idle
        ],
        "{name}: session sequence"
    );
}

#[test]
fn fri115_capture_decodes_and_reencodes_identically() {
    check_capture("fri115_capture.jsonl", FriVersion::V1, 725);
}

#[test]
fn fri27_capture_decodes_and_reencodes_identically() {
    check_capture("fri27_capture.jsonl", FriVersion::V2, 925);
}

#[test]
fn fri_commanding_replies_carry_all_seven_joints_near_the_ipo_start() {
    for (name, version) in [
        ("fri115_capture.jsonl", FriVersion::V1),
        ("fri27_capture.jsonl", FriVersion::V2),
    ] {
        for d in capture(name)
            .iter()
            .filter(|d| !d.from_controller && d.state.starts_with("COMMANDING"))
        {
            let m: CommandMessage = fri::decode(version, &d.bytes).unwrap();
            let q = m
                .command_data
                .and_then(|c| c.joint_position)
                .expect("joint position")
                .value;
            assert_eq!(q.len(), 7);
            // The SDK's sine overlay moves A4 by at most 0.04 rad around the ipo start pose.
            let start = [0.0, 0.5, 0.0, -1.2, 0.0, 0.6, 0.0];
            for (j, (a, b)) in q.iter().zip(start).enumerate() {
                let tol = if j == 3 { 0.0401 } else { 1e-12 };
                assert!(
                    (a - b).abs() <= tol,
                    "{name} cycle {}: joint {j} = {a}",
                    d.cycle
                );
            }
        }
    }
}

fn first(name: &str, from_controller: bool) -> Vec<u8> {
    capture(name)
        .into_iter()
        .find(|d| d.from_controller == from_controller)
        .unwrap()
        .bytes
}

#[test]
fn fri_wrong_message_identifier_is_rejected() {
    let monitoring = first("fri115_capture.jsonl", true);
    assert_eq!(
        fri::decode::<CommandMessage>(FriVersion::V1, &monitoring),
        Err(FriError::WrongMessageId {
            expected: COMMAND_MESSAGE_ID,
            found: MONITORING_MESSAGE_ID
        })
    );
    let command = first("fri27_capture.jsonl", false);
    assert_eq!(
        fri::decode::<MonitoringMessage>(FriVersion::V2, &command),
        Err(FriError::WrongMessageId {
            expected: MONITORING_MESSAGE_ID,
            found: COMMAND_MESSAGE_ID
        })
    );
}

#[test]
fn fri_truncated_datagram_is_rejected() {
    // 2.x: every truncation is caught by the length prefix or the trailer.
    let v2 = first("fri27_capture.jsonl", true);
    for len in 0..v2.len() {
        let err = fri::decode::<MonitoringMessage>(FriVersion::V2, &v2[..len]).unwrap_err();
        assert!(
            matches!(err, FriError::Truncated | FriError::LengthMismatch { .. }),
            "2.x truncated to {len}: {err:?}"
        );
    }
    // 1.x has no length: a cut inside a field is Truncated (a cut between top-level fields can only
    // be seen as missing content, which the appliance checks semantically).
    let v1 = first("fri115_capture.jsonl", true);
    assert_eq!(
        fri::decode::<MonitoringMessage>(FriVersion::V1, &v1[..v1.len() - 3]),
        Err(FriError::Truncated)
    );
    assert_eq!(
        fri::decode::<MonitoringMessage>(FriVersion::V1, &v1[..5]),
        Err(FriError::Truncated)
    );
    assert_eq!(
        fri::decode::<MonitoringMessage>(FriVersion::V1, &[]),
        Err(FriError::MissingField { field: "header" })
    );
}

#[test]
fn fri_corrupt_v2_crc_is_rejected() {
    let good = first("fri27_capture.jsonl", true);
    let body_len = good.len() - 8;
    // Any flipped bit in the protobuf or the trailer is a CRC mismatch.
    for byte in 4..good.len() {
        for bit in 0..8 {
            let mut bad = good.clone();
            bad[byte] ^= 1 << bit;
            let err = fri::decode::<MonitoringMessage>(FriVersion::V2, &bad).unwrap_err();
            assert!(
                matches!(err, FriError::CrcMismatch { .. }),
                "byte {byte} bit {bit}: {err:?}"
            );
        }
    }
    assert_eq!(body_len + 8, good.len());
}

/// A 1.x command datagram, built byte by byte, whose jointPosition carries `joints` values.
fn command_with_joints(joints: usize) -> Vec<u8> {
    let header = [0x08, 0x81, 0x80, 0x0d, 0x10, 0x01, 0x18, 0x01];
    let mut values = Vec::new();
    for _ in 0..joints {
        values.push(0x09);
        values.extend_from_slice(&0.25f64.to_le_bytes());
    }
    let mut command_data = vec![0x0a, values.len() as u8];
    command_data.extend_from_slice(&values);
    let mut datagram = vec![0x0a, header.len() as u8];
    datagram.extend_from_slice(&header);
    datagram.extend_from_slice(&[0x12, command_data.len() as u8]);
    datagram.extend_from_slice(&command_data);
    datagram
}

#[test]
fn fri_oversized_repeated_field_is_rejected() {
    let seven: CommandMessage = fri::decode(FriVersion::V1, &command_with_joints(7)).unwrap();
    assert_eq!(
        seven
            .command_data
            .unwrap()
            .joint_position
            .unwrap()
            .value
            .as_slice(),
        &[0.25; 7]
    );
    assert_eq!(
        fri::decode::<CommandMessage>(FriVersion::V1, &command_with_joints(8)),
        Err(FriError::TooManyElements {
            field: "JointValues.value",
            max: 7
        })
    );
    assert!(JointValues::from_slice(&[0.0; 8]).is_err());
}

#[test]
fn fri_oversized_datagram_is_rejected() {
    let big = vec![0u8; MAX_DATAGRAM_LEN + 1];
    assert_eq!(
        fri::decode::<MonitoringMessage>(FriVersion::V1, &big),
        Err(FriError::DatagramTooLong {
            len: MAX_DATAGRAM_LEN + 1
        })
    );
}

/// A length-delimited protobuf field, written byte by byte (lengths below 16,384).
fn delimited(key: u8, body: &[u8]) -> Vec<u8> {
    let n = body.len();
    let mut out = if n < 128 {
        vec![key, n as u8]
    } else {
        vec![key, 0x80 | (n & 0x7f) as u8, (n >> 7) as u8]
    };
    out.extend_from_slice(body);
    out
}

/// Unpacked doubles of field 1 or 2 (key 0x09 or 0x11), as KUKA's SDK writes them.
fn doubles(key: u8, values: &[f64]) -> Vec<u8> {
    values
        .iter()
        .flat_map(|v| std::iter::once(key).chain(v.to_le_bytes()))
        .collect()
}

/// A monitoring message's protobuf with only what FRI 2.7 added to the monitoring data, built byte
/// by byte: externalForce (6), measuredCartesianPose (9), measuredRedundancyInformation (10).
fn monitoring_with_2x_additions(pose_elements: usize) -> Vec<u8> {
    let header = [0x08, 0xc2, 0xa2, 0x91, 0x01, 0x10, 0x07, 0x18, 0x06];
    let force = doubles(0x09, &[1.0, 2.0, 3.0, 0.1, 0.2, 0.3]);
    let pose_values = [0.6, 0.0, 0.4, 0.0, 0.0, 1.0, 0.0, 0.5];
    let mut pose = delimited(0x0a, b"flange");
    pose.extend(doubles(0x11, &pose_values[..pose_elements]));
    let mut redundancy = vec![0x08, 0x00];
    redundancy.extend(doubles(0x11, &[0.25]));
    let mut data = delimited(0x32, &force);
    data.extend(delimited(0x4a, &pose));
    data.extend(delimited(0x52, &redundancy));
    let mut message = delimited(0x0a, &header);
    message.extend(delimited(0x1a, &data));
    message
}

/// The 2.x framing around a protobuf: length prefix and CRC-32.
fn framed_v2(body: &[u8]) -> Vec<u8> {
    let mut out = (body.len() as u32).to_le_bytes().to_vec();
    out.extend_from_slice(body);
    out.extend_from_slice(
        &crc::Crc::<u32>::new(&crc::CRC_32_ISO_HDLC)
            .checksum(body)
            .to_le_bytes(),
    );
    out
}

#[test]
fn fri_2x_monitoring_additions_decode_and_reencode_identically() {
    let datagram = framed_v2(&monitoring_with_2x_additions(7));
    let m: MonitoringMessage = fri::decode(FriVersion::V2, &datagram).unwrap();
    let data = m.monitor_data.as_ref().unwrap();
    assert_eq!(
        data.external_force.as_ref().unwrap().element.as_slice(),
        &[1.0, 2.0, 3.0, 0.1, 0.2, 0.3]
    );
    let pose = data.measured_cartesian_pose.as_ref().unwrap();
    assert_eq!(pose.name.as_str(), "flange");
    assert_eq!(
        pose.elements.as_slice(),
        &[0.6, 0.0, 0.4, 0.0, 0.0, 1.0, 0.0]
    );
    let redundancy = data.measured_redundancy_information.unwrap();
    assert_eq!(redundancy.strategy, fri::RedundancyStrategy::E1);
    assert_eq!(redundancy.value, 0.25);
    let mut out = [0u8; MAX_DATAGRAM_LEN];
    let n = fri::encode(FriVersion::V2, &m, &mut out).unwrap();
    assert_eq!(&out[..n], &datagram[..]);
}

#[test]
fn fri_2x_fields_in_a_1x_datagram_and_an_8_element_pose_are_rejected() {
    assert_eq!(
        fri::decode::<MonitoringMessage>(FriVersion::V1, &monitoring_with_2x_additions(7)),
        Err(FriError::NotInVersion {
            field: "externalForce",
            version: FriVersion::V1
        })
    );
    assert_eq!(
        fri::decode::<MonitoringMessage>(
            FriVersion::V2,
            &framed_v2(&monitoring_with_2x_additions(8))
        ),
        Err(FriError::TooManyElements {
            field: "measuredCartesianPose",
            max: 7
        })
    );
}
