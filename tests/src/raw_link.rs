//! A kerf-link connection that writes hand-made frames (signed with any key and counter, or not
//! at all, or not frames at the bytes level) and reads the appliance's answers: what an attacker
//! or a broken host could send, for tests of the appliance process.

use std::collections::VecDeque;
use std::io::{Read, Write};
use std::net::TcpStream;
use std::time::{Duration, Instant};

use kerf_protocol::link::LinkKey;
use kerf_protocol::link::codes::ErrorCode;
use kerf_protocol::link::frame::{
    ApplianceFrame, FrameReader, MAX_FRAME_LEN, decode_body, encode_host,
};
use kerf_protocol::link::message::{ApplianceMessage, ApplianceState, Hello, HostMessage};
use kerf_protocol::link::{PROTOCOL_VERSION, SCHEMA_HASH};

use crate::noisy_link::identity;

/// This build's handshake.
pub fn hello() -> HostMessage {
    HostMessage::Hello(Hello {
        protocol_version: PROTOCOL_VERSION,
        schema_hash: SCHEMA_HASH,
        host: identity(),
    })
}

/// One TCP connection to the appliance.
pub struct RawLink {
    /// The socket, for bytes that are not frames.
    pub stream: TcpStream,
    reader: FrameReader,
    seq: u32,
    pending: VecDeque<ApplianceMessage>,
}

impl RawLink {
    /// Connects to `address`.
    pub fn connect(address: &str) -> RawLink {
        let stream = TcpStream::connect(address).unwrap_or_else(|e| panic!("{address}: {e}"));
        stream
            .set_read_timeout(Some(Duration::from_millis(50)))
            .unwrap_or_else(|e| panic!("{e}"));
        RawLink {
            stream,
            reader: FrameReader::new(),
            seq: 0,
            pending: VecDeque::new(),
        }
    }

    /// Frames `message` with the next sequence number, signed with `auth` if given.
    pub fn frame(&mut self, message: &HostMessage, auth: Option<(&LinkKey, u64)>) -> Vec<u8> {
        self.seq += 1;
        let mut out = [0u8; MAX_FRAME_LEN + 1];
        let n = encode_host(self.seq, message, auth, &mut out)
            .unwrap_or_else(|e| panic!("cannot frame {message:?}: {e:?}"));
        out[..n].to_vec()
    }

    /// Frames and sends `message`; its sequence number and bytes.
    pub fn send(&mut self, message: &HostMessage, auth: Option<(&LinkKey, u64)>) -> (u32, Vec<u8>) {
        let bytes = self.frame(message, auth);
        self.write(&bytes);
        (self.seq, bytes)
    }

    /// Frames and sends `message` as [`RawLink::send`] does; false when the appliance has closed
    /// the connection (the write fails with a broken pipe or a reset), for a test that keeps
    /// sending until the appliance closes it.
    pub fn send_unless_closed(
        &mut self,
        message: &HostMessage,
        auth: Option<(&LinkKey, u64)>,
    ) -> bool {
        use std::io::ErrorKind::{BrokenPipe, ConnectionAborted, ConnectionReset};
        let bytes = self.frame(message, auth);
        match self.stream.write_all(&bytes) {
            Ok(()) => true,
            Err(e) if matches!(e.kind(), BrokenPipe | ConnectionReset | ConnectionAborted) => false,
            Err(e) => panic!("{e}"),
        }
    }

    /// Sends `bytes` as they are.
    pub fn write(&mut self, bytes: &[u8]) {
        self.stream
            .write_all(bytes)
            .unwrap_or_else(|e| panic!("{e}"));
    }

    /// Sends `bytes` and returns the next answer.
    pub fn exchange(&mut self, bytes: &[u8]) -> ApplianceMessage {
        self.write(bytes);
        self.next_answer()
    }

    /// Reads what arrives until `deadline`; false once the appliance closed the link.
    fn read_until(&mut self, deadline: Instant) -> bool {
        let mut buf = [0u8; 4096];
        while Instant::now() < deadline {
            let n = match self.stream.read(&mut buf) {
                Ok(0) => return false,
                Ok(n) => n,
                Err(_) => continue,
            };
            for &b in &buf[..n] {
                if let Some(Ok(body)) = self.reader.push(b)
                    && let Ok(frame) = decode_body::<ApplianceFrame>(body)
                {
                    self.pending.push_back(frame.message);
                }
            }
            if !self.pending.is_empty() {
                return true;
            }
        }
        true
    }

    /// The next message from the appliance, waiting up to 3 s (a panic after that).
    pub fn next_answer(&mut self) -> ApplianceMessage {
        let deadline = Instant::now() + Duration::from_secs(3);
        while self.pending.is_empty() {
            assert!(Instant::now() < deadline, "no answer within 3 s");
            assert!(self.read_until(deadline), "the appliance closed the link");
        }
        self.pending
            .pop_front()
            .unwrap_or_else(|| panic!("no message"))
    }

    /// Everything the appliance says within `within`.
    pub fn answers(&mut self, within: Duration) -> Vec<ApplianceMessage> {
        let deadline = Instant::now() + within;
        while Instant::now() < deadline && self.read_until(deadline) {}
        self.pending.drain(..).collect()
    }

    /// Whether the appliance closes the connection within `within` (what it says meanwhile is
    /// kept for [`RawLink::answers`]).
    pub fn closed_within(&mut self, within: Duration) -> bool {
        let deadline = Instant::now() + within;
        while Instant::now() < deadline {
            if !self.read_until(deadline) {
                return true;
            }
        }
        false
    }

    /// The code of the nack answering `seq` within 300 ms (seq 0: a frame the appliance could
    /// not read).
    pub fn refusal(&mut self, seq: u32) -> Option<ErrorCode> {
        self.answers(Duration::from_millis(300))
            .into_iter()
            .find_map(|m| match m {
                ApplianceMessage::Nack { seq: s, code, .. } if s == seq => Some(code),
                _ => None,
            })
    }

    /// The appliance's state (an unsigned status request).
    pub fn state(&mut self) -> ApplianceState {
        self.send(&HostMessage::GetStatus, None);
        self.answers(Duration::from_millis(300))
            .into_iter()
            .find_map(|m| match m {
                ApplianceMessage::Status(s) => Some(s.state),
                _ => None,
            })
            .unwrap_or_else(|| panic!("no status"))
    }
}
