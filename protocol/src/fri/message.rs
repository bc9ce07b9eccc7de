//! FRIMonitoringMessage, FRICommandMessage and their parts, as reconstructed from KUKA's generated code.
//!
//! Field numbers and bounds follow `shared/specs/kuka-fri.md`. Encoding writes fields in field-number
//! order and repeated doubles unpacked, as KUKA's nanopb-based SDK does, so that a decoded datagram
//! re-encodes to the identical bytes. Decoding also accepts packed doubles and skips unknown fields
//! (proto2 rules); every repeated field is bounded and an excess is an error, never a reallocation.

use heapless::{String, Vec};

use super::enums::*;
use super::wire::*;
use super::{FriError, FriVersion};

/// Maximum joints in a `JointValues` (the LBR has seven).
pub const MAX_JOINTS: usize = 7;
/// Maximum elements in a `CartesianVector`.
pub const MAX_CARTESIAN: usize = 6;
/// Maximum I/O values in one message.
pub const MAX_IO_VALUES: usize = 10;
/// Maximum transformations in one message.
pub const MAX_TRANSFORMATIONS: usize = 5;
/// Maximum length of an I/O or transformation name.
pub const MAX_NAME_LEN: usize = 64;
/// Elements of an FRI 1.x transformation: a row-major 3x4 matrix.
pub const MATRIX_LEN: usize = 12;
/// Elements of an FRI 2.x `QuaternionTransformation`: x, y, z, qw, qx, qy, qz.
pub const QUATERNION_POSE_LEN: usize = 7;

/// Message identifier of FRIMonitoringMessage (controller -> client).
pub const MONITORING_MESSAGE_ID: u32 = 0x0024_5142;
/// Message identifier of FRICommandMessage (client -> controller).
pub const COMMAND_MESSAGE_ID: u32 = 0x0003_4001;

fn nested<M: Decode>(value: Value<'_>, field: &'static str) -> Result<M, FriError> {
    M::decode(value.bytes(field)?)
}

fn push_bounded<T, const N: usize>(
    dst: &mut Vec<T, N>,
    item: T,
    field: &'static str,
) -> Result<(), FriError> {
    dst.push(item)
        .map_err(|_| FriError::TooManyElements { field, max: N })
}

fn required<T>(value: Option<T>, field: &'static str) -> Result<T, FriError> {
    value.ok_or(FriError::MissingField { field })
}

/// `JointValues`: one value per joint (rad for positions, Nm for torques).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct JointValues {
    /// The per-joint values, A1 first.
    pub value: Vec<f64, MAX_JOINTS>,
}

impl JointValues {
    /// Joint values from a slice; more than [`MAX_JOINTS`] is an error.
    pub fn from_slice(values: &[f64]) -> Result<Self, FriError> {
        Vec::from_slice(values)
            .map(|value| Self { value })
            .map_err(|_| FriError::TooManyElements {
                field: "JointValues.value",
                max: MAX_JOINTS,
            })
    }
}

impl Encode for JointValues {
    fn encode<S: Sink>(&self, s: &mut S) -> Result<(), FriError> {
        put_doubles(s, 1, &self.value)
    }
}

impl Decode for JointValues {
    fn decode(bytes: &[u8]) -> Result<Self, FriError> {
        let mut out = Self::default();
        for f in Fields::new(bytes) {
            if let (1, v) = f? {
                push_doubles(&mut out.value, v, "JointValues.value")?;
            }
        }
        Ok(out)
    }
}

/// `TimeStamp`: controller time.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct TimeStamp {
    /// Seconds.
    pub sec: u32,
    /// Nanoseconds within the second.
    pub nanosec: u32,
}

impl Encode for TimeStamp {
    fn encode<S: Sink>(&self, s: &mut S) -> Result<(), FriError> {
        put_uint(s, 1, self.sec.into())?;
        put_uint(s, 2, self.nanosec.into())
    }
}

