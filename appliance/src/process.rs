//! The `kerf-appliance run` process: the core driven at the FRI cycle by the robot's monitoring
//! messages, with the cart's I/O exchanged each cycle, the kerf link's frames handed to the link
//! session, the core's events appended to the on-disk log (by a writer thread: the loop never
//! waits for the disk), and each signed command's counter covered by the authentication
//! counter's reservation on disk before it is handled (kept ahead by a thread of its own, see
//! [`crate::auth_counter`]). The cart's I/O is exchanged on its own thread too.
//!
//! The core boots latched in `Fault(PowerOn)` with the spindle off; nothing here moves or spins
//! anything that the core did not command. A restart (a crash, `kill -9`, a power loss) comes back
//! the same way: latched, the event log intact and one `Boot` line longer, the counter restored so
//! that a command replayed from before the restart is refused.

extern crate std;

use std::format;
use std::os::raw::c_long;
use std::string::{String, ToString};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};
use std::vec::Vec;

use kerf_protocol::fri::ConnectionQuality;
use kerf_protocol::link::frame::{FrameReader, MAX_FRAME_LEN, encode_appliance};
use kerf_protocol::link::key_file::load_key_file;
use kerf_protocol::link::message::{ApplianceMessage, ApplianceState, Identity};

use crate::auth_counter::{CounterFile, CounterKeeper};
use crate::cart_io::CartLink;
use crate::config::Config;
use crate::core::machine::{Inputs, Machine};
use crate::core::session::Session;
use crate::event_log::{EventLog, LogWriter, Source};
use crate::fri_client::{FriClient, Received};
use crate::link::{Link, LinkEvent};
use crate::realtime::enter_real_time;

/// Everything the process opened at start, before the loop runs.
pub struct Appliance {
    machine: Machine,
    session: Session,
    log: LogWriter,
    counter: CounterKeeper,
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
        let counter = CounterFile::open(&config.log.dir)
            .and_then(CounterKeeper::start)
            .map_err(|e| format!("the authentication counter: {e}"))?;
        let session = Session::new(key, counter.floor(), identity);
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
        let mut pacer =
            ValidationPacer::new(cycle, self.machine.limits().validation_points_per_cycle);
        // A commit handled in the first cycle already gets a first slice's budget.
        self.machine
            .set_validation_budget(pacer.next(false, Duration::ZERO));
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
                if let Some(note) = timing.received(r) {
                    self.log.note(Source::Fri, now_ms(), note);
                }
            }
            // The cart: exchanged on its own thread; inputs that stop arriving age, and the
            // core's I/O timeout decides what that means.
            if let Some(io) = cart.exchange(&outputs) {
                inputs.io = io;
            }
            timing.reached(Stage::Cart);
            // The host's frames, answered on the link they came from.
            for (index, (link, reader)) in self.links.iter().zip(readers.iter_mut()).enumerate() {
                while let Some(event) = link.try_recv() {
                    match event {
                        LinkEvent::Connected(_) | LinkEvent::Closed => {
                            reader.clear();
                            self.session.close();
                        }
                        LinkEvent::Bytes(bytes) => {
                            timing.link_bytes += bytes.len();
                            for byte in bytes {
                                let Some(frame) = reader.push(byte) else {
                                    continue;
                                };
                                timing.link_frames += 1;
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
                                        let sent = Instant::now();
                                        link.send(&out[..n]).ok();
                                        timing.link_sending += sent.elapsed();
                                    }
                                }
                            }
                        }
                    }
                }
            }
            timing.reached(Stage::Link);
            let polled = Instant::now();
            let validating = self.machine.state() == ApplianceState::Validating;
            outputs = self.machine.poll(now_ms(), &inputs);
            self.machine
                .set_validation_budget(pacer.next(validating, polled.elapsed()));
            if let Some(message) = self.session.unsolicited(&mut self.machine) {
                seq = seq.wrapping_add(1);
                let link = active.and_then(|i| self.links.get(i));
                if let (Some(link), Ok(n)) = (link, encode_appliance(seq, &message, &mut out)) {
                    link.send(&out[..n]).ok();
                }
            }
            timing.reached(Stage::Poll);
            if let Some(Err(e)) = received
                .as_ref()
                .map(|r| self.fri.answer(r, outputs.joints))
            {
                self.log.note(Source::Fri, now_ms(), format!("{e:?}"));
            }
            timing.reached(Stage::Answer);
            while let Some(e) = self.machine.pop_event() {
                self.log.event(e.number, e.time_ms, &e.kind);
            }
            timing.reached(Stage::Log);
            if let Some(note) = received.as_ref().and_then(|_| timing.ended()) {
                self.log.note(Source::Fri, now_ms(), note);
            }
            if let Some(e) = self.log.failure() {
                return Err(format!("the event log failed: {e}; stopping"));
            }
            if let Some(e) = self.counter.failure() {
                return Err(format!(
                    "cannot save the authentication counter: {e}; stopping"
                ));
            }
        }
        Ok(())
    }
}

