//! KUKA FRI (Fast Robot Interface): the UDP datagrams between the robot controller and its client.
//!
//! A small hand-written protobuf codec for exactly FRIMonitoringMessage and FRICommandMessage, bounded
//! and allocation-free, in both framings:
//! - FRI 1.x: the datagram is the bare protobuf message;
//! - FRI 2.x: `u32 LE length | protobuf | u32 LE CRC-32 (IEEE/zlib) of the protobuf`.
//!
//! ```
//! use kerf_protocol::fri::{self, FriVersion, CommandMessage, MessageHeader, COMMAND_MESSAGE_ID};
//! let reply = CommandMessage {
//!     header: MessageHeader { message_identifier: COMMAND_MESSAGE_ID, sequence_counter: 1, reflected_sequence_counter: 7 },
//!     ..Default::default()
//! };
//! let mut buf = [0u8; fri::MAX_DATAGRAM_LEN];
//! let n = fri::encode(FriVersion::V2, &reply, &mut buf).unwrap();
//! assert_eq!(fri::decode::<CommandMessage>(FriVersion::V2, &buf[..n]).unwrap(), reply);
//! ```

mod enums;
mod message;
mod wire;

pub use enums::*;
pub use message::*;

use wire::SliceSink;

/// FRI UDP buffers are 1500 bytes; a longer datagram is refused.
pub const MAX_DATAGRAM_LEN: usize = 1500;

const CRC32_IEEE: crc::Crc<u32> = crc::Crc::<u32>::new(&crc::CRC_32_ISO_HDLC);

/// The FRI wire framing, which must match the controller's Sunrise/FRI version.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum FriVersion {
    /// FRI 1.x (e.g. 1.15): bare protobuf.
    V1,
    /// FRI 2.x (e.g. 2.7): length prefix, protobuf, CRC-32.
    V2,
}

/// Why a datagram could not be decoded or encoded. Each cause is its own variant.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FriError {
    /// The header's message identifier is not the one this message type carries.
    WrongMessageId {
        /// The identifier this message type must carry.
        expected: u32,
        /// The identifier found.
        found: u32,
    },
    /// The datagram ends inside a field or before the 2.x trailer.
    Truncated,
    /// The FRI 2.x length prefix does not match the datagram size.
    LengthMismatch {
        /// Protobuf length declared in the prefix.
        declared: u32,
        /// Protobuf bytes actually present.
        actual: u32,
    },
    /// The FRI 2.x CRC-32 does not match the protobuf bytes.
    CrcMismatch {
        /// CRC carried in the datagram.
        received: u32,
        /// CRC computed over the protobuf.
        computed: u32,
    },
    /// A repeated field or string holds more elements than its bound.
    TooManyElements {
        /// The field.
        field: &'static str,
        /// Its bound.
        max: usize,
    },
    /// A required field is absent.
    MissingField {
        /// The field.
        field: &'static str,
    },
    /// An enum field carries a value the enum does not define.
    InvalidEnum {
        /// The field.
        field: &'static str,
        /// The value.
        value: i32,
    },
    /// A field has the wrong protobuf wire type for its declaration.
    WrongWireType {
        /// The field.
        field: &'static str,
    },
    /// A wire type protobuf does not allow here (groups or reserved values).
    UnsupportedWireType {
        /// The raw wire type.
        wire_type: u8,
    },
    /// A varint longer than ten bytes or above 64 bits.
    VarintOverflow,
    /// A string field is not UTF-8.
    InvalidUtf8 {
        /// The field.
        field: &'static str,
    },
    /// The datagram exceeds [`MAX_DATAGRAM_LEN`].
    DatagramTooLong {
        /// Its length.
        len: usize,
    },
    /// The output buffer is too small for the encoded datagram.
    BufferTooSmall,
    /// A field that the configured FRI version's schema does not have.
    NotInVersion {
        /// The field.
        field: &'static str,
        /// The version whose schema lacks it.
        version: FriVersion,
    },
}

impl core::fmt::Display for FriError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            FriError::WrongMessageId { expected, found } => write!(
                f,
                "wrong FRI message identifier {found:#x} (expected {expected:#x}): the peer speaks another message"
            ),
            FriError::Truncated => write!(f, "FRI datagram truncated"),
            FriError::LengthMismatch { declared, actual } => write!(
                f,
                "FRI 2.x length prefix says {declared} bytes but {actual} are present (is the controller FRI 1.x?)"
            ),
            FriError::CrcMismatch { received, computed } => write!(
                f,
                "FRI 2.x CRC-32 mismatch: datagram carries {received:#010x}, computed {computed:#010x}"
            ),
            FriError::TooManyElements { field, max } => {
                write!(f, "FRI field {field} has more than {max} elements")
            }
            FriError::MissingField { field } => write!(f, "FRI required field {field} missing"),
            FriError::InvalidEnum { field, value } => {
                write!(f, "FRI field {field} has undefined value {value}")
            }
            FriError::WrongWireType { field } => {
                write!(f, "FRI field {field} has the wrong wire type")
            }
            FriError::UnsupportedWireType { wire_type } => {
                write!(f, "unsupported protobuf wire type {wire_type}")
            }
            FriError::VarintOverflow => write!(f, "protobuf varint overflows 64 bits"),
            FriError::InvalidUtf8 { field } => write!(f, "FRI string {field} is not UTF-8"),
            FriError::DatagramTooLong { len } => {
                write!(f, "FRI datagram of {len} bytes exceeds {MAX_DATAGRAM_LEN}")
            }
            FriError::BufferTooSmall => write!(f, "output buffer too small for the FRI datagram"),
            FriError::NotInVersion { field, version } => write!(
                f,
                "FRI field {field} is not in the FRI {} schema (is the configured FRI version the controller's?)",
                match version {
                    FriVersion::V1 => "1.x",
                    FriVersion::V2 => "2.x",
                }
            ),
        }
    }
}

