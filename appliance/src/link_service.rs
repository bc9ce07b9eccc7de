//! The kerf link's session, on a thread of its own at normal priority: it takes the links' bytes,
//! frames them, checks each frame (handshake, signature, replay counter, made durable on disk
//! first) with the core's [`Authenticator`], and hands only the checked commands to the real-time
//! loop through a bounded queue; the loop's replies come back through another, and this thread
//! encodes them and queues them for the links' writers. The FRI loop never frames, verifies,
//! waits for the disk or encodes a reply.
//!
//! One session serves every link: the connection whose `Hello` opened it owns it, and what the
//! core says unasked (a plan's verdict) goes there. A connection has [`HANDSHAKE_TIMEOUT_MS`] to
//! authenticate; one that does not, or that only sends refused frames, is closed with the reason.
//! While the authenticated host is live (a frame within the heartbeat timeout), a new TCP
//! connection is refused with `LinkBusy`. Each round takes a bounded number of reads and frames
//! per link, so that one link cannot starve the other; the queue to the loop is bounded and never
//! waited on, and a full one holds the reading, and with it the sender.

extern crate std;

use std::string::{String, ToString};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{Receiver, SyncSender, TryRecvError, TrySendError};
use std::time::{Duration, Instant};
use std::vec::Vec;

use kerf_protocol::link::codes::ErrorCode;
use kerf_protocol::link::frame::{FrameReader, MAX_FRAME_LEN, encode_appliance};
use kerf_protocol::link::is_hello;
use kerf_protocol::link::message::{ApplianceMessage, Capabilities};

use crate::auth_counter::CounterKeeper;
use crate::core::session::{Authenticator, Checked, Command, Replies};
use crate::event_log::{Entry, LogWriter, NoteLimiter, Source, note_text};
use crate::link::{Chunk, Link, LinkEvent};

/// How long a new connection (TCP), or a session opened by a `Hello`, has to authenticate with
/// its first signed frame before it is closed, ms.
pub const HANDSHAKE_TIMEOUT_MS: u64 = 1_000;
/// Checked commands queued for the loop (it takes [`COMMANDS_PER_CYCLE`] a cycle).
pub const COMMAND_QUEUE: usize = 16;
/// Reply batches queued from the loop (one per command, and the verdicts).
pub const REPLY_QUEUE: usize = 2 * COMMAND_QUEUE + 8;
/// Commands the loop takes per cycle.
pub const COMMANDS_PER_CYCLE: usize = 16;
/// Link events (reads of at most [`crate::link::CHUNK_LEN`] bytes) taken per link and round.
const EVENTS_PER_ROUND: usize = 8;
/// Frames checked per link and round.
const FRAMES_PER_ROUND: usize = 16;
/// Refused frames after which a connection that has not authenticated is closed.
const UNAUTHENTICATED_REFUSALS: u32 = 16;
/// How long a round with nothing to do sleeps.
const IDLE_SLEEP: Duration = Duration::from_millis(1);

/// What the link thread hands the loop.
#[derive(Debug)]
#[allow(clippy::large_enum_variant)] // by value through a preallocated queue: a box would allocate
pub enum ToLoop {
    /// A checked command from connection `generation` of link `link`.
    Command {
        /// The link's index.
        link: usize,
        /// Its connection.
        generation: u32,
        /// The command.
        command: Command,
    },
    /// A signed command's counter could not be saved: the disk failed (the command is dropped).
    CounterNotSaved,
}

/// What the loop hands the link thread.
#[derive(Debug)]
#[allow(clippy::large_enum_variant)] // by value through a preallocated queue: a box would allocate
pub enum FromLoop {
    /// The machine's replies to a command, for the connection it came on.
    Replies {
        /// The link's index.
        link: usize,
        /// Its connection.
        generation: u32,
        /// The replies.
        replies: Replies,
    },
    /// What the machine tells the host unasked, for the session's owner.
    Unsolicited(ApplianceMessage),
}

/// The link thread's view of one link's current connection.
struct LinkState {
    tcp: bool,
    generation: Option<u32>,
    reader: FrameReader,
    /// A read not yet consumed, and how far.
    pending: Option<(Chunk, usize)>,
    /// When the connection must have authenticated by.
    deadline_ms: Option<u64>,
    /// The last frame of the authenticated session.
    last_frame_ms: u64,
    /// Frames refused on this connection.
    refusals: u32,
}

