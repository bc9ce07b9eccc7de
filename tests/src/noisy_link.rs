//! The appliance's link session and core served in-process on one end of a byte stream, and the
//! host's end joined to it through a noisy line in each direction (`kerf_sim::line`): the real
//! server against the real client, with a transport's damage between them.

use std::io::{Read, Write};
use std::os::unix::net::UnixStream;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use kerf_appliance::core::interface::Inputs;
use kerf_appliance::core::limits::Limits;
use kerf_appliance::core::machine::Machine;
use kerf_appliance::core::session::Session;
use kerf_appliance::core::store::Store;
use kerf_host::link_client::Client;
use kerf_protocol::link::frame::{FrameReader, MAX_FRAME_LEN, encode_appliance};
use kerf_protocol::link::message::{ApplianceMessage, Identity};
use kerf_protocol::link::{LinkKey, is_hello};
use kerf_sim::line::{LineCounts, LineNoise, NoisyLine};

/// The identity both ends give.
pub fn identity() -> Identity {
    Identity {
        model: "kerf-test".try_into().unwrap_or_default(),
        serial: "0".try_into().unwrap_or_default(),
        version: "0".try_into().unwrap_or_default(),
    }
}

/// The host's link client on `host_end` with `key`, handshake done.
pub fn client_on(host_end: &UnixStream, key: LinkKey) -> Result<Client, String> {
    let reader = host_end.try_clone().map_err(|e| e.to_string())?;
    let writer = host_end.try_clone().map_err(|e| e.to_string())?;
    let mut client = Client::over(Box::new(reader), Box::new(writer), key);
    client.handshake(identity()).map_err(|e| e.to_string())?;
    Ok(client)
}

/// The appliance's core and link session with healthy inputs, outliving its connections.
pub struct Appliance {
    shared: Arc<Mutex<(Machine<Box<Store>>, Session)>>,
    start: Instant,
    /// Connections served so far: each one's number.
    connections: AtomicU64,
    /// The number of the connection whose handshake opened the session (changed only under
    /// `shared`'s lock): only its end closes the session, as the process releases the session
    /// only when its owner's connection closes.
    owner: Arc<AtomicU64>,
}

impl Appliance {
    /// A core with the default limits and a session keyed with `key`.
    pub fn new(key: LinkKey) -> Appliance {
        let session = Session::new(key, 0, identity());
        Appliance {
            shared: Arc::new(Mutex::new((
                Machine::new(Limits::default(), Box::new(Store::new())),
                session,
            ))),
            start: Instant::now(),
            connections: AtomicU64::new(0),
            owner: Arc::new(AtomicU64::new(0)),
        }
    }

    /// Serves one connection on `stream` in a thread, polling the core every millisecond, until
    /// the stream closes; the session is closed then if this connection opened it, as the process
    /// does (a connection that ends after a newer one's handshake leaves that session open).
    pub fn serve(&self, stream: UnixStream) -> JoinHandle<()> {
        self.serve_losing(stream, |_| false)
    }

    /// [`Appliance::serve`], with every reply for which `lost` holds never sent (a message the
    /// line lost whole).
    pub fn serve_losing(
        &self,
        mut stream: UnixStream,
        lost: impl Fn(&ApplianceMessage) -> bool + Send + 'static,
    ) -> JoinHandle<()> {
        let (shared, start) = (Arc::clone(&self.shared), self.start);
        let owner = Arc::clone(&self.owner);
        let connection = self.connections.fetch_add(1, Ordering::SeqCst) + 1;
        std::thread::spawn(move || {
            let close = |session: &mut Session| {
                if owner.load(Ordering::SeqCst) == connection {
                    session.close();
                }
            };
            let mut reader: FrameReader = FrameReader::new();
            let mut out = [0u8; MAX_FRAME_LEN + 1];
            let mut buf = [0u8; 4096];
            let mut seq = 0u32;
            stream.set_read_timeout(Some(Duration::from_millis(1))).ok();
            loop {
                let read = stream.read(&mut buf);
                let now = start.elapsed().as_millis() as u64;
                let inputs = Inputs::healthy(now, Limits::default().ready);
                let Ok(mut guard) = shared.lock() else { return };
                let (machine, session) = &mut *guard;
                machine.poll(now, &inputs);
                let mut replies = Vec::new();
                match read {
                    Ok(0) => {
                        close(session);
                        return;
                    }
                    Ok(n) => {
                        for &b in &buf[..n] {
                            if let Some(frame) = reader.push(b) {
                                if frame.is_ok_and(is_hello) {
                                    owner.store(connection, Ordering::SeqCst);
                                }
                                replies.extend(session.receive(frame, machine, &inputs, now));
                            }
                        }
                    }
                    Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {}
                    Err(e) if e.kind() == std::io::ErrorKind::TimedOut => {}
                    Err(_) => {
                        close(session);
                        return;
                    }
                }
                replies.extend(session.unsolicited(machine));
                drop(guard);
                for reply in replies.into_iter().filter(|r| !lost(r)) {
                    seq = seq.wrapping_add(1);
                    if let Ok(n) = encode_appliance(seq, &reply, &mut out)
                        && stream.write_all(&out[..n]).is_err()
                    {
                        return;
                    }
                }
            }
        })
    }