impl Decode for TimeStamp {
    fn decode(bytes: &[u8]) -> Result<Self, FriError> {
        let (mut sec, mut nanosec) = (None, None);
        for f in Fields::new(bytes) {
            match f? {
                (1, v) => sec = Some(v.uint32("TimeStamp.sec")?),
                (2, v) => nanosec = Some(v.uint32("TimeStamp.nanosec")?),
                _ => {}
            }
        }
        Ok(Self {
            sec: required(sec, "TimeStamp.sec")?,
            nanosec: required(nanosec, "TimeStamp.nanosec")?,
        })
    }
}

/// `CartesianVector`: up to six elements (force x, y, z, torque a, b, c).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct CartesianVector {
    /// The elements.
    pub element: Vec<f64, MAX_CARTESIAN>,
}

impl Encode for CartesianVector {
    fn encode<S: Sink>(&self, s: &mut S) -> Result<(), FriError> {
        put_doubles(s, 1, &self.element)
    }
}

impl Decode for CartesianVector {
    fn decode(bytes: &[u8]) -> Result<Self, FriError> {
        let mut out = Self::default();
        for f in Fields::new(bytes) {
            if let (1, v) = f? {
                push_doubles(&mut out.element, v, "CartesianVector.element")?;
            }
        }
        Ok(out)
    }
}

/// `Checksum` (FRI 1.x end-of-message data).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Checksum {
    /// The checksum value.
    pub crc32: Option<i32>,
}

impl Encode for Checksum {
    fn encode<S: Sink>(&self, s: &mut S) -> Result<(), FriError> {
        self.crc32.map_or(Ok(()), |c| put_int32(s, 1, c))
    }
}

impl Decode for Checksum {
    fn decode(bytes: &[u8]) -> Result<Self, FriError> {
        let mut out = Self::default();
        for f in Fields::new(bytes) {
            if let (1, v) = f? {
                out.crc32 = Some(v.int32("Checksum.crc32")?);
            }
        }
        Ok(out)
    }
}

/// `MessageHeader`: identifier and sequence counters.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct MessageHeader {
    /// [`MONITORING_MESSAGE_ID`] or [`COMMAND_MESSAGE_ID`].
    pub message_identifier: u32,
    /// The sender's own counter.
    pub sequence_counter: u32,
    /// The last sequence counter received from the peer.
    pub reflected_sequence_counter: u32,
}

impl Encode for MessageHeader {
    fn encode<S: Sink>(&self, s: &mut S) -> Result<(), FriError> {
        put_uint(s, 1, self.message_identifier.into())?;
        put_uint(s, 2, self.sequence_counter.into())?;
        put_uint(s, 3, self.reflected_sequence_counter.into())
    }
}

impl Decode for MessageHeader {
    fn decode(bytes: &[u8]) -> Result<Self, FriError> {
        let (mut id, mut seq, mut reflected) = (None, None, None);
        for f in Fields::new(bytes) {
            match f? {
                (1, v) => id = Some(v.uint32("MessageHeader.messageIdentifier")?),
                (2, v) => seq = Some(v.uint32("MessageHeader.sequenceCounter")?),
                (3, v) => reflected = Some(v.uint32("MessageHeader.reflectedSequenceCounter")?),
                _ => {}
            }
        }
        Ok(Self {
            message_identifier: required(id, "MessageHeader.messageIdentifier")?,
            sequence_counter: required(seq, "MessageHeader.sequenceCounter")?,
            reflected_sequence_counter: required(
                reflected,
                "MessageHeader.reflectedSequenceCounter",
            )?,
        })
    }
}

/// `ConnectionInfo`: session state, quality and timing.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ConnectionInfo {
    /// The session state.
    pub session_state: SessionState,
    /// The connection quality.
    pub quality: ConnectionQuality,
    /// Controller send period in ms.
    pub send_period: Option<u32>,
    /// The client answers every n-th monitoring message.
    pub receive_multiplier: Option<u32>,
}

impl Encode for ConnectionInfo {
    fn encode<S: Sink>(&self, s: &mut S) -> Result<(), FriError> {
        put_int32(s, 1, self.session_state.to_wire())?;
        put_int32(s, 2, self.quality.to_wire())?;
        if let Some(p) = self.send_period {
            put_uint(s, 3, p.into())?;
        }
        self.receive_multiplier
            .map_or(Ok(()), |m| put_uint(s, 4, m.into()))
    }
}

