//! The event log on disk: append-only, one line per event, never truncated, surviving restarts.
//!
//! `events.log` holds one JSON object per line, a [`LogLine`] written with serde under the schema
//! of `docs/event-log.md`: `{"boot": B, "source": S, "number": N, "time_ms": T, "unix_ms": U,
//! "event": E}`, where `boot` counts the process starts recorded in the file (each start writes a
//! [`Entry::Boot`] line first), `source` says who recorded it ([`Source`]), `number` is the core's
//! event number (`null` for the other sources), `time_ms` the time from the process's start,
//! `unix_ms` the wall clock, and `event` what happened ([`Entry`]: the core's events as the
//! protocol types them, the link's refusals, the FRI loop's stalls and dropped datagrams, notes).
//! The file is opened for appending only and each line is flushed to the disk before the call
//! returns. [`EventLog::read`] reads a log back as data.
//!
//! The control loop never waits for the event log and never allocates for it: [`LogWriter`] owns
//! it on a thread of its own and takes entries by value through a bounded, preallocated queue (the
//! core's events as they are, texts formatted into fixed buffers of [`NOTE_LEN`] bytes; an entry
//! that finds the queue full is counted, and the count is the next line written). The writer
//! thread serializes and writes them. A disk that fails is reported back to the loop through a
//! flag, and the loop treats it as a fault (`StorageFailed`: retract, spindle off, latched) and
//! goes on serving its status.

extern crate std;

use core::fmt::Write as _;
use std::fs::{File, OpenOptions};
use std::io::{self, BufRead, Write};
use std::path::Path;
use std::string::{String, ToString};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, SyncSender, TrySendError, sync_channel};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{SystemTime, UNIX_EPOCH};
use std::{format, vec::Vec};

use kerf_protocol::link::codes::ErrorCode;
use kerf_protocol::link::message::EventKind;
use serde::{Deserialize, Serialize};

/// Who recorded an entry.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Source {
    /// The process itself (its boot, its configuration, the log's own losses).
    Process,
    /// The safety core (its numbered events).
    Core,
    /// The kerf link: commands refused.
    Link,
    /// The FRI client: a datagram that failed to decode or to send; the loop's timing.
    Fri,
}

/// What one line says. `T` is the text type: a fixed buffer ([`NoteText`]) on the way to the
/// disk, a `String` read back.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Entry<T = String> {
    /// The process started.
    Boot,
    /// One of the core's events (state changes, faults latched and cleared, plans, the cut's end).
    Core(EventKind),
    /// The link refused a command (at most one line per 100 ms, standing for `count` refusals).
    Refused {
        /// The link's name (`tcp`, `serial`).
        link: T,
        /// The refused frame's sequence number (0 when it could not be read).
        sequence: u32,
        /// Why.
        code: ErrorCode,
        /// The code's detail (e.g. the next expected point index).
        detail: u32,
        /// The refusals this line stands for (itself and those since the last line).
        count: u64,
    },
    /// The FRI loop stalled: no monitoring message for longer than three cycles, or an answer (or
    /// the cycle) more than half a cycle after its message.
    Stall {
        /// The gap before the message, ms, when it was the stall.
        no_message_ms: Option<u64>,
        /// The answer's delay after the message, µs, when it was late.
        answered_us: Option<u64>,
        /// What the loop measured: who was late, each stage's time, the thread's context switches.
        detail: T,
    },
    /// Datagrams from other senders than the configured controller were dropped.
    ForeignDatagrams {
        /// Dropped since the last such line.
        dropped: u64,
        /// Dropped since the process started.
        since_start: u64,
    },
    /// Entries the writer's queue was too full to take (written before the next one).
    Dropped {
        /// How many.
        entries: u64,
    },
    /// Anything else, in words.
    Note(T),
}

/// One line of the log.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LogLine<T = String> {
    /// The process start that wrote it (1 for the first recorded in the file).
    pub boot: u64,
    /// Who recorded it.
    pub source: Source,
    /// The core's event number (core entries only).
    pub number: Option<u32>,
    /// Time from the process's start, ms.
    pub time_ms: u64,
    /// Wall clock, ms since the Unix epoch.
    pub unix_ms: u64,
    /// What happened.
    pub event: Entry<T>,
}