impl LinkState {
    fn new(tcp: bool) -> Self {
        Self {
            tcp,
            generation: None,
            reader: FrameReader::new(),
            pending: None,
            deadline_ms: None,
            last_frame_ms: 0,
            refusals: 0,
        }
    }

    /// Connection `generation` is the link's current one from `now_ms`.
    fn connect(&mut self, generation: u32, now_ms: u64) {
        self.generation = Some(generation);
        self.reader.clear();
        self.pending = None;
        self.refusals = 0;
        // A TCP connection must authenticate in time; a serial port is open all the time, and
        // its clock starts with a Hello.
        self.deadline_ms = self.tcp.then_some(now_ms + HANDSHAKE_TIMEOUT_MS);
    }

    /// The connection was closed here (TCP), or its session ended (serial).
    fn end(&mut self) {
        if self.tcp {
            self.generation = None;
        }
        self.reader.clear();
        self.pending = None;
        self.deadline_ms = None;
        self.refusals = 0;
    }
}

/// The link thread's state: the links, the session and the queues to and from the loop.
pub struct LinkService {
    links: Vec<Link>,
    states: Vec<LinkState>,
    auth: Authenticator,
    capabilities: Capabilities,
    /// The link and connection whose Hello opened the session.
    owner: Option<(usize, u32)>,
    /// A checked command the loop's full queue could not take yet.
    held: Option<ToLoop>,
    seq: u32,
    out: [u8; MAX_FRAME_LEN + 1],
    refusals: NoteLimiter,
    heartbeat_ms: u64,
    log: Arc<LogWriter>,
    counter: Arc<CounterKeeper>,
    start: Instant,
}

/// The loop's ends of the link thread's queues.
pub struct LoopEnds {
    /// Checked commands, oldest first.
    pub commands: Receiver<ToLoop>,
    /// Replies and unasked messages for the host.
    pub replies: SyncSender<FromLoop>,
}

impl LinkService {
    /// A service over `links` with the session `auth`, which publishes `capabilities` in its
    /// `Welcome` and holds a host live for `heartbeat_ms` after its last frame.
    pub fn new(
        links: Vec<Link>,
        auth: Authenticator,
        capabilities: Capabilities,
        heartbeat_ms: u64,
        log: Arc<LogWriter>,
        counter: Arc<CounterKeeper>,
    ) -> Self {
        let states = links
            .iter()
            .map(|l| LinkState::new(l.name().starts_with("tcp://")))
            .collect();
        Self {
            links,
            states,
            auth,
            capabilities,
            owner: None,
            held: None,
            seq: 0,
            out: [0; MAX_FRAME_LEN + 1],
            refusals: NoteLimiter::default(),
            heartbeat_ms,
            log,
            counter,
            start: Instant::now(),
        }
    }

    /// What each link serves on.
    pub fn link_names(&self) -> Vec<String> {
        self.links.iter().map(|l| l.name().to_string()).collect()
    }

    fn now_ms(&self) -> u64 {
        self.start.elapsed().as_millis() as u64
    }

    /// Serves the links until `stop` is set or the loop's ends are dropped; times in the event
    /// log count from `start`, as the loop's do.
    pub fn run(
        mut self,
        stop: &AtomicBool,
        start: Instant,
        to_loop: SyncSender<ToLoop>,
        from_loop: Receiver<FromLoop>,
    ) {
        self.start = start;
        while !stop.load(Ordering::Relaxed) {
            let mut busy = false;
            if let Some(item) = self.held.take()
                && !self.hand_over(&to_loop, item)
            {
                return;
            }
            loop {
                match from_loop.try_recv() {
                    Ok(reply) => {
                        busy = true;
                        self.deliver(reply);
                    }
                    Err(TryRecvError::Empty) => break,
                    Err(TryRecvError::Disconnected) => return,
                }
            }
            for index in 0..self.links.len() {
                match self.serve(index, &to_loop) {
                    Some(worked) => busy |= worked,
                    None => return,
                }
            }
            if !busy {
                std::thread::sleep(IDLE_SLEEP);
            }
        }
    }

