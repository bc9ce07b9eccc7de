//! The appliance's end of the kerf link: one received frame in, the replies out, in two parts
//! that can run apart: the [`Authenticator`] (the link's checks, which never touch the machine)
//! and [`dispatch`] (the machine's decision).
//!
//! In order: a frame the reader refused (too long, bad COBS, bad CRC) is nacked with its code and
//! sequence 0; a handshake with another protocol version or schema is refused by what differs,
//! read before the rest is decoded; a body that does not decode is nacked; every command before a
//! successful `Hello` is refused; a tagged frame must verify with a counter above every one
//! accepted before (the counter survives restarts through [`Authenticator::last_counter`]; the
//! caller makes [`Authenticator::counter_to_accept`] durable first), and the commands that
//! [`HostMessage::requires_auth`] names must be tagged (an untagged abort of a cut in progress is
//! taken as a hold: stopping never waits for a key); then the [`Machine`] decides. Every refusal is a nack with a
//! code, and none changes the machine's state.
//!
//! The session is bound to the connection it was opened on: the host's first tagged frame after
//! the handshake authenticates it, and from then on every frame on that connection is the host's
//! sign of life (the dead-man). Frames on a session not yet authenticated never are: a stranger
//! who connects while the host is away can read the status, but cannot keep a cut going.

use core::borrow::BorrowMut;

use heapless::Vec;
use kerf_protocol::link::codes::ErrorCode;
use kerf_protocol::link::frame::{FrameError, HostFrame, MAX_FRAME_LEN, authenticate, decode_body};
use kerf_protocol::link::message::{
    ApplianceMessage, Capabilities, HostMessage, Identity, Welcome, WorkEnvelope,
};
use kerf_protocol::link::{LinkKey, PROTOCOL_VERSION, ReplayGuard, SCHEMA_HASH, peek_handshake};

use super::interface::Inputs;
use super::limits::Limits;
use super::machine::Machine;
use super::store::{CAPACITY, Store};

/// The replies to one frame (at most an ack and a status).
pub type Replies = Vec<ApplianceMessage, 2>;

/// The link session in one place: the [`Authenticator`]'s checks, then [`dispatch`] to the
/// machine (for a loop that does both; the appliance process runs the checks on its link thread).
#[derive(Debug, Clone)]
pub struct Session {
    auth: Authenticator,
}

/// What the appliance tells the host it accepts.
pub fn capabilities(limits: &Limits) -> Capabilities {
    Capabilities {
        max_points: CAPACITY as u32,
        max_frame_len: MAX_FRAME_LEN as u16,
        envelope: WorkEnvelope {
            min_mm: limits.envelope_min_mm.map(|v| v as f32),
            max_mm: limits.envelope_max_mm.map(|v| v as f32),
        },
        max_feed_mm_s: limits.feed_mm_s[1] as f32,
        spindle_rpm: limits.spindle_rpm,
        max_tilt_deg: limits.max_tilt_deg as f32,
        max_depth_mm: limits.max_depth_mm as f32,
        cutter_radius_mm: limits.cutter_radius_mm as f32,
        max_segment_mm: limits.max_segment_mm as f32,
        tool: limits.tool(),
        tool_tip_tolerance_mm: limits.tool_tip_tolerance_mm as f32,
    }
}

fn one(message: ApplianceMessage) -> Replies {
    let mut r = Replies::new();
    // Capacity two: one always fits.
    let _ = r.push(message);
    r
}

/// A nack of frame `seq` with `code` and `detail`, as the only reply.
pub fn nack(seq: u32, code: ErrorCode, detail: u32) -> Replies {
    one(ApplianceMessage::Nack { seq, code, detail })
}

/// A frame the [`Authenticator`] checked: answered at once, or a command for the machine.
#[derive(Debug, Clone, PartialEq)]
#[allow(clippy::large_enum_variant)] // by value through a preallocated queue: a box would allocate
pub enum Checked {
    /// The only reply; the machine is not asked (a refusal, or the `Welcome` to a handshake).
    Answer(ApplianceMessage),
    /// A command that passed every check of the link, for [`dispatch`].
    Command(Command),
}

