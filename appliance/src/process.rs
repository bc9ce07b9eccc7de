//! The `kerf-appliance run` process: the core driven at the FRI cycle by the robot's monitoring
//! messages. Around the loop, each on a thread of its own at normal priority: the kerf link's
//! session ([`crate::link_service`]: framing, the handshake, signatures and replay counters made
//! durable on disk, reply encoding), which hands the loop only checked commands through a bounded
//! queue; the cart's I/O ([`crate::cart_io`]); the event log's writer (the loop never waits for
//! the disk); and the authentication counter's reservation, kept ahead on disk
//! ([`crate::auth_counter`]).
//!
//! Each cycle the loop takes a bounded number of the link's commands (so that no input rate takes
//! the cycle), and the core once per monitoring message from the configured controller. A disk
//! that fails (the event log or the counter) is a fault like the others (`StorageFailed`): the
//! tool retracts, the spindle stops, and the appliance goes on serving its status.
//!
//! The core boots latched in `Fault(PowerOn)` with the spindle off; nothing here moves or spins
//! anything that the core did not command. A restart (a crash, `kill -9`, a power loss) comes back
//! the same way: latched, the event log intact and one `Boot` line longer, the counter restored so
//! that a command replayed from before the restart is refused.

extern crate std;

use core::fmt::Write as _;
use std::boxed::Box;
use std::format;
use std::os::raw::c_long;
use std::string::{String, ToString};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{TryRecvError, TrySendError, sync_channel};
use std::time::{Duration, Instant};
use std::vec::Vec;

use kerf_protocol::fri::ConnectionQuality;
use kerf_protocol::link::key_file::load_key_file;
use kerf_protocol::link::message::{ApplianceMessage, ApplianceState, Identity};
use nix::sys::signal::{SigSet, Signal};

use crate::auth_counter::{CounterFile, CounterKeeper};
use crate::cart_io::CartLink;
use crate::config::Config;
use crate::core::interface::Inputs;
use crate::core::machine::Machine;
use crate::core::robot_pace::newer;
use crate::core::session::{Authenticator, capabilities, dispatch};
use crate::core::store::Store;
use crate::event_log::{Entry, EventLog, LogWriter, NoteLimiter, NoteText, Source, note_text};
use crate::fri_client::{FriClient, Received};
use crate::link::Link;
use crate::link_service::{
    COMMAND_QUEUE, COMMANDS_PER_CYCLE, FromLoop, LinkService, LoopEnds, REPLY_QUEUE, ToLoop,
};
use crate::realtime::enter_real_time;

/// Everything the process opened at start, before the loop runs.
pub struct Appliance {
    machine: Machine<Box<Store>>,
    /// The kerf link's session and its links, moved to their thread when the loop starts.
    service: Option<LinkService>,
    log: Arc<LogWriter>,
    counter: Arc<CounterKeeper>,
    fri: FriClient,
    tcp_address: Option<std::net::SocketAddr>,
    config: Config,
}