/// Sizes the validation's slice to the time it takes on this build and CPU: each validation
/// starts with [`ValidationPacer::FIRST`] points per cycle, and each slice after is scaled so
/// that a poll takes about a quarter of the cycle (at most doubling or halving per cycle, at most
/// the configured `validation_points_per_cycle`). A debug build runs the inverse kinematics about
/// a hundred times slower than a release build, for which the configured slice is sized: without
/// this its first slice stalled the loop for 84 ms and the controller counted the missed replies.
struct ValidationPacer {
    target: Duration,
    max: u32,
    budget: u32,
}

impl ValidationPacer {
    /// Points in a validation's first slice.
    const FIRST: u32 = 8;

    fn new(cycle: Duration, max: u32) -> Self {
        Self {
            target: cycle / 4,
            max: max.max(1),
            budget: Self::FIRST.min(max.max(1)),
        }
    }

    /// The budget for the next poll, after a poll that took `took` (`validating`: a validation
    /// slice ran in it).
    fn next(&mut self, validating: bool, took: Duration) -> u32 {
        self.budget = if validating {
            let scale = self.target.as_secs_f64() / took.as_secs_f64().max(1e-6);
            let scaled = f64::from(self.budget) * scale.clamp(0.5, 2.0);
            (scaled as u32).clamp(1, self.max)
        } else {
            Self::FIRST.min(self.max)
        };
        self.budget
    }
}

/// The steps of one cycle after its monitoring message arrived, in order.
#[derive(Debug, Clone, Copy)]
enum Stage {
    /// The cart's image exchanged.
    Cart,
    /// The host's frames handled and answered.
    Link,
    /// The core polled and its unasked message sent.
    Poll,
    /// The controller answered.
    Answer,
    /// The core's events queued for the event log.
    Log,
}

/// The stages' names, in [`Stage`]'s order.
const STAGES: [&str; 5] = ["cart", "link", "poll", "answer", "log"];

/// What the FRI loop's timing tells an engineer: a gap between the controller's monitoring
/// messages longer than three cycles (and whether the loop or the controller was late), a cycle
/// that took more than half a cycle (with the time each of its stages took and the loop
/// thread's context switches, so that what stalled is on record), and each change of the
/// connection quality the controller reports.
struct CycleTiming {
    cycle: Duration,
    last_message: Option<Instant>,
    /// When each [`Stage`] of the current cycle ended.
    reached: [Option<Instant>; 5],
    /// The loop thread's usage when the message arrived.
    usage: Option<ThreadUsage>,
    /// Frames and bytes the link stage took in this cycle.
    link_frames: usize,
    link_bytes: usize,
    /// Time the link stage spent writing replies.
    link_sending: Duration,
    quality: Option<ConnectionQuality>,
}

impl CycleTiming {
    fn new(cycle: Duration) -> Self {
        Self {
            cycle,
            last_message: None,
            reached: [None; 5],
            usage: None,
            link_frames: 0,
            link_bytes: 0,
            link_sending: Duration::ZERO,
            quality: None,
        }
    }

    /// A monitoring message arrived now: a note on a long gap or a quality change.
    fn received(&mut self, received: &Received) -> Option<String> {
        let now = Instant::now();
        let gap = self.last_message.replace(now).map(|t| now - t);
        self.reached = [None; 5];
        (self.link_frames, self.link_bytes) = (0, 0);
        self.link_sending = Duration::ZERO;
        let before_usage = core::mem::replace(&mut self.usage, thread_usage());
        let quality = received.message.connection_info.map(|c| c.quality);
        let changed = quality != self.quality;
        let before = core::mem::replace(&mut self.quality, quality);
        match (gap, changed) {
            (Some(gap), _) if gap > 3 * self.cycle => Some(format!(
                "no monitoring message for {} ms ({}; quality {quality:?}{})",
                gap.as_millis(),
                match received.skipped {
                    0 => "none queued behind it: the controller sent late".into(),
                    n => format!("{n} older ones queued behind it: the loop was late"),
                },
                usage_between(before_usage, self.usage)
            )),
            (_, true) if before.is_some() => Some(format!(
                "the controller reports quality {quality:?} (was {before:?})"
            )),
            _ => None,
        }
    }