    /// The core and the session, locked.
    pub fn lock(&self) -> MutexGuard<'_, (Machine<Box<Store>>, Session)> {
        self.shared
            .lock()
            .unwrap_or_else(|_| panic!("a server thread panicked"))
    }
}

/// The relays of one connection; [`Relays::join`] gives what each line did.
pub struct Relays {
    to_appliance: JoinHandle<LineCounts>,
    to_host: JoinHandle<LineCounts>,
}

impl Relays {
    /// Waits for both relays to end (the connection closed or the line was cut): the counts of
    /// the line to the appliance and of the line to the host.
    pub fn join(self) -> (LineCounts, LineCounts) {
        let counts = |h: JoinHandle<LineCounts>| h.join().unwrap_or_default();
        (counts(self.to_appliance), counts(self.to_host))
    }
}

/// Copies `from` to `to` through `line` until either closes or the line is cut, then shuts both
/// down (a cut line ends the connection in both directions).
fn relay(mut from: UnixStream, mut to: UnixStream, mut line: NoisyLine) -> LineCounts {
    let mut buf = [0u8; 4096];
    let mut out = Vec::new();
    loop {
        let n = match from.read(&mut buf) {
            Ok(0) | Err(_) => break,
            Ok(n) => n,
        };
        out.clear();
        let open = line.carry(&buf[..n], &mut out);
        if to.write_all(&out).is_err() || !open {
            break;
        }
    }
    from.shutdown(std::net::Shutdown::Both).ok();
    to.shutdown(std::net::Shutdown::Both).ok();
    line.counts()
}

/// A connection whose bytes cross `to_appliance` on the way to the appliance and `to_host` on
/// the way back (damage drawn from `seed`): the host's end, the appliance's end, the relays.
pub fn noisy_connection(
    to_appliance: LineNoise,
    to_host: LineNoise,
    seed: u64,
) -> std::io::Result<(UnixStream, UnixStream, Relays)> {
    let (host_end, host_side) = UnixStream::pair()?;
    let (appliance_side, appliance_end) = UnixStream::pair()?;
    let (a, b) = (host_side.try_clone()?, appliance_side.try_clone()?);
    let up = NoisyLine::new(to_appliance, seed);
    let down = NoisyLine::new(to_host, seed.wrapping_add(1));
    let relays = Relays {
        to_appliance: std::thread::spawn(move || relay(host_side, appliance_side, up)),
        to_host: std::thread::spawn(move || relay(b, a, down)),
    };
    Ok((host_end, appliance_end, relays))
}

/// The host's side of a serial cable: a pseudo-terminal whose slave side the appliance opens by
/// path. Connections take the cable one after another; the appliance's bytes go to the newest
/// (what it sends while no connection holds the cable, or to one that was cut, is lost, as on a
/// cable that is unplugged).
pub struct SerialCable {
    master: std::fs::File,
    /// The slave's path, for the appliance's configuration.
    pub path: std::path::PathBuf,
    current: Arc<Mutex<Option<UnixStream>>>,
    // Held open so that the pseudo-terminal outlives the appliance's restarts.
    _slave: std::os::fd::OwnedFd,
}

