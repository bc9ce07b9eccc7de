//! The event log on disk: append-only, one line per event, never truncated, surviving restarts.
//!
//! `events.log` holds one JSON object per line: `{"boot": B, "source": S, "number": N,
//! "time_ms": T, "unix_ms": U, "event": "..."}`, where `boot` counts the process starts recorded
//! in the file (each start writes a `Boot` line first), `source` says who recorded it (`process`,
//! `core`: the safety core's events, numbered; `link`: commands the link refused, with their
//! sequence and code; `fri`: FRI datagrams that failed, and the FRI loop's timing: a late answer,
//! a long gap between monitoring messages, a change of the reported quality), `number` is the core's event number
//! (`null` for the other sources), `time_ms` the time from the process's start, `unix_ms` the
//! wall clock, and `event` the entry as its source describes it. The file is opened for
//! appending only and each line is flushed to the disk before the call returns.
//!
//! The control loop never waits for the event log and never allocates for it: [`LogWriter`] owns
//! it on a thread of its own and takes entries by value through a bounded, preallocated queue (the
//! core's events as they are, notes formatted into a fixed buffer of [`NOTE_LEN`] bytes; an entry
//! that finds the queue full is counted, and the count is the next line written). The writer
//! thread formats and writes them. A disk that fails is reported back to the loop through a flag,
//! and the loop treats it as a fault (`StorageFailed`: retract, spindle off, latched) and goes on
//! serving its status.

extern crate std;

use core::fmt::Write as _;
use std::fmt::Debug;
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

/// The line each process start writes first.
#[derive(Debug)]
struct Boot;

/// Who recorded an entry.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Source {
    /// The process itself (its boot).
    Process,
    /// The safety core (its numbered events).
    Core,
    /// The kerf link: a command refused, with its sequence number and code.
    Link,
    /// The FRI client: a datagram that failed to decode or to send; the loop's timing.
    Fri,
}

impl Source {
    fn name(self) -> &'static str {
        match self {
            Source::Process => "process",
            Source::Core => "core",
            Source::Link => "link",
            Source::Fri => "fri",
        }
    }
}

/// The open log.
#[derive(Debug)]
pub struct EventLog {
    file: File,
    boot: u64,
}

/// JSON string escaping for an event's text.
fn quoted(text: &str) -> String {
    let mut out = String::with_capacity(text.len() + 2);
    out.push('"');
    for c in text.chars() {
        match c {
            '"' => out.push_str("\\\""),
            '\\' => out.push_str("\\\\"),
            c if (c as u32) < 0x20 => out.push_str(&format!("\\u{:04x}", c as u32)),
            c => out.push(c),
        }
    }
    out.push('"');
    out
}

impl EventLog {
    /// Opens (creating if needed) the log in `dir`, counts the boots already in it, reads the
    /// saved counter, and records this boot.
    pub fn open(dir: &Path) -> io::Result<EventLog> {
        std::fs::create_dir_all(dir)?;
        let path = dir.join("events.log");
        let boots = match File::open(&path) {
            Ok(f) => io::BufReader::new(f)
                .lines()
                .map_while(Result::ok)
                .filter(|l| l.contains("\"event\": \"Boot\""))
                .count() as u64,
            Err(e) if e.kind() == io::ErrorKind::NotFound => 0,
            Err(e) => return Err(e),
        };
        let file = OpenOptions::new().append(true).create(true).open(&path)?;
        let mut log = EventLog {
            file,
            boot: boots + 1,
        };
        log.append(Source::Process, None, 0, &Boot)?;
        Ok(log)
    }

    /// This process's boot number (1 for the first start recorded in the file).
    pub fn boot(&self) -> u64 {
        self.boot
    }

    /// Appends one entry from `source` (`number`: the core's event number) and syncs it.
    pub fn append(
        &mut self,
        source: Source,
        number: Option<u32>,
        time_ms: u64,
        event: &impl Debug,
    ) -> io::Result<()> {
        self.append_text(source, number, time_ms, &format!("{event:?}"))
    }

    /// Appends one entry described by `text` and syncs it to the disk.
    pub fn append_text(
        &mut self,
        source: Source,
        number: Option<u32>,
        time_ms: u64,
        text: &str,
    ) -> io::Result<()> {
        let unix_ms = SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .map_or(0, |d| d.as_millis());
        let number = number.map_or("null".to_string(), |n| n.to_string());
        let line = format!(
            "{{\"boot\": {}, \"source\": \"{}\", \"number\": {number}, \"time_ms\": {time_ms}, \"unix_ms\": {unix_ms}, \"event\": {}}}\n",
            self.boot,
            source.name(),
            quoted(text)
        );
        self.file.write_all(line.as_bytes())?;
        self.file.sync_data()
    }

