//! The host's end of the kerf link: the handshake, requests answered by an ack or a nack (sent
//! again on a timeout, and at once when a frame either way arrived damaged), signed commands with
//! a counter above the appliance's, streaming a plan in chunks that shrink on a noisy line and
//! grow back on a clean one, waiting for its verdict, and the appliance's status.
//!
//! The link is any byte stream: TCP, a serial port, or a pseudo-terminal. A thread reads it and
//! hands the bytes over a channel, so every wait here has a deadline and a dropped link is an
//! error that says so, never a hang.

use std::collections::VecDeque;
use std::io::{Read, Write};
use std::net::{TcpStream, ToSocketAddrs};
use std::path::Path;
use std::sync::mpsc::{Receiver, RecvTimeoutError, channel};
use std::time::{Duration, Instant};

use kerf_protocol::link::codes::ErrorCode;
use kerf_protocol::link::frame::{
    ApplianceFrame, FrameReader, MAX_FRAME_LEN, decode_body, encode_host,
};
use kerf_protocol::link::message::{
    ApplianceMessage, ApplianceState, Hello, HostMessage, Identity, PlanHeader, PlanParameters,
    PlanRef, PlanVerdict, Status, Welcome,
};
use kerf_protocol::link::toolpath::{ChunkEncoder, PlanDigest, QuantizedPoint};
use kerf_protocol::link::{LinkKey, PROTOCOL_VERSION, SCHEMA_HASH};

/// How long a request waits for its ack or nack before it is sent again.
pub const REPLY_TIMEOUT: Duration = Duration::from_millis(500);
/// How many times a request goes unanswered before the link counts as lost.
pub const ATTEMPTS: usize = 3;
/// How many times a request may be resent because a frame arrived damaged (the line is alive,
/// only noisy) before the line counts as too noisy to use.
pub const DAMAGED_RESENDS: usize = 24;
/// How long the verdict on a committed plan may take (validation runs a slice per cycle).
pub const VERDICT_TIMEOUT: Duration = Duration::from_secs(10);
/// Point data per chunk on a clean line, bytes (a chunk frame stays well under the frame limit).
const CHUNK_DATA: usize = 512;
/// The smallest chunk a noisy line shrinks them to, bytes: each damaged chunk halves the size of
/// the next ones, each run of [`CLEAN_CHUNKS_TO_GROW`] clean chunks doubles it back.
const CHUNK_DATA_MIN: usize = 32;
/// Chunks acked at the first attempt before the chunk size doubles again.
const CLEAN_CHUNKS_TO_GROW: usize = 8;

/// Why a link operation failed.
#[derive(Debug, Clone, PartialEq)]
pub enum LinkError {
    /// The link could not be opened.
    Open(String),
    /// The link closed or failed.
    Lost(String),
    /// No answer after every attempt.
    Timeout(&'static str),
    /// The line damaged a request or its answers every time it was resent.
    Noisy(&'static str),
    /// The plan was committed but its verdict did not come within [`VERDICT_TIMEOUT`], and the
    /// status does not show it loaded.
    NoVerdict,
    /// The appliance speaks another protocol version or schema.
    Mismatch(String),
    /// The appliance refused a request.
    Refused {
        /// What was asked.
        what: &'static str,
        /// Why.
        code: ErrorCode,
        /// The code's detail (e.g. the open interlocks' bits, the next expected point).
        detail: u32,
    },
    /// Something answered that the protocol does not allow here.
    Unexpected(String),
}

impl std::fmt::Display for LinkError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            LinkError::Open(e) => write!(f, "cannot open the kerf link: {e}"),
            LinkError::Lost(e) => write!(
                f,
                "the kerf link dropped: {e}; check the cable or the address, then `kerf status`"
            ),
            LinkError::Timeout(what) => write!(
                f,
                "no answer to {what} after {ATTEMPTS} attempts of {} ms; is the appliance running?",
                REPLY_TIMEOUT.as_millis()
            ),
            LinkError::Noisy(what) => write!(
                f,
                "the line damaged {what} or its answer {DAMAGED_RESENDS} times in a row; check the cable, its shielding and the baud rate"
            ),
            LinkError::NoVerdict => write!(
                f,
                "the appliance acknowledged the plan but sent no verdict within {} s (lost on a noisy line, or the appliance stopped), and its status does not show the plan loaded: send the plan again",
                VERDICT_TIMEOUT.as_secs()
            ),
            LinkError::Mismatch(e) => write!(f, "{e}"),
            LinkError::Refused { what, code, detail } => {
                write!(f, "the appliance refused {what}: {code} (detail {detail})")
            }
            LinkError::Unexpected(e) => write!(f, "unexpected answer: {e}"),
        }
    }
}

