//! The kerf link's byte streams: TCP (one connection at a time, on the configured address) and a
//! serial port (`tokio-serial`'s port). Their threads own the sockets: an acceptor, a reader per
//! connection and a writer. The link's session ([`crate::link_service`]) only exchanges bounded,
//! allocation-free messages with them through bounded queues: it never waits on a socket, and no
//! input rate can grow memory.
//!
//! Each connection has a generation number; events and replies carry it, so that nothing of a
//! connection that was replaced reaches the one after it. While the link service says that an
//! authenticated host session is live ([`Link::set_session_live`]), a new TCP connection is
//! answered at once with a `LinkBusy` nack and closed; otherwise it replaces the current
//! connection (which was not authenticated, or whose host went silent) and the session gives it the
//! handshake timeout to authenticate.

extern crate std;

use std::boxed::Box;
use std::io::{self, Read, Write};
use std::net::{Shutdown, SocketAddr, TcpListener, TcpStream};
use std::path::{Path, PathBuf};
use std::string::{String, ToString};
use std::sync::atomic::{AtomicBool, AtomicU32, Ordering};
use std::sync::mpsc::{Receiver, SyncSender, TrySendError, sync_channel};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use kerf_protocol::link::codes::ErrorCode;
use kerf_protocol::link::frame::{MAX_FRAME_LEN, encode_appliance};
use kerf_protocol::link::message::ApplianceMessage;

/// Bytes one read delivers at most.
pub const CHUNK_LEN: usize = 512;
/// Events queued from the link's threads to the link service (with the chunk size, the memory a link can
/// hold: 16 x 512 bytes).
pub const EVENT_QUEUE: usize = 16;
/// Replies queued from the link service to the writer; a reply that finds the queue full is dropped (the
/// host asks again).
pub const REPLY_QUEUE: usize = 32;

/// Bytes read from the host in one piece.
pub type Chunk = heapless::Vec<u8, CHUNK_LEN>;
/// One encoded frame for the host.
pub type Frame = heapless::Vec<u8, { MAX_FRAME_LEN + 1 }>;
/// Who connected.
pub type Peer = heapless::String<64>;

/// What a link delivers to the link service.
#[derive(Debug, Clone, PartialEq, Eq)]
#[allow(clippy::large_enum_variant)] // by value through a preallocated queue: a box would allocate
pub enum LinkEvent {
    /// A host connected (TCP) or the port opened (serial): connection `generation`.
    Connected {
        /// The connection.
        generation: u32,
        /// Its peer address or port name.
        peer: Peer,
    },
    /// Bytes from connection `generation`.
    Bytes {
        /// The connection.
        generation: u32,
        /// The bytes.
        bytes: Chunk,
    },
    /// Connection `generation` closed or the port failed.
    Closed {
        /// The connection.
        generation: u32,
    },
}

/// What the link service hands the writer.
#[allow(clippy::large_enum_variant)] // by value through a preallocated queue: a box would allocate
enum Outgoing {
    /// Send a frame on connection `generation` (dropped if another one is current).
    Frame(u32, Frame),
    /// Close connection `generation` after what was queued before.
    Close(u32),
}

/// The current connection's writing half and how to close it.
struct Current {
    generation: u32,
    writer: Box<dyn Write + Send>,
    closer: Option<TcpStream>,
}

type Slot = Arc<Mutex<Option<Current>>>;

/// One link server.
pub struct Link {
    events: Receiver<LinkEvent>,
    replies: SyncSender<Outgoing>,
    live: Arc<AtomicBool>,
    close_wanted: Arc<AtomicU32>,
    name: String,
}

impl core::fmt::Debug for Link {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("Link").field("name", &self.name).finish()
    }
}

/// Reads `stream` into `events` until it ends, as connection `generation` (then recorded in
/// `ended`, for the acceptor); false once the link service is gone. A full queue makes the reader
/// wait, and the sender with it.
fn pump(
    stream: &mut dyn Read,
    generation: u32,
    events: &SyncSender<LinkEvent>,
    ended: &AtomicU32,
) -> bool {
    let mut buf = [0u8; CHUNK_LEN];
    loop {
        match stream.read(&mut buf) {
            Ok(0) => break,
            Ok(n) => {
                let bytes = Chunk::from_slice(&buf[..n]).unwrap_or_default();
                if events.send(LinkEvent::Bytes { generation, bytes }).is_err() {
                    return false;
                }
            }
            Err(e)
                if matches!(
                    e.kind(),
                    io::ErrorKind::TimedOut | io::ErrorKind::WouldBlock
                ) => {}
            Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
            Err(_) => break,
        }
    }
    ended.fetch_max(generation, Ordering::AcqRel);
    events.send(LinkEvent::Closed { generation }).is_ok()
}

