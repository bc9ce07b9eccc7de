//! The FRI client on UDP: the appliance's end of the session with the Sunrise controller.
//!
//! The controller sends a monitoring message every period; the client answers every
//! `receive_multiplier`-th one with a command that reflects its sequence counter and, in
//! COMMANDING_WAIT and COMMANDING_ACTIVE, carries seven joint positions: the core's command when
//! it has one, else the interpolator's position (the robot holds still). Framing (1.x or 2.x) must
//! match the controller's Sunrise version.

extern crate std;

use std::io;
use std::net::{SocketAddr, UdpSocket};
use std::time::Duration;

use kerf_protocol::fri::{
    COMMAND_MESSAGE_ID, CommandMessage, ConnectionQuality, DriveState, FriError, FriVersion,
    JointValues, MAX_DATAGRAM_LEN, MessageCommandData, MessageHeader, MonitoringMessage,
    SafetyState, SessionState, decode, encode,
};

use crate::core::kinematics::Joints;
use crate::core::machine::RobotInputs;

/// Why a datagram was not used.
#[derive(Debug)]
pub enum FriClientError {
    /// The socket failed.
    Io(io::Error),
    /// A datagram did not decode (wrong framing, corrupted, another message).
    Decode(FriError),
}

impl core::fmt::Display for FriClientError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            FriClientError::Io(e) => write!(f, "FRI socket: {e}"),
            FriClientError::Decode(e) => write!(f, "FRI datagram refused: {e}"),
        }
    }
}

impl std::error::Error for FriClientError {}

/// The last monitoring message, as the client needs it to answer.
#[derive(Debug, Clone)]
pub struct Received {
    /// The message.
    pub message: MonitoringMessage,
    /// Where it came from (the controller).
    pub from: SocketAddr,
    /// Older messages that were queued behind it and skipped (the loop was late).
    pub skipped: u32,
}

/// The client socket.
#[derive(Debug)]
pub struct FriClient {
    socket: UdpSocket,
    version: FriVersion,
    sequence: u32,
}

fn seven(values: &Option<JointValues>) -> Option<Joints> {
    let v = values.as_ref()?;
    let mut q = [0.0; 7];
    (v.value.len() == 7).then(|| {
        q.copy_from_slice(&v.value);
        q
    })
}

impl FriClient {
    /// Binds the client port (the controller sends to it).
    pub fn bind(address: SocketAddr, version: FriVersion) -> io::Result<Self> {
        let socket = UdpSocket::bind(address)?;
        Ok(Self {
            socket,
            version,
            sequence: 0,
        })
    }

    /// The bound address.
    pub fn local_addr(&self) -> io::Result<SocketAddr> {
        self.socket.local_addr()
    }

    /// Waits up to `timeout` for the next monitoring message; `Ok(None)` on timeout.
    pub fn receive(&self, timeout: Duration) -> Result<Option<Received>, FriClientError> {
        self.socket
            .set_read_timeout(Some(timeout.max(Duration::from_micros(100))))
            .map_err(FriClientError::Io)?;
        let mut buf = [0u8; MAX_DATAGRAM_LEN];
        match self.socket.recv_from(&mut buf) {
            Ok((n, from)) => {
                let message = decode(self.version, &buf[..n]).map_err(FriClientError::Decode)?;
                Ok(Some(Received {
                    message,
                    from,
                    skipped: 0,
                }))
            }
            Err(e)
                if matches!(
                    e.kind(),
                    io::ErrorKind::WouldBlock | io::ErrorKind::TimedOut
                ) =>
            {
                Ok(None)
            }
            Err(e) => Err(FriClientError::Io(e)),
        }
    }

    /// Waits up to `timeout` for a monitoring message, then takes any that queued behind it and
    /// returns the newest: after a stall the loop answers the controller's latest period, not a
    /// backlog of stale ones. Undecodable datagrams in the backlog are skipped.
    pub fn receive_latest(&self, timeout: Duration) -> Result<Option<Received>, FriClientError> {
        let Some(mut latest) = self.receive(timeout)? else {
            return Ok(None);
        };
        self.socket
            .set_nonblocking(true)
            .map_err(FriClientError::Io)?;
        let mut buf = [0u8; MAX_DATAGRAM_LEN];
        while let Ok((n, from)) = self.socket.recv_from(&mut buf) {
            if let Ok(message) = decode(self.version, &buf[..n]) {
                latest = Received {
                    message,
                    from,
                    skipped: latest.skipped + 1,
                };
            }
        }
        self.socket
            .set_nonblocking(false)
            .map_err(FriClientError::Io)?;
        Ok(Some(latest))
    }

    /// What the core reads from a monitoring message received at `now_ms`.
    pub fn robot_inputs(message: &MonitoringMessage, now_ms: u64) -> Option<RobotInputs> {
        let measured = seven(&message.monitor_data.as_ref()?.measured_joint_position)?;
        let connection = message.connection_info?;
        let info = message.robot_info.as_ref();
        Some(RobotInputs {
            measured,
            commanding: connection.session_state == SessionState::CommandingActive,
            quality_good: matches!(
                connection.quality,
                ConnectionQuality::Good | ConnectionQuality::Excellent
            ),
            safety_ok: info.is_some_and(|i| {
                i.safety_state == Some(SafetyState::NormalOperation)
                    && !i.drive_state.is_empty()
                    && i.drive_state.iter().all(|d| *d == DriveState::Active)
            }),
            received_ms: now_ms,
        })
    }

    /// Answers `received` if it expects an answer: with `joints` when commanding (else the
    /// interpolator's position), nothing else when only monitoring.
    pub fn answer(
        &mut self,
        received: &Received,
        joints: Option<Joints>,
    ) -> Result<(), FriClientError> {
        let m = &received.message;
        let connection = m.connection_info;
        let multiplier = connection
            .and_then(|c| c.receive_multiplier)
            .unwrap_or(1)
            .max(1);
        if !m.header.sequence_counter.is_multiple_of(multiplier) {
            return Ok(());
        }
        let commanding = connection.is_some_and(|c| {
            matches!(
                c.session_state,
                SessionState::CommandingWait | SessionState::CommandingActive
            )
        });
        let hold = m.ipo_data.as_ref().and_then(|i| seven(&i.joint_position));
        let position = if commanding { joints.or(hold) } else { None };
        self.sequence = self.sequence.wrapping_add(1);
        let command = CommandMessage {
            header: MessageHeader {
                message_identifier: COMMAND_MESSAGE_ID,
                sequence_counter: self.sequence,
                reflected_sequence_counter: m.header.sequence_counter,
            },
            command_data: position.map(|q| MessageCommandData {
                joint_position: JointValues::from_slice(&q).ok(),
                ..Default::default()
            }),
            end_of_message_data: None,
        };
        let mut buf = [0u8; MAX_DATAGRAM_LEN];
        let n = encode(self.version, &command, &mut buf).map_err(FriClientError::Decode)?;
        self.socket
            .send_to(&buf[..n], received.from)
            .map_err(FriClientError::Io)?;
        Ok(())
    }
}