/// A host command that passed the link's checks (framing, handshake, signature, counter).
#[derive(Debug, Clone, PartialEq)]
pub struct Command {
    /// The frame's sequence number, which the reply acknowledges.
    pub seq: u32,
    /// What the host asks.
    pub request: Request,
    /// Whether it came on an authenticated session: the host's sign of life (the dead-man).
    pub from_host: bool,
    /// Whether the host asked for the status with it (`GetStatus`).
    pub wants_status: bool,
}

/// What a checked command asks of the machine.
#[derive(Debug, Clone, PartialEq)]
#[allow(clippy::large_enum_variant)] // by value through a preallocated queue: a box would allocate
pub enum Request {
    /// A command signed where it must be.
    Message(HostMessage),
    /// An abort without a signature: taken as a hold of a cut that can hold (stopping never
    /// waits for a key), refused otherwise.
    UnsignedAbort,
}

/// The link's checks of each frame: framing, handshake, signature and replay counter, and the
/// session bound to the connection it was opened on. It never touches the machine, so that it
/// can run apart from the real-time loop.
#[derive(Debug, Clone)]
pub struct Authenticator {
    key: LinkKey,
    guard: ReplayGuard,
    open: bool,
    authenticated: bool,
    device: Identity,
}

impl Authenticator {
    /// A closed session with the link key and the last counter accepted before (from storage).
    pub fn new(key: LinkKey, last_counter: u64, device: Identity) -> Self {
        Self {
            key,
            guard: ReplayGuard::new(last_counter),
            open: false,
            authenticated: false,
            device,
        }
    }

    /// The last authentication counter accepted (to persist across restarts).
    pub fn last_counter(&self) -> u64 {
        self.guard.last_accepted()
    }

    /// The link dropped: the next command must be a `Hello` again.
    pub fn close(&mut self) {
        self.open = false;
        self.authenticated = false;
    }

    /// Whether a handshake succeeded on this link.
    pub fn is_open(&self) -> bool {
        self.open
    }

    /// Whether the host authenticated this session (a verified tagged frame since the handshake).
    pub fn is_authenticated(&self) -> bool {
        self.authenticated
    }

    /// The counter that checking `body` (a frame's body as the reader delivered it) would accept:
    /// `Some` only for an authentic, signed frame with a fresh counter. The caller makes that
    /// counter durable before it hands the frame to [`Authenticator::check`].
    pub fn counter_to_accept(&self, body: &[u8]) -> Option<u64> {
        let frame = decode_body::<HostFrame>(body).ok()?;
        let auth = frame.auth?;
        let mut guard = self.guard;
        authenticate(&self.key, &mut guard, body, &frame).ok()?;
        (guard.last_accepted() == auth.counter).then_some(auth.counter)
    }

    /// Checks one frame as the reader delivered it; `capabilities` go into the `Welcome`.
    pub fn check(
        &mut self,
        frame: Result<&[u8], FrameError>,
        capabilities: &Capabilities,
    ) -> Checked {
        let refuse = |seq, code| {
            Checked::Answer(ApplianceMessage::Nack {
                seq,
                code,
                detail: 0,
            })
        };
        let body = match frame {
            Ok(body) => body,
            Err(e) => return refuse(0, e.code()),
        };
        if let Some((version, hash)) = peek_handshake(body) {
            if version != PROTOCOL_VERSION {
                return Checked::Answer(ApplianceMessage::Nack {
                    seq: 0,
                    code: ErrorCode::VersionMismatch,
                    detail: u32::from(PROTOCOL_VERSION),
                });
            }
            if hash != SCHEMA_HASH {
                return refuse(0, ErrorCode::SchemaMismatch);
            }
        }
        let Ok(frame) = decode_body::<HostFrame>(body) else {
            return refuse(0, ErrorCode::FrameMalformed);
        };
        let seq = frame.seq;
        if let HostMessage::Hello(_) = frame.message {
            self.open = true;
            self.authenticated = false;
            return Checked::Answer(ApplianceMessage::Welcome(Welcome {
                protocol_version: PROTOCOL_VERSION,
                schema_hash: SCHEMA_HASH,
                device: self.device.clone(),
                capabilities: *capabilities,
                last_auth_counter: self.guard.last_accepted(),
            }));
        }
        if !self.open {
            return refuse(seq, ErrorCode::NoHandshake);
        }
        let wants_status = frame.message == HostMessage::GetStatus;
        let request = match authenticate(&self.key, &mut self.guard, body, &frame) {
            Ok(()) => Request::Message(frame.message),
            Err(ErrorCode::AuthMissing) if frame.message == HostMessage::Abort => {
                Request::UnsignedAbort
            }
            Err(code) => return refuse(seq, code),
        };
        self.authenticated |= frame.auth.is_some();
        Checked::Command(Command {
            seq,
            request,
            from_host: self.authenticated,
            wants_status,
        })
    }
}

