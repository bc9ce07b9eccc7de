//! The `kerf-appliance run` process: the core driven at the FRI cycle by the robot's monitoring
//! messages, with the cart's I/O exchanged each cycle, the kerf link's frames handed to the link
//! session, the core's events appended to the on-disk log (by a writer thread: the loop never
//! waits for the disk), and the authentication counter's reservation made durable before a
//! command that exceeds it is handled. The cart's I/O is exchanged on its own thread too.
//!
//! The core boots latched in `Fault(PowerOn)` with the spindle off; nothing here moves or spins
//! anything that the core did not command. A restart (a crash, `kill -9`, a power loss) comes back
//! the same way: latched, the event log intact and one `Boot` line longer, the counter restored so
//! that a command replayed from before the restart is refused.

extern crate std;

use std::format;
use std::string::{String, ToString};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};
use std::vec::Vec;

use kerf_protocol::fri::{ConnectionQuality, MonitoringMessage};
use kerf_protocol::link::frame::{FrameReader, MAX_FRAME_LEN, encode_appliance};
use kerf_protocol::link::key_file::load_key_file;
use kerf_protocol::link::message::{ApplianceMessage, Identity};

use crate::cart_io::CartLink;
use crate::config::Config;
use crate::core::machine::{Inputs, Machine};
use crate::core::session::Session;
use crate::event_log::{CounterFile, EventLog, LogWriter, Source};
use crate::fri_client::FriClient;
use crate::link::{Link, LinkEvent};
use crate::realtime::enter_real_time;

/// Everything the process opened at start, before the loop runs.
pub struct Appliance {
    machine: Machine,
    session: Session,
    log: LogWriter,
    counter: CounterFile,
    fri: FriClient,
    links: Vec<Link>,
    tcp_address: Option<std::net::SocketAddr>,
    config: Config,
}

impl Appliance {
    /// Opens everything `config` names; refuses to start on a key file others can read, an event
    /// log that cannot be written, or an address that cannot be bound.
    pub fn start(config: Config) -> Result<Appliance, String> {
        let limits = config.limits()?;
        let key = load_key_file(&config.link.key_file).map_err(|e| e.to_string())?;
        let log = EventLog::open(&config.log.dir).map_err(|e| {
            format!(
                "cannot open the event log in {}: {e}",
                config.log.dir.display()
            )
        })?;
        let identity = Identity {
            model: "kerf-appliance".try_into().unwrap_or_default(),
            serial: format!("boot-{}", log.boot())
                .as_str()
                .try_into()
                .unwrap_or_default(),
            version: env!("CARGO_PKG_VERSION").try_into().unwrap_or_default(),
        };
        let counter = CounterFile::open(&config.log.dir).map_err(|e| e.to_string())?;
        let session = Session::new(key, counter.saved(), identity);
        let log = LogWriter::spawn(log)
            .map_err(|e| format!("cannot start the event log's writer: {e}"))?;
        let fri = FriClient::bind(config.fri.bind, config.fri_version()?)
            .map_err(|e| format!("cannot bind the FRI client on {}: {e}", config.fri.bind))?;
        let mut links = Vec::new();
        let mut tcp_address = None;
        if let Some(address) = config.link.tcp {
            let (link, bound) = Link::tcp(address)
                .map_err(|e| format!("cannot serve the kerf link on {address}: {e}"))?;
            links.push(link);
            tcp_address = Some(bound);
        }
        if let Some(path) = &config.link.serial {
            links.push(Link::serial(path, config.link.baud).map_err(|e| {
                format!(
                    "cannot open the kerf link's serial port {}: {e}",
                    path.display()
                )
            })?);
        }
        Ok(Appliance {
            machine: Machine::new(limits),
            session,
            log,
            counter,
            fri,
            links,
            tcp_address,
            config,
        })
    }

    /// The kerf link's TCP address, if served.
    pub fn link_address(&self) -> Option<std::net::SocketAddr> {
        self.tcp_address
    }

    /// What each link serves on.
    pub fn link_names(&self) -> Vec<String> {
        self.links.iter().map(|l| l.name().to_string()).collect()
    }