impl Decode for ConnectionInfo {
    fn decode(bytes: &[u8]) -> Result<Self, FriError> {
        let (mut state, mut quality, mut period, mut multiplier) = (None, None, None, None);
        for f in Fields::new(bytes) {
            match f? {
                (1, v) => state = Some(SessionState::from_wire(v.int32("sessionState")?)?),
                (2, v) => quality = Some(ConnectionQuality::from_wire(v.int32("quality")?)?),
                (3, v) => period = Some(v.uint32("ConnectionInfo.sendPeriod")?),
                (4, v) => multiplier = Some(v.uint32("ConnectionInfo.receiveMultiplier")?),
                _ => {}
            }
        }
        Ok(Self {
            session_state: required(state, "ConnectionInfo.sessionState")?,
            quality: required(quality, "ConnectionInfo.quality")?,
            send_period: period,
            receive_multiplier: multiplier,
        })
    }
}

/// `RobotInfo`: joints, safety, drives and modes.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct RobotInfo {
    /// Number of joints.
    pub number_of_joints: Option<i32>,
    /// Safety state.
    pub safety_state: Option<SafetyState>,
    /// One drive state per joint.
    pub drive_state: Vec<DriveState, MAX_JOINTS>,
    /// Operation mode.
    pub operation_mode: Option<OperationMode>,
    /// Control mode.
    pub control_mode: Option<ControlMode>,
}

impl Encode for RobotInfo {
    fn encode<S: Sink>(&self, s: &mut S) -> Result<(), FriError> {
        if let Some(n) = self.number_of_joints {
            put_int32(s, 1, n)?;
        }
        if let Some(v) = self.safety_state {
            put_int32(s, 2, v.to_wire())?;
        }
        for d in &self.drive_state {
            put_int32(s, 5, d.to_wire())?;
        }
        if let Some(v) = self.operation_mode {
            put_int32(s, 6, v.to_wire())?;
        }
        self.control_mode
            .map_or(Ok(()), |v| put_int32(s, 7, v.to_wire()))
    }
}

impl Decode for RobotInfo {
    fn decode(bytes: &[u8]) -> Result<Self, FriError> {
        let mut out = Self::default();
        for f in Fields::new(bytes) {
            match f? {
                (1, v) => out.number_of_joints = Some(v.int32("RobotInfo.numberOfJoints")?),
                (2, v) => out.safety_state = Some(SafetyState::from_wire(v.int32("safetyState")?)?),
                (5, Value::Bytes(packed)) => {
                    for d in Fields::packed_varints(packed) {
                        let d = DriveState::from_wire(d? as i64 as i32)?;
                        push_bounded(&mut out.drive_state, d, "RobotInfo.driveState")?;
                    }
                }
                (5, v) => {
                    let d = DriveState::from_wire(v.int32("driveState")?)?;
                    push_bounded(&mut out.drive_state, d, "RobotInfo.driveState")?;
                }
                (6, v) => {
                    out.operation_mode = Some(OperationMode::from_wire(v.int32("operationMode")?)?)
                }
                (7, v) => out.control_mode = Some(ControlMode::from_wire(v.int32("controlMode")?)?),
                _ => {}
            }
        }
        Ok(out)
    }
}

/// `FriIOValue`: one named controller I/O.
#[derive(Debug, Clone, PartialEq)]
pub struct FriIoValue {
    /// I/O name as configured on the controller.
    pub name: String<MAX_NAME_LEN>,
    /// Value type.
    pub io_type: IoType,
    /// Input or output.
    pub direction: IoDirection,
    /// Boolean or digital value.
    pub digital_value: Option<u64>,
    /// Analog value.
    pub analog_value: Option<f64>,
}

impl Encode for FriIoValue {
    fn encode<S: Sink>(&self, s: &mut S) -> Result<(), FriError> {
        put_str(s, 1, &self.name)?;
        put_int32(s, 2, self.io_type.to_wire())?;
        put_int32(s, 3, self.direction.to_wire())?;
        if let Some(v) = self.digital_value {
            put_uint(s, 4, v)?;
        }
        self.analog_value.map_or(Ok(()), |v| put_double(s, 5, v))
    }
}