impl<T> LogLine<T> {
    /// The core's event this line records, if it records one.
    pub fn core_event(&self) -> Option<&EventKind> {
        match &self.event {
            Entry::Core(kind) => Some(kind),
            _ => None,
        }
    }
}

impl core::fmt::Display for LogLine {
    /// The line as the file holds it.
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        let text = serde_json::to_string(self).map_err(|_| core::fmt::Error)?;
        f.write_str(&text)
    }
}

/// The open log.
#[derive(Debug)]
pub struct EventLog {
    file: File,
    boot: u64,
}

impl EventLog {
    /// Opens (creating if needed) the log in `dir`, counts the boots already in it, and records
    /// this boot.
    ///
    /// A line that is not an entry (torn by a power loss in the middle of its write, or written
    /// in another format) is kept as it is and counted in a note after the boot line: the
    /// appliance starts all the same.
    pub fn open(dir: &Path) -> io::Result<EventLog> {
        std::fs::create_dir_all(dir)?;
        let path = dir.join("events.log");
        let (mut boots, mut unread, mut torn) = (0u64, 0u64, false);
        match std::fs::read(&path) {
            Ok(bytes) => {
                torn = bytes.last().is_some_and(|&b| b != b'\n');
                for line in bytes.split(|&b| b == b'\n').filter(|l| !l.is_empty()) {
                    match serde_json::from_slice::<LogLine>(line) {
                        Ok(l) => boots += u64::from(l.event == Entry::Boot),
                        Err(_) => unread += 1,
                    }
                }
            }
            Err(e) if e.kind() == io::ErrorKind::NotFound => {}
            Err(e) => return Err(e),
        }
        let mut file = OpenOptions::new().append(true).create(true).open(&path)?;
        if torn {
            // The boot line starts a line of its own, after the torn one.
            file.write_all(b"\n")?;
        }
        let mut log = EventLog {
            file,
            boot: boots + 1,
        };
        log.append(Source::Process, None, 0, Entry::<&str>::Boot)?;
        if unread > 0 {
            let note = format!(
                "{unread} earlier lines of this log are not entries (torn by a power loss or in another format); kept as they are"
            );
            log.append(Source::Process, None, 0, Entry::Note(note))?;
        }
        Ok(log)
    }

    /// This process's boot number (1 for the first start recorded in the file).
    pub fn boot(&self) -> u64 {
        self.boot
    }

    /// Appends one entry from `source` (`number`: the core's event number) and syncs it.
    pub fn append<T: Serialize>(
        &mut self,
        source: Source,
        number: Option<u32>,
        time_ms: u64,
        event: Entry<T>,
    ) -> io::Result<()> {
        let unix_ms = SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .map_or(0, |d| d.as_millis() as u64);
        let line = LogLine {
            boot: self.boot,
            source,
            number,
            time_ms,
            unix_ms,
            event,
        };
        let mut text = serde_json::to_string(&line).map_err(io::Error::other)?;
        text.push('\n');
        self.file.write_all(text.as_bytes())?;
        self.file.sync_data()
    }

    /// Every line of the log in `dir`, as data; a line that is not a [`LogLine`] is an
    /// `InvalidData` error naming its number.
    pub fn read(dir: &Path) -> io::Result<Vec<LogLine>> {
        let f = File::open(dir.join("events.log"))?;
        io::BufReader::new(f)
            .lines()
            .enumerate()
            .map(|(i, line)| {
                serde_json::from_str(&line?).map_err(|e| {
                    io::Error::new(
                        io::ErrorKind::InvalidData,
                        format!("events.log line {}: {e}", i + 1),
                    )
                })
            })
            .collect()
    }
}

/// Entries waiting for the disk.
const QUEUE: usize = 1024;

/// Longest note, bytes (a longer one is cut, ending in `...`).
pub const NOTE_LEN: usize = 512;

/// A note's text, formatted without allocating.
pub type NoteText = heapless::String<NOTE_LEN>;

/// Formats `text` into a note, cut at [`NOTE_LEN`] bytes.
pub fn note_text(text: impl core::fmt::Display) -> NoteText {
    let mut out = NoteText::new();
    if write!(out, "{text}").is_err() {
        while out.len() > NOTE_LEN - 3 {
            out.pop();
        }
        let _ = out.push_str("...");
    }
    out
}