impl SerialCable {
    /// A pseudo-terminal pair in raw mode, its master read by a thread that lasts as long as the
    /// test process.
    pub fn open() -> std::io::Result<SerialCable> {
        use nix::fcntl::{FcntlArg, FdFlag};
        let io = std::io::Error::from;
        let (pty, path) = kerf_cell::loopback::raw_pty().map_err(io)?;
        // Not inherited by the processes the tests start (they would hold the cable open).
        for fd in [&pty.master, &pty.slave] {
            nix::fcntl::fcntl(fd, FcntlArg::F_SETFD(FdFlag::FD_CLOEXEC)).map_err(io)?;
        }
        let master = std::fs::File::from(pty.master);
        let current: Arc<Mutex<Option<UnixStream>>> = Arc::new(Mutex::new(None));
        let (mut from, to) = (master.try_clone()?, Arc::clone(&current));
        std::thread::spawn(move || {
            let mut buf = [0u8; 4096];
            while let Ok(n) = from.read(&mut buf) {
                if n == 0 {
                    return;
                }
                let mut holder = to.lock().unwrap_or_else(|e| e.into_inner());
                if holder
                    .as_mut()
                    .is_some_and(|s| s.write_all(&buf[..n]).is_err())
                {
                    *holder = None;
                }
            }
        });
        Ok(SerialCable {
            master,
            path,
            current,
            _slave: pty.slave,
        })
    }

    /// A connection over the cable whose bytes cross `to_appliance` and `to_host` (damage drawn
    /// from `seed`): the host's end and the relays. The connection before is closed.
    pub fn connect(
        &self,
        to_appliance: LineNoise,
        to_host: LineNoise,
        seed: u64,
    ) -> std::io::Result<(UnixStream, Relays)> {
        let (host_end, mut appliance_end, relays) = noisy_connection(to_appliance, to_host, seed)?;
        self.hold(Some(appliance_end.try_clone()?));
        let mut master = self.master.try_clone()?;
        std::thread::spawn(move || std::io::copy(&mut appliance_end, &mut master));
        Ok((host_end, relays))
    }

    /// Unplugs the cable: the current connection closes, and what the appliance sends is lost
    /// until the next [`SerialCable::connect`].
    pub fn disconnect(&self) {
        self.hold(None);
    }

    /// Makes `stream` the cable's connection, closing the one before (its relays and its copy
    /// into the cable end with it).
    fn hold(&self, stream: Option<UnixStream>) {
        let mut current = self.current.lock().unwrap_or_else(|e| e.into_inner());
        if let Some(old) = std::mem::replace(&mut *current, stream) {
            old.shutdown(std::net::Shutdown::Both).ok();
        }
    }
}

/// A connection to the appliance's kerf link on TCP at `address` whose bytes cross
/// `to_appliance` and `to_host` (damage drawn from `seed`): the host's end and the relays. A cut
/// line closes the TCP connection, as a dropped network link ends a session.
pub fn noisy_tcp(
    address: &str,
    to_appliance: LineNoise,
    to_host: LineNoise,
    seed: u64,
) -> std::io::Result<(UnixStream, Relays)> {
    let (host_end, mut appliance_end, relays) = noisy_connection(to_appliance, to_host, seed)?;
    let mut tcp = std::net::TcpStream::connect(address)?;
    let (mut from_host, mut to_tcp) = (appliance_end.try_clone()?, tcp.try_clone()?);
    std::thread::spawn(move || {
        std::io::copy(&mut from_host, &mut to_tcp).ok();
        to_tcp.shutdown(std::net::Shutdown::Both).ok();
    });
    std::thread::spawn(move || {
        std::io::copy(&mut tcp, &mut appliance_end).ok();
        appliance_end.shutdown(std::net::Shutdown::Both).ok();
    });
    Ok((host_end, relays))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cell::KEY_HEX;

    /// The link-noise test's reconnect after a cut line: the cut connection's thread saw its end
    /// only after the new connection's handshake, closed the session the new one had opened, and
    /// every later command was refused `NoHandshake`.
    #[test]
    fn a_connection_ending_after_a_newer_handshake_leaves_the_newer_session_open() {
        let key = LinkKey::from_hex(KEY_HEX).unwrap();
        let appliance = Appliance::new(key.clone());
        let (old_host, old_appliance) = UnixStream::pair().unwrap();
        let old_thread = appliance.serve(old_appliance);
        let mut old = client_on(&old_host, key.clone()).unwrap();
        old.status().unwrap();

        let (new_host, new_appliance) = UnixStream::pair().unwrap();
        appliance.serve(new_appliance);
        let mut new = client_on(&new_host, key).unwrap();
        drop(old);
        old_host.shutdown(std::net::Shutdown::Both).unwrap();
        old_thread.join().unwrap();

        let status = new.status();
        assert!(status.is_ok(), "the newer session was closed: {status:?}");
        new_host.shutdown(std::net::Shutdown::Both).unwrap();
    }
}