impl Decode for FriIoValue {
    fn decode(bytes: &[u8]) -> Result<Self, FriError> {
        let (mut name, mut io_type, mut direction) = (None, None, None);
        let (mut digital_value, mut analog_value) = (None, None);
        for f in Fields::new(bytes) {
            match f? {
                (1, v) => name = Some(bounded_str(v, "FriIOValue.name")?),
                (2, v) => io_type = Some(IoType::from_wire(v.int32("type")?)?),
                (3, v) => direction = Some(IoDirection::from_wire(v.int32("direction")?)?),
                (4, v) => digital_value = Some(v.varint("FriIOValue.digitalValue")?),
                (5, v) => analog_value = Some(v.double("FriIOValue.analogValue")?),
                _ => {}
            }
        }
        Ok(Self {
            name: required(name, "FriIOValue.name")?,
            io_type: required(io_type, "FriIOValue.type")?,
            direction: required(direction, "FriIOValue.direction")?,
            digital_value,
            analog_value,
        })
    }
}

/// A named frame: FRI 1.x's `Transformation` (a row-major 3x4 matrix, [`MATRIX_LEN`] elements) or
/// FRI 2.x's `QuaternionTransformation` (x, y, z, qw, qx, qy, qz, [`QUATERNION_POSE_LEN`] elements).
/// Both put the name in field 1, the elements in field 2 and the time in field 3; which layout a
/// message carries follows from its [`FriVersion`](super::FriVersion), checked by
/// [`FriMessage::check_version`](super::FriMessage::check_version).
#[derive(Debug, Clone, PartialEq)]
pub struct Transformation {
    /// Frame name.
    pub name: String<MAX_NAME_LEN>,
    /// The matrix (1.x) or the position and quaternion (2.x).
    pub elements: Vec<f64, MATRIX_LEN>,
    /// When it was valid.
    pub timestamp: Option<TimeStamp>,
}

impl Transformation {
    /// Checks the element count against `version`'s layout (at most its bound, as nanopb does).
    fn check_version(&self, version: FriVersion, field: &'static str) -> Result<(), FriError> {
        let max = match version {
            FriVersion::V1 => MATRIX_LEN,
            FriVersion::V2 => QUATERNION_POSE_LEN,
        };
        if self.elements.len() > max {
            return Err(FriError::TooManyElements { field, max });
        }
        Ok(())
    }
}

impl Encode for Transformation {
    fn encode<S: Sink>(&self, s: &mut S) -> Result<(), FriError> {
        put_str(s, 1, &self.name)?;
        put_doubles(s, 2, &self.elements)?;
        put_opt_message(s, 3, &self.timestamp)
    }
}

impl Decode for Transformation {
    fn decode(bytes: &[u8]) -> Result<Self, FriError> {
        let mut name = None;
        let mut elements = Vec::new();
        let mut timestamp = None;
        for f in Fields::new(bytes) {
            match f? {
                (1, v) => name = Some(bounded_str(v, "Transformation.name")?),
                (2, v) => push_doubles(&mut elements, v, "Transformation.elements")?,
                (3, v) => timestamp = Some(nested(v, "Transformation.timestamp")?),
                _ => {}
            }
        }
        Ok(Self {
            name: required(name, "Transformation.name")?,
            elements,
            timestamp,
        })
    }
}

/// `RedundancyInformation` (FRI 2.x): how the arm's redundant degree of freedom is resolved.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RedundancyInformation {
    /// The strategy.
    pub strategy: RedundancyStrategy,
    /// Its value (for E1, the angle of A3 in rad).
    pub value: f64,
}

impl Encode for RedundancyInformation {
    fn encode<S: Sink>(&self, s: &mut S) -> Result<(), FriError> {
        put_int32(s, 1, self.strategy.to_wire())?;
        put_double(s, 2, self.value)
    }
}