/// What the control loop hands the writer.
struct Queued {
    source: Source,
    number: Option<u32>,
    time_ms: u64,
    entry: Entry<NoteText>,
}

/// The event log written on its own thread: [`LogWriter::event`] and [`LogWriter::note`] queue
/// without touching the disk, never wait and never allocate (with 1,024 entries already queued
/// the entry is counted as dropped, and the writer records the count); [`LogWriter::failed`]
/// tells that a disk error happened and [`LogWriter::failure`] what it was; dropping the writer
/// writes what is queued and joins the thread.
pub struct LogWriter {
    queue: Option<SyncSender<Queued>>,
    failure: Arc<Mutex<Option<String>>>,
    failed: Arc<AtomicBool>,
    dropped: Arc<AtomicU64>,
    thread: Option<JoinHandle<()>>,
}

impl LogWriter {
    /// Moves the open `log` to a writer thread.
    pub fn spawn(mut log: EventLog) -> io::Result<LogWriter> {
        let (queue, entries): (SyncSender<Queued>, Receiver<Queued>) = sync_channel(QUEUE);
        let failure = Arc::new(Mutex::new(None));
        let report = Arc::clone(&failure);
        let failed = Arc::new(AtomicBool::new(false));
        let flag = Arc::clone(&failed);
        let dropped = Arc::new(AtomicU64::new(0));
        let lost = Arc::clone(&dropped);
        let thread = std::thread::Builder::new()
            .name("event-log".into())
            .spawn(move || {
                for e in entries {
                    let missed = lost.swap(0, Ordering::Relaxed);
                    let written = if missed > 0 {
                        let dropped = Entry::<&str>::Dropped { entries: missed };
                        log.append(Source::Process, None, e.time_ms, dropped)
                    } else {
                        Ok(())
                    }
                    .and_then(|()| log.append(e.source, e.number, e.time_ms, e.entry));
                    if let Err(e) = written {
                        if let Ok(mut f) = report.lock() {
                            f.get_or_insert(e.to_string());
                        }
                        flag.store(true, Ordering::Release);
                        return;
                    }
                }
            })?;
        Ok(LogWriter {
            queue: Some(queue),
            failure,
            failed,
            dropped,
            thread: Some(thread),
        })
    }

    /// Queues `entry` from `source` (`number`: the core's event number), without waiting or
    /// allocating.
    pub fn push(&self, source: Source, number: Option<u32>, time_ms: u64, entry: Entry<NoteText>) {
        if let Some(q) = &self.queue {
            let queued = Queued {
                source,
                number,
                time_ms,
                entry,
            };
            // Disconnected only when the thread stopped on an error, which `failure` tells.
            if let Err(TrySendError::Full(_)) = q.try_send(queued) {
                self.dropped.fetch_add(1, Ordering::Relaxed);
            }
        }
    }

    /// Queues one of the core's events.
    pub fn event(&self, number: u32, time_ms: u64, event: &EventKind) {
        self.push(
            Source::Core,
            Some(number),
            time_ms,
            Entry::Core(event.clone()),
        );
    }

    /// Queues a note from `source`, described by `text` (formatted here, without allocating:
    /// `format_args!` is the way to pass one).
    pub fn note(&self, source: Source, time_ms: u64, text: impl core::fmt::Display) {
        self.push(source, None, time_ms, Entry::Note(note_text(text)));
    }

    /// Whether a disk error happened (one atomic load: the loop asks every cycle).
    pub fn failed(&self) -> bool {
        self.failed.load(Ordering::Acquire)
    }

    /// The first disk error, once one happened.
    pub fn failure(&self) -> Option<String> {
        if !self.failed() {
            return None;
        }
        self.failure.lock().ok().and_then(|f| f.clone())
    }
}

impl Drop for LogWriter {
    fn drop(&mut self) {
        self.queue = None;
        if let Some(t) = self.thread.take() {
            t.join().ok();
        }
    }
}

/// At most one note per [`NoteLimiter::SPACING_MS`], each with the count of what it stands for.
#[derive(Default)]
pub struct NoteLimiter {
    last_ms: Option<u64>,
    count: u64,
}