impl Appliance {
    /// Opens everything `config` names; refuses to start on a key file others can read, an event
    /// log that cannot be written, or an address that cannot be bound.
    pub fn start(config: Config) -> Result<Appliance, String> {
        // A file-size limit then fails a write (EFBIG, handled as a failed disk) instead of
        // killing the process mid-cut; the threads started below inherit the mask.
        let mut xfsz = SigSet::empty();
        xfsz.add(Signal::SIGXFSZ);
        xfsz.thread_block()
            .map_err(|e| format!("cannot block SIGXFSZ: {e}"))?;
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
        let auth = Authenticator::new(key, counter.floor(), identity);
        let counter = Arc::new(counter);
        let log = Arc::new(
            LogWriter::spawn(log)
                .map_err(|e| format!("cannot start the event log's writer: {e}"))?,
        );
        let fri = FriClient::bind(
            config.fri.bind,
            config.fri_version()?,
            config.fri.controller,
        )
        .map_err(|e| format!("cannot bind the FRI client on {}: {e}", config.fri.bind))?;
        let mut links = Vec::new();
        let mut tcp_address = None;
        if let Some(address) = config.link.tcp {
            if address.ip().is_unspecified() {
                let warning = format!(
                    "WARNING: the kerf link serves {address}: every network this cart is on can reach it (bind_all_interfaces = true)"
                );
                std::eprintln!("kerf-appliance: {warning}");
                log.note(Source::Process, 0, warning);
            }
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
        let service = LinkService::new(
            links,
            auth,
            capabilities(&limits),
            u64::from(limits.host_heartbeat_timeout_ms),
            Arc::clone(&log),
            Arc::clone(&counter),
        );
        Ok(Appliance {
            machine: Machine::new(limits, Box::new(Store::new())),
            service: Some(service),
            log,
            counter,
            fri,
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
        self.service
            .as_ref()
            .map(LinkService::link_names)
            .unwrap_or_default()
    }

    /// Runs until `stop` is set: the link's session on a thread of its own, the loop on this one.
    pub fn run(mut self, stop: &AtomicBool) -> Result<(), String> {
        let start = Instant::now();
        let (to_loop, commands) = sync_channel(COMMAND_QUEUE);
        let (replies, from_loop) = sync_channel(REPLY_QUEUE);
        let service = self
            .service
            .take()
            .ok_or("the appliance's loop was started twice")?;
        std::thread::scope(|scope| {
            // Before the loop enters real time, so that the link's thread stays at normal priority.
            std::thread::Builder::new()
                .name("kerf-link".into())
                .spawn_scoped(scope, move || service.run(stop, start, to_loop, from_loop))
                .map_err(|e| format!("cannot start the kerf link's thread: {e}"))?;
            self.serve(stop, start, LoopEnds { commands, replies })
        })
    }

    /// The loop: the robot's messages set the pace; each cycle the cart, the link's checked
    /// commands, the core and its answer to the controller, the host's replies, the log.
    fn serve(&mut self, stop: &AtomicBool, start: Instant, link: LoopEnds) -> Result<(), String> {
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
        let mut foreign = NoteLimiter::default();
        let mut timing = CycleTiming::new(cycle);
        let mut pacer =
            ValidationPacer::new(cycle, self.machine.limits().validation_points_per_cycle);
        // A commit handled in the first cycle already gets a first slice's budget.
        self.machine
            .set_validation_budget(pacer.next(false, Duration::ZERO));
        let mut storage_failed = false;
        let mut unsent_verdict: Option<FromLoop> = None;
        while !stop.load(Ordering::Relaxed) {
            // The robot sets the pace: wait up to a cycle for its monitoring message.
            let mut received = self.fri_receive(cycle, &now_ms, &mut foreign);
            if let Some(r) = &received
                && let Some(note) = timing.received(r)
            {
                self.log.note(Source::Fri, now_ms(), note);
            }
            // The cart: exchanged on its own thread; inputs that stop arriving age, and the
            // core's I/O timeout decides what that means.
            if let Some(io) = cart.exchange(&outputs) {
                inputs.io = io;
            }
            timing.reached(Stage::Cart);
            // The host's commands, checked on the link thread, a bounded number per cycle; the
            // replies go back to it for the connection each came on.
            for _ in 0..COMMANDS_PER_CYCLE {
                let item = match link.commands.try_recv() {
                    Ok(item) => item,
                    Err(TryRecvError::Empty) => break,
                    // The link's thread ends with a stop, or it failed.
                    Err(TryRecvError::Disconnected) if stop.load(Ordering::Relaxed) => {
                        return Ok(());
                    }
                    Err(TryRecvError::Disconnected) => {
                        return Err("the kerf link's thread stopped".into());
                    }
                };
                match item {
                    ToLoop::Command {
                        link: index,
                        generation,
                        command,
                    } => {
                        timing.link_commands += 1;
                        let replies = dispatch(&command, &mut self.machine, &inputs, now_ms());
                        // A full queue drops the replies: the host asks again.
                        let _ = link.replies.try_send(FromLoop::Replies {
                            link: index,
                            generation,
                            replies,
                        });
                    }
                    ToLoop::CounterNotSaved => self.machine.storage_failed(now_ms()),
                }
            }
            timing.reached(Stage::Link);
            // The core: once per monitoring message, oldest first (a message with newer ones
            // queued behind it is counted and answered but moves nothing), or once without one.
            let polled = Instant::now();
            let validating = self.machine.state() == ApplianceState::Validating;
            let mut answer_failed = None;
            let had_message = received.is_some();
            for taken in 1.. {
                // At most a bounded backlog per cycle: a flood of datagrams cannot keep the loop
                // from its cart and its link.
                let next = received
                    .as_ref()
                    .filter(|_| taken < FRI_MESSAGES_PER_CYCLE)
                    .and_then(|_| self.fri_receive(Duration::ZERO, &now_ms, &mut foreign));
                // Stale: a newer message is queued behind it (a copy or an older one is not).
                let stale = match (&received, &next) {
                    (Some(r), Some(n)) => newer(
                        n.message.header.sequence_counter,
                        r.message.header.sequence_counter,
                    ),
                    _ => false,
                };
                inputs.robot = received
                    .as_ref()
                    .and_then(|r| FriClient::robot_inputs(&r.message, now_ms(), stale));
                outputs = self.machine.poll(now_ms(), &inputs);
                // The cart's outputs after every poll: a latched stop reaches the drive at once.
                if let Some(io) = cart.exchange(&outputs) {
                    inputs.io = io;
                }
                if let Some(r) = &received
                    && outputs.answer
                    && let Err(e) = self.fri.answer(r, outputs.joints)
                {
                    answer_failed = Some(e);
                }
                if next.is_none() {
                    break;
                }
                timing.stale += 1;
                received = next;
            }
            self.machine
                .set_validation_budget(pacer.next(validating, polled.elapsed()));
            timing.reached(Stage::Core);
            if let Some(e) = answer_failed {
                self.log.note(Source::Fri, now_ms(), format_args!("{e:?}"));
            }
            // A verdict waits for room in the queue: it is said once, and the host needs it.
            if unsent_verdict.is_none() {
                unsent_verdict = self
                    .machine
                    .take_verdict()
                    .map(|v| FromLoop::Unsolicited(ApplianceMessage::Verdict(v)));
            }
            if let Some(verdict) = unsent_verdict.take()
                && let Err(TrySendError::Full(verdict)) = link.replies.try_send(verdict)
            {
                unsent_verdict = Some(verdict);
            }
            timing.reached(Stage::Host);
            if let Some(more) = foreign.pending_note(now_ms()) {
                self.log.push(
                    Source::Fri,
                    None,
                    now_ms(),
                    Entry::ForeignDatagrams {
                        dropped: more,
                        since_start: self.fri.foreign_datagrams(),
                    },
                );
            }
            while let Some(e) = self.machine.pop_event() {
                self.log.event(e.number, e.time_ms, &e.kind);
            }
            timing.reached(Stage::Log);
            if had_message && let Some(stall) = timing.ended() {
                self.log.push(Source::Fri, None, now_ms(), stall);
            }
            // A disk that fails is a fault like the others: the tool retracts, the spindle stops,
            // the fault latches, and the appliance goes on serving its status.
            if !storage_failed && (self.log.failed() || self.counter.failed()) {
                storage_failed = true;
                let what = self
                    .log
                    .failure()
                    .map(|e| format!("the event log failed: {e}"))
                    .or(self
                        .counter
                        .failure()
                        .map(|e| format!("cannot save the authentication counter: {e}")))
                    .unwrap_or_default();
                std::eprintln!("kerf-appliance: {what}; retracting and latching StorageFailed");
                self.machine.storage_failed(now_ms());
            }
        }
        Ok(())
    }

    /// The next monitoring message from the controller, waiting up to `wait`; a datagram from
    /// the controller that does not decode is logged and skipped. `foreign` counts what other
    /// senders sent, for a note.
    fn fri_receive(
        &mut self,
        wait: Duration,
        now_ms: &dyn Fn() -> u64,
        foreign: &mut NoteLimiter,
    ) -> Option<Received> {
        let before = self.fri.foreign_datagrams();
        let received = match if wait.is_zero() {
            self.fri.try_receive()
        } else {
            self.fri.receive(wait)
        } {
            Ok(r) => r,
            Err(e) => {
                self.log.note(Source::Fri, now_ms(), format_args!("{e}"));
                None
            }
        };
        foreign.count(self.fri.foreign_datagrams() - before);
        received
    }
}

/// Monitoring messages the loop takes per cycle (a backlog after a late cycle is a few).
const FRI_MESSAGES_PER_CYCLE: usize = 16;

/// Sizes the validation's slice to the time it takes on this build and CPU: each validation
/// starts with [`ValidationPacer::FIRST`] points per cycle, and each slice after is scaled so
/// that a poll takes about a quarter of the cycle (at most doubling or halving per cycle, at most
/// the configured `validation_points_per_cycle`). A debug build runs the inverse kinematics about
/// a hundred times slower than a release build, for which the configured slice is sized: without
/// this a debug build's first slice would stall the loop for about 84 ms, and the controller
/// would count the missed replies.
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
    /// The link's checked commands handled and their replies queued.
    Link,
    /// The core polled for each monitoring message, and the controller answered.
    Core,
    /// The core's unasked message queued for the host.
    Host,
    /// The core's events queued for the event log.
    Log,
}

/// The stages' names, in [`Stage`]'s order.
const STAGES: [&str; 5] = ["cart", "link", "core", "host", "log"];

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
    /// The loop thread's usage when the message arrived, and when the one before it did.
    usage: Option<ThreadUsage>,
    usage_before_gap: Option<ThreadUsage>,
    /// The link's checked commands the loop handled in this cycle.
    link_commands: usize,
    /// Monitoring messages of this cycle that had newer ones queued behind them.
    stale: u32,
    /// The gap before this cycle's message, when longer than three cycles.
    long_gap: Option<Duration>,
    quality: Option<ConnectionQuality>,
}

impl CycleTiming {
    fn new(cycle: Duration) -> Self {
        Self {
            cycle,
            last_message: None,
            reached: [None; 5],
            usage: None,
            usage_before_gap: None,
            link_commands: 0,
            stale: 0,
            long_gap: None,
            quality: None,
        }
    }