impl Decode for RedundancyInformation {
    fn decode(bytes: &[u8]) -> Result<Self, FriError> {
        let (mut strategy, mut value) = (None, None);
        for f in Fields::new(bytes) {
            match f? {
                (1, v) => strategy = Some(RedundancyStrategy::from_wire(v.int32("strategy")?)?),
                (2, v) => value = Some(v.double("RedundancyInformation.value")?),
                _ => {}
            }
        }
        Ok(Self {
            strategy: required(strategy, "RedundancyInformation.strategy")?,
            value: required(value, "RedundancyInformation.value")?,
        })
    }
}

/// An error for a field that `version`'s schema does not have.
fn absent_in<T>(
    value: &Option<T>,
    version: FriVersion,
    field: &'static str,
) -> Result<(), FriError> {
    match value {
        Some(_) => Err(FriError::NotInVersion { field, version }),
        None => Ok(()),
    }
}

/// `MessageMonitorData`: measured and commanded joint data.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct MessageMonitorData {
    /// Measured joint positions (rad).
    pub measured_joint_position: Option<JointValues>,
    /// Measured torques (Nm).
    pub measured_torque: Option<JointValues>,
    /// Commanded joint positions (FRI 1.x only).
    pub commanded_joint_position: Option<JointValues>,
    /// Commanded torques (Nm).
    pub commanded_torque: Option<JointValues>,
    /// External torques (Nm).
    pub external_torque: Option<JointValues>,
    /// Estimated external force and torque at the TCP (FRI 2.x only).
    pub external_force: Option<CartesianVector>,
    /// I/O values the client asked to read.
    pub read_io_request: Vec<FriIoValue, MAX_IO_VALUES>,
    /// Measured flange or TCP pose, position and quaternion (FRI 2.x only).
    pub measured_cartesian_pose: Option<Transformation>,
    /// Measured redundancy of the arm (FRI 2.x only).
    pub measured_redundancy_information: Option<RedundancyInformation>,
    /// Controller time of the sample.
    pub timestamp: Option<TimeStamp>,
}

impl MessageMonitorData {
    fn check_version(&self, version: FriVersion) -> Result<(), FriError> {
        match version {
            FriVersion::V1 => {
                absent_in(&self.external_force, version, "externalForce")?;
                absent_in(
                    &self.measured_cartesian_pose,
                    version,
                    "measuredCartesianPose",
                )?;
                absent_in(
                    &self.measured_redundancy_information,
                    version,
                    "measuredRedundancy",
                )
            }
            FriVersion::V2 => {
                absent_in(
                    &self.commanded_joint_position,
                    version,
                    "commandedJointPosition",
                )?;
                self.measured_cartesian_pose.as_ref().map_or(Ok(()), |t| {
                    t.check_version(version, "measuredCartesianPose")
                })
            }
        }
    }
}

impl Encode for MessageMonitorData {
    fn encode<S: Sink>(&self, s: &mut S) -> Result<(), FriError> {
        put_opt_message(s, 1, &self.measured_joint_position)?;
        put_opt_message(s, 2, &self.measured_torque)?;
        put_opt_message(s, 3, &self.commanded_joint_position)?;
        put_opt_message(s, 4, &self.commanded_torque)?;
        put_opt_message(s, 5, &self.external_torque)?;
        put_opt_message(s, 6, &self.external_force)?;
        for io in &self.read_io_request {
            put_message(s, 8, io)?;
        }
        put_opt_message(s, 9, &self.measured_cartesian_pose)?;
        put_opt_message(s, 10, &self.measured_redundancy_information)?;
        put_opt_message(s, 15, &self.timestamp)
    }
}