/// Hands a checked command to the machine: the host's sign of life first, then the machine
/// decides; the replies are an ack (with the status when asked) or a nack with the machine's
/// reason. A refusal changes nothing in the machine.
pub fn dispatch<S: BorrowMut<Store>>(
    command: &Command,
    machine: &mut Machine<S>,
    inputs: &Inputs,
    now_ms: u64,
) -> Replies {
    let seq = command.seq;
    let message = match &command.request {
        Request::Message(m) => m,
        Request::UnsignedAbort if machine.holdable() => &HostMessage::Hold,
        Request::UnsignedAbort => return nack(seq, ErrorCode::AuthMissing, 0),
    };
    if command.from_host {
        machine.host_alive(now_ms);
    }
    let mut replies = Replies::new();
    match machine.handle(message, now_ms) {
        Ok(()) => {
            let _ = replies.push(ApplianceMessage::Ack { seq });
            if command.wants_status {
                let _ = replies.push(ApplianceMessage::Status(machine.status(inputs)));
            }
        }
        Err(refusal) => {
            let _ = replies.push(ApplianceMessage::Nack {
                seq,
                code: refusal.code,
                detail: refusal.detail,
            });
        }
    }
    replies
}

impl Session {
    /// A closed session with the link key and the last counter accepted before (from storage).
    pub fn new(key: LinkKey, last_counter: u64, device: Identity) -> Self {
        Self {
            auth: Authenticator::new(key, last_counter, device),
        }
    }

    /// The last authentication counter accepted (to persist across restarts).
    pub fn last_counter(&self) -> u64 {
        self.auth.last_counter()
    }

    /// The link dropped: the next command must be a `Hello` again.
    pub fn close(&mut self) {
        self.auth.close();
    }

    /// Whether a handshake succeeded on this link.
    pub fn is_open(&self) -> bool {
        self.auth.is_open()
    }

    /// Whether the host authenticated this session (a verified tagged frame since the handshake).
    pub fn is_authenticated(&self) -> bool {
        self.auth.is_authenticated()
    }

    /// See [`Authenticator::counter_to_accept`].
    pub fn counter_to_accept(&self, body: &[u8]) -> Option<u64> {
        self.auth.counter_to_accept(body)
    }

    /// What the machine has to tell the host unasked, after a poll: the verdict on a committed or
    /// checked plan once its validation ends.
    pub fn unsolicited<S: BorrowMut<Store>>(
        &self,
        machine: &mut Machine<S>,
    ) -> Option<ApplianceMessage> {
        machine.take_verdict().map(ApplianceMessage::Verdict)
    }

    /// Handles one frame as the reader delivered it: the link's checks, then the machine.
    pub fn receive<S: BorrowMut<Store>>(
        &mut self,
        frame: Result<&[u8], FrameError>,
        machine: &mut Machine<S>,
        inputs: &Inputs,
        now_ms: u64,
    ) -> Replies {
        match self.auth.check(frame, &capabilities(machine.limits())) {
            Checked::Answer(reply) => one(reply),
            Checked::Command(command) => dispatch(&command, machine, inputs, now_ms),
        }
    }
}
