//! The FRI client on UDP: the appliance's end of the session with the Sunrise controller.
//!
//! It behaves as KUKA's client SDK does: it takes monitoring messages only from the configured
//! controller (address and port; anything else is dropped unread and counted), answers nothing in
//! IDLE, answers every `receiveMultiplier`-th message it received (the core counts them, see
//! `core::robot_pace`), starts its own sequence counter at 0, and reflects the controller's. In
//! COMMANDING_WAIT and COMMANDING_ACTIVE a command carries seven joint positions: the core's
//! command when it has one, else the controller's interpolated position (the robot holds still).
//! While monitoring, FRI 1.x sends the controller's commanded joint position back (as the 1.15
//! SDK does) and FRI 2.x sends no command data. Framing (1.x or 2.x) must match the controller's
//! Sunrise version.

extern crate std;

use std::io;
use std::net::{SocketAddr, UdpSocket};
use std::os::fd::AsFd;
use std::time::Duration;

use kerf_protocol::fri::{
    COMMAND_MESSAGE_ID, CommandMessage, ConnectionQuality, DriveState, FriError, FriVersion,
    JointValues, MAX_DATAGRAM_LEN, MessageCommandData, MessageHeader, MonitoringMessage,
    SafetyState, SessionState, decode, encode,
};
use nix::poll::{PollFd, PollFlags, PollTimeout, poll};

use crate::core::interface::RobotInputs;
use crate::core::kinematics::Joints;

/// Why a datagram was not used.
#[derive(Debug)]
pub enum FriClientError {
    /// The socket failed.
    Io(io::Error),
    /// A datagram from the controller did not decode (wrong framing, corrupted, another message).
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

/// Datagrams from other senders [`FriClient::try_receive`] drops at most per call.
pub const FOREIGN_PER_CALL: usize = 64;

/// A monitoring message from the controller.
#[derive(Debug, Clone)]
pub struct Received {
    /// The message.
    pub message: MonitoringMessage,
}

/// The client socket.
#[derive(Debug)]
pub struct FriClient {
    socket: UdpSocket,
    version: FriVersion,
    controller: SocketAddr,
    sequence: u32,
    foreign: u64,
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
    /// Binds the client port (the controller sends to it) and takes monitoring messages from
    /// `controller` only.
    pub fn bind(
        address: SocketAddr,
        version: FriVersion,
        controller: SocketAddr,
    ) -> io::Result<Self> {
        let socket = UdpSocket::bind(address)?;
        socket.set_nonblocking(true)?;
        Ok(Self {
            socket,
            version,
            controller,
            sequence: 0,
            foreign: 0,
        })
    }

    /// The bound address.
    pub fn local_addr(&self) -> io::Result<SocketAddr> {
        self.socket.local_addr()
    }

    /// Datagrams dropped so far because they came from another address or port than the
    /// controller's.
    pub fn foreign_datagrams(&self) -> u64 {
        self.foreign
    }

    /// The next monitoring message from the controller already queued, if any (no waiting; at
    /// most [`FOREIGN_PER_CALL`] datagrams from other senders are dropped per call, so that a
    /// flood cannot hold the caller).
    pub fn try_receive(&mut self) -> Result<Option<Received>, FriClientError> {
        let mut buf = [0u8; MAX_DATAGRAM_LEN];
        for _ in 0..FOREIGN_PER_CALL {
            match self.socket.recv_from(&mut buf) {
                Ok((_, from)) if from != self.controller => {
                    self.foreign = self.foreign.saturating_add(1);
                }
                Ok((n, _)) => {
                    let message =
                        decode(self.version, &buf[..n]).map_err(FriClientError::Decode)?;
                    return Ok(Some(Received { message }));
                }
                Err(e) if e.kind() == io::ErrorKind::WouldBlock => return Ok(None),
                Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
                Err(e) => return Err(FriClientError::Io(e)),
            }
        }
        Ok(None)
    }

    /// Waits up to `timeout` for the next monitoring message from the controller; `Ok(None)` on
    /// timeout (or when a flood of foreign datagrams fills it).
    pub fn receive(&mut self, timeout: Duration) -> Result<Option<Received>, FriClientError> {
        let deadline = std::time::Instant::now() + timeout;
        loop {
            if let Some(r) = self.try_receive()? {
                return Ok(Some(r));
            }
            let left = deadline.saturating_duration_since(std::time::Instant::now());
            if left.is_zero() {
                return Ok(None);
            }
            // Whole milliseconds, at least one: the controller's periods are whole milliseconds.
            let ms = u16::try_from(left.as_millis().max(1)).unwrap_or(u16::MAX);
            let mut fds = [PollFd::new(self.socket.as_fd(), PollFlags::POLLIN)];
            match poll(&mut fds, PollTimeout::from(ms)) {
                Ok(_) | Err(nix::errno::Errno::EINTR) => {}
                Err(e) => return Err(FriClientError::Io(io::Error::from(e))),
            }
        }
    }

    /// What the core reads from a monitoring message received at `now_ms` (`stale`: newer ones
    /// are queued behind it).
    pub fn robot_inputs(
        message: &MonitoringMessage,
        now_ms: u64,
        stale: bool,
    ) -> Option<RobotInputs> {
        let measured = seven(&message.monitor_data.as_ref()?.measured_joint_position)?;
        let connection = message.connection_info?;
        let info = message.robot_info.as_ref();
        Some(RobotInputs {
            measured,
            ipo: message
                .ipo_data
                .as_ref()
                .and_then(|i| seven(&i.joint_position)),
            session: connection.session_state,
            quality_good: matches!(
                connection.quality,
                ConnectionQuality::Good | ConnectionQuality::Excellent
            ),
            safety_ok: info.is_some_and(|i| {
                i.safety_state == Some(SafetyState::NormalOperation)
                    && !i.drive_state.is_empty()
                    && i.drive_state.iter().all(|d| *d == DriveState::Active)
            }),
            sequence: message.header.sequence_counter,
            send_period_ms: connection.send_period.unwrap_or(0),
            receive_multiplier: connection.receive_multiplier.unwrap_or(0),
            stale,
            received_ms: now_ms,
        })
    }

    /// Answers `received` with `joints` when commanding (else the interpolator's position); the
    /// caller answers only what the core said to answer.
    pub fn answer(
        &mut self,
        received: &Received,
        joints: Option<Joints>,
    ) -> Result<(), FriClientError> {
        let m = &received.message;
        let session = m.connection_info.map(|c| c.session_state);
        let position = match session {
            Some(SessionState::Idle) | None => return Ok(()),
            Some(SessionState::CommandingWait | SessionState::CommandingActive) => {
                joints.or(m.ipo_data.as_ref().and_then(|i| seven(&i.joint_position)))
            }
            Some(_) if self.version == FriVersion::V1 => m
                .monitor_data
                .as_ref()
                .and_then(|d| seven(&d.commanded_joint_position)),
            Some(_) => None,
        };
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
        self.sequence = self.sequence.wrapping_add(1);
        let mut buf = [0u8; MAX_DATAGRAM_LEN];
        let n = encode(self.version, &command, &mut buf).map_err(FriClientError::Decode)?;
        self.socket
            .send_to(&buf[..n], self.controller)
            .map_err(FriClientError::Io)?;
        Ok(())
    }
}