    /// Queues `item` for the loop without waiting (a waiting sender would make the loop's
    /// receive wake it, a lock in the real-time thread): a full queue holds it, and with it the
    /// reading, until the loop has taken some. False once the loop is gone.
    fn hand_over(&mut self, to_loop: &SyncSender<ToLoop>, item: ToLoop) -> bool {
        match to_loop.try_send(item) {
            Ok(()) => true,
            Err(TrySendError::Full(item)) => {
                self.held = Some(item);
                true
            }
            Err(TrySendError::Disconnected(_)) => false,
        }
    }

    /// Sends what the loop handed back.
    fn deliver(&mut self, reply: FromLoop) {
        match reply {
            FromLoop::Replies {
                link,
                generation,
                replies,
            } => self.send(link, generation, &replies),
            FromLoop::Unsolicited(message) => {
                if let Some((link, generation)) = self.owner {
                    self.send(link, generation, core::slice::from_ref(&message));
                }
            }
        }
    }

    /// Encodes and queues `replies` for connection `generation` of link `index`; each refusal is
    /// counted and on record (a note per 100 ms at most, with the count of those it stands for).
    fn send(&mut self, index: usize, generation: u32, replies: &[ApplianceMessage]) {
        for reply in replies {
            if let ApplianceMessage::Nack { seq, code, detail } = reply {
                if let Some(state) = self.states.get_mut(index)
                    && state.generation == Some(generation)
                {
                    state.refusals += 1;
                }
                let now = self.now_ms();
                if let Some(more) = self.refusals.admit(now)
                    && let Some(link) = self.links.get(index)
                {
                    self.log.push(
                        Source::Link,
                        None,
                        now,
                        Entry::Refused {
                            link: note_text(link.name()),
                            sequence: *seq,
                            code: *code,
                            detail: *detail,
                            count: more,
                        },
                    );
                }
            }
            self.seq = self.seq.wrapping_add(1);
            if let (Ok(n), Some(link)) = (
                encode_appliance(self.seq, reply, &mut self.out),
                self.links.get(index),
            ) {
                link.send(generation, &self.out[..n]);
            }
        }
    }

    /// One round of link `index`: its events and frames, a bounded number of each, then its
    /// deadlines. `Some(true)` when it had something to do; `None` once the loop is gone.
    fn serve(&mut self, index: usize, to_loop: &SyncSender<ToLoop>) -> Option<bool> {
        let mut busy = false;
        let mut frames = 0;
        for _ in 0..EVENTS_PER_ROUND {
            if frames >= FRAMES_PER_ROUND || self.held.is_some() {
                break;
            }
            let state = &mut self.states[index];
            if state.pending.is_none() {
                let Some(event) = self.links[index].try_recv() else {
                    break;
                };
                busy = true;
                let now = self.now_ms();
                match event {
                    LinkEvent::Connected { generation, .. } => {
                        self.states[index].connect(generation, now);
                        if self.owner.is_some_and(|(i, _)| i == index) {
                            self.auth.close();
                            self.owner = None;
                        }
                    }
                    LinkEvent::Closed { generation } => {
                        let state = &mut self.states[index];
                        if state.generation == Some(generation) {
                            state.generation = None;
                            state.reader.clear();
                        }
                        if self.owner == Some((index, generation)) {
                            self.auth.close();
                            self.owner = None;
                        }
                    }
                    LinkEvent::Bytes { generation, bytes } => {
                        let state = &mut self.states[index];
                        if state.generation == Some(generation) {
                            state.pending = Some((bytes, 0));
                        }
                    }
                }
                continue;
            }
            let Some(generation) = state.generation else {
                state.pending = None;
                continue;
            };
            let Some((bytes, mut at)) = state.pending.take() else {
                continue;
            };
            while at < bytes.len() && frames < FRAMES_PER_ROUND && self.held.is_none() {
                let byte = bytes[at];
                at += 1;
                let Some(frame) = self.states[index].reader.push(byte) else {
                    continue;
                };
                frames += 1;
                // The body leaves the reader's buffer, which the checks below cannot borrow.
                let mut body = [0u8; MAX_FRAME_LEN + 1];
                let length = frame.map(|b| {
                    body[..b.len()].copy_from_slice(b);
                    b.len()
                });
                if !self.frame(index, generation, length.map(|n| &body[..n]), to_loop) {
                    return None;
                }
            }
            if at < bytes.len() {
                self.states[index].pending = Some((bytes, at));
            }
        }
        self.expire(index);
        let authenticated = self.authenticated_on(index);
        let fresh = self
            .now_ms()
            .saturating_sub(self.states[index].last_frame_ms)
            <= self.heartbeat_ms;
        self.links[index].set_session_live(authenticated && fresh);
        Some(busy)
    }