    /// Runs until `stop` is set.
    pub fn run(mut self, stop: &AtomicBool) -> Result<(), String> {
        let start = Instant::now();
        let now_ms = || start.elapsed().as_millis() as u64;
        let cycle = Duration::from_millis(u64::from(self.machine.limits().cycle_ms));
        let mut inputs = Inputs::default();
        let mut outputs = self.machine.poll(now_ms(), &inputs);
        let cart = CartLink::spawn(self.config.cart.address, cycle, start, outputs)
            .map_err(|e| format!("cannot start the cart I/O thread: {e}"))?;
        // After the cart thread started, so that only this loop runs at the real-time priority.
        if let Some(priority) = self.config.fri.realtime_priority {
            match enter_real_time(priority) {
                Ok(()) => self.log.note(
                    Source::Process,
                    now_ms(),
                    format!("the FRI loop runs at SCHED_FIFO priority {priority}, memory locked"),
                ),
                Err(e) if self.config.fri.realtime_required => return Err(e),
                Err(e) => self.log.note(
                    Source::Process,
                    now_ms(),
                    format!(
                        "{e}; running without real-time guarantees (realtime_required = false)"
                    ),
                ),
            }
        }
        let mut readers: Vec<FrameReader> = self.links.iter().map(|_| FrameReader::new()).collect();
        let mut seq = 0u32;
        let mut out = [0u8; MAX_FRAME_LEN + 1];
        // The link the host last spoke on: where what the core says unasked goes.
        let mut active: Option<usize> = None;
        let mut timing = CycleTiming::new(cycle);
        while !stop.load(Ordering::Relaxed) {
            // The robot sets the pace: wait up to a cycle for its monitoring message.
            let received = match self.fri.receive_latest(cycle) {
                Ok(r) => r,
                Err(e) => {
                    self.log.note(Source::Fri, now_ms(), format!("{e:?}"));
                    None
                }
            };
            if let Some(r) = &received {
                inputs.robot = FriClient::robot_inputs(&r.message, now_ms()).or(inputs.robot);
                if let Some(note) = timing.received(&r.message) {
                    self.log.note(Source::Fri, now_ms(), note);
                }
            }
            // The cart: exchanged on its own thread; inputs that stop arriving age, and the
            // core's I/O timeout decides what that means.
            if let Some(io) = cart.exchange(&outputs) {
                inputs.io = io;
            }
            // The host's frames, answered on the link they came from.
            for (index, (link, reader)) in self.links.iter().zip(readers.iter_mut()).enumerate() {
                while let Some(event) = link.try_recv() {
                    match event {
                        LinkEvent::Connected(_) | LinkEvent::Closed => {
                            reader.clear();
                            self.session.close();
                        }
                        LinkEvent::Bytes(bytes) => {
                            for byte in bytes {
                                let Some(frame) = reader.push(byte) else {
                                    continue;
                                };
                                active = Some(index);
                                if let Some(c) = frame
                                    .ok()
                                    .and_then(|body| self.session.counter_to_accept(body))
                                {
                                    self.counter.cover(c).map_err(|e| {
                                        format!(
                                            "cannot save the authentication counter: {e}; stopping"
                                        )
                                    })?;
                                }
                                let replies = self.session.receive(
                                    frame,
                                    &mut self.machine,
                                    &inputs,
                                    now_ms(),
                                );
                                for reply in replies {
                                    // Every refusal is on record: forged, replayed, unsigned,
                                    // out of state.
                                    if let ApplianceMessage::Nack { seq, code, detail } = &reply {
                                        self.log.note(
                                            Source::Link,
                                            now_ms(),
                                            format!(
                                                "Refused {{ link: {}, seq: {seq}, code: {}, detail: {detail} }}",
                                                link.name(),
                                                code.name()
                                            ),
                                        );
                                    }
                                    seq = seq.wrapping_add(1);
                                    if let Ok(n) = encode_appliance(seq, &reply, &mut out) {
                                        link.send(&out[..n]).ok();
                                    }
                                }
                            }
                        }
                    }
                }
            }
            outputs = self.machine.poll(now_ms(), &inputs);
            if let Some(message) = self.session.unsolicited(&mut self.machine) {
                seq = seq.wrapping_add(1);
                let link = active.and_then(|i| self.links.get(i));
                if let (Some(link), Ok(n)) = (link, encode_appliance(seq, &message, &mut out)) {
                    link.send(&out[..n]).ok();
                }
            }
            if let Some(Err(e)) = received
                .as_ref()
                .map(|r| self.fri.answer(r, outputs.joints))
            {
                self.log.note(Source::Fri, now_ms(), format!("{e:?}"));
            }
            if let Some(note) = received.as_ref().and_then(|_| timing.answered()) {
                self.log.note(Source::Fri, now_ms(), note);
            }
            while let Some(e) = self.machine.pop_event() {
                self.log.event(e.number, e.time_ms, &e.kind);
            }
            if let Some(e) = self.log.failure() {
                return Err(format!("the event log failed: {e}; stopping"));
            }
        }
        Ok(())
    }
}

/// What the FRI loop's timing tells an engineer: a gap between the controller's monitoring
/// messages longer than three cycles, an answer later than half a cycle after its message, and
/// each change of the connection quality the controller reports.
struct CycleTiming {
    cycle: Duration,
    last_message: Option<Instant>,
    quality: Option<ConnectionQuality>,
}

impl CycleTiming {
    fn new(cycle: Duration) -> Self {
        Self {
            cycle,
            last_message: None,
            quality: None,
        }
    }

    /// A monitoring message arrived now: a note on a long gap or a quality change.
    fn received(&mut self, message: &MonitoringMessage) -> Option<String> {
        let now = Instant::now();
        let gap = self.last_message.replace(now).map(|t| now - t);
        let quality = message.connection_info.map(|c| c.quality);
        let changed = quality != self.quality;
        let before = core::mem::replace(&mut self.quality, quality);
        match (gap, changed) {
            (Some(gap), _) if gap > 3 * self.cycle => Some(format!(
                "no monitoring message for {} ms (quality {quality:?})",
                gap.as_millis()
            )),
            (_, true) if before.is_some() => Some(format!(
                "the controller reports quality {quality:?} (was {before:?})"
            )),
            _ => None,
        }
    }

    /// The answer to the last message left now: a note if it took more than half a cycle.
    fn answered(&self) -> Option<String> {
        let took = self.last_message?.elapsed();
        (took > self.cycle / 2).then(|| {
            format!(
                "answered {} µs after the monitoring message",
                took.as_micros()
            )
        })
    }
}
