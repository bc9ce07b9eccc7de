//! Authentication of state-changing host commands: a truncated HMAC-SHA256 tag over the frame with a
//! monotonic counter, keyed by a pre-shared 256-bit key, and a replay guard on the receiver.
//!
//! The tag covers the domain tag `kerf-link-v1` and every postcard byte of the frame before the tag
//! (sequence number, message, counter). The receiver checks, in order: a tag is present when the
//! message needs one ([`ErrorCode::AuthMissing`]), it verifies in constant time
//! ([`ErrorCode::AuthInvalid`]), and its counter is greater than the last accepted one
//! ([`ErrorCode::AuthReplay`]). Only then does the counter advance.

use hmac::{Hmac, KeyInit, Mac};
use sha2::Sha256;

use super::ErrorCode;

/// Bytes of the truncated HMAC-SHA256 tag (128 bits).
pub const TAG_LEN: usize = 16;
/// Bytes of a link key.
pub const KEY_LEN: usize = 32;
const DOMAIN: &[u8] = b"kerf-link-v1";

/// The pre-shared link key. Its `Debug` output never shows the key.
#[derive(Clone)]
pub struct LinkKey([u8; KEY_LEN]);

/// Why a key could not be read from its text form.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum KeyError {
    /// Not 64 hexadecimal digits (after trimming white space).
    BadLength {
        /// Digits found.
        found: usize,
    },
    /// A character that is not a hexadecimal digit, at this position.
    NotHex {
        /// Position of the character.
        position: usize,
    },
}

impl core::fmt::Display for KeyError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            KeyError::BadLength { found } => {
                write!(f, "link key must be 64 hexadecimal digits, found {found}")
            }
            KeyError::NotHex { position } => {
                write!(
                    f,
                    "link key has a non-hexadecimal character at position {position}"
                )
            }
        }
    }
}

impl LinkKey {
    /// A key from raw bytes.
    pub const fn from_bytes(bytes: [u8; KEY_LEN]) -> Self {
        Self(bytes)
    }

    /// A key from its file form: 64 hexadecimal digits, surrounding white space ignored.
    pub fn from_hex(text: &str) -> Result<Self, KeyError> {
        let text = text.trim();
        if text.len() != 2 * KEY_LEN {
            return Err(KeyError::BadLength { found: text.len() });
        }
        let mut key = [0u8; KEY_LEN];
        for (i, c) in text.bytes().enumerate() {
            let nibble = match c {
                b'0'..=b'9' => c - b'0',
                b'a'..=b'f' => c - b'a' + 10,
                b'A'..=b'F' => c - b'A' + 10,
                _ => return Err(KeyError::NotHex { position: i }),
            };
            key[i / 2] |= nibble << (4 * (1 - i % 2));
        }
        Ok(Self(key))
    }

    fn mac(&self, signed: &[u8]) -> Hmac<Sha256> {
        // HMAC pads a key shorter than the hash block with zeros; padding it here is the same key
        // and makes construction infallible.
        let mut block = [0u8; 64];
        block[..KEY_LEN].copy_from_slice(&self.0);
        let mut mac = <Hmac<Sha256> as KeyInit>::new(&block.into());
        mac.update(DOMAIN);
        mac.update(signed);
        mac
    }

    /// The truncated tag over `signed`.
    pub fn tag(&self, signed: &[u8]) -> [u8; TAG_LEN] {
        let full = self.mac(signed).finalize().into_bytes();
        let mut tag = [0u8; TAG_LEN];
        tag.copy_from_slice(&full[..TAG_LEN]);
        tag
    }

    /// Whether `tag` is the tag over `signed` (constant-time comparison).
    pub fn verify(&self, signed: &[u8], tag: &[u8; TAG_LEN]) -> bool {
        self.mac(signed).verify_truncated_left(tag).is_ok()
    }
}

impl core::fmt::Debug for LinkKey {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str("LinkKey(<redacted>)")
    }
}

/// The receiver's replay state: the last accepted counter.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct ReplayGuard {
    last_accepted: u64,
}

impl ReplayGuard {
    /// A guard that accepts only counters above `last_accepted` (restored from storage after a restart).
    pub const fn new(last_accepted: u64) -> Self {
        Self { last_accepted }
    }

    /// The last accepted counter.
    pub const fn last_accepted(&self) -> u64 {
        self.last_accepted
    }

    /// Accepts `counter` if it is greater than the last accepted one.
    pub fn accept(&mut self, counter: u64) -> Result<(), ErrorCode> {
        if counter <= self.last_accepted {
            return Err(ErrorCode::AuthReplay);
        }
        self.last_accepted = counter;
        Ok(())
    }
}