impl Decode for MessageMonitorData {
    fn decode(bytes: &[u8]) -> Result<Self, FriError> {
        let mut out = Self::default();
        for f in Fields::new(bytes) {
            match f? {
                (1, v) => out.measured_joint_position = Some(nested(v, "measuredJointPosition")?),
                (2, v) => out.measured_torque = Some(nested(v, "measuredTorque")?),
                (3, v) => out.commanded_joint_position = Some(nested(v, "commandedJointPosition")?),
                (4, v) => out.commanded_torque = Some(nested(v, "commandedTorque")?),
                (5, v) => out.external_torque = Some(nested(v, "externalTorque")?),
                (6, v) => out.external_force = Some(nested(v, "externalForce")?),
                (8, v) => push_bounded(
                    &mut out.read_io_request,
                    nested(v, "readIORequest")?,
                    "MessageMonitorData.readIORequest",
                )?,
                (9, v) => out.measured_cartesian_pose = Some(nested(v, "measuredCartesianPose")?),
                (10, v) => {
                    out.measured_redundancy_information = Some(nested(v, "measuredRedundancy")?)
                }
                (15, v) => out.timestamp = Some(nested(v, "MessageMonitorData.timestamp")?),
                _ => {}
            }
        }
        Ok(out)
    }
}

/// `MessageIpoData`: the controller's interpolator state.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct MessageIpoData {
    /// Interpolated joint position (rad): what a client commands in COMMANDING_WAIT.
    pub joint_position: Option<JointValues>,
    /// Interpolated Cartesian pose, position and quaternion (FRI 2.x only).
    pub cartesian_pose: Option<Transformation>,
    /// Interpolated redundancy (FRI 2.x only).
    pub redundancy_information: Option<RedundancyInformation>,
    /// Command mode the robot program expects.
    pub client_command_mode: Option<ClientCommandMode>,
    /// Overlay type of the robot program.
    pub overlay_type: Option<OverlayType>,
    /// Tracking performance, 0..1.
    pub tracking_performance: Option<f64>,
}

impl MessageIpoData {
    fn check_version(&self, version: FriVersion) -> Result<(), FriError> {
        match version {
            FriVersion::V1 => {
                absent_in(&self.cartesian_pose, version, "ipoData.cartesianPose")?;
                absent_in(&self.redundancy_information, version, "ipoData.redundancy")
            }
            FriVersion::V2 => self.cartesian_pose.as_ref().map_or(Ok(()), |t| {
                t.check_version(version, "ipoData.cartesianPose")
            }),
        }
    }
}

impl Encode for MessageIpoData {
    fn encode<S: Sink>(&self, s: &mut S) -> Result<(), FriError> {
        put_opt_message(s, 1, &self.joint_position)?;
        put_opt_message(s, 2, &self.cartesian_pose)?;
        put_opt_message(s, 3, &self.redundancy_information)?;
        if let Some(m) = self.client_command_mode {
            put_int32(s, 10, m.to_wire())?;
        }
        if let Some(o) = self.overlay_type {
            put_int32(s, 11, o.to_wire())?;
        }
        self.tracking_performance
            .map_or(Ok(()), |t| put_double(s, 12, t))
    }
}

impl Decode for MessageIpoData {
    fn decode(bytes: &[u8]) -> Result<Self, FriError> {
        let mut out = Self::default();
        for f in Fields::new(bytes) {
            match f? {
                (1, v) => out.joint_position = Some(nested(v, "MessageIpoData.jointPosition")?),
                (2, v) => out.cartesian_pose = Some(nested(v, "ipoData.cartesianPose")?),
                (3, v) => out.redundancy_information = Some(nested(v, "ipoData.redundancy")?),
                (10, v) => {
                    let m = ClientCommandMode::from_wire(v.int32("clientCommandMode")?)?;
                    out.client_command_mode = Some(m);
                }
                (11, v) => {
                    out.overlay_type = Some(OverlayType::from_wire(v.int32("overlayType")?)?)
                }
                (12, v) => out.tracking_performance = Some(v.double("trackingPerformance")?),
                _ => {}
            }
        }
        Ok(out)
    }
}

/// `MessageEndOf`: trailing length and checksum (the checksum is FRI 1.x only).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct MessageEndOf {
    /// Message length.
    pub message_length: Option<i32>,
    /// Message checksum.
    pub message_checksum: Option<Checksum>,
}

impl Encode for MessageEndOf {
    fn encode<S: Sink>(&self, s: &mut S) -> Result<(), FriError> {
        if let Some(l) = self.message_length {
            put_int32(s, 1, l)?;
        }
        put_opt_message(s, 2, &self.message_checksum)
    }
}