    /// The cycle's `stage` ended now.
    fn reached(&mut self, stage: Stage) {
        self.reached[stage as usize] = Some(Instant::now());
    }

    /// The cycle ended: a note if its answer left, or the cycle ended, more than half a cycle
    /// after its message, with the microseconds each stage took.
    fn ended(&self) -> Option<String> {
        let start = self.last_message?;
        let answered = self.reached[Stage::Answer as usize]? - start;
        let took = self.reached[Stage::Log as usize]? - start;
        if took <= self.cycle / 2 {
            return None;
        }
        let mut steps = String::new();
        let mut from = start;
        for (name, end) in STAGES.iter().zip(self.reached) {
            let Some(end) = end else { continue };
            let separator = if steps.is_empty() { "" } else { ", " };
            steps.push_str(&format!("{separator}{name} {}", (end - from).as_micros()));
            from = end;
        }
        let switches = usage_between(self.usage, thread_usage());
        Some(format!(
            "answered {} µs after the monitoring message, cycle ended after {} µs ({steps} µs; \
             the link took {} frames, {} bytes, and {} µs to write replies{switches})",
            answered.as_micros(),
            took.as_micros(),
            self.link_frames,
            self.link_bytes,
            self.link_sending.as_micros()
        ))
    }
}

/// What the loop thread has used so far, as the kernel counts it.
#[derive(Debug, Clone, Copy)]
struct ThreadUsage {
    voluntary: c_long,
    involuntary: c_long,
    /// Time on the CPU (without time the hypervisor stole from a virtual CPU).
    cpu: Duration,
    /// Of it, time in the kernel.
    system: Duration,
    /// Page faults served without and with a disk read.
    faults: (c_long, c_long),
}

/// The calling thread's usage so far.
fn thread_usage() -> Option<ThreadUsage> {
    use nix::sys::resource::{UsageWho, getrusage};
    use nix::time::{ClockId, clock_gettime};
    let usage = getrusage(UsageWho::RUSAGE_THREAD).ok()?;
    let cpu = Duration::from(clock_gettime(ClockId::CLOCK_THREAD_CPUTIME_ID).ok()?);
    let system = usage.system_time();
    Some(ThreadUsage {
        voluntary: usage.voluntary_context_switches(),
        involuntary: usage.involuntary_context_switches(),
        cpu,
        system: Duration::new(
            u64::try_from(system.tv_sec()).unwrap_or(0),
            u32::try_from(system.tv_usec()).unwrap_or(0) * 1000,
        ),
        faults: (usage.minor_page_faults(), usage.major_page_faults()),
    })
}

/// The loop thread's usage between `before` and `after`, as a note's tail. Time on the CPU close
/// to the time that passed: the loop's own work; voluntary switches: the loop waited (a lock, the
/// kernel); involuntary: another task took its CPU; none of these: the time went where the guest
/// cannot see it (a virtual machine's vCPU not run).
fn usage_between(before: Option<ThreadUsage>, after: Option<ThreadUsage>) -> String {
    match (before, after) {
        (Some(b), Some(a)) => format!(
            "; {} µs on the CPU ({} µs in the kernel), {} minor and {} major page faults, {} voluntary, {} involuntary context switches",
            a.cpu.saturating_sub(b.cpu).as_micros(),
            a.system.saturating_sub(b.system).as_micros(),
            a.faults.0 - b.faults.0,
            a.faults.1 - b.faults.1,
            a.voluntary - b.voluntary,
            a.involuntary - b.involuntary
        ),
        _ => String::new(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_validation_slice_shrinks_to_fit_the_cycle_on_a_slow_build_and_grows_on_a_fast_one() {
        let cycle = Duration::from_millis(10);
        let mut pacer = ValidationPacer::new(cycle, 256);
        // A slow build: 8 points took 3 ms (a quarter cycle is 2.5 ms).
        let slow = pacer.next(true, Duration::from_millis(3));
        assert_eq!(slow, 6, "scaled to 2.5/3 of 8");
        // Twenty times too slow: halved at most per cycle, never below one point.
        let mut budget = slow;
        for _ in 0..10 {
            budget = pacer.next(true, Duration::from_millis(50));
        }
        assert_eq!(budget, 1);
        // A fast build: doubling per cycle up to the configured slice.
        let grown: Vec<u32> = (0..10)
            .map(|_| pacer.next(true, Duration::from_micros(10)))
            .collect();
        assert_eq!(&grown[..4], &[2, 4, 8, 16]);
        assert_eq!(grown[9], 256);
        // The next validation starts small again.
        assert_eq!(
            pacer.next(false, Duration::from_micros(5)),
            ValidationPacer::FIRST
        );
    }
}