impl std::error::Error for LinkError {}

/// What [`Client::receive`] saw.
enum Incoming {
    Message(Box<ApplianceMessage>),
    Damaged,
    Nothing,
}

/// An open kerf link.
pub struct Client {
    writer: Box<dyn Write + Send>,
    incoming: Receiver<Result<Vec<u8>, String>>,
    reader: FrameReader,
    pending: VecDeque<ApplianceMessage>,
    key: LinkKey,
    seq: u32,
    counter: u64,
    /// A TCP link's socket, shut down on [`Client::close`] and on drop (its reader thread holds
    /// a clone of it that would otherwise keep it open).
    tcp: Option<TcpStream>,
    /// What the appliance said in the handshake.
    pub welcome: Option<Welcome>,
    /// Requests sent again (after a timeout or a damaged frame either way) since the link opened.
    pub retransmissions: u32,
}

impl Drop for Client {
    fn drop(&mut self) {
        self.close();
    }
}

impl Client {
    /// A link over `reader` and `writer` (the two directions of one byte stream), signing with
    /// `key`; nothing is sent until [`Client::handshake`].
    pub fn over(
        mut reader: Box<dyn Read + Send>,
        writer: Box<dyn Write + Send>,
        key: LinkKey,
    ) -> Client {
        let (tx, incoming) = channel();
        // Reads until the stream ends or fails, which it reports once and stops: a closed stream
        // reads as empty at once, forever.
        std::thread::spawn(move || {
            let mut buf = [0u8; 1024];
            loop {
                let end = match reader.read(&mut buf) {
                    Ok(0) => "closed by the appliance".to_string(),
                    Ok(n) => {
                        if tx.send(Ok(buf[..n].to_vec())).is_err() {
                            return;
                        }
                        continue;
                    }
                    Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
                    Err(e) if e.kind() == std::io::ErrorKind::TimedOut => continue,
                    Err(e) => e.to_string(),
                };
                tx.send(Err(end)).ok();
                return;
            }
        });
        Client {
            writer,
            incoming,
            reader: FrameReader::new(),
            pending: VecDeque::new(),
            key,
            seq: 0,
            counter: 0,
            tcp: None,
            welcome: None,
            retransmissions: 0,
        }
    }

    /// Closes the link (a TCP connection is shut down at once; the appliance sees the host go).
    pub fn close(&mut self) {
        if let Some(s) = self.tcp.take() {
            s.shutdown(std::net::Shutdown::Both).ok();
        }
    }

    /// Connects over TCP to `address` (`HOST:PORT`).
    pub fn tcp(address: &str, key: LinkKey) -> Result<Client, LinkError> {
        let open = |e: String| LinkError::Open(format!("tcp://{address}: {e}"));
        let target = address
            .to_socket_addrs()
            .map_err(|e| open(e.to_string()))?
            .next()
            .ok_or_else(|| open("no address".into()))?;
        let stream = TcpStream::connect_timeout(&target, Duration::from_secs(3))
            .map_err(|e| open(e.to_string()))?;
        stream.set_nodelay(true).ok();
        let reader = stream.try_clone().map_err(|e| open(e.to_string()))?;
        let handle = stream.try_clone().map_err(|e| open(e.to_string()))?;
        let mut client = Client::over(Box::new(reader), Box::new(stream), key);
        client.tcp = Some(handle);
        Ok(client)
    }

    /// Opens the serial port at `path` at `baud`, 8N1, no flow control.
    pub fn serial(path: &Path, baud: u32, key: LinkKey) -> Result<Client, LinkError> {
        let open = |e: String| LinkError::Open(format!("serial port {}: {e}", path.display()));
        let port = tokio_serial::new(path.to_string_lossy(), baud)
            .timeout(Duration::from_millis(100))
            .open()
            .map_err(|e| open(e.to_string()))?;
        let reader = port.try_clone().map_err(|e| open(e.to_string()))?;
        Ok(Client::over(Box::new(reader), Box::new(port), key))
    }

