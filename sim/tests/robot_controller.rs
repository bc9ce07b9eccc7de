//! The simulated Sunrise controller against the FRI specification and KUKA's own SDK captures.

use kerf_protocol::fri::{
    COMMAND_MESSAGE_ID, CommandMessage, ConnectionQuality, FriVersion, JointValues,
    MessageCommandData, MessageHeader, MonitoringMessage, SafetyState, SessionState, decode,
    encode,
};
use kerf_sim::robot::controller::{Controller, ControllerParams, Snapshot, Violation};

/// (direction, datagram) of every line of a capture.
fn capture(name: &str) -> Vec<(String, Vec<u8>)> {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../shared/data/fri")
        .join(name);
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    text.lines()
        .map(|line| {
            let field = |key: &str| {
                let start = line.find(&format!("\"{key}\": \"")).unwrap() + key.len() + 5;
                line[start..].split('"').next().unwrap().to_string()
            };
            let hex = field("hex");
            let bytes = (0..hex.len() / 2)
                .map(|k| u8::from_str_radix(&hex[2 * k..2 * k + 2], 16).unwrap())
                .collect();
            (field("dir"), bytes)
        })
        .collect()
}

fn seven(j: &Option<JointValues>) -> [f64; 7] {
    let mut q = [0.0; 7];
    q.copy_from_slice(&j.as_ref().unwrap().value);
    q
}

/// The controller's snapshot that a captured monitoring message reports.
fn snapshot_of(m: &MonitoringMessage) -> Snapshot {
    let info = m.robot_info.as_ref().unwrap();
    let data = m.monitor_data.as_ref().unwrap();
    let conn = m.connection_info.unwrap();
    let ipo = m.ipo_data.as_ref();
    Snapshot {
        header: m.header,
        session: conn.session_state,
        quality: conn.quality,
        send_period_ms: conn.send_period.unwrap(),
        receive_multiplier: conn.receive_multiplier.unwrap(),
        safety: info.safety_state.unwrap(),
        drives_on: info
            .drive_state
            .iter()
            .all(|d| *d == kerf_protocol::fri::DriveState::Active),
        operation_mode: info.operation_mode.unwrap(),
        measured: seven(&data.measured_joint_position),
        commanded: data
            .commanded_joint_position
            .as_ref()
            .map_or([0.0; 7], |_| seven(&data.commanded_joint_position)),
        torques: [
            seven(&data.measured_torque),
            seven(&data.commanded_torque),
            seven(&data.external_torque),
        ],
        external_force: [0.0; 6],
        ipo: ipo.map_or(seven(&data.measured_joint_position), |i| {
            seven(&i.joint_position)
        }),
        tracking_performance: ipo.map_or(1.0, |i| i.tracking_performance.unwrap()),
        timestamp: data.timestamp.unwrap(),
    }
}

/// Takes the fields FRI 2.7 added out of a simulated monitoring message, checking that the
/// simulator sent each of them.
fn without_2x_additions(m: &mut MonitoringMessage) {
    let data = m.monitor_data.as_mut().unwrap();
    assert!(data.external_force.take().is_some());
    assert!(data.measured_cartesian_pose.take().is_some());
    assert!(data.measured_redundancy_information.take().is_some());
    if let Some(ipo) = m.ipo_data.as_mut() {
        assert!(ipo.cartesian_pose.take().is_some());
        assert!(ipo.redundancy_information.take().is_some());
    }
}

#[test]
fn the_simulators_monitoring_messages_match_the_captured_format_byte_for_byte() {
    for (name, version) in [
        ("fri115_capture.jsonl", FriVersion::V1),
        ("fri27_capture.jsonl", FriVersion::V2),
    ] {
        let mut checked = 0;
        for (dir, bytes) in capture(name) {
            if dir != "ctrl->client" {
                continue;
            }
            let captured: MonitoringMessage = decode(version, &bytes).unwrap();
            let mut ours = snapshot_of(&captured).message(version);
            if version == FriVersion::V2 {
                // The captures' test controller leaves out what 2.7 added; a Sunrise controller
                // sends it, and so does the simulator.
                without_2x_additions(&mut ours);
            }
            let mut out = [0u8; 1500];
            let n = encode(version, &ours, &mut out).unwrap();
            assert_eq!(
                &out[..n],
                &bytes[..],
                "{name}: monitoring message {} differs",
                captured.header.sequence_counter
            );
            checked += 1;
        }
        assert!(checked > 300, "{name}: {checked} messages");
    }
}

