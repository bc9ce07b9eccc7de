//! The event log on disk: append-only, one line per event, never truncated, surviving restarts;
//! and the last accepted authentication counter, so that a replayed command stays refused after
//! a restart.
//!
//! `events.log` holds one JSON object per line: `{"boot": B, "number": N, "time_ms": T,
//! "unix_ms": U, "event": "..."}`, where `boot` counts the process starts recorded in the file
//! (each start writes a `Boot` line first), `number` and `time_ms` are the core's (from its boot),
//! `unix_ms` the wall clock, and `event` the event as the core describes it. The file is opened for
//! appending only and each line is flushed to the disk before the call returns.
//!
//! `auth_counter` holds the counter as decimal text; it is replaced atomically (written beside,
//! synced, renamed) each time the counter rises.

extern crate std;

use std::fmt::Debug;
use std::fs::{File, OpenOptions};
use std::io::{self, BufRead, Write};
use std::path::{Path, PathBuf};
use std::string::String;
use std::time::{SystemTime, UNIX_EPOCH};
use std::{format, vec::Vec};

/// The line each process start writes first.
#[derive(Debug)]
struct Boot;

/// The open log.
#[derive(Debug)]
pub struct EventLog {
    file: File,
    counter_path: PathBuf,
    boot: u64,
    counter: u64,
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
        let counter_path = dir.join("auth_counter");
        let counter = match std::fs::read_to_string(&counter_path) {
            Ok(text) => text.trim().parse().map_err(|_| {
                io::Error::new(
                    io::ErrorKind::InvalidData,
                    format!(
                        "{}: not a counter; the appliance will not guess one (restore it or reset the link key)",
                        counter_path.display()
                    ),
                )
            })?,
            Err(e) if e.kind() == io::ErrorKind::NotFound => 0,
            Err(e) => return Err(e),
        };
        let mut log = EventLog {
            file,
            counter_path,
            boot: boots + 1,
            counter,
        };
        log.append(0, 0, &Boot)?;
        Ok(log)
    }

    /// This process's boot number (1 for the first start recorded in the file).
    pub fn boot(&self) -> u64 {
        self.boot
    }

    /// The last authentication counter saved.
    pub fn counter(&self) -> u64 {
        self.counter
    }

    /// Appends one event and syncs it to the disk.
    pub fn append(&mut self, number: u32, time_ms: u64, event: &impl Debug) -> io::Result<()> {
        let unix_ms = SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .map_or(0, |d| d.as_millis());
        let line = format!(
            "{{\"boot\": {}, \"number\": {number}, \"time_ms\": {time_ms}, \"unix_ms\": {unix_ms}, \"event\": {}}}\n",
            self.boot,
            quoted(&format!("{event:?}"))
        );
        self.file.write_all(line.as_bytes())?;
        self.file.sync_data()
    }

    /// Saves `counter` if it is above the saved one (atomically: beside, synced, renamed).
    pub fn save_counter(&mut self, counter: u64) -> io::Result<()> {
        if counter <= self.counter {
            return Ok(());
        }
        let beside = self.counter_path.with_extension("new");
        {
            let mut f = File::create(&beside)?;
            f.write_all(format!("{counter}\n").as_bytes())?;
            f.sync_all()?;
        }
        std::fs::rename(&beside, &self.counter_path)?;
        self.counter = counter;
        Ok(())
    }

    /// Every line in the log in `dir` (for tests and `kerf-appliance events`).
    pub fn read_lines(dir: &Path) -> io::Result<Vec<String>> {
        let f = File::open(dir.join("events.log"))?;
        io::BufReader::new(f).lines().collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::string::ToString;

    #[test]
    fn the_log_survives_a_restart_and_keeps_every_line_and_the_counter() {
        let dir = std::env::temp_dir().join(format!("kerf-events-{}", std::process::id()));
        std::fs::remove_dir_all(&dir).ok();
        {
            let mut log = EventLog::open(&dir).unwrap_or_else(|e| panic!("{e}"));
            assert_eq!((log.boot(), log.counter()), (1, 0));
            log.append(1, 5, &kerf_protocol::link::codes::FaultCode::EStop)
                .unwrap_or_else(|e| panic!("{e}"));
            log.save_counter(7).unwrap_or_else(|e| panic!("{e}"));
            log.save_counter(3).unwrap_or_else(|e| panic!("{e}"));
        }
        let log = EventLog::open(&dir).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!((log.boot(), log.counter()), (2, 7));
        let lines = EventLog::read_lines(&dir).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(lines.len(), 3, "{lines:?}");
        assert!(lines[1].contains("\"boot\": 1") && lines[1].contains("\"event\": \"EStop\""));
        assert!(lines[2].contains("\"boot\": 2") && lines[2].contains("Boot"));
        std::fs::write(dir.join("auth_counter"), "seven").unwrap_or_else(|e| panic!("{e}"));
        let e = EventLog::open(&dir).expect_err("a corrupt counter");
        assert!(e.to_string().contains("not a counter"), "{e}");
        std::fs::remove_dir_all(&dir).ok();
    }
}