    fn write(&mut self, message: &HostMessage, signed: bool) -> Result<u32, LinkError> {
        self.seq = self.seq.wrapping_add(1);
        let auth = if signed {
            self.counter += 1;
            Some((&self.key, self.counter))
        } else {
            None
        };
        let mut out = [0u8; MAX_FRAME_LEN + 1];
        let n = encode_host(self.seq, message, auth, &mut out)
            .map_err(|e| LinkError::Unexpected(format!("cannot encode {message:?}: {e:?}")))?;
        self.writer
            .write_all(&out[..n])
            .and_then(|()| self.writer.flush())
            .map_err(|e| LinkError::Lost(e.to_string()))?;
        Ok(self.seq)
    }

    /// The next message from the appliance, waiting until `deadline`; `None` at the deadline.
    pub fn next_message(
        &mut self,
        deadline: Instant,
    ) -> Result<Option<ApplianceMessage>, LinkError> {
        loop {
            match self.receive(deadline)? {
                Incoming::Message(m) => return Ok(Some(*m)),
                Incoming::Damaged => {}
                Incoming::Nothing => return Ok(None),
            }
        }
    }

    /// The next message, or word that a frame arrived damaged, waiting until `deadline`.
    fn receive(&mut self, deadline: Instant) -> Result<Incoming, LinkError> {
        loop {
            if let Some(m) = self.pending.pop_front() {
                return Ok(Incoming::Message(Box::new(m)));
            }
            let left = deadline.saturating_duration_since(Instant::now());
            let bytes = match self.incoming.recv_timeout(left) {
                Ok(Ok(bytes)) => bytes,
                Ok(Err(e)) => return Err(LinkError::Lost(e)),
                Err(RecvTimeoutError::Timeout) => return Ok(Incoming::Nothing),
                Err(RecvTimeoutError::Disconnected) => {
                    return Err(LinkError::Lost("the reader stopped".into()));
                }
            };
            let mut damaged = false;
            for b in bytes {
                // A frame that fails its CRC or does not decode is dropped, and said so.
                match self
                    .reader
                    .push(b)
                    .map(|frame| frame.map(decode_body::<ApplianceFrame>))
                {
                    Some(Ok(Ok(frame))) => self.pending.push_back(frame.message),
                    Some(_) => damaged = true,
                    None => {}
                }
            }
            if damaged && self.pending.is_empty() {
                return Ok(Incoming::Damaged);
            }
        }
    }

    /// Sends `message` (signed when the protocol requires it) and waits for its ack; sends it
    /// again on a timeout, at once when the appliance could not read it (a nack with sequence
    /// 0: a damaged frame) or when a frame from the appliance arrived damaged (it may have been
    /// the answer). Messages that arrive meanwhile and answer nothing (statuses, verdicts) are
    /// kept for [`Client::next_message`].
    ///
    /// A request sent again may have been carried out the first time: a chunk the appliance
    /// already has is answered with the next index it expects, which [`Client::send_plan`]
    /// takes as an ack; other commands are refused as out of state, which their callers check.
    pub fn request(&mut self, what: &'static str, message: &HostMessage) -> Result<(), LinkError> {
        self.request_within(what, message, message.requires_auth(), DAMAGED_RESENDS)
    }

    /// [`Client::request`], signed when `signed`, giving up with [`LinkError::Noisy`] after
    /// `damaged_resends` resends for damage.
    fn request_within(
        &mut self,
        what: &'static str,
        message: &HostMessage,
        signed: bool,
        damaged_resends: usize,
    ) -> Result<(), LinkError> {
        let mut kept = VecDeque::new();
        let (mut unanswered, mut damaged) = (0, 0);
        let outcome = loop {
            if unanswered >= ATTEMPTS {
                break Err(LinkError::Timeout(what));
            }
            if damaged > damaged_resends {
                break Err(LinkError::Noisy(what));
            }
            if unanswered + damaged > 0 {
                self.retransmissions += 1;
            }
            let seq = self.write(message, signed)?;
            let deadline = Instant::now() + REPLY_TIMEOUT;
            let answer = loop {
                let m = match self.receive(deadline)? {
                    Incoming::Nothing => break None,
                    // It may have been the answer: send the request again now.
                    Incoming::Damaged => break Some(Err(LinkError::Noisy(what))),
                    Incoming::Message(m) => *m,
                };
                match m {
                    ApplianceMessage::Ack { seq: s } if s == seq => break Some(Ok(())),
                    ApplianceMessage::Nack {
                        seq: s,
                        code,
                        detail,
                    } if s == seq => break Some(Err(LinkError::Refused { what, code, detail })),
                    // Seq 0: the request arrived damaged (CRC, framing); send it again.
                    ApplianceMessage::Nack { seq: 0, .. } => {
                        break Some(Err(LinkError::Noisy(what)));
                    }
                    ApplianceMessage::Ack { .. } | ApplianceMessage::Nack { .. } => {}
                    other => kept.push_back(other),
                }
            };
            match answer {
                None => unanswered += 1,
                Some(Err(LinkError::Noisy(_))) => damaged += 1,
                Some(done) => break done,
            }
        };
        self.pending.extend(kept);
        outcome
    }

