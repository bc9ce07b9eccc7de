//! The controller's UDP runner in real time, against a client that answers every message at once.

use std::net::UdpSocket;
use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use kerf_protocol::fri::{
    COMMAND_MESSAGE_ID, CommandMessage, ConnectionQuality, FriVersion, MAX_DATAGRAM_LEN,
    MessageCommandData, MessageHeader, MonitoringMessage, decode, encode,
};
use kerf_sim::robot::controller::ControllerParams;
use kerf_sim::robot::udp::{Faults, run};
use nalgebra::Isometry3;

const PERIOD_MS: u32 = 10;

/// Answers each monitoring message with its own measured joints until `stop` is set.
fn answer_every_message(client: &UdpSocket, stop: &AtomicBool) {
    client
        .set_read_timeout(Some(Duration::from_millis(50)))
        .unwrap();
    let mut buf = [0u8; MAX_DATAGRAM_LEN];
    let mut seq = 0;
    while !stop.load(Ordering::Relaxed) {
        let Ok((n, from)) = client.recv_from(&mut buf) else {
            continue;
        };
        let m: MonitoringMessage = decode(FriVersion::V2, &buf[..n]).unwrap();
        seq += 1;
        let command = CommandMessage {
            header: MessageHeader {
                message_identifier: COMMAND_MESSAGE_ID,
                sequence_counter: seq,
                reflected_sequence_counter: m.header.sequence_counter,
            },
            command_data: Some(MessageCommandData {
                joint_position: m.monitor_data.unwrap().measured_joint_position,
                ..Default::default()
            }),
            end_of_message_data: None,
        };
        let n = encode(FriVersion::V2, &command, &mut buf).unwrap();
        client.send_to(&buf[..n], from).unwrap();
    }
}

/// Regression: the runner waited for the next tick with the socket's receive timeout, which
/// Linux counts in scheduler ticks; it woke up to several milliseconds late, and the next message
/// then went out at once, back to back with the late one, whose reply could not have come yet.
/// The missed replies dropped the quality below GOOD a few times a second with nothing wrong at
/// the client, and ended commanding mid-cut (the appliance latched `RobotLinkLost`).
#[test]
fn regression_a_late_wake_never_sends_two_monitoring_messages_back_to_back() {
    let controller = UdpSocket::bind("127.0.0.1:0").unwrap();
    let client = UdpSocket::bind("127.0.0.1:0").unwrap();
    let client_address = client.local_addr().unwrap();
    let stop = AtomicBool::new(false);
    let log = std::thread::scope(|s| {
        s.spawn(|| answer_every_message(&client, &stop));
        let log = run(
            ControllerParams {
                send_period_ms: PERIOD_MS,
                ..Default::default()
            },
            &controller,
            client_address,
            &Mutex::new(Faults::default()),
            Isometry3::identity(),
            &AtomicBool::new(false),
            Some(Duration::from_millis(1500)),
        )
        .unwrap();
        stop.store(true, Ordering::Relaxed);
        log
    });
    assert!(log.len() > 100, "{} periods", log.len());
    let shortest = log
        .windows(2)
        .map(|w| w[1].time_ms - w[0].time_ms)
        .min()
        .unwrap();
    assert!(
        shortest >= u64::from(PERIOD_MS),
        "two messages {shortest} ms apart"
    );
    // After the first quality window, a client that answers at once keeps the quality at GOOD
    // or better (a few late wake-ups of the client's own thread on a loaded machine allowed).
    let settled = &log[30..];
    let good = settled
        .iter()
        .filter(|r| {
            matches!(
                r.quality,
                ConnectionQuality::Good | ConnectionQuality::Excellent
            )
        })
        .count();
    assert!(
        good * 100 >= settled.len() * 95,
        "GOOD or better in {good} of {} periods",
        settled.len()
    );
}