    /// Every line in the log in `dir` (for tests and `kerf-appliance events`).
    pub fn read_lines(dir: &Path) -> io::Result<Vec<String>> {
        let f = File::open(dir.join("events.log"))?;
        io::BufReader::new(f).lines().collect()
    }
}

use kerf_protocol::link::message::EventKind;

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

/// What an entry says.
#[allow(clippy::large_enum_variant)] // by value through a preallocated queue: a box would allocate
enum Body {
    /// One of the core's events, formatted by the writer.
    Core(EventKind),
    /// A note, already formatted.
    Note(NoteText),
}

/// What the control loop hands the writer.
struct Entry {
    source: Source,
    number: Option<u32>,
    time_ms: u64,
    body: Body,
}

/// The event log written on its own thread: [`LogWriter::event`] and [`LogWriter::note`] queue
/// without touching the disk, never wait and never allocate (with 1,024 entries already queued
/// the entry is counted as dropped, and the writer records the count); [`LogWriter::failed`]
/// tells that a disk error happened and [`LogWriter::failure`] what it was; dropping the writer
/// writes what is queued and joins the thread.
pub struct LogWriter {
    queue: Option<SyncSender<Entry>>,
    failure: Arc<Mutex<Option<String>>>,
    failed: Arc<AtomicBool>,
    dropped: Arc<AtomicU64>,
    thread: Option<JoinHandle<()>>,
}

impl LogWriter {
    /// Moves the open `log` to a writer thread.
    pub fn spawn(mut log: EventLog) -> io::Result<LogWriter> {
        let (queue, entries): (SyncSender<Entry>, Receiver<Entry>) = sync_channel(QUEUE);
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
                        let text = format!("{missed} entries dropped: the log's queue was full");
                        log.append_text(Source::Process, None, e.time_ms, &text)
                    } else {
                        Ok(())
                    }
                    .and_then(|()| match &e.body {
                        Body::Core(kind) => log.append(e.source, e.number, e.time_ms, kind),
                        Body::Note(text) => log.append_text(e.source, e.number, e.time_ms, text),
                    });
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

    fn push(&self, source: Source, number: Option<u32>, time_ms: u64, body: Body) {
        if let Some(q) = &self.queue {
            let entry = Entry {
                source,
                number,
                time_ms,
                body,
            };
            // Disconnected only when the thread stopped on an error, which `failure` tells.
            if let Err(TrySendError::Full(_)) = q.try_send(entry) {
                self.dropped.fetch_add(1, Ordering::Relaxed);
            }
        }
    }

    /// Queues one of the core's events (the writer formats it).
    pub fn event(&self, number: u32, time_ms: u64, event: &EventKind) {
        self.push(
            Source::Core,
            Some(number),
            time_ms,
            Body::Core(event.clone()),
        );
    }

    /// Queues an entry from another source than the core, described by `text` (formatted here,
    /// without allocating: `format_args!` is the way to pass one).
    pub fn note(&self, source: Source, time_ms: u64, text: impl core::fmt::Display) {
        self.push(source, None, time_ms, Body::Note(note_text(text)));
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

    #[test]
    fn the_log_survives_a_restart_and_keeps_every_line() {
        let dir = std::env::temp_dir().join(format!("kerf-events-{}", std::process::id()));
        std::fs::remove_dir_all(&dir).ok();
        {
            let mut log = EventLog::open(&dir).unwrap_or_else(|e| panic!("{e}"));
            assert_eq!(log.boot(), 1);
            log.append(
                Source::Core,
                Some(1),
                5,
                &kerf_protocol::link::codes::FaultCode::EStop,
            )
            .unwrap_or_else(|e| panic!("{e}"));
        }
        let log = EventLog::open(&dir).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(log.boot(), 2);
        let lines = EventLog::read_lines(&dir).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(lines.len(), 3, "{lines:?}");
        assert!(lines[1].contains("\"boot\": 1") && lines[1].contains("\"event\": \"EStop\""));
        assert!(
            lines[1].contains("\"source\": \"core\", \"number\": 1"),
            "{}",
            lines[1]
        );
        assert!(lines[0].contains("\"source\": \"process\", \"number\": null"));
        assert!(lines[2].contains("\"boot\": 2") && lines[2].contains("Boot"));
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
        let lines = EventLog::read_lines(&dir).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(lines.len(), 101, "the boot line and every event");
        assert!(lines[100].contains("entry 100"), "{}", lines[100]);
        std::fs::remove_dir_all(&dir).ok();
    }
}
