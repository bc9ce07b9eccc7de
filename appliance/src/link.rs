//! The kerf link's byte streams: TCP (one host at a time, on the configured address) and a serial
//! port (`tokio-serial`'s port, read in its own thread). Each delivers its bytes through a channel
//! to the control loop; replies go back on the stream they answer.

extern crate std;

use std::boxed::Box;
use std::io::{self, Read, Write};
use std::net::{SocketAddr, TcpListener};
use std::path::{Path, PathBuf};
use std::string::{String, ToString};
use std::sync::mpsc::{Receiver, Sender, channel};
use std::sync::{Arc, Mutex};
use std::time::Duration;
use std::vec::Vec;

/// What a link delivers to the control loop.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum LinkEvent {
    /// A host connected (TCP) or the port opened (serial).
    Connected(String),
    /// Bytes from the host.
    Bytes(Vec<u8>),
    /// The connection closed or the port failed.
    Closed,
}

/// Where replies go: the current connection's writing half.
type Writer = Arc<Mutex<Option<Box<dyn Write + Send>>>>;

/// One link server.
pub struct Link {
    events: Receiver<LinkEvent>,
    writer: Writer,
    name: String,
}

impl core::fmt::Debug for Link {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("Link").field("name", &self.name).finish()
    }
}

/// Reads `stream` into `events` until it ends; false once the control loop is gone.
fn pump(stream: &mut dyn Read, events: &Sender<LinkEvent>) -> bool {
    let mut buf = [0u8; 1024];
    loop {
        match stream.read(&mut buf) {
            Ok(0) => return true,
            Ok(n) => {
                if events.send(LinkEvent::Bytes(buf[..n].to_vec())).is_err() {
                    return false;
                }
            }
            Err(e) if e.kind() == io::ErrorKind::TimedOut => {}
            Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
            Err(_) => return true,
        }
    }
}

/// Runs `serve` in a named thread that owns the sending side of a new link.
fn spawn(
    name: String,
    serve: impl FnOnce(Sender<LinkEvent>, Writer) + Send + 'static,
) -> io::Result<Link> {
    let (tx, events) = channel();
    let writer: Writer = Arc::new(Mutex::new(None));
    let slot = writer.clone();
    std::thread::Builder::new()
        .name(std::format!("kerf-link {name}"))
        .spawn(move || serve(tx, slot))?;
    Ok(Link {
        events,
        writer,
        name,
    })
}

/// Installs `stream` as the writer and announces it; false once the control loop is gone.
fn connected(
    slot: &Writer,
    stream: Box<dyn Write + Send>,
    tx: &Sender<LinkEvent>,
    who: String,
) -> bool {
    if let Ok(mut w) = slot.lock() {
        *w = Some(stream);
    }
    tx.send(LinkEvent::Connected(who)).is_ok()
}

/// Drops the writer and announces the close; false once the control loop is gone.
fn closed(slot: &Writer, tx: &Sender<LinkEvent>) -> bool {
    if let Ok(mut w) = slot.lock() {
        *w = None;
    }
    tx.send(LinkEvent::Closed).is_ok()
}

impl Link {
    /// Listens on `address` (the configured one; loopback unless configured otherwise).
    pub fn tcp(address: SocketAddr) -> io::Result<(Link, SocketAddr)> {
        let listener = TcpListener::bind(address)?;
        let bound = listener.local_addr()?;
        let link = spawn(std::format!("tcp://{bound}"), move |tx, slot| {
            for stream in listener.incoming() {
                let Ok(stream) = stream else { continue };
                let (Ok(peer), Ok(mut reader)) = (stream.peer_addr(), stream.try_clone()) else {
                    continue;
                };
                stream.set_nodelay(true).ok();
                if !connected(&slot, Box::new(stream), &tx, peer.to_string()) {
                    return;
                }
                if !pump(&mut reader, &tx) || !closed(&slot, &tx) {
                    return;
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
        spawn(path.display().to_string(), move |tx, slot| {
            let mut port = Some(first);
            loop {
                let Some(mut reader) = port.take() else {
                    std::thread::sleep(Duration::from_secs(1));
                    port = open(&path).ok();
                    continue;
                };
                let Ok(writer) = reader.try_clone() else {
                    continue;
                };
                if !connected(&slot, writer, &tx, path.display().to_string()) {
                    return;
                }
                if !pump(&mut reader, &tx) || !closed(&slot, &tx) {
                    return;
                }
            }
        })
    }

    /// What the link serves on.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// The next event, if one is waiting.
    pub fn try_recv(&self) -> Option<LinkEvent> {
        self.events.try_recv().ok()
    }

    /// Sends `bytes` to the host (dropped when none is connected: the host asks again).
    pub fn send(&self, bytes: &[u8]) -> io::Result<()> {
        let mut slot = self
            .writer
            .lock()
            .map_err(|_| io::Error::other("link writer poisoned"))?;
        match slot.as_mut() {
            Some(stream) => stream.write_all(bytes).and_then(|()| stream.flush()),
            None => Ok(()),
        }
    }
}