#[test]
fn the_controller_accepts_the_commands_of_kukas_client_sdk() {
    for (name, version) in [
        ("fri115_capture.jsonl", FriVersion::V1),
        ("fri27_capture.jsonl", FriVersion::V2),
    ] {
        let mut c = Controller::new(ControllerParams {
            version,
            ..Default::default()
        });
        let mut commands = 0;
        for (dir, bytes) in capture(name) {
            if dir == "client->ctrl" {
                let m: CommandMessage = decode(version, &bytes).unwrap();
                assert_eq!(m.header.message_identifier, COMMAND_MESSAGE_ID);
                // The SDK's sine overlay stays inside every limit: no safety stop.
                assert_eq!(c.command(&m), Ok(()), "{name}");
                commands += 1;
            }
        }
        assert!(commands > 300 && c.safety() == SafetyState::NormalOperation);
    }
}

/// A client that answers every message in time with the ipo position plus `offset`, as KUKA's
/// overlay examples do (nothing in IDLE).
fn answer(
    c: &mut Controller,
    m: &MonitoringMessage,
    seq: &mut u32,
    offset: [f64; 7],
) -> Result<(), Violation> {
    if m.connection_info.unwrap().session_state == SessionState::Idle {
        return Ok(());
    }
    *seq += 1;
    let mut q = seven(&m.ipo_data.as_ref().unwrap().joint_position);
    for k in 0..7 {
        q[k] += offset[k];
    }
    let commanding = matches!(
        m.connection_info.unwrap().session_state,
        SessionState::CommandingWait | SessionState::CommandingActive
    );
    let command = CommandMessage {
        header: MessageHeader {
            message_identifier: COMMAND_MESSAGE_ID,
            sequence_counter: *seq,
            reflected_sequence_counter: m.header.sequence_counter,
        },
        command_data: commanding.then(|| MessageCommandData {
            joint_position: Some(JointValues::from_slice(&q).unwrap()),
            ..Default::default()
        }),
        end_of_message_data: None,
    };
    c.command(&command)
}

/// A controller that a good client brought to COMMANDING_ACTIVE over 100 periods (500 ms), and
/// the client's sequence counter.
fn commanding() -> (Controller, u32) {
    let mut c = Controller::new(ControllerParams::default());
    let mut seq = 0;
    for period in 0..100u64 {
        let m = c.monitoring(period * 5);
        answer(&mut c, &m, &mut seq, [0.0; 7]).unwrap();
    }
    assert_eq!(c.session(), SessionState::CommandingActive);
    (c, seq)
}

#[test]
fn the_session_goes_from_monitoring_to_commanding_with_a_good_client() {
    let mut c = Controller::new(ControllerParams::default());
    let (mut seq, mut seen) = (0, Vec::new());
    for period in 0..100u64 {
        let m = c.monitoring(period * 5);
        seen.push((
            m.connection_info.unwrap().session_state,
            m.connection_info.unwrap().quality,
        ));
        answer(&mut c, &m, &mut seq, [0.0; 7]).unwrap();
    }
    let first = |s: SessionState| seen.iter().position(|(x, _)| *x == s).unwrap();
    // IDLE first, as a controller's session opens.
    assert_eq!(first(SessionState::MonitoringWait), 5);
    assert!(seen[..5].iter().all(|(s, _)| *s == SessionState::Idle));
    assert_eq!(
        seen[5],
        (SessionState::MonitoringWait, ConnectionQuality::Poor)
    );
    assert!(first(SessionState::MonitoringWait) < first(SessionState::MonitoringReady));
    assert!(first(SessionState::MonitoringReady) < first(SessionState::CommandingWait));
    assert!(first(SessionState::CommandingWait) < first(SessionState::CommandingActive));
    assert_eq!(c.session(), SessionState::CommandingActive);
    assert_eq!(c.quality(), ConnectionQuality::Excellent);
}