    /// A monitoring message arrived now: a note on a quality change (a long gap is noted when
    /// the cycle ends, with what queued behind the message).
    fn received(&mut self, received: &Received) -> Option<NoteText> {
        let now = Instant::now();
        let gap = self.last_message.replace(now).map(|t| now - t);
        self.reached = [None; 5];
        self.link_commands = 0;
        self.stale = 0;
        self.long_gap = gap.filter(|g| *g > 3 * self.cycle);
        self.usage_before_gap = core::mem::replace(&mut self.usage, thread_usage());
        let quality = received.message.connection_info.map(|c| c.quality);
        let before = core::mem::replace(&mut self.quality, quality);
        (quality != before && before.is_some()).then(|| {
            note_text(format_args!(
                "the controller reports quality {quality:?} (was {before:?})"
            ))
        })
    }

    /// The cycle's `stage` ended now.
    fn reached(&mut self, stage: Stage) {
        self.reached[stage as usize] = Some(Instant::now());
    }

    /// The cycle ended: a stall on record if its answer left, or the cycle ended, more than half
    /// a cycle after its message (with the microseconds each stage took), or if a long gap came
    /// before the message.
    fn ended(&mut self) -> Option<Entry<NoteText>> {
        let start = self.last_message?;
        let answered = self.reached[Stage::Core as usize]? - start;
        let took = self.reached[Stage::Log as usize]? - start;
        // Noted once: the next cycle without a message ends nothing.
        let reached = core::mem::take(&mut self.reached);
        let gap = self.long_gap.take();
        let slow = took > self.cycle / 2;
        if gap.is_none() && !slow {
            return None;
        }
        let mut note = NoteText::new();
        if let Some(gap) = gap {
            let _ = write!(note, "no monitoring message for {} ms (", gap.as_millis());
            let _ = match self.stale {
                0 => write!(note, "none queued behind it: the controller sent late"),
                n => write!(note, "{n} more queued behind it: the loop was late"),
            };
            let _ = write!(
                note,
                "; quality {:?}{})",
                self.quality,
                UsageBetween(self.usage_before_gap, self.usage)
            );
            if slow {
                let _ = write!(note, "; ");
            }
        }
        if slow {
            let _ = write!(
                note,
                "answered {} µs after the monitoring message, cycle ended after {} µs (",
                answered.as_micros(),
                took.as_micros()
            );
            let mut from = start;
            let mut first = true;
            for (name, end) in STAGES.iter().zip(reached) {
                let Some(end) = end else { continue };
                let separator = if first { "" } else { ", " };
                first = false;
                let _ = write!(note, "{separator}{name} {}", (end - from).as_micros());
                from = end;
            }
            let _ = write!(
                note,
                " µs; the link's commands: {}{})",
                self.link_commands,
                UsageBetween(self.usage, thread_usage())
            );
        }
        Some(Entry::Stall {
            no_message_ms: gap.map(|g| g.as_millis() as u64),
            answered_us: slow.then_some(answered.as_micros() as u64),
            detail: note,
        })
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

/// The loop thread's usage between two readings, as a note's tail. Time on the CPU close to the
/// time that passed: the loop's own work; voluntary switches: the loop waited (a lock, the
/// kernel); involuntary: another task took its CPU; none of these: the time went where the guest
/// cannot see it (a virtual machine's vCPU not run).
struct UsageBetween(Option<ThreadUsage>, Option<ThreadUsage>);

impl core::fmt::Display for UsageBetween {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match (self.0, self.1) {
            (Some(b), Some(a)) => write!(
                f,
                "; {} µs on the CPU ({} µs in the kernel), {} minor and {} major page faults, {} voluntary, {} involuntary context switches",
                a.cpu.saturating_sub(b.cpu).as_micros(),
                a.system.saturating_sub(b.system).as_micros(),
                a.faults.0 - b.faults.0,
                a.faults.1 - b.faults.1,
                a.voluntary - b.voluntary,
                a.involuntary - b.involuntary
            ),
            _ => Ok(()),
        }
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
