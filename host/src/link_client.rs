//! The host's end of the kerf link: the handshake, requests answered by an ack or a nack (sent
//! again on a timeout), signed commands with a counter above the appliance's, streaming a plan
//! and waiting for its verdict, and the appliance's status.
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
    ApplianceMessage, Hello, HostMessage, Identity, PlanHeader, PlanParameters, PlanRef,
    PlanVerdict, Status, Welcome,
};
use kerf_protocol::link::toolpath::{ChunkEncoder, PlanDigest, QuantizedPoint};
use kerf_protocol::link::{LinkKey, PROTOCOL_VERSION, SCHEMA_HASH};

/// How long a request waits for its ack or nack before it is sent again.
pub const REPLY_TIMEOUT: Duration = Duration::from_millis(500);
/// How many times a request is sent before the link counts as lost.
pub const ATTEMPTS: usize = 3;
/// How long the verdict on a committed plan may take (validation runs a slice per cycle).
pub const VERDICT_TIMEOUT: Duration = Duration::from_secs(10);
/// Point data per chunk, bytes (a chunk frame stays well under the frame limit).
const CHUNK_DATA: usize = 512;

/// Why a link operation failed.
#[derive(Debug, Clone, PartialEq)]
pub enum LinkError {
    /// The link could not be opened.
    Open(String),
    /// The link closed or failed.
    Lost(String),
    /// No answer after every attempt.
    Timeout(&'static str),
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
            LinkError::Mismatch(e) => write!(f, "{e}"),
            LinkError::Refused { what, code, detail } => {
                write!(f, "the appliance refused {what}: {code} (detail {detail})")
            }
            LinkError::Unexpected(e) => write!(f, "unexpected answer: {e}"),
        }
    }
}

impl std::error::Error for LinkError {}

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
    /// Requests sent again (after a timeout or a damaged-frame nack) since the link opened.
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
        std::thread::spawn(move || {
            let mut buf = [0u8; 1024];
            loop {
                let sent = match reader.read(&mut buf) {
                    Ok(0) => tx.send(Err("closed by the appliance".to_string())),
                    Ok(n) => tx.send(Ok(buf[..n].to_vec())),
                    Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
                    Err(e) if e.kind() == std::io::ErrorKind::TimedOut => continue,
                    Err(e) => tx.send(Err(e.to_string())),
                };
                if sent.is_err() {
                    return;
                }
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
            if let Some(m) = self.pending.pop_front() {
                return Ok(Some(m));
            }
            let left = deadline.saturating_duration_since(Instant::now());
            let bytes = match self.incoming.recv_timeout(left) {
                Ok(Ok(bytes)) => bytes,
                Ok(Err(e)) => return Err(LinkError::Lost(e)),
                Err(RecvTimeoutError::Timeout) => return Ok(None),
                Err(RecvTimeoutError::Disconnected) => {
                    return Err(LinkError::Lost("the reader stopped".into()));
                }
            };
            for b in bytes {
                // A frame that fails its CRC or does not decode is dropped: the request it
                // answered times out and is sent again.
                if let Some(Ok(body)) = self.reader.push(b)
                    && let Ok(frame) = decode_body::<ApplianceFrame>(body)
                {
                    self.pending.push_back(frame.message);
                }
            }
        }
    }

    /// Sends `message` (signed when the protocol requires it) and waits for its ack; sends it
    /// again on a timeout or when the appliance could not read it (a nack with sequence 0: a
    /// damaged frame). Messages that arrive meanwhile and answer nothing (statuses, verdicts)
    /// are kept for [`Client::next_message`].
    pub fn request(&mut self, what: &'static str, message: &HostMessage) -> Result<(), LinkError> {
        let mut kept = VecDeque::new();
        for attempt in 0..ATTEMPTS {
            if attempt > 0 {
                self.retransmissions += 1;
            }
            let seq = self.write(message, message.requires_auth())?;
            let deadline = Instant::now() + REPLY_TIMEOUT;
            while let Some(m) = self.next_message(deadline)? {
                match m {
                    ApplianceMessage::Ack { seq: s } if s == seq => {
                        self.pending.extend(kept);
                        return Ok(());
                    }
                    // Seq 0: the frame arrived damaged (CRC, framing); send it again.
                    ApplianceMessage::Nack { seq: 0, .. } => break,
                    ApplianceMessage::Nack {
                        seq: s,
                        code,
                        detail,
                    } if s == seq => {
                        self.pending.extend(kept);
                        return Err(LinkError::Refused { what, code, detail });
                    }
                    ApplianceMessage::Ack { .. } | ApplianceMessage::Nack { .. } => {}
                    other => kept.push_back(other),
                }
            }
        }
        self.pending.extend(kept);
        Err(LinkError::Timeout(what))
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
                        return Ok(w);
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
        let mut sent = 0;
        for chunk in ChunkEncoder::new(plan_id, points, CHUNK_DATA) {
            let count = usize::from(chunk.point_count);
            let next = chunk.first_index + u32::from(chunk.point_count);
            match self.request("a chunk of the plan", &HostMessage::Chunk(chunk)) {
                Ok(()) => {}
                // Sent again after its ack was lost: the appliance already has it and expects
                // the next one.
                Err(LinkError::Refused {
                    code: ErrorCode::ChunkOutOfOrder,
                    detail,
                    ..
                }) if detail == next => {}
                Err(e) => return Err(e),
            }
            sent += count;
            progress(sent, points.len());
        }
        let plan = PlanRef { plan_id, digest };
        if check_only {
            self.request("the check", &HostMessage::Check(plan))?;
        } else {
            self.request("the commit", &HostMessage::Commit(plan))?;
        }
        let deadline = Instant::now() + VERDICT_TIMEOUT;
        let mut kept = VecDeque::new();
        let verdict = loop {
            match self.next_message(deadline)? {
                Some(ApplianceMessage::Verdict(v)) if v.plan.plan_id == plan_id => break Ok(v),
                Some(other) => kept.push_back(other),
                None => break Err(LinkError::Timeout("the commit's verdict")),
            }
        };
        self.pending.extend(kept);
        let verdict = verdict?;
        if verdict.plan.digest != digest {
            return Err(LinkError::Unexpected(
                "the appliance's verdict names another digest than the plan sent".into(),
            ));
        }
        Ok(verdict)
    }
}