#[cfg(feature = "use-std")]
impl std::error::Error for FriError {}

/// A top-level FRI message with its fixed message identifier.
pub trait FriMessage: Sized + private::Sealed {
    /// The `messageIdentifier` this message carries in its header.
    const MESSAGE_IDENTIFIER: u32;

    /// Checks that every field the message carries is in `version`'s schema (1.x has no Cartesian
    /// poses, external force or redundancy; 2.x has no commanded joint position in the monitoring
    /// data and no end-of-message data) and that each transformation has at most its version's
    /// elements. [`decode`] and [`encode`] both apply it: a datagram with another version's fields
    /// means the configured version is wrong.
    fn check_version(&self, version: FriVersion) -> Result<(), FriError>;
}

mod private {
    pub trait Sealed: super::wire::Encode + super::wire::Decode {}
    impl Sealed for super::MonitoringMessage {}
    impl Sealed for super::CommandMessage {}
}

impl FriMessage for MonitoringMessage {
    const MESSAGE_IDENTIFIER: u32 = MONITORING_MESSAGE_ID;

    fn check_version(&self, version: FriVersion) -> Result<(), FriError> {
        MonitoringMessage::check_version(self, version)
    }
}

impl FriMessage for CommandMessage {
    const MESSAGE_IDENTIFIER: u32 = COMMAND_MESSAGE_ID;

    fn check_version(&self, version: FriVersion) -> Result<(), FriError> {
        CommandMessage::check_version(self, version)
    }
}

/// Returns the protobuf payload of a datagram, checking the 2.x length prefix and CRC.
fn payload(version: FriVersion, datagram: &[u8]) -> Result<&[u8], FriError> {
    if datagram.len() > MAX_DATAGRAM_LEN {
        return Err(FriError::DatagramTooLong {
            len: datagram.len(),
        });
    }
    match version {
        FriVersion::V1 => Ok(datagram),
        FriVersion::V2 => {
            let (prefix, rest) = datagram
                .split_first_chunk::<4>()
                .ok_or(FriError::Truncated)?;
            let declared = u32::from_le_bytes(*prefix);
            let (body, trailer) = rest.split_last_chunk::<4>().ok_or(FriError::Truncated)?;
            if declared as usize != body.len() {
                return Err(FriError::LengthMismatch {
                    declared,
                    actual: body.len() as u32,
                });
            }
            let received = u32::from_le_bytes(*trailer);
            let computed = CRC32_IEEE.checksum(body);
            if received != computed {
                return Err(FriError::CrcMismatch { received, computed });
            }
            Ok(body)
        }
    }
}

/// Reads only the header of a datagram (after checking its framing): tells which message it is.
pub fn peek_header(version: FriVersion, datagram: &[u8]) -> Result<MessageHeader, FriError> {
    header_of(payload(version, datagram)?)
}

fn header_of(payload: &[u8]) -> Result<MessageHeader, FriError> {
    for field in wire::Fields::new(payload) {
        if let (1, value) = field? {
            return wire::Decode::decode(value.bytes("header")?);
        }
    }
    Err(FriError::MissingField { field: "header" })
}

/// Decodes a datagram into a message, checking framing, then the message identifier, then content.
pub fn decode<M: FriMessage>(version: FriVersion, datagram: &[u8]) -> Result<M, FriError> {
    let payload = payload(version, datagram)?;
    let found = header_of(payload)?.message_identifier;
    if found != M::MESSAGE_IDENTIFIER {
        return Err(FriError::WrongMessageId {
            expected: M::MESSAGE_IDENTIFIER,
            found,
        });
    }
    let message = M::decode(payload)?;
    message.check_version(version)?;
    Ok(message)
}

/// Encodes a message as one datagram into `buf`; returns the datagram length.
pub fn encode<M: FriMessage>(
    version: FriVersion,
    message: &M,
    buf: &mut [u8],
) -> Result<usize, FriError> {
    message.check_version(version)?;
    let body_len = message.encoded_len();
    let (start, total) = match version {
        FriVersion::V1 => (0, body_len),
        FriVersion::V2 => (4, body_len + 8),
    };
    if total > MAX_DATAGRAM_LEN {
        return Err(FriError::DatagramTooLong { len: total });
    }
    let out = buf.get_mut(..total).ok_or(FriError::BufferTooSmall)?;
    let mut sink = SliceSink::new(&mut out[start..start + body_len]);
    message.encode(&mut sink)?;
    if version == FriVersion::V2 {
        let crc = CRC32_IEEE.checksum(&out[4..4 + body_len]);
        out[..4].copy_from_slice(&(body_len as u32).to_le_bytes());
        out[4 + body_len..].copy_from_slice(&crc.to_le_bytes());
    }
    Ok(total)
}