/// The writer thread: sends each queued frame on its connection, closes on request (in the
/// queue, or in `close_wanted` when its queue entry found the queue full).
fn write_replies(slot: Slot, replies: Receiver<Outgoing>, close_wanted: Arc<AtomicU32>) {
    for outgoing in replies {
        let Ok(mut current) = slot.lock() else {
            return;
        };
        if let Some(c) = current.as_ref()
            && close_wanted.load(Ordering::Acquire) == c.generation
            && let Some(s) = &c.closer
        {
            s.shutdown(Shutdown::Both).ok();
        }
        match (outgoing, current.as_mut()) {
            (Outgoing::Frame(generation, frame), Some(c)) if c.generation == generation => {
                let written = c.writer.write_all(&frame).and_then(|()| c.writer.flush());
                // The reader sees the same failure and reports the close.
                if written.is_err()
                    && let Some(s) = &c.closer
                {
                    s.shutdown(Shutdown::Both).ok();
                }
            }
            (Outgoing::Close(generation), Some(c)) if c.generation == generation => {
                if let Some(s) = &c.closer {
                    s.shutdown(Shutdown::Both).ok();
                }
            }
            _ => {}
        }
    }
}

/// Whether the peer of `stream` closed it (its end of stream is waiting, unread), without
/// reading anything: the reader thread may not have seen it yet.
fn peer_closed(stream: &TcpStream) -> bool {
    use nix::sys::socket::{MsgFlags, recv};
    use std::os::fd::AsRawFd;
    let mut byte = [0u8; 1];
    matches!(
        recv(
            stream.as_raw_fd(),
            &mut byte,
            MsgFlags::MSG_PEEK | MsgFlags::MSG_DONTWAIT
        ),
        Ok(0) | Err(nix::errno::Errno::ECONNRESET)
    )
}

/// Connections the kernel holds for the acceptor, at most (the system caps it at `somaxconn`).
const ACCEPT_BACKLOG: i32 = 1024;

/// A listening socket on `address` with [`ACCEPT_BACKLOG`]: the standard library listens with
/// 128, and a flood of held connections beyond that waits unanswered in the kernel (their
/// handshakes dropped and retried over seconds) instead of being refused with `LinkBusy` at once.
/// Listening again on a listening socket sets its backlog (Linux).
fn listen(address: SocketAddr) -> io::Result<TcpListener> {
    use nix::sys::socket::{Backlog, listen};
    let listener = TcpListener::bind(address)?;
    listen(&listener, Backlog::new(ACCEPT_BACKLOG)?)?;
    Ok(listener)
}

/// A peer name, cut to fit.
fn peer_name(name: &str) -> Peer {
    let mut peer = Peer::new();
    for c in name.chars() {
        if peer.push(c).is_err() {
            break;
        }
    }
    peer
}

/// The frame a connection gets when another host holds the session.
fn busy_frame() -> Frame {
    let mut out = [0u8; MAX_FRAME_LEN + 1];
    let busy = ApplianceMessage::Nack {
        seq: 0,
        code: ErrorCode::LinkBusy,
        detail: 0,
    };
    encode_appliance(0, &busy, &mut out)
        .ok()
        .and_then(|n| Frame::from_slice(&out[..n]).ok())
        .unwrap_or_default()
}

impl Link {
    fn new(name: String) -> (Link, SyncSender<LinkEvent>, Receiver<Outgoing>, Slot) {
        let (tx, events) = sync_channel(EVENT_QUEUE);
        let (replies, outgoing) = sync_channel(REPLY_QUEUE);
        let link = Link {
            events,
            replies,
            live: Arc::new(AtomicBool::new(false)),
            close_wanted: Arc::new(AtomicU32::new(0)),
            name,
        };
        (link, tx, outgoing, Arc::new(Mutex::new(None)))
    }

    fn spawn_writer(&self, slot: &Slot, outgoing: Receiver<Outgoing>) -> io::Result<()> {
        let (slot, close_wanted) = (Arc::clone(slot), Arc::clone(&self.close_wanted));
        std::thread::Builder::new()
            .name(std::format!("kerf-link-writer {}", self.name))
            .spawn(move || write_replies(slot, outgoing, close_wanted))
            .map(|_| ())
    }