impl NoteLimiter {
    /// The least time between two notes, ms.
    pub const SPACING_MS: u64 = 100;

    /// One more occurrence at `now_ms`: `Some(count)` when a note is due.
    pub fn admit(&mut self, now_ms: u64) -> Option<u64> {
        self.count += 1;
        self.pending_note(now_ms)
    }

    /// `n` more occurrences.
    pub fn count(&mut self, n: u64) {
        self.count += n;
    }

    /// `Some(count)` when occurrences are waiting and a note is due at `now_ms`.
    pub fn pending_note(&mut self, now_ms: u64) -> Option<u64> {
        if self.count == 0
            || self
                .last_ms
                .is_some_and(|t| now_ms.saturating_sub(t) < Self::SPACING_MS)
        {
            return None;
        }
        self.last_ms = Some(now_ms);
        Some(core::mem::take(&mut self.count))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use kerf_protocol::link::codes::FaultCode;
    use kerf_protocol::link::message::ApplianceState;
    use std::vec::Vec;

    #[test]
    fn the_log_survives_a_restart_and_keeps_every_line() {
        let dir = std::env::temp_dir().join(format!("kerf-events-{}", std::process::id()));
        std::fs::remove_dir_all(&dir).ok();
        let estop = Entry::<&str>::Core(EventKind::FaultRaised(FaultCode::EStop));
        {
            let mut log = EventLog::open(&dir).unwrap_or_else(|e| panic!("{e}"));
            assert_eq!(log.boot(), 1);
            log.append(Source::Core, Some(1), 5, estop.clone())
                .unwrap_or_else(|e| panic!("{e}"));
        }
        let log = EventLog::open(&dir).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(log.boot(), 2);
        let lines = EventLog::read(&dir).unwrap_or_else(|e| panic!("{e}"));
        let seen: Vec<_> = lines
            .iter()
            .map(|l| (l.boot, l.source, l.number, l.time_ms, l.event.clone()))
            .collect();
        assert_eq!(
            seen,
            [
                (1, Source::Process, None, 0, Entry::Boot),
                (
                    1,
                    Source::Core,
                    Some(1),
                    5,
                    Entry::Core(EventKind::FaultRaised(FaultCode::EStop))
                ),
                (2, Source::Process, None, 0, Entry::Boot),
            ]
        );
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn regression_a_line_torn_by_a_power_loss_does_not_keep_the_appliance_from_starting() {
        let dir = std::env::temp_dir().join(format!("kerf-torn-{}", std::process::id()));
        std::fs::remove_dir_all(&dir).ok();
        drop(EventLog::open(&dir).unwrap_or_else(|e| panic!("{e}")));
        // The power went in the middle of a line's write.
        let mut file = OpenOptions::new()
            .append(true)
            .open(dir.join("events.log"))
            .unwrap_or_else(|e| panic!("{e}"));
        file.write_all(br#"{"boot":1,"source":"core","num"#)
            .unwrap_or_else(|e| panic!("{e}"));
        drop(file);
        let log = EventLog::open(&dir).unwrap_or_else(|e| panic!("the log does not open: {e}"));
        assert_eq!(
            log.boot(),
            2,
            "the boots are counted from the lines that read"
        );
        drop(log);
        // The torn line is kept on a line of its own, and this boot's line after it counts.
        let text = std::fs::read_to_string(dir.join("events.log")).unwrap_or_default();
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines[1], r#"{"boot":1,"source":"core","num"#, "{text}");
        assert!(
            lines[3].contains("1 earlier lines of this log are not entries"),
            "{text}"
        );
        let log = EventLog::open(&dir).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(log.boot(), 3, "{text}");
        std::fs::remove_dir_all(&dir).ok();
    }

    /// Every kind of entry, as the writer queues it.
    fn one_of_each() -> Vec<(Source, Option<u32>, Entry<NoteText>)> {
        std::vec![
            (Source::Process, None, Entry::Boot),
            (
                Source::Core,
                Some(7),
                Entry::Core(EventKind::StateChanged {
                    from: ApplianceState::Cutting,
                    to: ApplianceState::Holding,
                }),
            ),
            (
                Source::Link,
                None,
                Entry::Refused {
                    link: note_text("tcp"),
                    sequence: 41,
                    code: ErrorCode::AuthReplay,
                    detail: 0,
                    count: 3,
                },
            ),
            (
                Source::Fri,
                None,
                Entry::Stall {
                    no_message_ms: Some(42),
                    answered_us: None,
                    detail: note_text("none queued behind it: the controller sent late"),
                },
            ),
            (
                Source::Fri,
                None,
                Entry::ForeignDatagrams {
                    dropped: 12,
                    since_start: 40,
                },
            ),
            (Source::Process, None, Entry::Dropped { entries: 2 }),
            (
                Source::Process,
                None,
                Entry::Note(note_text("a \"quoted\" note")),
            ),
        ]
    }

    #[test]
    fn every_entry_round_trips_through_the_schema_and_a_line_reads_as_documented() {
        let dir = std::env::temp_dir().join(format!("kerf-schema-{}", std::process::id()));
        std::fs::remove_dir_all(&dir).ok();
        {
            let mut log = EventLog::open(&dir).unwrap_or_else(|e| panic!("{e}"));
            for (source, number, entry) in one_of_each() {
                log.append(source, number, 9, entry)
                    .unwrap_or_else(|e| panic!("{e}"));
            }
        }
        let lines = EventLog::read(&dir).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(lines.len(), 1 + one_of_each().len());
        for (line, (source, number, entry)) in lines[1..].iter().zip(one_of_each()) {
            assert_eq!(
                (line.source, line.number, line.time_ms),
                (source, number, 9)
            );
            assert_eq!(
                serde_json::to_value(&line.event).ok(),
                serde_json::to_value(&entry).ok()
            );
        }
        // The shapes docs/event-log.md shows.
        let text = std::fs::read_to_string(dir.join("events.log")).unwrap_or_default();
        let lines: Vec<&str> = text.lines().collect();
        let event = |i: usize| {
            let line = lines[i];
            let at = line.find(r#""event":"#).map_or(0, |at| at + 8);
            &line[at..line.len() - 1]
        };
        assert!(
            lines[0].starts_with(
                r#"{"boot":1,"source":"process","number":null,"time_ms":0,"unix_ms":"#
            )
        );
        assert_eq!(event(0), r#""boot""#);
        assert_eq!(
            event(2),
            r#"{"core":{"StateChanged":{"from":"Cutting","to":"Holding"}}}"#
        );
        assert_eq!(
            event(3),
            r#"{"refused":{"link":"tcp","sequence":41,"code":"AuthReplay","detail":0,"count":3}}"#
        );
        assert_eq!(
            event(4),
            r#"{"stall":{"no_message_ms":42,"answered_us":null,"detail":"none queued behind it: the controller sent late"}}"#
        );
        assert_eq!(
            event(5),
            r#"{"foreign_datagrams":{"dropped":12,"since_start":40}}"#
        );
        assert_eq!(event(6), r#"{"dropped":{"entries":2}}"#);
        assert_eq!(event(7), r#"{"note":"a \"quoted\" note"}"#);
        // A line that is not an entry is refused with its number.
        std::fs::write(
            dir.join("events.log"),
            format!("{}\n{{\"boot\": 1}}\n", lines[0]),
        )
        .unwrap_or_else(|e| panic!("{e}"));
        let err = EventLog::read(&dir).err().map(|e| e.to_string());
        assert!(
            err.as_deref()
                .is_some_and(|e| e.starts_with("events.log line 2:")),
            "{err:?}"
        );
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn the_writer_thread_writes_every_queued_entry_before_it_is_dropped() {
        let dir = std::env::temp_dir().join(format!("kerf-writer-{}", std::process::id()));
        std::fs::remove_dir_all(&dir).ok();
        {
            let log = EventLog::open(&dir).unwrap_or_else(|e| panic!("{e}"));
            let writer = LogWriter::spawn(log).unwrap_or_else(|e| panic!("{e}"));
            for n in 1..=100u32 {
                writer.note(Source::Process, u64::from(n), format_args!("entry {n}"));
            }
            assert_eq!(writer.failure(), None);
        }
        let lines = EventLog::read(&dir).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(lines.len(), 101, "the boot line and every event");
        assert_eq!(lines[100].event, Entry::Note("entry 100".into()));
        std::fs::remove_dir_all(&dir).ok();
    }
}