    /// Checks one frame of connection `generation` of link `index`: answered here, or its
    /// command handed to the loop. False once the loop is gone.
    fn frame(
        &mut self,
        index: usize,
        generation: u32,
        frame: Result<&[u8], kerf_protocol::link::frame::FrameError>,
        to_loop: &SyncSender<ToLoop>,
    ) -> bool {
        let here = (index, generation);
        let body = frame.ok();
        let hello = body.is_some_and(is_hello);
        let live_elsewhere = self.owner.is_some_and(|o| o != here) && self.auth.is_authenticated();
        let answer = |code| {
            Checked::Answer(ApplianceMessage::Nack {
                seq: 0,
                code,
                detail: 0,
            })
        };
        let checked = if body.is_none() {
            // A frame the reader refused: nacked with its code, nothing else.
            self.auth.check(frame, &self.capabilities)
        } else if hello && live_elsewhere {
            answer(ErrorCode::LinkBusy)
        } else if !hello && self.owner != Some(here) {
            answer(ErrorCode::NoHandshake)
        } else {
            if hello {
                self.auth.close();
                self.owner = Some(here);
                self.states[index].deadline_ms = Some(self.now_ms() + HANDSHAKE_TIMEOUT_MS);
            }
            // A signed command is handled only once its counter is on disk.
            if let Some(counter) = body.and_then(|b| self.auth.counter_to_accept(b))
                && let Err(e) = self.counter.cover(counter)
            {
                self.log.note(
                    Source::Process,
                    self.now_ms(),
                    format_args!("cannot save the authentication counter: {e}"),
                );
                return self.hand_over(to_loop, ToLoop::CounterNotSaved);
            }
            let checked = self.auth.check(frame, &self.capabilities);
            if self.auth.is_authenticated() {
                let now = self.now_ms();
                let state = &mut self.states[index];
                state.deadline_ms = None;
                state.refusals = 0;
                state.last_frame_ms = now;
            }
            checked
        };
        match checked {
            Checked::Answer(reply) => {
                self.send(index, generation, core::slice::from_ref(&reply));
                true
            }
            Checked::Command(command) => self.hand_over(
                to_loop,
                ToLoop::Command {
                    link: index,
                    generation,
                    command,
                },
            ),
        }
    }

    /// Whether link `index`'s current connection carries the authenticated session.
    fn authenticated_on(&self, index: usize) -> bool {
        self.owner.is_some_and(|(i, g)| {
            i == index && Some(g) == self.states[index].generation && self.auth.is_authenticated()
        })
    }

    /// Closes link `index`'s connection, with the reason, when it did not authenticate in time or
    /// only sends refused frames; the session it opened with it.
    fn expire(&mut self, index: usize) {
        let authenticated = self.authenticated_on(index);
        let state = &self.states[index];
        let expired = state.deadline_ms.is_some_and(|d| self.now_ms() >= d);
        let abusive = !authenticated && state.refusals >= UNAUTHENTICATED_REFUSALS;
        let Some(generation) = state.generation else {
            return;
        };
        if !(expired || abusive) {
            return;
        }
        let nack = ApplianceMessage::Nack {
            seq: 0,
            code: ErrorCode::HandshakeTimeout,
            detail: 0,
        };
        self.send(index, generation, core::slice::from_ref(&nack));
        self.links[index].close(generation);
        if self.owner.is_some_and(|(i, _)| i == index) {
            self.auth.close();
            self.owner = None;
        }
        self.states[index].end();
    }
}