impl Decode for MessageEndOf {
    fn decode(bytes: &[u8]) -> Result<Self, FriError> {
        let mut out = Self::default();
        for f in Fields::new(bytes) {
            match f? {
                (1, v) => out.message_length = Some(v.int32("MessageEndOf.messageLength")?),
                (2, v) => out.message_checksum = Some(nested(v, "MessageEndOf.messageChecksum")?),
                _ => {}
            }
        }
        Ok(out)
    }
}

/// `FRIMonitoringMessage`: what the controller sends every send period.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct MonitoringMessage {
    /// Identifier and counters.
    pub header: MessageHeader,
    /// Robot state.
    pub robot_info: Option<RobotInfo>,
    /// Measured data.
    pub monitor_data: Option<MessageMonitorData>,
    /// Session and quality.
    pub connection_info: Option<ConnectionInfo>,
    /// Interpolator data.
    pub ipo_data: Option<MessageIpoData>,
    /// Transformations the client is asked to provide.
    pub requested_transformations: Vec<Transformation, MAX_TRANSFORMATIONS>,
    /// End-of-message data.
    pub end_of_message_data: Option<MessageEndOf>,
}

impl MonitoringMessage {
    /// Checks that every field is in `version`'s schema and within its bounds.
    pub(super) fn check_version(&self, version: FriVersion) -> Result<(), FriError> {
        if version == FriVersion::V2 {
            absent_in(&self.end_of_message_data, version, "endOfMessageData")?;
        }
        self.requested_transformations
            .iter()
            .try_for_each(|t| t.check_version(version, "requestedTransformations"))?;
        self.monitor_data
            .as_ref()
            .map_or(Ok(()), |m| m.check_version(version))?;
        self.ipo_data
            .as_ref()
            .map_or(Ok(()), |m| m.check_version(version))
    }
}

impl Encode for MonitoringMessage {
    fn encode<S: Sink>(&self, s: &mut S) -> Result<(), FriError> {
        put_message(s, 1, &self.header)?;
        put_opt_message(s, 2, &self.robot_info)?;
        put_opt_message(s, 3, &self.monitor_data)?;
        put_opt_message(s, 4, &self.connection_info)?;
        put_opt_message(s, 5, &self.ipo_data)?;
        for t in &self.requested_transformations {
            put_message(s, 6, t)?;
        }
        put_opt_message(s, 15, &self.end_of_message_data)
    }
}

impl Decode for MonitoringMessage {
    fn decode(bytes: &[u8]) -> Result<Self, FriError> {
        let mut header = None;
        let mut out = Self::default();
        for f in Fields::new(bytes) {
            match f? {
                (1, v) => header = Some(nested(v, "FRIMonitoringMessage.header")?),
                (2, v) => out.robot_info = Some(nested(v, "robotInfo")?),
                (3, v) => out.monitor_data = Some(nested(v, "monitorData")?),
                (4, v) => out.connection_info = Some(nested(v, "connectionInfo")?),
                (5, v) => out.ipo_data = Some(nested(v, "ipoData")?),
                (6, v) => push_bounded(
                    &mut out.requested_transformations,
                    nested(v, "requestedTransformations")?,
                    "FRIMonitoringMessage.requestedTransformations",
                )?,
                (15, v) => out.end_of_message_data = Some(nested(v, "endOfMessageData")?),
                _ => {}
            }
        }
        out.header = required(header, "FRIMonitoringMessage.header")?;
        Ok(out)
    }
}

/// `MessageCommandData`: what the client commands.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct MessageCommandData {
    /// Commanded joint positions (rad).
    pub joint_position: Option<JointValues>,
    /// Cartesian wrench feed-forward.
    pub cartesian_wrench_feed_forward: Option<CartesianVector>,
    /// Commanded joint torques (Nm).
    pub joint_torque: Option<JointValues>,
    /// Transformations the client provides.
    pub commanded_transformations: Vec<Transformation, MAX_TRANSFORMATIONS>,
    /// I/O values to write.
    pub write_io_request: Vec<FriIoValue, MAX_IO_VALUES>,
    /// Commanded Cartesian pose, position and quaternion (FRI 2.x only).
    pub cartesian_pose: Option<Transformation>,
    /// Commanded redundancy (FRI 2.x only).
    pub redundancy_information: Option<RedundancyInformation>,
}