    /// Listens on `address` (the configured one; loopback unless configured otherwise).
    pub fn tcp(address: SocketAddr) -> io::Result<(Link, SocketAddr)> {
        let listener = listen(address)?;
        let bound = listener.local_addr()?;
        let (link, tx, outgoing, slot) = Link::new(std::format!("tcp://{bound}"));
        link.spawn_writer(&slot, outgoing)?;
        let live = Arc::clone(&link.live);
        let busy = busy_frame();
        // The newest connection whose stream ended: a session on it is gone, whatever the link service
        // has not yet seen.
        let ended = Arc::new(AtomicU32::new(0));
        std::thread::Builder::new()
            .name(std::format!("kerf-link-accept {bound}"))
            .spawn(move || {
                let mut generation = 0u32;
                for stream in listener.incoming() {
                    let Ok(mut stream) = stream else { continue };
                    let session_gone = ended.load(Ordering::Acquire) >= generation
                        || slot.lock().ok().is_some_and(|c| {
                            c.as_ref()
                                .and_then(|c| c.closer.as_ref())
                                .is_some_and(peer_closed)
                        });
                    if live.load(Ordering::Acquire) && !session_gone {
                        // Refused at once, with the reason, whatever the peer does next.
                        stream
                            .set_write_timeout(Some(Duration::from_millis(100)))
                            .ok();
                        stream.write_all(&busy).ok();
                        stream.shutdown(Shutdown::Both).ok();
                        continue;
                    }
                    let (Ok(peer), Ok(mut reader), Ok(closer)) =
                        (stream.peer_addr(), stream.try_clone(), stream.try_clone())
                    else {
                        continue;
                    };
                    stream.set_nodelay(true).ok();
                    stream.set_write_timeout(Some(Duration::from_secs(1))).ok();
                    generation = generation.wrapping_add(1);
                    if let Ok(mut current) = slot.lock() {
                        if let Some(old) = current.take()
                            && let Some(s) = old.closer
                        {
                            s.shutdown(Shutdown::Both).ok();
                        }
                        *current = Some(Current {
                            generation,
                            writer: Box::new(stream),
                            closer: Some(closer),
                        });
                    }
                    let connected = LinkEvent::Connected {
                        generation,
                        peer: peer_name(&peer.to_string()),
                    };
                    if tx.send(connected).is_err() {
                        return;
                    }
                    let (events, ended) = (tx.clone(), Arc::clone(&ended));
                    let spawned = std::thread::Builder::new()
                        .name(std::format!("kerf-link-read {peer}"))
                        .spawn(move || pump(&mut reader, generation, &events, &ended));
                    if spawned.is_err() {
                        tx.send(LinkEvent::Closed { generation }).ok();
                    }
                }
            })?;
        Ok((link, bound))
    }

    /// Serves on the serial port at `path` with `baud`, 8N1, no flow control; reopens it a second
    /// after it fails. The first open must succeed (a wrong path is a configuration error).
    pub fn serial(path: &Path, baud: u32) -> io::Result<Link> {
        let open = move |path: &PathBuf| {
            tokio_serial::new(path.to_string_lossy(), baud)
                .timeout(Duration::from_millis(100))
                .open()
                .map_err(io::Error::other)
        };
        let path = path.to_path_buf();
        let first = open(&path)?;
        let (link, tx, outgoing, slot) = Link::new(path.display().to_string());
        link.spawn_writer(&slot, outgoing)?;
        std::thread::Builder::new()
            .name(std::format!("kerf-link {}", path.display()))
            .spawn(move || {
                let mut port = Some(first);
                let mut generation = 0u32;
                loop {
                    let Some(mut reader) = port.take() else {
                        std::thread::sleep(Duration::from_secs(1));
                        port = open(&path).ok();
                        continue;
                    };
                    let Ok(writer) = reader.try_clone() else {
                        continue;
                    };
                    generation = generation.wrapping_add(1);
                    if let Ok(mut current) = slot.lock() {
                        *current = Some(Current {
                            generation,
                            writer,
                            closer: None,
                        });
                    }
                    let connected = LinkEvent::Connected {
                        generation,
                        peer: peer_name(&path.display().to_string()),
                    };
                    if tx.send(connected).is_err()
                        || !pump(&mut reader, generation, &tx, &AtomicU32::new(0))
                    {
                        return;
                    }
                }
            })?;
        Ok(link)
    }

    /// What the link serves on.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// The next event, if one is waiting (never waits).
    pub fn try_recv(&self) -> Option<LinkEvent> {
        self.events.try_recv().ok()
    }

    /// Queues `frame` for connection `generation`; false when the queue is full and it was
    /// dropped (the host asks again). Never waits.
    pub fn send(&self, generation: u32, frame: &[u8]) -> bool {
        let Ok(frame) = Frame::from_slice(frame) else {
            return false;
        };
        !matches!(
            self.replies.try_send(Outgoing::Frame(generation, frame)),
            Err(TrySendError::Full(_) | TrySendError::Disconnected(_))
        )
    }

    /// Closes connection `generation` once what was queued for it is written (a TCP connection;
    /// a serial port stays open).
    pub fn close(&self, generation: u32) {
        // In the queue, after what was queued for it (the reason for the close among it); only
        // when the queue is full does the writer close at its next item instead.
        if self.replies.try_send(Outgoing::Close(generation)).is_err() {
            self.close_wanted.store(generation, Ordering::Release);
        }
    }

    /// Tells the acceptor whether an authenticated host session is live (new connections are then
    /// refused with `LinkBusy`).
    pub fn set_session_live(&self, live: bool) {
        self.live.store(live, Ordering::Release);
    }
}