    /// The handshake: refuses an appliance with another protocol version or schema, and takes its
    /// last authentication counter to continue above it.
    pub fn handshake(&mut self, host: Identity) -> Result<Welcome, LinkError> {
        let hello = HostMessage::Hello(Hello {
            protocol_version: PROTOCOL_VERSION,
            schema_hash: SCHEMA_HASH,
            host,
        });
        for _ in 0..ATTEMPTS {
            self.write(&hello, false)?;
            let deadline = Instant::now() + REPLY_TIMEOUT;
            while let Some(m) = self.next_message(deadline)? {
                match m {
                    ApplianceMessage::Welcome(w) => {
                        self.counter = self.counter.max(w.last_auth_counter);
                        self.welcome = Some(w.clone());
                        // The session is the host's once a signed frame proves the key: from
                        // then on its frames keep the appliance's dead-man alive.
                        let beat = HostMessage::Heartbeat { host_time_ms: 0 };
                        self.request_within(
                            "the session's authentication",
                            &beat,
                            true,
                            DAMAGED_RESENDS,
                        )?;
                        return Ok(w);
                    }
                    ApplianceMessage::Nack {
                        code: code @ ErrorCode::LinkBusy,
                        detail,
                        ..
                    } => {
                        return Err(LinkError::Refused {
                            what: "the handshake (another host holds the appliance's session)",
                            code,
                            detail,
                        });
                    }
                    ApplianceMessage::Nack {
                        code: ErrorCode::VersionMismatch,
                        detail,
                        ..
                    } => {
                        return Err(LinkError::Mismatch(format!(
                            "the appliance speaks kerf-link protocol version {detail}, this kerf {PROTOCOL_VERSION}: install matching versions"
                        )));
                    }
                    ApplianceMessage::Nack {
                        code: ErrorCode::SchemaMismatch,
                        ..
                    } => {
                        return Err(LinkError::Mismatch(format!(
                            "the appliance's message schema differs from this kerf's ({}): install matching versions",
                            kerf_protocol::link::ProtocolInfo
                        )));
                    }
                    _ => {}
                }
            }
        }
        Err(LinkError::Timeout("the handshake"))
    }

    /// One status report.
    pub fn status(&mut self) -> Result<Status, LinkError> {
        self.request("the status request", &HostMessage::GetStatus)?;
        let deadline = Instant::now() + REPLY_TIMEOUT;
        let mut kept = VecDeque::new();
        let status = loop {
            match self.next_message(deadline)? {
                Some(ApplianceMessage::Status(s)) => break Ok(s),
                Some(other) => kept.push_back(other),
                None => break Err(LinkError::Timeout("the status request")),
            }
        };
        self.pending.extend(kept);
        status
    }