impl MessageCommandData {
    fn check_version(&self, version: FriVersion) -> Result<(), FriError> {
        if version == FriVersion::V1 {
            absent_in(&self.cartesian_pose, version, "commandData.cartesianPose")?;
            absent_in(
                &self.redundancy_information,
                version,
                "commandData.redundancy",
            )?;
        }
        self.commanded_transformations
            .iter()
            .chain(&self.cartesian_pose)
            .try_for_each(|t| t.check_version(version, "commandData.transformation"))
    }
}

impl Encode for MessageCommandData {
    fn encode<S: Sink>(&self, s: &mut S) -> Result<(), FriError> {
        put_opt_message(s, 1, &self.joint_position)?;
        put_opt_message(s, 2, &self.cartesian_wrench_feed_forward)?;
        put_opt_message(s, 3, &self.joint_torque)?;
        for t in &self.commanded_transformations {
            put_message(s, 4, t)?;
        }
        for io in &self.write_io_request {
            put_message(s, 5, io)?;
        }
        put_opt_message(s, 6, &self.cartesian_pose)?;
        put_opt_message(s, 7, &self.redundancy_information)
    }
}

impl Decode for MessageCommandData {
    fn decode(bytes: &[u8]) -> Result<Self, FriError> {
        let mut out = Self::default();
        for f in Fields::new(bytes) {
            match f? {
                (1, v) => out.joint_position = Some(nested(v, "MessageCommandData.jointPosition")?),
                (2, v) => out.cartesian_wrench_feed_forward = Some(nested(v, "cartesianWrench")?),
                (3, v) => out.joint_torque = Some(nested(v, "MessageCommandData.jointTorque")?),
                (4, v) => push_bounded(
                    &mut out.commanded_transformations,
                    nested(v, "commandedTransformations")?,
                    "MessageCommandData.commandedTransformations",
                )?,
                (5, v) => push_bounded(
                    &mut out.write_io_request,
                    nested(v, "writeIORequest")?,
                    "MessageCommandData.writeIORequest",
                )?,
                (6, v) => out.cartesian_pose = Some(nested(v, "commandData.cartesianPose")?),
                (7, v) => out.redundancy_information = Some(nested(v, "commandData.redundancy")?),
                _ => {}
            }
        }
        Ok(out)
    }
}

/// `FRICommandMessage`: the client's reply.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct CommandMessage {
    /// Identifier and counters.
    pub header: MessageHeader,
    /// The commands.
    pub command_data: Option<MessageCommandData>,
    /// End-of-message data.
    pub end_of_message_data: Option<MessageEndOf>,
}

impl CommandMessage {
    /// Checks that every field is in `version`'s schema and within its bounds.
    pub(super) fn check_version(&self, version: FriVersion) -> Result<(), FriError> {
        if version == FriVersion::V2 {
            absent_in(&self.end_of_message_data, version, "endOfMessageData")?;
        }
        self.command_data
            .as_ref()
            .map_or(Ok(()), |m| m.check_version(version))
    }
}

impl Encode for CommandMessage {
    fn encode<S: Sink>(&self, s: &mut S) -> Result<(), FriError> {
        put_message(s, 1, &self.header)?;
        put_opt_message(s, 2, &self.command_data)?;
        put_opt_message(s, 15, &self.end_of_message_data)
    }
}

impl Decode for CommandMessage {
    fn decode(bytes: &[u8]) -> Result<Self, FriError> {
        let mut header = None;
        let mut out = Self::default();
        for f in Fields::new(bytes) {
            match f? {
                (1, v) => header = Some(nested(v, "FRICommandMessage.header")?),
                (2, v) => out.command_data = Some(nested(v, "commandData")?),
                (15, v) => out.end_of_message_data = Some(nested(v, "endOfMessageData")?),
                _ => {}
            }
        }
        out.header = required(header, "FRICommandMessage.header")?;
        Ok(out)
    }
}
