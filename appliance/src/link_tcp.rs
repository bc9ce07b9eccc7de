//! The kerf link on TCP: one host at a time, bytes in through a channel to the control loop,
//! replies written back on the same connection. A new connection replaces nothing: it waits until
//! the current one closes.

extern crate std;

use std::io::{self, Read, Write};
use std::net::{SocketAddr, TcpListener, TcpStream};
use std::sync::mpsc::{Receiver, Sender, channel};
use std::sync::{Arc, Mutex};
use std::vec::Vec;

/// What the link delivers to the control loop.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum LinkEvent {
    /// A host connected.
    Connected(SocketAddr),
    /// Bytes from the host.
    Bytes(Vec<u8>),
    /// The host's connection closed.
    Closed,
}

/// The TCP link server.
#[derive(Debug)]
pub struct TcpLink {
    events: Receiver<LinkEvent>,
    writer: Arc<Mutex<Option<TcpStream>>>,
    address: SocketAddr,
}

/// Reads `stream` into `events` until it closes.
fn pump(mut stream: TcpStream, events: &Sender<LinkEvent>) {
    let mut buf = [0u8; 1024];
    loop {
        match stream.read(&mut buf) {
            Ok(0) | Err(_) => return,
            Ok(n) => {
                if events.send(LinkEvent::Bytes(buf[..n].to_vec())).is_err() {
                    return;
                }
            }
        }
    }
}

impl TcpLink {
    /// Listens on `address` (the configured one; loopback unless configured otherwise).
    pub fn serve(address: SocketAddr) -> io::Result<TcpLink> {
        let listener = TcpListener::bind(address)?;
        let address = listener.local_addr()?;
        let (tx, events) = channel();
        let writer: Arc<Mutex<Option<TcpStream>>> = Arc::new(Mutex::new(None));
        let slot = writer.clone();
        std::thread::Builder::new()
            .name("kerf-link-tcp".into())
            .spawn(move || {
                for stream in listener.incoming() {
                    let Ok(stream) = stream else { continue };
                    let peer = stream.peer_addr();
                    let (Ok(peer), Ok(reader)) = (peer, stream.try_clone()) else {
                        continue;
                    };
                    stream.set_nodelay(true).ok();
                    if let Ok(mut w) = slot.lock() {
                        *w = Some(stream);
                    }
                    if tx.send(LinkEvent::Connected(peer)).is_err() {
                        return;
                    }
                    pump(reader, &tx);
                    if let Ok(mut w) = slot.lock() {
                        *w = None;
                    }
                    if tx.send(LinkEvent::Closed).is_err() {
                        return;
                    }
                }
            })?;
        Ok(TcpLink {
            events,
            writer,
            address,
        })
    }

    /// The address actually bound.
    pub fn local_addr(&self) -> SocketAddr {
        self.address
    }

    /// The next event, if one is waiting.
    pub fn try_recv(&self) -> Option<LinkEvent> {
        self.events.try_recv().ok()
    }

    /// Sends `bytes` to the connected host (dropped when none is connected: the host asks again).
    pub fn send(&self, bytes: &[u8]) -> io::Result<()> {
        let mut slot = self
            .writer
            .lock()
            .map_err(|_| io::Error::other("link writer poisoned"))?;
        match slot.as_mut() {
            Some(stream) => stream.write_all(bytes),
            None => Ok(()),
        }
    }
}
