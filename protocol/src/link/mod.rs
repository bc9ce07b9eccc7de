//! The kerf link between the planning host and the cutting appliance, over serial or TCP.
//!
//! - [`message`]: what is said (handshake, plan transfer, commands, telemetry, events, acks);
//! - [`frame`]: how it is framed on a byte stream (COBS, CRC-32C, bounded size) and authenticated;
//! - [`auth`]: the pre-shared key, the HMAC tag and the replay guard (and, with `use-std`,
//!   `key_file` to read the key from a protected file);
//! - [`toolpath`]: the compact point codec and the plan digest (and, with `use-std`,
//!   `plan_file`: the plan as `kerf plan` writes it);
//! - [`codes`]: the published error and fault numbers.
//!
//! A session: the host sends `Hello`; the appliance answers `Welcome` with its version, schema hash,
//! identity and limits; the host refuses to go on if either differs from its own. The host then
//! streams `PlanHeader` and `Chunk`s (each acked or nacked by sequence number; a nack says where to
//! resume), and an authenticated `Commit` naming the plan digest; the appliance validates the whole
//! plan and answers with a `Verdict`. `Arm`, `Start`, `Resume`, `Abort` and `Reset` are authenticated
//! too; `Hold` never needs a key (an unsigned `Abort` is taken as a hold).

pub mod auth;
pub mod codes;
pub mod frame;
#[cfg(feature = "use-std")]
pub mod key_file;
pub mod message;
#[cfg(feature = "use-std")]
pub mod plan_file;
pub mod toolpath;

pub use auth::{LinkKey, ReplayGuard};
pub use codes::{ErrorCode, FaultCode};
pub use frame::{
    ApplianceFrame, Auth, FrameError, FrameReader, HostFrame, MAX_FRAME_LEN, authenticate,
    decode_body, encode_appliance, encode_host,
};
pub use message::*;

use postcard_schema::key::Key;

/// Version of the kerf-link protocol; peers with different versions refuse each other.
pub const PROTOCOL_VERSION: u16 = 2;

/// Hash of the message set: the postcard schemas of both frame types, the buffer bounds and the
/// error and fault tables. Any change to what goes on the wire changes it.
pub const SCHEMA_HASH: [u8; 8] = schema_hash();

const fn fnv1a64(mut hash: u64, bytes: &[u8]) -> u64 {
    let mut i = 0;
    while i < bytes.len() {
        hash ^= bytes[i] as u64;
        hash = hash.wrapping_mul(0x0100_0000_01b3);
        i += 1;
    }
    hash
}

const fn schema_hash() -> [u8; 8] {
    let mut h = 0xcbf2_9ce4_8422_2325;
    h = fnv1a64(h, &Key::for_path::<HostFrame>("kerf-link/host").to_bytes());
    h = fnv1a64(
        h,
        &Key::for_path::<ApplianceFrame>("kerf-link/appliance").to_bytes(),
    );
    h = fnv1a64(h, &(CHUNK_DATA_MAX as u64).to_le_bytes());
    h = fnv1a64(h, &(IDENTITY_LEN as u64).to_le_bytes());
    h = fnv1a64(h, &(auth::TAG_LEN as u64).to_le_bytes());
    let mut i = 0;
    while i < ErrorCode::ALL.len() {
        h = fnv1a64(h, &ErrorCode::ALL[i].number().to_le_bytes());
        h = fnv1a64(h, ErrorCode::ALL[i].name().as_bytes());
        i += 1;
    }
    let mut i = 0;
    while i < FaultCode::ALL.len() {
        h = fnv1a64(h, &FaultCode::ALL[i].number().to_le_bytes());
        h = fnv1a64(h, FaultCode::ALL[i].name().as_bytes());
        i += 1;
    }
    h.to_le_bytes()
}

/// The version and schema hash at the start of a handshake frame body (Hello or Welcome), read without
/// decoding the rest: a peer built from another schema can still say exactly what differs.
pub fn peek_handshake(body: &[u8]) -> Option<(u16, [u8; 8])> {
    match postcard::take_from_bytes::<(u32, u32, u16, [u8; 8])>(body) {
        Ok(((_seq, 0, version, hash), _)) => Some((version, hash)),
        _ => None,
    }
}

/// Whether a frame body is a host's handshake (`Hello`): the frame that opens a session.
pub fn is_hello(body: &[u8]) -> bool {
    matches!(
        frame::decode_body::<frame::HostFrame>(body),
        Ok(frame::HostFrame {
            message: message::HostMessage::Hello(_),
            ..
        })
    )
}

/// What a build speaks, for `protocol` subcommands and logs: version, schema hash, frame bound.
pub struct ProtocolInfo;

impl core::fmt::Display for ProtocolInfo {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(f, "kerf-link v{PROTOCOL_VERSION} schema ")?;
        SCHEMA_HASH.iter().try_for_each(|b| write!(f, "{b:02x}"))?;
        write!(
            f,
            " max-frame {MAX_FRAME_LEN} B; FRI 1.x and 2.x; toolpath quantum {} um",
            toolpath::POSITION_QUANTUM_MM * 1000.0
        )
    }
}