    /// Streams a plan (header, chunks, then a signed commit, or a check with `check_only`),
    /// calling `progress(points sent, total)` after each chunk, and waits for the verdict.
    pub fn send_plan(
        &mut self,
        plan_id: u32,
        parameters: &PlanParameters,
        points: &[QuantizedPoint],
        check_only: bool,
        progress: &mut dyn FnMut(usize, usize),
    ) -> Result<PlanVerdict, LinkError> {
        let digest = PlanDigest::of_plan(plan_id, parameters, points);
        let point_count = u32::try_from(points.len())
            .map_err(|_| LinkError::Unexpected(format!("{} points", points.len())))?;
        self.request(
            "the plan header",
            &HostMessage::PlanHeader(PlanHeader {
                plan_id,
                point_count,
                parameters: *parameters,
                digest,
            }),
        )?;
        let (mut size, mut clean) = (CHUNK_DATA, 0);
        let mut chunks = ChunkEncoder::new(plan_id, points, size);
        // A noisy line gets smaller chunks (fewer bits to lose per frame): a chunk damaged on
        // the way is sent again in halves until it is the smallest size, which gets the whole
        // budget of resends; a run of clean chunks doubles the size again.
        while let Some(chunk) = chunks.next() {
            let first = chunk.first_index as usize;
            let next = first + usize::from(chunk.point_count);
            let resends = if size > CHUNK_DATA_MIN {
                0
            } else {
                DAMAGED_RESENDS
            };
            let resent = self.retransmissions;
            match self.request_within(
                "a chunk of the plan",
                &HostMessage::Chunk(chunk),
                false,
                resends,
            ) {
                Ok(()) => {}
                // A chunk sent again after its ack was lost, which the appliance has: it names
                // the point it expects next (one this chunk, or a larger one before it, ended at).
                Err(LinkError::Refused {
                    code: ErrorCode::ChunkOutOfOrder,
                    detail,
                    ..
                }) if (first + 1..=points.len()).contains(&(detail as usize)) => {
                    chunks.continue_from(detail as usize, size);
                    progress(detail as usize, points.len());
                    continue;
                }
                Err(LinkError::Noisy(_)) if size > CHUNK_DATA_MIN => {
                    self.retransmissions += 1;
                    (size, clean) = ((size / 2).max(CHUNK_DATA_MIN), 0);
                    chunks.continue_from(first, size);
                    continue;
                }
                Err(e) => return Err(e),
            }
            if self.retransmissions == resent {
                clean += 1;
                if clean >= CLEAN_CHUNKS_TO_GROW && size < CHUNK_DATA {
                    (size, clean) = ((size * 2).min(CHUNK_DATA), 0);
                    chunks.continue_from(next, size);
                }
            }
            progress(next, points.len());
        }
        let plan = PlanRef { plan_id, digest };
        let (what, message) = if check_only {
            ("the check", HostMessage::Check(plan))
        } else {
            ("the commit", HostMessage::Commit(plan))
        };
        let resent = self.retransmissions;
        match self.request(what, &message) {
            Ok(()) => {}
            // Sent again after its ack was lost: the first copy was taken (the appliance is
            // validating it), and its verdict follows.
            Err(LinkError::Refused {
                code: ErrorCode::WrongState,
                ..
            }) if self.retransmissions > resent => {}
            Err(e) => return Err(e),
        }
        let deadline = Instant::now() + VERDICT_TIMEOUT;
        let mut kept = VecDeque::new();
        let verdict = loop {
            match self.next_message(deadline)? {
                Some(ApplianceMessage::Verdict(v)) if v.plan.plan_id == plan_id => break Ok(v),
                Some(other) => kept.push_back(other),
                None => break Err(LinkError::NoVerdict),
            }
        };
        self.pending.extend(kept);
        let verdict = match verdict {
            Err(LinkError::NoVerdict) if !check_only => {
                self.verdict_from_status(PlanRef { plan_id, digest }, point_count)?
            }
            other => other?,
        };
        if verdict.plan.digest != digest {
            return Err(LinkError::Unexpected(
                "the appliance's verdict names another digest than the plan sent".into(),
            ));
        }
        Ok(verdict)
    }

    /// The verdict on a commit whose `Verdict` message was lost, read from the status: the
    /// appliance loads a plan only after its digest and its validation passed, and the host
    /// gives each send its own plan id, so the plan loaded under `plan`'s id with its point count
    /// passed. Anything else stays [`LinkError::NoVerdict`] (a rejection's reason is not in the
    /// status).
    fn verdict_from_status(
        &mut self,
        plan: PlanRef,
        point_count: u32,
    ) -> Result<PlanVerdict, LinkError> {
        let s = self.status()?;
        let loaded = s.state == ApplianceState::Loaded
            && (s.progress.plan_id, s.progress.point_count) == (plan.plan_id, point_count);
        if !loaded {
            return Err(LinkError::NoVerdict);
        }
        Ok(PlanVerdict {
            plan,
            check_only: false,
            rejection: None,
            needs: None,
        })
    }
}