#[test]
fn losing_replies_degrades_the_quality_and_ends_commanding() {
    let (mut c, mut seq) = commanding();
    assert_eq!(c.session(), SessionState::CommandingActive);
    // Every second reply lost: 50 % in the window, below FAIR's 70 %.
    let mut qualities = Vec::new();
    for period in 100..160u64 {
        let m = c.monitoring(period * 5);
        qualities.push(m.connection_info.unwrap().quality);
        if !period.is_multiple_of(2) {
            answer(&mut c, &m, &mut seq, [0.0; 7]).unwrap();
        }
    }
    assert_eq!(c.quality(), ConnectionQuality::Poor);
    assert!(
        qualities.contains(&ConnectionQuality::Good),
        "passes through GOOD"
    );
    assert_eq!(
        c.session(),
        SessionState::MonitoringWait,
        "commanding ended on the way down"
    );
    // Late replies count as lost too: each answers its message only after the next went out.
    let mut c = Controller::new(ControllerParams::default());
    let mut previous = None;
    for period in 0..60u64 {
        let m = c.monitoring(period * 5);
        if let Some(p) = previous.replace(m) {
            let _ = answer(&mut c, &p, &mut seq, [0.0; 7]);
        }
    }
    assert_eq!(c.quality(), ConnectionQuality::Poor);
}

#[test]
fn a_command_beyond_the_velocity_limit_is_a_safety_stop_reported_in_the_next_message() {
    let (mut c, mut seq) = commanding();
    let m = c.monitoring(500);
    let before = c.measured();
    // A1 at 98 deg/s may move 0.49 deg in 5 ms; command 1 deg.
    let mut jump = [0.0; 7];
    jump[0] = 1f64.to_radians();
    let v = answer(&mut c, &m, &mut seq, jump).unwrap_err();
    assert!(
        matches!(v, Violation::VelocityLimit { joint: 0, .. }),
        "{v:?}"
    );
    let m = c.monitoring(505);
    let info = m.robot_info.as_ref().unwrap();
    assert_eq!(info.safety_state, Some(SafetyState::SafetyStopLevel1));
    assert_eq!(
        m.connection_info.unwrap().session_state,
        SessionState::MonitoringReady
    );
    assert_eq!(c.measured(), before, "the robot stopped where it was");
    // Out of the position limits: also a stop.
    let (mut c, mut seq) = commanding();
    let m = c.monitoring(500);
    let mut far = [0.0; 7];
    far[3] = -1.0; // A4 from -1.2 rad to -2.2 rad (-126 deg): beyond 120 deg
    assert_eq!(
        answer(&mut c, &m, &mut seq, far),
        Err(Violation::PositionLimit)
    );
}

#[test]
fn the_receive_multiplier_is_honoured() {
    let mut c = Controller::new(ControllerParams {
        receive_multiplier: 2,
        ..Default::default()
    });
    let mut seq = 0;
    let mut received = 0;
    for period in 0..200u64 {
        let m = c.monitoring(period * 5);
        // Answer only every second message received since the session opened, as the SDK does.
        if m.connection_info.unwrap().session_state != SessionState::Idle {
            received += 1;
            if received % 2 == 0 {
                answer(&mut c, &m, &mut seq, [0.0; 7]).unwrap();
            }
        }
    }
    assert_eq!(c.quality(), ConnectionQuality::Excellent);
    assert_eq!(c.session(), SessionState::CommandingActive);
}

#[test]
fn in_2x_the_controller_reports_the_flange_pose_and_redundancy_of_the_measured_joints() {
    // A2 at +90 degrees lays the straight arm along +x: the flange 926 mm out at the shoulder's
    // height (340 mm), turned 90 degrees about +y, then 0.3 rad about its own z by A3.
    let mut c = Controller::new(ControllerParams {
        start_joints: [0.0, std::f64::consts::FRAC_PI_2, 0.3, 0.0, 0.0, 0.0, 0.0],
        ..Default::default()
    });
    let m = (0..10u64).map(|k| c.monitoring(k * 5)).last().unwrap();
    let data = m.monitor_data.as_ref().unwrap();
    let pose = &data.measured_cartesian_pose.as_ref().unwrap().elements;
    let h = std::f64::consts::FRAC_1_SQRT_2;
    let (c, s) = (h * 0.15f64.cos(), h * 0.15f64.sin());
    for (got, want) in pose.iter().zip([0.926, 0.0, 0.340, c, s, c, s]) {
        assert!((got - want).abs() < 1e-9, "{pose:?}");
    }
    let redundancy = data.measured_redundancy_information.unwrap();
    assert_eq!(
        redundancy.strategy,
        kerf_protocol::fri::RedundancyStrategy::E1
    );
    assert_eq!(redundancy.value, 0.3);
    // The same message in 1.x would not be in its schema: encoding it there is refused.
    let mut out = [0u8; 1500];
    assert!(matches!(
        encode(FriVersion::V1, &m, &mut out),
        Err(kerf_protocol::fri::FriError::NotInVersion { .. })
    ));
}
